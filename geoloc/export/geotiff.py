"""The photo warped onto its placement's grid, written as a Cloud-Optimized GeoTIFF.

Output pixel centre (i, j) samples the photo (bilinear) at the photo point whose reference position is that
centre's: the inverse of photo px → ``H`` → reference affine → target CRS. With the reference's CRS the whole
chain is one 3×3 matrix (``cv2.warpPerspective``, exact); across CRSs the reference px are computed exactly by
pyproj on a 16-px lattice, interpolated bilinearly in between (projections are smooth at that scale), and
``H⁻¹`` is applied per pixel (``cv2.remap``). The photo's valid mask travels as a fourth channel through the same
bilinear sampling, so the alpha band is 255 inside the photo, 0 outside and on its nodata, and ramps over the
half pixel along the outline (an antialiased edge; the footprint's corners are the alpha's corners).

Memory stays bounded: blocks of ``block`` px are warped and written one at a time into a tiled temporary
GeoTIFF (blocks outside the footprint are skipped), its overviews are built (alpha-weighted average), and
GDAL's COG driver copies it, compressed; GDAL's block cache is capped meanwhile. The result replaces ``path``
only when complete, so a killed run leaves a hidden ``.*.tmp`` (see :func:`geoloc.atomicio.remove_stale_tmp`), never
a half-written GeoTIFF.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import shapely

from geoloc.atomicio import TMP_SUFFIX
from geoloc.errors import InputError
from geoloc.export.placement import Placement
from geoloc.georef.transform import crs_to_pixel, pixel_to_crs
from geoloc.imaging import PreparedImage, prepare_image

BLOCK = 1024
COG_BLOCK = 512
LATTICE = 16
GDAL_CACHE_MB = 128


def load_photo(photo) -> PreparedImage:
    """A photo as uint8 pixels + valid mask: a path GDAL reads, an (H, W[, 3]) array, or a PreparedImage."""
    if isinstance(photo, (str, os.PathLike)):
        from geoloc.georef.raster import GeoRaster

        return prepare_image(GeoRaster.open(photo))
    return prepare_image(photo)


def _bilinear_weights(nodes: np.ndarray, n: int) -> np.ndarray:
    """(n, len(nodes)) matrix interpolating values at integer ``nodes`` (increasing, 0 … n − 1) to 0 … n − 1."""
    W = np.zeros((n, len(nodes)))
    if len(nodes) == 1:
        W[:, 0] = 1.0
        return W
    t = np.arange(n)
    k = np.clip(np.searchsorted(nodes, t, side="right") - 1, 0, len(nodes) - 2)
    f = (t - nodes[k]) / (nodes[k + 1] - nodes[k])
    W[t, k] = 1.0 - f
    W[t, k + 1] = f
    return W


def _photo_maps(placement: Placement, col0: int, row0: int, bw: int, bh: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 (bh, bw) photo x / y sampled by each output pixel centre of a block (target CRS ≠ reference's)."""
    cols = np.unique(np.r_[np.arange(0, bw, LATTICE), bw - 1])
    rows = np.unique(np.r_[np.arange(0, bh, LATTICE), bh - 1])
    I, J = np.meshgrid(col0 + cols, row0 + rows)
    x, y = pixel_to_crs(placement.transform, I.ravel(), J.ravel())
    u, v = placement.crs_to_ref_px(x, y)
    Wr, Wc = _bilinear_weights(rows, bh), _bilinear_weights(cols, bw)
    U = Wr @ u.reshape(len(rows), len(cols)) @ Wc.T
    V = Wr @ v.reshape(len(rows), len(cols)) @ Wc.T
    Hi = np.linalg.inv(placement.H)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = Hi[2, 0] * U + Hi[2, 1] * V + Hi[2, 2]
        mx = (Hi[0, 0] * U + Hi[0, 1] * V + Hi[0, 2]) / w
        my = (Hi[1, 0] * U + Hi[1, 1] * V + Hi[1, 2]) / w
    bad = ~(np.isfinite(mx) & np.isfinite(my)) | (w <= 0)
    mx[bad], my[bad] = -1e6, -1e6  # far outside: sampled as border (alpha 0)
    return mx.astype(np.float32), my.astype(np.float32)


