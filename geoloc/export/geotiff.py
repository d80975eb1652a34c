"""The photo warped onto its placement's grid, written as a Cloud-Optimized GeoTIFF.

Output pixel centre (i, j) samples the photo (bilinear) at the photo point whose reference position is that
centre's: the inverse of photo px → ``H`` → reference affine → target CRS. With the reference's CRS the whole
chain is one 3×3 matrix (``cv2.warpPerspective``, exact); across CRSs the reference px are computed exactly by
pyproj on a 16-px lattice, interpolated bilinearly in between (projections are smooth at that scale), and
``H⁻¹`` is applied per pixel (``cv2.remap``). The photo's valid mask travels as a fourth channel through the same
bilinear sampling, so the alpha band is 255 inside the photo, 0 outside and on its nodata, and ramps over the
half pixel along the outline (an antialiased edge; the footprint's corners are the alpha's corners).

Colour is sampled premultiplied by alpha and written straight (divided by alpha where it is partial), so the
overviews are alpha-weighted averages: each warped block is halved (``cv2.INTER_AREA``) once per overview level
and written to that level's temporary GeoTIFF as it is made (GDAL's own alpha-aware averaging over the whole
image costs several times more). A VRT declares the levels as the full-resolution temporary's overviews and
GDAL's COG driver copies it, compressed, overviews included. Memory stays bounded: one block at a time, blocks
outside the footprint skipped, GDAL's block cache capped. The result replaces ``path`` only when complete, so a killed
run leaves a hidden ``.*.tmp`` (see :func:`geoloc.run.atomicio.remove_stale_tmp`), never
a half-written GeoTIFF.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import shapely
from affine import Affine

from geoloc.errors import InputError
from geoloc.export.placement import Placement
from geoloc.georef.raster import GeoRaster
from geoloc.georef.transform import crs_to_pixel, pixel_to_crs
from geoloc.imaging import PreparedImage, prepare_image
from geoloc.run.atomicio import atomic_path, temporary_beside

BLOCK = 1024
COG_BLOCK = 512
LATTICE = 16
GDAL_CACHE_MB = 128


def load_photo(photo) -> PreparedImage:
    """A photo as uint8 pixels + valid mask: a path GDAL reads, an (H, W[, 3]) array, or a PreparedImage."""
    if isinstance(photo, (str, os.PathLike)):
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
    grid_u, grid_v = np.meshgrid(col0 + cols, row0 + rows)
    x, y = pixel_to_crs(placement.transform, grid_u.ravel(), grid_v.ravel())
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
    """(bh, bw, channels) uint8 of a (rows, cols, channels) photo (colour premultiplied by its last channel, alpha)
    over one output window (col0, row0, bw, bh)."""
    import cv2

    col0, row0, bw, bh = window
    border = {"borderMode": cv2.BORDER_CONSTANT, "borderValue": 0}
    if placement.same_crs:
        M = placement.output_to_photo_matrix() @ np.array([[1.0, 0, col0], [0, 1.0, row0], [0, 0, 1.0]])
        out = cv2.warpPerspective(image, M, (bw, bh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, **border)
    else:
        mx, my = _photo_maps(placement, col0, row0, bw, bh)
        out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, **border)
    return out.reshape(bh, bw, -1)


def _straight(block: np.ndarray) -> np.ndarray:
    """(channels, h, w) of an (h, w, channels) block with premultiplied colour: colour divided by partial alphas."""
    a = block[..., -1]
    edge = (a > 0) & (a < 255)
    if edge.any():
        block = block.copy()
        colour = block[edge, :-1].astype(np.uint32)
        block[edge, :-1] = np.minimum(255, (colour * 255 + a[edge, None] // 2) // a[edge, None]).astype(np.uint8)
    return np.moveaxis(block, 2, 0)


def _halve(block: np.ndarray) -> np.ndarray:
    """An (h, w, channels) premultiplied block → its 2×2 means, (⌈h/2⌉, ⌈w/2⌉): the next overview level's pixels
    (an odd last row or column is paired with a transparent one beyond the edge)."""
    import cv2

    h, w = block.shape[:2]
    if h % 2 or w % 2:
        block = np.pad(block, ((0, h % 2), (0, w % 2), (0, 0)))
    return cv2.resize(block, (block.shape[1] // 2, block.shape[0] // 2), interpolation=cv2.INTER_AREA).reshape(
        block.shape[0] // 2, block.shape[1] // 2, -1
    )


def _windows(placement: Placement, block: int):
    """Output windows (col0, row0, bw, bh) of ``block`` px that meet the footprint's outline."""
    cols, rows = crs_to_pixel(placement.transform, *placement.outline(), offset="corner")
    outline = shapely.Polygon(np.column_stack([cols, rows])).buffer(1.0)
    for row0 in range(0, placement.height, block):
        for col0 in range(0, placement.width, block):
            bw, bh = min(block, placement.width - col0), min(block, placement.height - row0)
            if outline.intersects(shapely.box(col0, row0, col0 + bw, row0 + bh)):
                yield col0, row0, bw, bh


