"""The EarthMatch / AIMS folder layout: file names that carry their own metadata.

Query photo::

    @<lat>@<lon>@<nadir_lat>@<nadir_lon>@<tilt>@<focal_mm>@<cloud_pct>@<MRF>@.jpg

Candidate (a retrieved satellite surround)::

    pred_<k>__big_img__rot<θ>__@<LL lat>@<LL lon>@<UL lat>@<UL lon>@<UR lat>@<UR lon>@<LR lat>@<LR lon>@<z>_<row>_<col>@<year>@<c lat>@<c lon>@<km²>@0@.jpg

The candidate *footprint* is the 4×4 block of Web-Mercator tiles at zoom ``z`` starting at
(``row``, ``col``), row counted from the north. The image is the 3×3 *surround* of that footprint:
12×12 tiles starting at (row − 4, col − 4), saved at any pixel size. It is georeferenced exactly
in EPSG:3857 from the tile id (the corner lat/lon in the name are only checked against it).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

from shapely.geometry import box

from geoloc.config.frozen import Range
from geoloc.errors import GeoreferenceError, InputError
from geoloc.georef.footprint import area_m2
from geoloc.georef.transform import tile_corner_latlon, xyz_tile_bounds

FOOTPRINT_TILES = 4  # the footprint is 4×4 tiles
SURROUND_TILES = 3 * FOOTPRINT_TILES  # the image is the 3×3 surround: 12×12 tiles
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
# Corner lat/lon in names are printed with 5 decimals; a larger disagreement with the tile id is an error.
CORNER_TOLERANCE_DEG = 1e-3

_NUM = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
_QUERY_RE = re.compile(
    rf"^@(?P<lat>{_NUM})@(?P<lon>{_NUM})@(?P<nadir_lat>{_NUM})@(?P<nadir_lon>{_NUM})@(?P<tilt>{_NUM})"
    rf"@(?P<focal>{_NUM})@(?P<cloud>{_NUM})@(?P<mrf>[^@/\\]+)@(?P<ext>\.[A-Za-z]+)$"
)
_CAND_RE = re.compile(
    rf"^pred_(?P<rank>\d+)__big_img__rot(?P<rot>-?\d+)__"
    rf"@(?P<corners>(?:{_NUM}@){{8}})(?P<z>\d+)_(?P<row>\d+)_(?P<col>\d+)@(?P<year>\d+)"
    rf"@(?P<clat>{_NUM})@(?P<clon>{_NUM})@(?P<area>{_NUM})@(?P<tail>[^@]*)@(?P<ext>\.[A-Za-z]+)$"
)


@dataclasses.dataclass(frozen=True)
class QueryName:
    """Metadata in a query photo's name. ``lat``/``lon`` is NASA's photo centre point."""

    lat: float
    lon: float
    nadir_lat: float
    nadir_lon: float
    tilt_deg: float
    focal_mm: float
    cloud_pct: float
    mrf: str
    ext: str = ".jpg"

    def filename(self, decimals: int | None = None) -> str:
        def f(x: float) -> str:
            return _fmt(x, decimals)

        return (
            f"@{f(self.lat)}@{f(self.lon)}@{f(self.nadir_lat)}@{f(self.nadir_lon)}@{_fmt(self.tilt_deg)}"
            f"@{_fmt(self.focal_mm)}@{_fmt(self.cloud_pct)}@{self.mrf}@{self.ext}"
        )


@dataclasses.dataclass(frozen=True)
class CandidateName:
    """Metadata in a candidate's name.

    ``corners`` = (LL, UL, UR, LR) as (lat, lon) pairs of the footprint; ``rotation_deg`` the
    retrieval's 90°-step rotation hint.
    """

    rank: int
    rotation_deg: int
    corners: tuple[tuple[float, float], ...]
    z: int
    row: int
    col: int
    year: int
    center_lat: float
    center_lon: float
    area_km2: float  # the name's area field: EarthMatch writes km²
    tail: str = "0"
    ext: str = ".jpg"

    @property
    def surround_tile(self) -> tuple[int, int, int]:
        """(z, row, col) of the surround's top-left tile."""
        return self.z, self.row - FOOTPRINT_TILES, self.col - FOOTPRINT_TILES

    def footprint_bounds_3857(self) -> tuple[float, float, float, float]:
        return xyz_tile_bounds(self.z, self.row, self.col, FOOTPRINT_TILES, FOOTPRINT_TILES)

    def surround_bounds_3857(self) -> tuple[float, float, float, float]:
        z, r, c = self.surround_tile
        return xyz_tile_bounds(z, r, c, SURROUND_TILES, SURROUND_TILES)

    def filename(self) -> str:
        corners = "".join(f"{lat:.5f}@{lon:.5f}@" for lat, lon in self.corners)
        return (
            f"pred_{self.rank}__big_img__rot{self.rotation_deg}__@{corners}"
            f"{self.z}_{self.row:04d}_{self.col:04d}@{self.year}@{self.center_lat:.5f}@{self.center_lon:.5f}"
            f"@{_fmt(round(self.area_km2))}@{self.tail}@{self.ext}"
        )

    @classmethod
    def from_tile(cls, rank: int, rotation_deg: int, z: int, row: int, col: int, year: int = 2018) -> "CandidateName":
        """A candidate name whose corner, centre and area fields are computed from the tile id."""
        (tl_lat, tl_lon), (br_lat, br_lon) = _footprint_corner_latlon(z, row, col)
        corners = ((br_lat, tl_lon), (tl_lat, tl_lon), (tl_lat, br_lon), (br_lat, br_lon))
        c_lat, c_lon = (tl_lat + br_lat) / 2, (tl_lon + br_lon) / 2
        area = area_m2(box(tl_lon, br_lat, br_lon, tl_lat)) / 1e6
        return cls(rank, rotation_deg, corners, z, row, col, year, c_lat, c_lon, area)

    def check_corners(self, path=None) -> None:
        """Raise GeoreferenceError when the corner lat/lon in the name disagree with the tile id."""
        (tl_lat, tl_lon), (br_lat, br_lon) = _footprint_corner_latlon(self.z, self.row, self.col)
        expected = ((br_lat, tl_lon), (tl_lat, tl_lon), (tl_lat, br_lon), (br_lat, br_lon))
        worst = max(abs(a - b) for got, exp in zip(self.corners, expected) for a, b in zip(got, exp))
        if worst > CORNER_TOLERANCE_DEG:
            raise GeoreferenceError(
                f"footprint corners in the name disagree with tile {self.z}_{self.row}_{self.col} by {worst:.4f}°",
                path=path,
                hint="the file name was edited or the tile id is wrong",
            )