def _warp_block(image: np.ndarray, placement: Placement, window) -> np.ndarray:
    """(channels, bh, bw) uint8 of a (rows, cols, channels) photo (alpha last) over one output window
    (col0, row0, bw, bh)."""
    import cv2

    col0, row0, bw, bh = window
    border = {"borderMode": cv2.BORDER_CONSTANT, "borderValue": 0}
    if placement.same_crs:
        M = placement.output_to_photo_matrix() @ np.array([[1.0, 0, col0], [0, 1.0, row0], [0, 0, 1.0]])
        out = cv2.warpPerspective(image, M, (bw, bh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, **border)
    else:
        mx, my = _photo_maps(placement, col0, row0, bw, bh)
        out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, **border)
    return np.moveaxis(out.reshape(bh, bw, -1), 2, 0)


def _windows(placement: Placement, block: int):
    """Output windows (col0, row0, bw, bh) of ``block`` px that meet the footprint's outline."""
    cols, rows = crs_to_pixel(placement.transform, *placement.outline(), offset="corner")
    outline = shapely.Polygon(np.column_stack([cols, rows])).buffer(1.0)
    for row0 in range(0, placement.height, block):
        for col0 in range(0, placement.width, block):
            bw, bh = min(block, placement.width - col0), min(block, placement.height - row0)
            if outline.intersects(shapely.box(col0, row0, col0 + bw, row0 + bh)):
                yield col0, row0, bw, bh


def _tmp_beside(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def overview_factors(width: int, height: int, smallest: int = 512) -> list[int]:
    """Powers of two down to the first level whose larger side fits ``smallest`` px (as the COG driver does)."""
    factors, f = [], 2
    while max(width, height) > smallest and max(width, height) / f * 2 > smallest:
        factors.append(f)
        f *= 2
    return factors


def write_geotiff(photo, placement: Placement, path: str | os.PathLike, *, block: int = BLOCK,
                  compress: str = "ZSTD", level: int = 1, tags: dict | None = None) -> Path:
    """Warp ``photo`` onto ``placement``'s grid and write a COG (uint8 RGB or gray + alpha) at ``path``.

    ``compress`` / ``level``: the COG driver's (ZSTD 1 with the horizontal predictor compresses as well as DEFLATE 6
    here, several times faster).
    ``tags`` (str → JSON-able) are written as GDAL metadata beside the homography (``GEOLOC_H``).
    """
    import rasterio
    import rasterio.shutil
    from rasterio.enums import ColorInterp, Resampling

    prep = load_photo(photo)
    if prep.size != placement.photo_size:
        raise InputError(f"photo is {prep.size[0]}×{prep.size[1]} px but was placed as "
                         f"{placement.photo_size[0]}×{placement.photo_size[1]}")
    bands = 1 if prep.image.ndim == 2 else 3
    image = np.dstack([prep.image, np.where(prep.mask, 255, 0).astype(np.uint8)])  # photo + alpha
    interp = [ColorInterp.gray] if bands == 1 else [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw, cog = _tmp_beside(path), _tmp_beside(path)
    meta = {"GEOLOC_H": json.dumps(np.asarray(placement.H).round(12).tolist()),
            **{k: v if isinstance(v, str) else json.dumps(v) for k, v in (tags or {}).items()}}
    try:
        with rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB):
            with rasterio.open(raw, "w", driver="GTiff", width=placement.width, height=placement.height,
                               count=bands + 1, dtype="uint8", crs=placement.crs.to_wkt(),
                               transform=placement.transform, tiled=True, blockxsize=COG_BLOCK, blockysize=COG_BLOCK,
                               sparse_ok=True, bigtiff="IF_SAFER",
                               photometric="MINISBLACK" if bands == 1 else "RGB") as ds:
                ds.colorinterp = [*interp, ColorInterp.alpha]
                ds.update_tags(**meta)
                for col0, row0, bw, bh in _windows(placement, block):
                    ds.write(_warp_block(image, placement, (col0, row0, bw, bh)),
                             window=rasterio.windows.Window(col0, row0, bw, bh))
                # Built here (alpha-weighted) rather than by the COG driver, which is several times slower.
                ds.build_overviews(overview_factors(placement.width, placement.height), Resampling.average)
            rasterio.shutil.copy(raw, cog, driver="COG", compress=compress, predictor="YES", level=level,
                                 blocksize=COG_BLOCK, num_threads="ALL_CPUS", bigtiff="IF_SAFER")
        with open(cog, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(cog, path)
    finally:
        raw.unlink(missing_ok=True)
        cog.unlink(missing_ok=True)
    return path
