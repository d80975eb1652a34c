"""Basemaps read by windows: any raster GDAL opens (GeoTIFF, COG, VRT mosaic; any CRS), or a folder of XYZ tiles.

An XYZ folder holds ``<z>/<x>/<y>.jpg|jpeg|png`` (Web Mercator, ``y`` counted from the north, the layout of
EarthMatch's Sentinel-2 cloudless tiles). Each zoom level becomes one GDAL VRT mosaic (written where the caller
says; the tiles are read in place, only those a window touches). A missing tile reads as 0, which is nodata.

Reads go through :meth:`Basemap.read_region`: one window of the basemap, averaged down to the pixel grid asked
for, from the raster's overviews when it has them (build them, ``gdaladdo``, for large basemaps), in chunks, with
GDAL's block cache held to ``CACHE_MB``: the memory a read needs follows the output size, never the basemap's.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
from pyproj import Geod

from geoloc.errors import InputError, RasterReadError
from geoloc.georef.crs import WEB_MERCATOR, to_wgs84
from geoloc.georef.raster import GeoRaster
from geoloc.georef.transform import crs_to_pixel, xyz_tile_bounds
from geoloc.run.atomicio import atomic_write_text

TILE_SUFFIXES = (".jpg", ".jpeg", ".png")
CACHE_MB = 64
_INT = re.compile(r"^\d+$")


@dataclasses.dataclass(frozen=True)
class Basemap:
    """A basemap: ``levels`` are its rasters, finest first (one for a GDAL raster, one per zoom for XYZ tiles)."""

    source: str
    levels: tuple[GeoRaster, ...]

    @property
    def crs(self):
        return self.levels[0].crs

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """The union of the levels' bounds (left, bottom, right, top) in :attr:`crs`."""
        b = np.array([r.bounds for r in self.levels])
        return float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max())

    def pixel_m(self, level: GeoRaster, x: float, y: float) -> float:
        """Ground size (m) of one pixel of ``level`` at CRS point (x, y)."""
        kx, ky = metres_per_unit(level.crs, x, y)
        return math.sqrt(abs(level.transform.a * kx * level.transform.e * ky))

    def level_for(self, pixel_m: float, x: float, y: float) -> GeoRaster:
        """The coarsest level whose pixels are no larger than ``pixel_m`` metres at (x, y) (else the finest)."""
        fine_enough = [r for r in self.levels if self.pixel_m(r, x, y) <= pixel_m * 1.0001]
        return fine_enough[-1] if fine_enough else self.levels[0]

    def read_region(self, level: GeoRaster, bounds, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """Gray float32 pixels (rows, cols) = ``shape`` of CRS ``bounds`` (left, bottom, right, top) and their
        valid mask; the part of ``bounds`` outside ``level`` is invalid. Pixels are averaged when downsampling,
        from the raster's coarsest adequate overview, in chunks of at most ``CHUNK_PX``² source pixels."""
        rows, cols = shape
        left, bottom, right, top = bounds
        gray = np.zeros(shape, np.float32)
        valid = np.zeros(shape, bool)
        u, v = crs_to_pixel(level.transform, [left, right], [top, bottom], offset="corner")
        u0, u1 = sorted(float(a) for a in u)
        v0, v1 = sorted(float(a) for a in v)
        su, sv = (u1 - u0) / cols, (v1 - v0) / rows  # level pixels per output pixel
        # Output pixels whose source lies inside the level.
        c0, c1 = max(0, math.ceil(-u0 / su - 1e-9)), min(cols, math.floor((level.width - u0) / su + 1e-9))
        r0, r1 = max(0, math.ceil(-v0 / sv - 1e-9)), min(rows, math.floor((level.height - v0) / sv + 1e-9))
        if c1 - c0 < 1 or r1 - r0 < 1:
            return gray, valid
        with _Reader(level, min(su, sv)) as reader:
            f = reader.factor
            step = max(1, int(CHUNK_PX // max(su / f, sv / f)))  # output pixels per chunk side
            for rr in range(r0, r1, step):
                for cc in range(c0, c1, step):
                    re, ce = min(r1, rr + step), min(c1, cc + step)
                    win = [(u0 + cc * su) / f, (v0 + rr * sv) / f, (u0 + ce * su) / f, (v0 + re * sv) / f]
                    g, ok = reader.read(win, (re - rr, ce - cc))
                    gray[rr:re, cc:ce], valid[rr:re, cc:ce] = g, ok
        return gray, valid


#: Largest chunk side (source pixels) :meth:`Basemap.read_region` reads at once: 2048² × 3 bands = 12 MB.
CHUNK_PX = 2048


class _Reader:
    """One open raster (at the overview whose decimation ``factor`` is the largest not above the wanted one)."""

    def __init__(self, level: GeoRaster, wanted_factor: float):
        self.level, self.factor, self._ds, self._env = level, 1.0, None, None
        self.bands = [1, 2, 3] if level.count >= 3 else [1]
        if level.array is not None:
            return
        import rasterio
        from rasterio.errors import RasterioIOError

        self._env = rasterio.Env(GDAL_CACHEMAX=CACHE_MB)
        self._env.__enter__()
        try:
            with rasterio.open(level.path) as ds:
                factors = [f for f in ds.overviews(1) if f <= wanted_factor]
            overview = {"overview_level": len(factors) - 1} if factors else {}
            self._ds = rasterio.open(level.path, **overview)
        except RasterioIOError as exc:
            self.close()
            raise RasterReadError(f"basemap not readable ({exc})", path=level.path) from exc
        self.factor = level.width / self._ds.width

    def read(self, win, shape) -> tuple[np.ndarray, np.ndarray]:
        """Gray and valid (``shape``) of source window ``win`` = [u0, v0, u1, v1] (pixels of this overview)."""
        w, h = (self.level.width, self.level.height) if self._ds is None else (self._ds.width, self._ds.height)
        eps = 1e-6  # a window edge that is a whole pixel up to rounding stays that pixel
        a0, b0 = max(0, math.floor(win[0] + eps)), max(0, math.floor(win[1] + eps))
        a1, b1 = min(w, max(a0 + 1, math.ceil(win[2] - eps))), min(h, max(b0 + 1, math.ceil(win[3] - eps)))
        if self._ds is None:
            px = self.level.read((a0, b0, a1 - a0, b1 - b0), bands=self.bands)
        else:
            from rasterio.errors import RasterioError
            from rasterio.windows import Window

            try:
                px = self._ds.read(self.bands, window=Window(a0, b0, a1 - a0, b1 - b0))
            except RasterioError as exc:
                raise RasterReadError(f"basemap pixels not readable ({exc})", path=self.level.path) from exc
        ok = self.level.valid_mask(px)
        px = px.astype(np.float32)
        g = px[0] if len(self.bands) == 1 else 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2]
        return resize_valid(g, ok, shape)

    def close(self) -> None:
        if self._ds is not None:
            self._ds.close()
            self._ds = None
        if self._env is not None:
            self._env.__exit__(None, None, None)
            self._env = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def resize_valid(image: np.ndarray, valid: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``image`` (float32) resized to ``shape`` (averaged when shrinking) over its ``valid`` pixels only; an output
    pixel is valid when at least half of what it covers is."""
    import cv2

    if image.shape == tuple(shape):
        return np.where(valid, image, 0.0).astype(np.float32), valid
    ok = valid.astype(np.float32)
    size = (shape[1], shape[0])
    inter = cv2.INTER_AREA if image.shape[0] >= shape[0] else cv2.INTER_LINEAR
    g = cv2.resize(image * ok, size, interpolation=inter)
    o = cv2.resize(ok, size, interpolation=inter)
    return np.where(o > 0.5, g / np.maximum(o, 1e-6), 0.0).astype(np.float32), o > 0.5


_GEOD = Geod(ellps="WGS84")


def metres_per_unit(crs, x: float, y: float) -> tuple[float, float]:
    """Ground metres per CRS unit along x and along y at (x, y) (1, 1 for UTM; 1/cos φ for Web Mercator)."""
    lon, lat = to_wgs84(crs, [x, x + 1.0, x], [y, y, y + 1.0])
    _, _, dx = _GEOD.inv(lon[0], lat[0], lon[1], lat[1])
    _, _, dy = _GEOD.inv(lon[0], lat[0], lon[2], lat[2])
    if not (dx > 0 and dy > 0):
        raise InputError(f"CRS point ({x:g}, {y:g}) has no ground scale (outside the CRS's area?)")
    return float(dx), float(dy)


def open_basemap(path: str | Path, vrt_dir: str | Path | None = None) -> Basemap:
    """A GDAL raster (georeferenced) or an XYZ tile folder; the latter's VRTs go to ``vrt_dir``
    (default: the folder itself)."""
    path = Path(path)
    if not path.exists():
        raise InputError(
            "basemap not found", path=path, hint="give a GeoTIFF/VRT or an XYZ tile folder <z>/<x>/<y>.jpg"
        )
    if not path.is_dir():
        return Basemap(str(path), (GeoRaster.open(path).require_georeference(),))
    zooms = sorted((int(p.name) for p in path.iterdir() if p.is_dir() and _INT.match(p.name)), reverse=True)
    out = Path(vrt_dir) if vrt_dir is not None else path
    out.mkdir(parents=True, exist_ok=True)
    levels = [lv for z in zooms if (lv := _xyz_level(path / str(z), z, out / f"basemap-z{z}.vrt")) is not None]
    if not levels:
        raise InputError(
            "no XYZ tiles in the folder", path=path, hint="expected <z>/<x>/<y>.jpg|png, e.g. 14/4823/6160.jpg"
        )
    return Basemap(str(path), tuple(levels))


def _xyz_level(zoom_dir: Path, z: int, vrt: Path) -> GeoRaster | None:
    tiles = {}
    for xdir in zoom_dir.iterdir():
        if not (xdir.is_dir() and _INT.match(xdir.name)):
            continue
        for f in xdir.iterdir():
            if f.suffix.lower() in TILE_SUFFIXES and _INT.match(f.stem) and f.stat().st_size > 0:
                tiles[(int(xdir.name), int(f.stem))] = f.resolve()
    if not tiles:
        return None
    first = GeoRaster.open(next(iter(tiles.values())))
    size = first.width
    if first.height != size:
        raise RasterReadError(f"XYZ tiles must be square, this one is {first.width}×{first.height}", path=first.path)
    atomic_write_text(vrt, xyz_vrt(tiles, z, size, first.count))
    return GeoRaster.open(vrt)


def xyz_vrt(tiles: dict[tuple[int, int], Path], z: int, size: int, bands: int) -> str:
    """VRT XML of a mosaic of XYZ tiles ``{(x, y): path}`` of ``size`` px at zoom ``z`` (3 bands, or 1 from gray
    tiles; pixel value 0, where a tile is missing, is nodata)."""
    xs = [x for x, _ in tiles]
    ys = [y for _, y in tiles]
    x0, y0 = min(xs), min(ys)
    nx, ny = max(xs) - x0 + 1, max(ys) - y0 + 1
    left, bottom, right, top = xyz_tile_bounds(z, y0, x0, ny, nx)
    res = (right - left) / (nx * size)
    out_bands = 3 if bands >= 3 else 1
    parts = [
        f'<VRTDataset rasterXSize="{nx * size}" rasterYSize="{ny * size}">',
        f"<SRS>{escape(WEB_MERCATOR.to_wkt())}</SRS>",
        f"<GeoTransform>{left!r}, {res!r}, 0, {top!r}, 0, {-res!r}</GeoTransform>",
    ]
    for b in range(1, out_bands + 1):
        parts.append(f'<VRTRasterBand dataType="Byte" band="{b}"><NoDataValue>0</NoDataValue>')
        for (x, y), p in sorted(tiles.items()):
            parts.append(
                f'<SimpleSource><SourceFilename relativeToVRT="0">{escape(str(p))}</SourceFilename>'
                f"<SourceBand>{b if bands >= 3 else 1}</SourceBand>"
                f'<SourceProperties RasterXSize="{size}" RasterYSize="{size}" DataType="Byte" '
                f'BlockXSize="{size}" BlockYSize="1"/>'
                f'<SrcRect xOff="0" yOff="0" xSize="{size}" ySize="{size}"/>'
                f'<DstRect xOff="{(x - x0) * size}" yOff="{(y - y0) * size}" xSize="{size}" ySize="{size}"/>'
                "</SimpleSource>"
            )
        parts.append("</VRTRasterBand>")
    parts.append("</VRTDataset>")
    return "\n".join(parts) + "\n"
