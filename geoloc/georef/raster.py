"""``GeoRaster``: pixels + rasterio ``Affine`` + CRS, read lazily through windows.

A GeoRaster is either backed by a file (metadata read on open, pixels read per window, so a
1024×1024 crop of a 30000×30000 GeoTIFF reads only that window) or by an in-memory array.
Pixel arrays are always (bands, rows, cols), as rasterio returns them.
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
from affine import Affine
from pyproj import CRS

from geoloc.errors import GeoreferenceError, InputError, RasterReadError
from geoloc.georef import transform as tf
from geoloc.georef.crs import as_crs, from_wgs84, to_wgs84
from geoloc.imagefile import quiet_not_georeferenced, require_complete, require_pixels


def _sidecar_crs(path: Path) -> CRS | None:
    """CRS from a ``.prj`` beside the image (GDAL reads ``.aux.xml`` itself, not ``.prj``)."""
    for prj in (path.with_suffix(".prj"), Path(str(path) + ".prj")):
        if prj.is_file():
            try:
                return CRS.from_user_input(prj.read_text(errors="replace").strip())
            except Exception as exc:  # pyproj raises CRSError; any failure means a bad sidecar
                raise GeoreferenceError(f"unreadable projection file: {exc}", path=prj) from exc
    return None


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise RasterReadError("file not found", path=path, hint="check the path")
    if path.is_dir():
        raise RasterReadError("is a folder, not a raster", path=path, hint="give the path of an image file")
    if path.stat().st_size == 0:
        raise RasterReadError("file is empty", path=path, hint="the download or copy may have been interrupted")


@dataclasses.dataclass(frozen=True)
class GeoRaster:
    """A raster with an affine transform and CRS (both may be absent for plain images)."""

    width: int
    height: int
    count: int
    dtype: str
    transform: Affine = Affine.identity()
    crs: CRS | None = None
    nodata: float | None = None
    path: str | None = None
    array: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def open(cls, path: str | os.PathLike, crs=None) -> "GeoRaster":
        """Open any raster GDAL reads (GeoTIFF, JP2, JPG/PNG with world file + .prj/.aux.xml); a JPEG or PNG cut
        short is a :class:`RasterReadError` (GDAL would read it as a partial image).

        ``crs`` overrides or supplies the CRS (e.g. for a world file without ``.prj``).
        """
        import rasterio
        from rasterio.errors import RasterioIOError

        path = Path(path)
        _check_readable(path)
        require_complete(path)
        quiet_not_georeferenced()
        try:
            with rasterio.open(path) as ds:
                transform, ds_crs = ds.transform, ds.crs
                width, height, count = ds.width, ds.height, ds.count
                dtype, nodata = ds.dtypes[0], ds.nodata
        except RasterioIOError as exc:
            raise RasterReadError(
                f"not a readable raster ({_short(exc, path)})",
                path=path,
                hint="the file may be truncated or not an image",
            ) from exc
        if crs is not None:
            crs_ = as_crs(crs)
        elif ds_crs is not None:
            crs_ = as_crs(ds_crs)
        else:
            crs_ = _sidecar_crs(path)
        return cls(
            width=width,
            height=height,
            count=count,
            dtype=dtype,
            transform=transform,
            crs=crs_,
            nodata=nodata,
            path=str(path),
        )

    @classmethod
    def from_array(
        cls, array: np.ndarray, transform: Affine = Affine.identity(), crs=None, nodata: float | None = None
    ) -> "GeoRaster":
        """Wrap an array (rows, cols) or (bands, rows, cols)."""
        arr = np.asarray(array)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[1] == 0 or arr.shape[2] == 0:
            raise InputError(f"expected a (bands, rows, cols) array, got shape {np.shape(array)}")
        return cls(
            width=arr.shape[2],
            height=arr.shape[1],
            count=arr.shape[0],
            dtype=str(arr.dtype),
            transform=transform,
            crs=as_crs(crs) if crs is not None else None,
            nodata=nodata,
            array=arr,
        )

    @classmethod
    def from_corner_latlon(
        cls, source, tl_lat: float, tl_lon: float, br_lat: float, br_lon: float, mode: str = "mercator"
    ) -> "GeoRaster":
        """A plain image (path or array) whose outer corners are known in lat/lon.

        ``mode="mercator"`` for web-map exports (affine built in EPSG:3857), ``"linear"`` for
        images linear in lat/lon (EPSG:4326).
        """
        base = cls._plain(source)
        T, crs = tf.affine_from_corner_latlon(tl_lat, tl_lon, br_lat, br_lon, base.width, base.height, mode)
        return dataclasses.replace(base, transform=T, crs=as_crs(crs))

    @classmethod
    def from_xyz_tiles(cls, source, z: int, row: int, col: int, n_rows: int, n_cols: int) -> "GeoRaster":
        """An image (path or array, any pixel size) covering an XYZ Web-Mercator tile block, exactly."""
        base = cls._plain(source)
        T = tf.xyz_tile_affine(z, row, col, n_rows, n_cols, base.width, base.height)
        return dataclasses.replace(base, transform=T, crs=as_crs("EPSG:3857"))

    @classmethod
    def _plain(cls, source) -> "GeoRaster":
        if isinstance(source, GeoRaster):
            return source
        if isinstance(source, np.ndarray):
            return cls.from_array(source)
        return cls.open(source)

    # ------------------------------------------------------------------ properties
    @property
    def georeferenced(self) -> bool:
        return self.crs is not None and self.transform != Affine.identity()

    @property
    def georeference(self) -> tf.Georeference | None:
        """Its transform and CRS; None when it is not :attr:`georeferenced`."""
        return tf.Georeference(self.transform, self.crs) if self.georeferenced else None

    @property
    def name(self) -> str:
        return self.path or "<array>"

    def require_georeference(self) -> "GeoRaster":
        if not self.georeferenced:
            raise GeoreferenceError(
                "raster has no georeferencing (no CRS or no geotransform)",
                path=self.path,
                hint="use a GeoTIFF, add a world file (.jgw/.pgw/.wld) with a .prj, or give corner coordinates",
            )
        return self

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(left, bottom, right, top) in the raster CRS (north-up and rotated rasters alike)."""
        xs, ys = tf.pixel_to_crs(
            self.transform, [0, self.width, 0, self.width], [0, 0, self.height, self.height], offset="corner"
        )
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    # ------------------------------------------------------------------ coordinates
    def pixel_to_crs(self, u, v):
        """Keypoint (pixel-centre) coordinates → CRS."""
        return tf.pixel_to_crs(self.require_georeference().transform, u, v)

    def crs_to_pixel(self, x, y):
        return tf.crs_to_pixel(self.require_georeference().transform, x, y)

    def pixel_to_lonlat(self, u, v):
        x, y = self.pixel_to_crs(u, v)
        return to_wgs84(self.crs, x, y)

    def lonlat_to_pixel(self, lon, lat):
        self.require_georeference()
        x, y = from_wgs84(self.crs, lon, lat)
        return self.crs_to_pixel(x, y)

    def contains_pixel(self, u, v) -> np.ndarray:
        u, v = np.asarray(u, float), np.asarray(v, float)
        return (u >= -0.5) & (v >= -0.5) & (u < self.width - 0.5) & (v < self.height - 0.5)

    # ------------------------------------------------------------------ pixels
    def read(
        self,
        window: tuple[int, int, int, int] | None = None,
        bands: list[int] | None = None,
        out_shape: tuple[int, int] | None = None,
        resampling: str = "bilinear",
    ) -> np.ndarray:
        """Pixels (bands, rows, cols) of ``window = (col_off, row_off, width, height)`` (whole raster if None).

        ``bands`` are 1-based as in rasterio. ``out_shape = (rows, cols)`` resamples while reading: ``"bilinear"``
        or ``"average"`` (the mean of the covered pixels, for strong downsampling).
        """
        if resampling not in ("bilinear", "average"):
            raise InputError(f"resampling must be bilinear or average, not {resampling!r}")
        col_off, row_off, w, h = window if window is not None else (0, 0, self.width, self.height)
        if w <= 0 or h <= 0 or col_off < 0 or row_off < 0 or col_off + w > self.width or row_off + h > self.height:
            raise InputError(f"window {window} outside raster of {self.width}×{self.height}", path=self.path)
        idx = list(bands) if bands is not None else list(range(1, self.count + 1))
        if any(b < 1 or b > self.count for b in idx):
            raise InputError(f"band index out of range 1..{self.count}: {idx}", path=self.path)
        if self.array is not None:
            arr = self.array[[b - 1 for b in idx], row_off : row_off + h, col_off : col_off + w]
            if out_shape is not None and tuple(out_shape) != (h, w):
                import cv2

                inter = cv2.INTER_LINEAR if resampling == "bilinear" else cv2.INTER_AREA
                arr = np.stack([cv2.resize(b, (out_shape[1], out_shape[0]), interpolation=inter) for b in arr])
            return arr
        return self._read_file(idx, (col_off, row_off, w, h), out_shape, resampling)

    def _read_file(self, idx, window, out_shape, resampling: str = "bilinear") -> np.ndarray:
        import rasterio
        from rasterio.enums import Resampling
        from rasterio.errors import RasterioError
        from rasterio.windows import Window

        require_pixels(self.path, *(window[2:] if out_shape is None else out_shape[::-1]))
        kwargs = {}
        if out_shape is not None:
            kwargs = {"out_shape": (len(idx), *out_shape), "resampling": Resampling[resampling]}
        quiet_not_georeferenced()
        try:
            with rasterio.open(self.path) as ds:
                return ds.read(idx, window=Window(*window), **kwargs)
        except RasterioError as exc:
            raise RasterReadError(
                f"pixels cannot be read ({_short(exc, self.path)})",
                path=self.path,
                hint="the file may be truncated or corrupt",
            ) from exc

    def crop(
        self, col_off: int, row_off: int, width: int, height: int, clamp: bool = True, bands: list[int] | None = None
    ) -> "GeoRaster":
        """An in-memory GeoRaster of a window, its transform shifted to the window origin.

        With ``clamp`` the window is shifted (not shrunk, where the raster is large enough) to lie inside.
        """
        if clamp:
            width, height = min(width, self.width), min(height, self.height)
            col_off = int(min(max(col_off, 0), self.width - width))
            row_off = int(min(max(row_off, 0), self.height - height))
        arr = self.read((col_off, row_off, width, height), bands=bands)
        T = self.transform @ Affine.translation(col_off, row_off)
        return GeoRaster(
            width=width,
            height=height,
            count=arr.shape[0],
            dtype=str(arr.dtype),
            transform=T,
            crs=self.crs,
            nodata=self.nodata,
            path=self.path,
            array=arr,
        )

    def crop_centered(self, u: float, v: float, size: int | tuple[int, int], clamp: bool = True) -> "GeoRaster":
        """Crop of ``size`` (or (width, height)) centred on keypoint (u, v), clamped at the borders."""
        w, h = (size, size) if isinstance(size, int) else size
        return self.crop(int(round(u + 0.5 - w / 2)), int(round(v + 0.5 - h / 2)), w, h, clamp=clamp)

    def valid_mask(self, arr: np.ndarray) -> np.ndarray:
        """(rows, cols) bool: pixels that are not nodata in any band and finite."""
        arr = np.asarray(arr)
        if arr.ndim == 2:
            arr = arr[None]
        ok = np.ones(arr.shape[1:], bool)
        if np.issubdtype(arr.dtype, np.floating):
            ok &= np.isfinite(arr).all(axis=0)
        if self.nodata is not None and np.isfinite(self.nodata):
            ok &= ~(arr == self.nodata).all(axis=0)
        return ok


def _short(exc: BaseException, path=None) -> str:
    """GDAL's own reason, one line: rasterio's "See previous exception" wrapper is replaced by its cause,
    the "<file>, band 1: " prefix and GDAL's parenthesized advice are dropped."""
    while "previous exception" in str(exc) and exc.__cause__ is not None:
        exc = exc.__cause__
    text = str(exc.args[-1] if isinstance(getattr(exc, "args", None), tuple) and exc.args else exc)
    text = text.splitlines()[0] if text else type(exc).__name__
    text = re.sub(r"^.*?, band \d+: ", "", text)
    text = re.sub(r"\s*\(this error can be .*?\)$", "", text)
    if path is not None and text.startswith(f"{path}: "):
        text = text[len(f"{path}: ") :]
    return text[:200]
