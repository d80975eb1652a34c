"""Reader of the UAVLoc-M3 release layout (one folder per region).

::

    <Region>/satellite/*.jpg          tiles (no georeferencing: corners from the tile table)
    <Region>/drone/**/DSC*.jpg        frames (320×320 in the release)
    <Region>/<Region>.xlsx            id lon lat GPS_Alt roll pitch yaw
    <Region>/location_with_dem.xlsx   id target_lon target_lat relative_altitude
    <Region>/pxGT_dem.xlsx            id pixel_x pixel_y  (annotated view centre, satellite pixels)

Frames are keyed by the number in their file name (``DSC01497.jpg`` → 1497), which is the
``id`` of the tables. A frame without a table row falls back to the GPS in its EXIF.
"""

from __future__ import annotations

import re
from pathlib import Path

import openpyxl

from geoloc.errors import InputError, RasterReadError
from geoloc.run.atomicio import atomic_path
from geoloc.uav import exif
from geoloc.uav.frames import Frame, Region, frame_warnings
from geoloc.uav.tiles import LOCAL_TABLE_NAME, TileSet, load_table, shipped_table

POSE_COLUMNS = ("id", "lon", "lat", "GPS_Alt", "roll", "pitch", "yaw")
TARGET_COLUMNS = ("id", "target_lon", "target_lat", "relative_altitude")
PXGT_COLUMNS = ("id", "pixel_x", "pixel_y")
FRAME_SUFFIXES = (".jpg", ".jpeg", ".png")
_DIGITS = re.compile(r"(\d+)")


def frame_id(value) -> int | None:
    """An id cell or file stem (1497, 1497.0, "DSC01497", "DSC01497.jpg") → 1497; None when it has no number."""
    if value is None:
        return None
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return int(value) if float(value).is_integer() else None
    found = _DIGITS.findall(Path(str(value)).stem)
    return int(found[-1]) if found else None


def read_xlsx(path: str | Path, required: tuple[str, ...]) -> list[dict]:
    """Rows of the first sheet as dicts keyed by the header row; raises InputError naming missing columns."""
    path = Path(path)
    if not path.is_file():
        raise RasterReadError("file not found", path=path)
    try:
        wb = openpyxl.load_workbook(path, read_only=True, data_only=True)
    except Exception as exc:  # zipfile.BadZipFile, KeyError, InvalidFileException: all mean "not an xlsx"
        raise InputError(f"not a readable xlsx workbook ({type(exc).__name__}: {exc})", path=path) from exc
    try:
        rows = wb.worksheets[0].iter_rows(values_only=True)
        header = next(rows, None)
        if header is None:
            raise InputError("workbook is empty", path=path)
        names = [str(h).strip() if h is not None else "" for h in header]
        lower = {n.lower(): i for i, n in enumerate(names)}
        missing = [c for c in required if c.lower() not in lower]
        if missing:
            raise InputError(
                f"missing column(s) {', '.join(missing)}",
                path=path,
                hint=f"expected columns {' '.join(required)}; found {' '.join(n for n in names if n)}",
            )
        out = []
        for row in rows:
            if row is None or all(v is None for v in row):
                continue
            out.append({c: (row[lower[c.lower()]] if lower[c.lower()] < len(row) else None) for c in required})
        return out
    finally:
        wb.close()