def _vrt(raw: Path, levels: list[Path], placement: Placement, interp: list[str], tags: dict) -> str:
    """A VRT over ``raw`` whose bands declare ``levels`` (one file per overview factor, in order) as overviews."""
    from xml.sax.saxutils import escape, quoteattr

    T = placement.transform
    meta = "".join(f"<MDI key={quoteattr(k)}>{escape(v)}</MDI>" for k, v in tags.items())
    bands = []
    for b, name in enumerate(interp, start=1):
        overviews = "".join(
            f"<Overview><SourceFilename>{escape(str(p))}</SourceFilename><SourceBand>{b}</SourceBand></Overview>"
            for p in levels
        )
        bands.append(
            f'<VRTRasterBand dataType="Byte" band="{b}"><ColorInterp>{name}</ColorInterp><SimpleSource>'
            f"<SourceFilename>{escape(str(raw))}</SourceFilename><SourceBand>{b}</SourceBand></SimpleSource>"
            f"{overviews}</VRTRasterBand>"
        )
    return (
        f'<VRTDataset rasterXSize="{placement.width}" rasterYSize="{placement.height}">'
        f"<SRS>{escape(placement.crs.to_wkt())}</SRS><GeoTransform>{T.c!r},{T.a!r},{T.b!r},{T.f!r},{T.d!r},{T.e!r}"
        f"</GeoTransform><Metadata>{meta}</Metadata>{''.join(bands)}</VRTDataset>"
    )


def overview_factors(width: int, height: int, smallest: int = 512) -> list[int]:
    """Powers of two down to the first level whose larger side fits ``smallest`` px (as the COG driver does)."""
    factors, f = [], 2
    while max(width, height) > smallest and max(width, height) / f * 2 > smallest:
        factors.append(f)
        f *= 2
    return factors


def write_geotiff(
    photo,
    placement: Placement,
    path: str | os.PathLike,
    *,
    block: int = BLOCK,
    compress: str = "ZSTD",
    level: int = 1,
    tags: dict | None = None,
) -> Path:
    """Warp ``photo`` onto ``placement``'s grid and write a COG (uint8 RGB or gray + alpha) at ``path``.

    ``compress`` / ``level``: the COG driver's (ZSTD 1 with the horizontal predictor compresses as well as DEFLATE 6
    here, several times faster).
    ``tags`` (str → JSON-able) are written as GDAL metadata beside the homography (``GEOLOC_H``).
    """
    import contextlib

    import rasterio
    import rasterio.shutil
    from rasterio.windows import Window

    prep = load_photo(photo)
    if prep.size != placement.photo_size:
        raise InputError(
            f"photo is {prep.size[0]}×{prep.size[1]} px but was placed as "
            f"{placement.photo_size[0]}×{placement.photo_size[1]}"
        )
    bands = 1 if prep.image.ndim == 2 else 3
    image = np.dstack([prep.image, np.where(prep.mask, 255, 0).astype(np.uint8)])  # photo + alpha
    interp = (["Gray"] if bands == 1 else ["Red", "Green", "Blue"]) + ["Alpha"]
    factors = overview_factors(placement.width, placement.height)
    if factors and factors[-1] > block:
        raise InputError(f"a {placement.width}×{placement.height} px output needs blocks of {factors[-1]} px or more")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw, vrt = temporary_beside(path), temporary_beside(path)
    levels = [temporary_beside(path) for _ in factors]
    meta = {
        "GEOLOC_H": json.dumps(np.asarray(placement.H).round(12).tolist()),
        **{k: v if isinstance(v, str) else json.dumps(v) for k, v in (tags or {}).items()},
    }
    crs = placement.crs.to_wkt()
    profile = dict(
        driver="GTiff",
        count=bands + 1,
        dtype="uint8",
        tiled=True,
        blockxsize=COG_BLOCK,
        blockysize=COG_BLOCK,
        sparse_ok=True,
        bigtiff="IF_SAFER",
    )
    try:
        with rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB):
            with contextlib.ExitStack() as stack:
                outs = [
                    stack.enter_context(
                        rasterio.open(
                            p,
                            "w",
                            width=-(-placement.width // f),
                            height=-(-placement.height // f),
                            crs=crs,
                            transform=placement.transform @ Affine.scale(f),
                            **profile,
                        )
                    )
                    for p, f in zip([raw, *levels], [1, *factors])
                ]
                for col0, row0, bw, bh in _windows(placement, block):
                    pixels = _warp_block(image, placement, (col0, row0, bw, bh))
                    for ds, f in zip(outs, [1, *factors]):
                        if f > 1:
                            pixels = _halve(pixels)
                        ds.write(
                            _straight(pixels), window=Window(col0 // f, row0 // f, pixels.shape[1], pixels.shape[0])
                        )
            vrt.write_text(_vrt(raw, levels, placement, interp, meta), encoding="utf-8")
            with atomic_path(path) as cog:
                rasterio.shutil.copy(
                    vrt,
                    cog,
                    driver="COG",
                    compress=compress,
                    predictor="YES",
                    level=level,
                    blocksize=COG_BLOCK,
                    num_threads="ALL_CPUS",
                    bigtiff="IF_SAFER",
                )
    finally:
        for p in (raw, vrt, *levels):
            p.unlink(missing_ok=True)
    return path
