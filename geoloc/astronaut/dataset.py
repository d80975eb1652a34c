"""Astronaut datasets: queries with their retrieved candidates, from the EarthMatch layout or a manifest.

Both readers produce the same :class:`~geoloc.astronaut.specs.QuerySpec` / ``CandidateSpec`` records. A problem with
one item (malformed name, missing photo, path outside the dataset) is stored on that item as
``error`` instead of raising, so a run reports it and goes on.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from shapely.geometry import Polygon, shape

from geoloc.astronaut import layout
from geoloc.astronaut.manifest import read_manifest
from geoloc.astronaut.specs import CandidateSpec, Dataset, PhotoMetadata, QuerySpec
from geoloc.errors import GeolocError, GeoreferenceError, InputError, RasterReadError
from geoloc.georef.crs import from_wgs84
from geoloc.georef.footprint import Footprint, footprint_from_bounds
from geoloc.georef.raster import GeoRaster
from geoloc.georef.transform import affine_from_bounds
from geoloc.imagefile import truncated, truncation

TRUTH_FILE = "footprint.geojson"  # optional ground-truth footprint in a query folder (our extension)
#: Optional, at a dataset's root (our extension): ``{"physical_priors": false}`` when its photos were not taken
#: from the station (generated sets), so the physical priors must not judge them.
CAMERA_FILE = "camera.json"


def load_dataset(path: str | Path, need_candidates: bool = True) -> Dataset:
    """A dataset from an EarthMatch folder (one folder per query, or a single query folder),
    a ``queries.csv`` manifest, or a folder holding ``queries.csv``. Without ``need_candidates`` (search mode)
    a query without candidates is no error and a manifest needs no ``candidates.csv``."""
    path = Path(path)
    if not path.exists():
        raise InputError("dataset path not found", path=path, hint="give an EarthMatch folder or a queries.csv")
    if path.is_file():
        if path.suffix.lower() != ".csv":
            raise InputError("expected a folder or a queries.csv manifest", path=path)
        return _with_camera(read_manifest(path, need_candidates))
    if (path / "queries.csv").is_file():
        return _with_camera(read_manifest(path / "queries.csv", need_candidates))
    return read_earthmatch(path, need_candidates)


def read_earthmatch(root: str | Path, need_candidates: bool = True) -> Dataset:
    """The EarthMatch/AIMS layout: ``root/<query folder>/{@…@.jpg, pred_*.jpg}`` (or ``root`` is one query folder)."""
    root = Path(root)
    if any(layout.is_query_name(p.name) for p in root.iterdir() if p.is_file()):
        folders = [root]
    else:
        folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise InputError(
            "no query folders found",
            path=root,
            hint="expected one folder per query holding @…@.jpg and pred_*.jpg files",
        )
    return _with_camera(Dataset(root, "earthmatch", tuple(read_query_folder(f, need_candidates) for f in folders)))


def _with_camera(ds: Dataset) -> Dataset:
    """The dataset as its root's :data:`CAMERA_FILE` describes it."""
    if _physical_priors(ds.root / CAMERA_FILE):
        return ds
    return dataclasses.replace(ds, queries=tuple(dataclasses.replace(q, physical_priors=False) for q in ds.queries))


def _physical_priors(path: Path) -> bool:
    if not path.is_file():
        return True
    try:
        value = json.loads(path.read_text()).get("physical_priors", True)
    except (json.JSONDecodeError, AttributeError, OSError) as exc:
        raise InputError(
            f"unreadable camera file ({exc})", path=path, hint='expected {"physical_priors": true|false}'
        ) from None
    if not isinstance(value, bool):
        raise InputError("physical_priors must be true or false", path=path)
    return value


def read_query_folder(folder: Path, need_candidates: bool = True, photo: Path | None = None) -> QuerySpec:
    """One query folder; ``photo``: this one of the folder's photos (a folder of photos without candidates)."""
    files = sorted(p for p in folder.iterdir() if p.is_file())
    photos = [photo] if photo is not None else [p for p in files if layout.is_query_name(p.name)]
    candidates = tuple(_read_candidate(p) for p in files if layout.is_candidate_name(p.name))
    candidates = tuple(sorted(candidates, key=lambda c: c.rank))
    qid = folder.name
    if len(photos) != 1:
        why = (
            "no query photo (@lat@lon@…@MRF@.jpg) in the folder"
            if not photos
            else f"{len(photos)} query photos in one folder"
        )
        return QuerySpec(qid, None, candidates, error=why)
    try:
        meta = layout.parse_query_name(photos[0].name)
    except InputError as exc:
        return QuerySpec(qid, photos[0], candidates, error=exc.message)
    error = truncated(photos[0], "query photo") or (
        None if candidates or not need_candidates else "no candidates (pred_*.jpg) in the folder"
    )
    try:
        truth = _truth_footprint(folder / TRUTH_FILE)
    except InputError as exc:
        truth, error = None, exc.one_line()
    return QuerySpec(
        qid,
        photos[0],
        candidates,
        center=(meta.lon, meta.lat),
        footprint=truth,
        metadata=PhotoMetadata(meta.focal_mm, meta.tilt_deg, meta.cloud_pct, (meta.nadir_lon, meta.nadir_lat)),
        mrf=meta.mrf,
        error=error,
    )


