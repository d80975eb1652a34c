"""Reader of the UAV-VisLoc layout: one folder per flight, frames listed in a CSV, tile corners in a root CSV.

::

    <root>/satellite_coordinates_range.csv   mapname,LT_lat_map,LT_lon_map,RB_lat_map,RB_lon_map[,region]
    <root>/NN/NN.csv                         num,filename,lat,lon[,date,height,Omega,Kappa,Phi1,Phi2]
    <root>/NN/drone/*.JPG
    <root>/NN/satelliteNN.tif                (or any tile named in the coordinates CSV)

Attitude: Omega = pitch, Kappa = roll, Phi1 = yaw measured from east counter-clockwise; it is
converted to a heading clockwise from north (``90 - Phi1``). A tile that is georeferenced itself
(GeoTIFF) is used as is; otherwise the CSV corners apply, linear in lat/lon (``CORNER_MODE``).
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

from geoloc.errors import InputError, PathEscapeError
from geoloc.georef.raster import GeoRaster
from geoloc.run.safepath import resolve_inside
from geoloc.tables import read_csv
from geoloc.uav.frames import Frame, Region, frame_warnings
from geoloc.uav.tiles import TILE_SUFFIXES, Tile, TileSet, TileSpec

COORDINATE_CSV_NAMES = ("satellite_coordinates_range.csv", "satellite_ coordinates_range.csv")
MAP_COLUMNS = ("mapname", "LT_lat_map", "LT_lon_map", "RB_lat_map", "RB_lon_map")
#: Required; ``height``, ``Omega``, ``Kappa``, ``Phi1`` are read when present (a user's own flight log rarely has
#: attitude: a frame without yaw gets rotation search).
FLIGHT_COLUMNS = ("num", "filename", "lat", "lon")
CORNER_MODE = "linear"


def coordinates_csv(root: Path) -> Path | None:
    for name in COORDINATE_CSV_NAMES:
        if (Path(root) / name).is_file():
            return Path(root) / name
    return None


def find_flights(root: Path) -> dict[str, Path]:
    """Flight name → folder: subfolders holding ``<name>.csv``."""
    return {p.name: p for p in sorted(Path(root).iterdir()) if p.is_dir() and (p / f"{p.name}.csv").is_file()}


def map_specs(root: Path) -> list[TileSpec]:
    path = coordinates_csv(root)
    if path is None:
        return []
    specs = []
    for row in read_csv(path, MAP_COLUMNS):
        try:
            specs.append(
                TileSpec(
                    key=Path(row["mapname"]).stem,
                    match="stem",
                    tl_lat=float(row["LT_lat_map"]),
                    tl_lon=float(row["LT_lon_map"]),
                    br_lat=float(row["RB_lat_map"]),
                    br_lon=float(row["RB_lon_map"]),
                    width=0,
                    height=0,
                    mode=CORNER_MODE,
                )
            )
        except ValueError as exc:
            raise InputError(f"bad corner values for {row['mapname']!r}: {exc}", path=path) from exc
    return specs


def _num(v) -> float | None:
    """A finite float, or None for empty, non-numeric, NaN and infinite cells."""
    try:
        out = float(v)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


#: Date-time layouts seen in flight logs (ISO 8601 is read by ``fromisoformat`` first).
TIME_FORMATS = ("%Y:%m:%d %H:%M:%S", "%Y/%m/%d %H:%M:%S", "%Y-%m-%d %H:%M:%S", "%Y/%m/%d", "%Y:%m:%d")


def logged_time(value) -> str | None:
    """A flight log's date cell as ISO 8601 (UTC when it names no zone), or None when empty or unreadable."""
    text = str(value or "").strip()
    if not text:
        return None
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        when = None
        for fmt in TIME_FORMATS:
            try:
                when = dt.datetime.strptime(text, fmt)
                break
            except ValueError:
                continue
    if when is None:
        return None
    return (when if when.tzinfo else when.replace(tzinfo=dt.timezone.utc)).isoformat()


def frame_name(fname: str) -> str:
    """The key part of a flight CSV's ``filename``: its path as written, with its extension and without a leading
    ``drone/`` (``a/x.jpg``, ``b/x.jpg`` and ``x.png`` are three frames)."""
    parts = [p for p in str(fname).replace("\\", "/").split("/") if p not in ("", ".")]
    if len(parts) > 1 and parts[0] == "drone":
        parts = parts[1:]
    return "/".join(parts)


def read_flight(root: Path, name: str, folder: Path) -> Region:
    """One UAV-VisLoc flight as a Region (no annotated centres: the release has none)."""
    specs = map_specs(root)
    warnings: list[str] = []
    tiles, problems = [], {}
    for p in sorted(
        q for base in (folder, root) for q in base.iterdir() if q.is_file() and q.suffix.lower() in TILE_SUFFIXES
    ):
        spec = next((s for s in specs if s.key.lower() == p.stem.lower()), None)
        if spec is None:
            continue
        try:
            raster = GeoRaster.open(p)
            if not raster.georeferenced:
                raster = GeoRaster.from_corner_latlon(
                    raster, spec.tl_lat, spec.tl_lon, spec.br_lat, spec.br_lon, mode=spec.mode
                )
            tiles.append(Tile(p.name, raster))
        except (OSError, ValueError) as exc:
            problems[p.name] = str(exc)
    warnings += [f"tile {k}: {v}" for k, v in problems.items()]
    rows = read_csv(folder / f"{name}.csv", FLIGHT_COLUMNS)
    frames = []
    for row in rows:
        fname = row["filename"]
        lon, lat = _num(row["lon"]), _num(row["lat"])
        problem = None if lon is not None and lat is not None else f"no GPS in {name}.csv"
        try:
            options = [resolve_inside(folder, str(Path("drone") / fname)), resolve_inside(folder, fname)]
            path = next((c for c in options if c.is_file()), options[0])
        except PathEscapeError as exc:
            path, problem = folder, exc.message
        phi = _num(row.get("Phi1"))
        num = _num(row["num"])
        frames.append(
            Frame(
                key=f"{name}/{frame_name(fname)}",
                id=int(num) if num is not None and num.is_integer() else None,
                path=path,
                flight=name,
                lon=lon,
                lat=lat,
                alt=_num(row.get("height")),
                roll=_num(row.get("Kappa")),
                pitch=_num(row.get("Omega")),
                yaw=None if phi is None else (90.0 - phi) % 360.0,
                gps_source="table" if lon is not None else None,
                problem=problem,
                time=logged_time(row.get("date", "")),
            )
        )
    if not frames:
        warnings.append(f"no frames: {name}.csv has no rows")
    return Region(name, folder, "visloc", frames, TileSet(tiles, problems), warnings + frame_warnings(frames))
