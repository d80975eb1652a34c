"""Generic manifest for users' own data: ``queries.csv`` + ``candidates.csv`` beside it.

queries.csv: ``query_id, image`` and optionally ``center_lat, center_lon, footprint`` (WKT polygon
in lon/lat), ``focal_mm, tilt_deg, cloud_pct``, ``nadir_lat, nadir_lon`` (the station's sub-satellite point)
and ``date`` (ISO 8601 exposure date).
candidates.csv: ``query_id, rank, raster`` and optionally ``footprint`` (WKT, lon/lat) and
``rotation_deg`` (a 90°-step hint). Paths are relative to the manifest's folder; a path that
resolves outside that folder is refused (the item gets an error, the run goes on).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from pathlib import Path

import shapely
from shapely.geometry import Polygon

from geoloc.astronaut.layout import prior_problems
from geoloc.astronaut.specs import CandidateSpec, Dataset, PhotoMetadata, QuerySpec
from geoloc.errors import InputError, PathEscapeError
from geoloc.imagefile import truncated
from geoloc.run.safepath import resolve_inside
from geoloc.tables import read_csv

QUERY_COLUMNS = ("query_id", "image")
CANDIDATE_COLUMNS = ("query_id", "rank", "raster")
OPTIONAL_QUERY_COLUMNS = (
    "center_lat",
    "center_lon",
    "footprint",
    "focal_mm",
    "tilt_deg",
    "cloud_pct",
    "nadir_lat",
    "nadir_lon",
    "date",
)
OPTIONAL_CANDIDATE_COLUMNS = ("footprint", "rotation_deg")


def _float(value: str, what: str) -> float | None:
    if value == "":
        return None
    try:
        out = float(value)
    except ValueError:
        raise InputError(f"{what} is not a number: {value!r}") from None
    if not math.isfinite(out):
        raise InputError(f"{what} is not finite: {value!r}")
    return out


def _lonlat(row: dict, prefix: str) -> tuple[float, float] | None:
    """``<prefix>_lon, <prefix>_lat`` of a row as (lon, lat), range-checked; None when both are empty."""
    lat = _float(row.get(f"{prefix}_lat", ""), f"{prefix}_lat")
    lon = _float(row.get(f"{prefix}_lon", ""), f"{prefix}_lon")
    if (lat is None) != (lon is None):
        raise InputError(f"give both {prefix}_lat and {prefix}_lon, or neither")
    if lat is not None and (abs(lat) > 90 or abs(lon) > 180):
        raise InputError(f"{prefix} out of range: lat={lat}, lon={lon}")
    return None if lat is None else (lon, lat)


def _date(value: str) -> datetime.date | None:
    if value == "":
        return None
    try:
        return datetime.date.fromisoformat(value[:10])
    except ValueError:
        raise InputError(f"date is not an ISO 8601 date: {value!r}", hint="e.g. 2020-10-21") from None


def _polygon(value: str, what: str) -> Polygon | None:
    if value == "":
        return None
    try:
        geom = shapely.from_wkt(value)
    except Exception:  # shapely raises GEOSException for bad WKT
        raise InputError(f"{what} is not valid WKT") from None
    if not isinstance(geom, Polygon) or geom.is_empty or not geom.is_valid:
        raise InputError(f"{what} must be a valid WKT POLYGON in lon/lat")
    minx, miny, maxx, maxy = geom.bounds
    if minx < -180 or maxx > 180 or miny < -90 or maxy > 90:
        raise InputError(f"{what} is outside lon/lat range")
    return geom


def read_manifest(queries_csv: str | Path, need_candidates: bool = True) -> Dataset:
    """Without ``need_candidates`` (search mode) ``candidates.csv`` may be absent and a query may have none."""
    queries_csv = Path(queries_csv)
    root = queries_csv.parent
    qrows = read_csv(queries_csv, QUERY_COLUMNS, OPTIONAL_QUERY_COLUMNS)
    crows = (
        []
        if not need_candidates and not (root / "candidates.csv").exists()
        else read_csv(root / "candidates.csv", CANDIDATE_COLUMNS, OPTIONAL_CANDIDATE_COLUMNS)
    )
    by_query: dict[str, list[CandidateSpec]] = {}
    for i, row in enumerate(crows, start=2):
        by_query.setdefault(row["query_id"], []).append(_candidate(root, row, i))
    seen: set[str] = set()
    queries = []
    for i, row in enumerate(qrows, start=2):
        qid = row["query_id"]
        if not qid:
            raise InputError(f"line {i}: empty query_id", path=queries_csv)
        if qid in seen:
            raise InputError(f"line {i}: duplicate query_id {qid!r}", path=queries_csv)
        seen.add(qid)
        cands = tuple(sorted(by_query.get(qid, []), key=lambda c: c.rank))
        query = _query(root, row, cands, need_candidates)
        ranks = [c.rank for c in cands]
        if len(set(ranks)) < len(ranks) and not query.error:  # that query's error: the others still run
            twice = sorted({r for r in ranks if ranks.count(r) > 1})
            query = dataclasses.replace(
                query, error=f"candidates.csv: candidate rank {', '.join(map(str, twice))} given more than once"
            )
        queries.append(query)
    orphans = sorted(set(by_query) - seen)
    if orphans:
        raise InputError(f"candidates for unknown query_id(s): {', '.join(orphans[:5])}", path=root / "candidates.csv")
    return Dataset(root, "manifest", tuple(queries))


def _query(root: Path, row: dict, cands: tuple[CandidateSpec, ...], need_candidates: bool = True) -> QuerySpec:
    qid = row["query_id"]
    try:
        image = resolve_inside(root, row["image"]) if row["image"] else None
        if image is None:
            raise InputError("empty image path")
        given = _lonlat(row, "center")
        fp = _polygon(row.get("footprint", ""), "footprint")
        center = given if given is not None else ((fp.centroid.x, fp.centroid.y) if fp is not None else None)
        error = truncated(image, "query photo") or (
            None if cands or not need_candidates else "no candidates in candidates.csv"
        )
        priors = {k: _float(row.get(k, ""), k) for k in ("focal_mm", "tilt_deg", "cloud_pct")}
        if why := prior_problems(priors):
            raise InputError(f"out of range: {why}")
        return QuerySpec(
            qid,
            image,
            cands,
            center,
            fp,
            PhotoMetadata(**priors, nadir=_lonlat(row, "nadir")),
            mrf=qid,
            error=error,
            date=_date(row.get("date", "")),
        )
    except (InputError, PathEscapeError) as exc:
        return QuerySpec(qid, None, cands, error=exc.message)


def _candidate(root: Path, row: dict, line: int) -> CandidateSpec:
    try:
        rank = int(row["rank"])
    except ValueError:
        raise InputError(
            f"line {line}: rank is not an integer: {row['rank']!r}", path=root / "candidates.csv"
        ) from None
    if rank < 0:
        raise InputError(
            f"line {line}: rank must be ≥ 0 (0 = best retrieved), got {rank}", path=root / "candidates.csv"
        )
    try:
        path = resolve_inside(root, row["raster"]) if row["raster"] else None
        if path is None:
            raise InputError("empty raster path")
        rot = _float(row.get("rotation_deg", ""), "rotation_deg") or 0.0
        if rot % 90:
            raise InputError(f"rotation_deg {rot:g} is not a multiple of 90")
        return CandidateSpec(rank, path, int(rot), footprint=_polygon(row.get("footprint", ""), "footprint"))
    except (InputError, PathEscapeError) as exc:
        return CandidateSpec(rank, None, error=exc.message)
