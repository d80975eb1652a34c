"""Satellite tiles of a UAV region: the corner table, georeferencing, and which tile serves a frame.

The UAVLoc-M3 JPG tiles carry no georeferencing; their corners and sizes ship as data
(``geoloc/data/uavloc_m3_tiles.json``, facts from the release's code). A tile that GDAL can
georeference itself (GeoTIFF, world file + .prj) is used as is and overrides the table; a
region folder may also hold its own table (``tiles.json``, same format) that overrides the shipped one.

Chongmingdao tiles are named by the UAV id ranges they serve (``1517~1653,3310~3459.jpg``):
:meth:`TileSet.select` picks a tile by id range first, by bounds otherwise.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import json
import os
import re
from pathlib import Path

import rasterio
from rasterio.windows import Window

from geoloc.aligners.base import DetectorAligner, Features
from geoloc.aligners.blocks import BlockFeatures
from geoloc.errors import ConfigError, GeoreferenceError, InputError
from geoloc.georef.crs import position_problem
from geoloc.georef.raster import GeoRaster
from geoloc.imagefile import quiet_not_georeferenced
from geoloc.imaging import prepare_image
from geoloc.run.atomicio import atomic_path

TABLE_FORMAT = "geoloc-uav-tiles/1"
LOCAL_TABLE_NAME = "tiles.json"
TILE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
#: Untiled images (JPG/PNG: one-row blocks) above this many pixels are copied once to a tiled GeoTIFF:
#: a window of a baseline JPEG decodes every row above it (≈ 15 s per 1024² crop of a 16128×8192 tile).
TILED_COPY_MIN_PIXELS = 4096 * 4096
_STRIP_ROWS = 512
_CACHE_MB = 64
_RANGE = re.compile(r"^\s*(\d+)\s*~\s*(\d+)\s*$")


def parse_id_ranges(name: str) -> list[tuple[int, int]]:
    """``"1517~1653,3310~3459"`` → [(1517, 1653), (3310, 3459)]; [] when the name is not a range list."""
    parts = name.split(",")
    ranges = []
    for part in parts:
        m = _RANGE.match(part)
        if not m:
            return []
        a, b = int(m.group(1)), int(m.group(2))
        ranges.append((min(a, b), max(a, b)))
    return ranges


@dataclasses.dataclass(frozen=True)
class TileSpec:
    """One table entry: outer-corner lat/lon and the pixel size the corners refer to."""

    key: str
    match: str
    tl_lat: float
    tl_lon: float
    br_lat: float
    br_lon: float
    width: int
    height: int
    mode: str = "mercator"

    def __post_init__(self):
        for lon, lat in ((self.tl_lon, self.tl_lat), (self.br_lon, self.br_lat)):
            if (why := position_problem(lon, lat)) is not None:
                raise InputError(f"tile {self.key!r}: corner {why}")
        if self.width < 0 or self.height < 0:  # 0: not given (the raster's own size)
            raise InputError(f"tile {self.key!r}: width and height must be ≥ 0 px, got {self.width}×{self.height}")

    def matches(self, path: Path) -> bool:
        if self.match == "stem":
            return path.stem.lower() == self.key.lower()
        if self.match == "first-id":
            ranges = parse_id_ranges(path.stem)
            return bool(ranges) and str(ranges[0][0]) == self.key
        raise ConfigError(f"tile table: unknown match rule {self.match!r} for {self.key!r}")

    def linear_pixel(self, lon, lat):
        """The release's own (linear in lat/lon) pixel of a point, as it computed ``pxGT`` (before int())."""
        x = (lon - self.tl_lon) / (self.br_lon - self.tl_lon) * self.width
        y = (self.tl_lat - lat) / (self.tl_lat - self.br_lat) * self.height
        return x, y

    def linear_lonlat(self, x, y):
        """Inverse of :meth:`linear_pixel` (corner-convention pixel coordinates)."""
        lon = self.tl_lon + x / self.width * (self.br_lon - self.tl_lon)
        lat = self.tl_lat - y / self.height * (self.tl_lat - self.br_lat)
        return lon, lat