def _truth_footprint(path: Path) -> Polygon | None:
    """Optional ground-truth footprint beside the photo: a GeoJSON Polygon (Feature/FeatureCollection)."""
    if not path.is_file():
        return None
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
        if obj.get("type") == "FeatureCollection":
            obj = obj["features"][0]
        geom = shape(obj["geometry"] if obj.get("type") == "Feature" else obj)
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as exc:
        raise InputError(f"unreadable ground-truth footprint ({exc})", path=path) from None
    if not isinstance(geom, Polygon) or not geom.is_valid:
        raise InputError("ground-truth footprint must be one valid Polygon", path=path)
    return geom


def _read_candidate(path: Path) -> CandidateSpec:
    rank = _rank_from_name(path.name)
    try:
        name = layout.parse_candidate_name(path.name)
        name.check_corners(path)
        return CandidateSpec(
            name.rank,
            path,
            name.rotation_deg,
            name,
            footprint=bounds_polygon(name.footprint_bounds_3857(), "EPSG:3857"),
        )
    except GeolocError as exc:
        return CandidateSpec(rank, path, error=exc.message)


def _rank_from_name(name: str) -> int:
    digits = name[len("pred_") :].split("_", 1)[0]
    return int(digits) if digits.isdigit() else 10**6


def bounds_polygon(bounds, crs, points_per_edge: int = 16) -> Polygon:
    """WGS84 polygon (densified edges) of CRS bounds (left, bottom, right, top)."""
    T = affine_from_bounds(*bounds, 1, 1)
    return footprint_from_bounds(T, crs, 1, 1, points_per_edge).geometry


# ---------------------------------------------------------------------------------------------- opening
@dataclasses.dataclass(frozen=True)
class OpenedCandidate:
    """A candidate raster with its footprint region as CRS bounds (left, bottom, right, top)."""

    raster: GeoRaster
    footprint_bounds: tuple[float, float, float, float]


def open_candidate(spec: CandidateSpec) -> OpenedCandidate:
    """Georeference a candidate. Raises GeolocError subclasses (unreadable, not georeferenced)."""
    if spec.error:
        raise InputError(spec.error, path=spec.path)
    if why := truncation(spec.path):
        raise RasterReadError(why, path=spec.path)
    if spec.name is not None:  # EarthMatch surround: exact EPSG:3857 from the tile id
        z, row, col = spec.name.surround_tile
        raster = GeoRaster.from_xyz_tiles(spec.path, z, row, col, layout.SURROUND_TILES, layout.SURROUND_TILES)
        return OpenedCandidate(raster, spec.name.footprint_bounds_3857())
    raster = GeoRaster.open(spec.path).require_georeference()
    if spec.footprint is None:
        return OpenedCandidate(raster, raster.bounds)
    lon, lat = np.asarray(spec.footprint.exterior.coords).T
    x, y = from_wgs84(raster.crs, lon, lat)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise GeoreferenceError("footprint polygon cannot be expressed in the raster CRS", path=spec.path)
    fb = (float(x.min()), float(y.min()), float(x.max()), float(y.max()))
    rb = raster.bounds
    if fb[2] <= rb[0] or fb[0] >= rb[2] or fb[3] <= rb[1] or fb[1] >= rb[3]:
        raise GeoreferenceError("footprint polygon lies outside the candidate raster", path=spec.path)
    return OpenedCandidate(raster, fb)


def nominal_footprint(spec: CandidateSpec) -> Polygon | None:
    """The candidate's retrieved footprint (WGS84), from its name, manifest polygon, or raster bounds."""
    if spec.footprint is not None:
        return spec.footprint
    if spec.error or spec.path is None:
        return None
    try:
        raster = GeoRaster.open(spec.path).require_georeference()
    except GeolocError:
        return None
    return bounds_polygon(raster.bounds, raster.crs)


def footprint_contains(polygon: Polygon | None, center: tuple[float, float] | None, scale: float = 1.0) -> bool:
    if polygon is None or center is None:
        return False
    c = polygon.centroid
    return Footprint(polygon, (c.x, c.y)).contains(center[0], center[1], scale=scale)