def _footprint_corner_latlon(z: int, row: int, col: int):
    n = 2**z
    if not (0 <= row and row + FOOTPRINT_TILES <= n and 0 <= col and col + FOOTPRINT_TILES <= n):
        raise GeoreferenceError(f"tile block {z}_{row}_{col} lies outside the zoom-{z} grid")
    return tile_corner_latlon(z, row, col), tile_corner_latlon(z, row + FOOTPRINT_TILES, col + FOOTPRINT_TILES)


def _fmt(x: float, decimals: int | None = None) -> str:
    if decimals is not None:
        return f"{x:.{decimals}f}"
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def is_query_name(name: str) -> bool:
    return name.startswith("@") and Path(name).suffix.lower() in IMAGE_SUFFIXES


def is_candidate_name(name: str) -> bool:
    return name.startswith("pred_") and Path(name).suffix.lower() in IMAGE_SUFFIXES


def parse_query_name(name: str) -> QueryName:
    m = _QUERY_RE.match(Path(name).name)
    if not m:
        raise InputError(
            "malformed query file name",
            path=name,
            hint="expected @lat@lon@nadir_lat@nadir_lon@tilt@focal_mm@cloud_pct@MRF@.jpg",
        )
    g = m.groupdict()
    q = QueryName(
        float(g["lat"]),
        float(g["lon"]),
        float(g["nadir_lat"]),
        float(g["nadir_lon"]),
        float(g["tilt"]),
        float(g["focal"]),
        float(g["cloud"]),
        g["mrf"],
        g["ext"],
    )
    if abs(q.lat) > 90 or abs(q.lon) > 180:
        raise InputError(f"query centre out of range: lat={q.lat}, lon={q.lon}", path=name)
    if not (abs(q.nadir_lat) <= 90 and abs(q.nadir_lon) <= 180):
        raise InputError(f"nadir point out of range: lat={q.nadir_lat}, lon={q.nadir_lon}", path=name)
    why = prior_problems({"tilt_deg": q.tilt_deg, "focal_mm": q.focal_mm, "cloud_pct": q.cloud_pct})
    if why:
        raise InputError(f"out of range: {why}", path=name)
    return q


#: The photo priors' ranges, the same for the EarthMatch names and the manifests (degrees, mm, percent).
PRIOR_RANGES = {
    "tilt_deg": Range(ge=0, le=90),
    "focal_mm": Range(gt=0, lt=1e5),
    "cloud_pct": Range(ge=0, le=100),
}


def prior_problems(values: dict[str, float | None]) -> str | None:
    """``"tilt_deg must be ≤ 90, got 200.0; …"`` for the priors (None: unknown) outside :data:`PRIOR_RANGES`."""
    problems = [
        f"{k} {why}"
        for k, v in values.items()
        if v is not None and (why := PRIOR_RANGES[k].problem(v) if math.isfinite(v) else f"is not finite: {v}")
    ]
    return "; ".join(problems) or None


def parse_candidate_name(name: str) -> CandidateName:
    m = _CAND_RE.match(Path(name).name)
    if not m:
        raise InputError(
            "malformed candidate file name",
            path=name,
            hint="expected pred_<k>__big_img__rot<θ>__@<8 corner values>@<z>_<row>_<col>@<year>"
            "@<c lat>@<c lon>@<km²>@0@.jpg",
        )
    g = m.groupdict()
    vals = [float(v) for v in g["corners"].strip("@").split("@")]
    corners = tuple((vals[i], vals[i + 1]) for i in range(0, 8, 2))
    rot = int(g["rot"])
    if rot % 90:
        raise InputError(f"rotation hint {rot}° is not a multiple of 90°", path=name)
    return CandidateName(
        int(g["rank"]),
        rot,
        corners,
        int(g["z"]),
        int(g["row"]),
        int(g["col"]),
        int(g["year"]),
        float(g["clat"]),
        float(g["clon"]),
        float(g["area"]),
        g["tail"],
        g["ext"],
    )