def _float(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if f == f else None  # NaN → None


def _index_by_id(rows: list[dict]) -> dict[int, dict]:
    return {i: r for r in rows if (i := frame_id(r.get("id"))) is not None}


def _pose_table(folder: Path) -> Path | None:
    named = [p for p in folder.glob("*.xlsx") if p.stem.lower() == folder.name.lower()]
    return named[0] if named else None


def _optional_table(path: Path, required, warnings: list[str], what: str) -> dict[int, dict]:
    if not path.is_file():
        return {}
    try:
        return _index_by_id(read_xlsx(path, required))
    except InputError as exc:
        warnings.append(f"{what} unusable: {exc}")
        return {}


def list_frames(folder: Path) -> list[Path]:
    drone = folder / "drone"
    return sorted(
        (p for p in drone.rglob("*") if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES),
        key=lambda p: (frame_id(p.stem) or 0, str(p)),
    )


def tile_specs(folder: Path, tile_table: str | Path | None = None):
    """Table entries for a region: a user table, then the region's own ``tiles.json``, then the shipped table."""
    specs = []
    for source in (tile_table, folder / LOCAL_TABLE_NAME):
        if source is not None and Path(source).is_file():
            table = load_table(source)
            specs += [s for k, v in table.items() if k.lower() == folder.name.lower() for s in v]
    specs += [s for k, v in shipped_table().items() if k.lower() == folder.name.lower() for s in v]
    return specs


def read_region(folder: str | Path, tile_table: str | Path | None = None) -> Region:
    """Read one UAVLoc-M3 region folder (tiles opened lazily: metadata only, no pixels)."""
    folder = Path(folder)
    warnings: list[str] = []
    tiles = TileSet.from_folder(folder / "satellite", tile_specs(folder, tile_table))
    warnings += [f"tile {k}: {v}" for k, v in tiles.problems.items()]

    pose: dict[int, dict] = {}
    pose_problem = None
    pose_path = _pose_table(folder)
    if pose_path is None:
        pose_problem = f"no {folder.name}.xlsx"
    else:
        try:
            pose = _index_by_id(read_xlsx(pose_path, POSE_COLUMNS))
        except InputError as exc:
            pose_problem = str(exc)
            warnings.append(f"pose table unusable: {exc}")
    targets = _optional_table(folder / "location_with_dem.xlsx", TARGET_COLUMNS, warnings, "location_with_dem.xlsx")
    pxgt = _optional_table(folder / "pxGT_dem.xlsx", PXGT_COLUMNS, warnings, "pxGT_dem.xlsx")

    frames = []
    for path in list_frames(folder):
        fid = frame_id(path.stem)
        flight = path.parent.name if path.parent != folder / "drone" else ""
        key = f"{folder.name}/{path.relative_to(folder / 'drone').with_suffix('').as_posix()}"
        row = pose.get(fid) if fid is not None else None
        fields: dict = {"key": key, "id": fid, "path": path, "flight": flight}
        lon = lat = None
        bad_cells = None
        if row is not None:
            lon, lat = _float(row["lon"]), _float(row["lat"])
            bad = [
                f"{c} {row[c]!r}" for c, v in (("lon", lon), ("lat", lat)) if v is None and str(row[c] or "").strip()
            ]
            if bad:
                bad_cells = f"{', '.join(bad)} for id {fid} in {pose_path.name} is not a number"
            fields.update(
                alt=_float(row["GPS_Alt"]), roll=_float(row["roll"]), pitch=_float(row["pitch"]), yaw=_float(row["yaw"])
            )
        if lon is not None and lat is not None:
            fields.update(lon=lon, lat=lat, gps_source="table")
        else:
            gps = exif.read_gps(path)
            if gps is not None:
                fields.update(lon=gps[0], lat=gps[1], alt=fields.get("alt") or gps[2], gps_source="exif")
                if bad_cells:
                    warnings.append(f"{key}: {bad_cells}: its EXIF GPS is used")
            else:
                table_why = (
                    pose_problem
                    or bad_cells
                    or (
                        f"no row for id {fid} in {pose_path.name}"
                        if row is None
                        else f"empty lon/lat for id {fid} in {pose_path.name}"
                    )
                )
                fields["problem"] = f"no GPS: {table_why}; no EXIF GPS"
        if fid in pxgt:
            x, y = _float(pxgt[fid]["pixel_x"]), _float(pxgt[fid]["pixel_y"])
            if x is not None and y is not None:
                fields["truth_px"] = (x, y)
        if fid in targets:
            tl, tt = _float(targets[fid]["target_lon"]), _float(targets[fid]["target_lat"])
            if tl is not None and tt is not None:
                fields["truth_lonlat"] = (tl, tt)
        frames.append(Frame(**fields))
    if not frames:
        warnings.append("no frames under drone/")
    return Region(folder.name, folder, "uavloc-m3", frames, tiles, warnings + frame_warnings(frames))


def write_xlsx(path: Path, header: list[str], rows: list[list]) -> Path:
    """Write one sheet (header row + rows) as the release's tables are laid out (demo data, tests)."""
    wb = openpyxl.Workbook()
    ws = wb.active
    ws.append(header)
    for r in rows:
        ws.append(r)
    with atomic_path(path, ".xlsx") as tmp:
        wb.save(tmp)
    return path