def _read_table_file(text: str, where: str) -> dict[str, list[TileSpec]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"tile table is not valid JSON: {exc}", path=where) from exc
    if data.get("format") != TABLE_FORMAT or not isinstance(data.get("regions"), dict):
        raise ConfigError(f"tile table must have format {TABLE_FORMAT!r} and a 'regions' object", path=where)
    mode = data.get("mode", "mercator")
    out: dict[str, list[TileSpec]] = {}
    for region, entry in data["regions"].items():
        specs = []
        for t in entry.get("tiles", []):
            try:
                specs.append(
                    TileSpec(
                        key=str(t["key"]),
                        match=t.get("match", "stem"),
                        tl_lat=float(t["tl_lat"]),
                        tl_lon=float(t["tl_lon"]),
                        br_lat=float(t["br_lat"]),
                        br_lon=float(t["br_lon"]),
                        width=int(t["width"]),
                        height=int(t["height"]),
                        mode=t.get("mode", mode),
                    )
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(
                    f"tile table entry {t!r} of region {region!r} is incomplete: {exc}", path=where
                ) from exc
        out[region] = specs
    return out


def shipped_table() -> dict[str, list[TileSpec]]:
    """The UAVLoc-M3 tile table shipped with the toolkit, region → specs."""
    res = importlib.resources.files("geoloc") / "data" / "uavloc_m3_tiles.json"
    return _read_table_file(res.read_text(encoding="utf-8"), "geoloc/data/uavloc_m3_tiles.json")


def load_table(path: str | Path) -> dict[str, list[TileSpec]]:
    path = Path(path)
    return _read_table_file(path.read_text(encoding="utf-8"), str(path))


def cache_root() -> Path:
    """``$GEOLOC_CACHE`` or ``~/.cache/geoloc``."""
    env = os.environ.get("GEOLOC_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "geoloc"


def _untiled(raster: GeoRaster) -> bool:
    quiet_not_georeferenced()
    with rasterio.open(raster.path) as ds:
        bh, bw = ds.block_shapes[0]
    return bh < 16 or bw >= raster.width  # scanline / strip organised


def tiled_copy(raster: GeoRaster, cache_dir: Path | None = None) -> GeoRaster:
    """A tiled, JPEG-compressed GeoTIFF copy of a file-backed raster, made once and cached.

    The source is read forward in strips of ``_STRIP_ROWS`` rows (a sequential JPEG decode: memory
    stays at one strip, never the whole tile). The copy carries ``raster``'s transform and CRS; the
    cache key is the source's absolute path, size and modification time.
    """
    src = Path(raster.path).resolve()
    st = src.stat()
    key = hashlib.sha1(f"{src}|{st.st_size}|{st.st_mtime_ns}".encode()).hexdigest()[:16]
    folder = Path(cache_dir) if cache_dir is not None else cache_root() / "uav-tiles"
    target = folder / f"{src.stem}-{key}.tif"
    if not target.is_file():
        rgb = raster.count == 3 and raster.dtype == "uint8"
        profile = dict(
            driver="GTiff",
            width=raster.width,
            height=raster.height,
            count=raster.count,
            dtype=raster.dtype,
            tiled=True,
            blockxsize=512,
            blockysize=512,
            BIGTIFF="IF_SAFER",
            compress="JPEG" if rgb else "DEFLATE",
            **({"photometric": "YCBCR", "jpeg_quality": 95} if rgb else {}),
        )
        if raster.crs is not None:
            profile.update(crs=raster.crs.to_wkt(), transform=raster.transform)
        # A small block cache: GDAL would otherwise keep every decoded row (the whole tile) cached.
        quiet_not_georeferenced()
        with atomic_path(target, ".tif") as tmp, rasterio.Env(GDAL_CACHEMAX=_CACHE_MB):
            with rasterio.open(src) as ds, rasterio.open(tmp, "w", **profile) as out:
                for row in range(0, raster.height, _STRIP_ROWS):
                    win = Window(0, row, raster.width, min(_STRIP_ROWS, raster.height - row))
                    out.write(ds.read(window=win), window=win)
    copy = GeoRaster.open(target)
    return dataclasses.replace(copy, transform=raster.transform, crs=raster.crs)


@dataclasses.dataclass(frozen=True)
class Tile:
    """A georeferenced satellite tile (file-backed, windowed reads) and the table entry it came from.

    Read pixels through :meth:`reader`: large untiled images are then served from a tiled copy.
    """

    name: str
    raster: GeoRaster
    ranges: tuple[tuple[int, int], ...] = ()
    spec: TileSpec | None = None
    _reader: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)
    _features: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_features": {}}  # a worker extracts its own blocks

    def reader(self) -> GeoRaster:
        """The raster to read windows from (same transform/CRS as :attr:`raster`)."""
        if "r" not in self._reader:
            r = self.raster
            if r.path is not None and r.array is None and r.width * r.height >= TILED_COPY_MIN_PIXELS and _untiled(r):
                r = tiled_copy(r)
            self._reader["r"] = r
        return self._reader["r"]

    def window_features(self, aligner: DetectorAligner, window: tuple[int, int, int, int], mask) -> Features | None:
        """``aligner``'s features of the tile's ``window`` (col, row, width, height) as its crop gives them
        (``mask``: the crop's valid pixels), cut out of blocks of the tile that each run extracts once
        (:class:`~geoloc.aligners.blocks.BlockFeatures`); None where they cannot come from blocks: an aligner
        whose features depend on the whole image, or a tile of more than 8 bits (each crop is stretched on its
        own)."""
        if self.raster.dtype != "uint8":
            return None
        key = (type(aligner).__name__, repr(aligner.config))
        if key not in self._features:  # two threads may both build one: the first stays, nothing is extracted yet
            try:
                blocks = BlockFeatures(aligner, self._prepared, (self.raster.width, self.raster.height))
            except ValueError:  # features that depend on the whole image
                blocks = None
            self._features.setdefault(key, blocks)
        blocks = self._features[key]
        return None if blocks is None else blocks.window(*window, mask)

    def _prepared(self, col: int, row: int, width: int, height: int):
        crop = prepare_image(self.reader().crop(col, row, width, height, clamp=False))
        return crop.image, crop.mask

    def serves_id(self, frame_id: int) -> bool:
        return any(a <= frame_id <= b for a, b in self.ranges)

    def contains_lonlat(self, lon: float, lat: float) -> bool:
        u, v = self.raster.lonlat_to_pixel(lon, lat)
        return bool(self.raster.contains_pixel(u, v))

    def release_pixel_to_lonlat(self, x: float, y: float) -> tuple[float, float]:
        """A pixel written by the release (``pxGT``, int-truncated linear lat/lon) → (lon, lat).

        The truncated value stands for the pixel it fell in, hence + 0.5. Without a table entry
        (a georeferenced tile) the pixel is read through the tile's own affine.
        """
        if self.spec is not None:
            sx = self.spec.width / self.raster.width
            sy = self.spec.height / self.raster.height
            return self.spec.linear_lonlat((x + 0.5) * sx, (y + 0.5) * sy)
        lon, lat = self.raster.pixel_to_lonlat(x, y)
        return float(lon), float(lat)


def open_tile(path: Path, specs: list[TileSpec]) -> Tile:
    """Georeference one tile file: its own georeferencing first, else the matching table entry."""
    raster = GeoRaster.open(path)
    ranges = tuple(parse_id_ranges(path.stem))
    spec = next((s for s in specs if s.matches(path)), None)
    if raster.georeferenced:
        return Tile(path.name, raster, ranges, None)
    if spec is None:
        raise GeoreferenceError(
            "tile has no georeferencing and no entry in the tile table",
            path=path,
            hint=f"add a world file (+ .prj) beside it, or a '{LOCAL_TABLE_NAME}' entry in the region folder",
        )
    # Corners refer to the outer edges, so a rescaled copy of a tile stays correct (pxGT is rescaled on read).
    geo = GeoRaster.from_corner_latlon(raster, spec.tl_lat, spec.tl_lon, spec.br_lat, spec.br_lon, mode=spec.mode)
    return Tile(path.name, geo, ranges, spec)


@dataclasses.dataclass
class TileSet:
    """The tiles of one region; tiles that failed to open are kept with their reason."""

    tiles: list[Tile]
    problems: dict[str, str] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_folder(cls, folder: Path, specs: list[TileSpec]) -> "TileSet":
        tiles, problems = [], {}
        files = (
            sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in TILE_SUFFIXES)
            if Path(folder).is_dir()
            else []
        )
        for p in files:
            try:
                tiles.append(open_tile(p, specs))
            except (GeoreferenceError, OSError, ValueError) as exc:
                problems[p.name] = str(exc)
        return cls(tiles, problems)

    def by_name(self, name: str) -> Tile:
        for t in self.tiles:
            if t.name == name:
                return t
        raise InputError(f"no tile named {name!r}")

    def select(self, frame_id: int | None, lon: float, lat: float) -> Tile:
        """The tile serving a frame: the one whose id ranges hold ``frame_id`` and whose bounds hold the GPS,
        else the first tile whose bounds hold the GPS (range names overlap at their ends)."""
        if not self.tiles:
            why = "; ".join(f"{k}: {v}" for k, v in self.problems.items())
            raise InputError("region has no usable satellite tile" + (f" ({why})" if why else ""))
        if frame_id is not None:
            by_id = [t for t in self.tiles if t.serves_id(frame_id)]
            inside = [t for t in by_id if t.contains_lonlat(lon, lat)]
            if inside:
                return inside[0]
        for t in self.tiles:
            if t.contains_lonlat(lon, lat):
                return t
        raise InputError(f"GPS ({lon:.6f}, {lat:.6f}) lies outside every tile of the region")
