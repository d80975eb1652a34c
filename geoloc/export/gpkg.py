"""A run's layers as one GeoPackage (pyogrio): one layer per geometry kind, typed fields, run settings as metadata.

Input is the run's GeoJSON features (each with a ``kind`` property, as the astronaut and UAV outputs write
them); features of one kind become one layer (``footprint`` → ``footprints``, ``centre`` → ``centres``...),
EPSG:4326. A layer's fields are the union of its features' properties, typed from their values: all booleans
→ boolean, all integers → int64, numbers → float64 (missing → null), anything else text (lists and objects as
compact JSON). Polygon layers are written as MultiPolygon (a footprint split at the antimeridian is one).
The file is written beside its target and renamed over it, so readers never see half a GeoPackage.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from geoloc.errors import InputError

#: GeoPackage 1.2, not the newest 1.4 that pyogrio's GDAL writes by default: GDAL before 3.7 (QGIS builds
#: among them) warns on 1.4 files.
GPKG_VERSION = "1.2"
LAYER_NAMES = {"footprint": "footprints", "centre": "centres", "annotated": "annotated_centres",
               "trajectory": "trajectories", "uncertainty": "uncertainty",
               "ground_truth_center": "ground_truth_centres"}
_GEOMETRY_TYPES = {"Polygon": "MultiPolygon", "MultiPolygon": "MultiPolygon", "Point": "Point",
                   "LineString": "LineString", "MultiLineString": "MultiLineString", "MultiPoint": "MultiPoint"}


def _column(values: list) -> tuple[np.ndarray, np.ndarray | None]:
    """One typed field (values, null mask or None)."""
    present = [v for v in values if v is not None]
    missing = np.array([v is None for v in values])
    mask = missing if missing.any() else None
    if present and all(isinstance(v, bool) for v in present):
        return np.array([bool(v) if v is not None else False for v in values]), mask
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return np.array([v if v is not None else 0 for v in values], dtype=np.int64), mask
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return np.array([float(v) if v is not None else np.nan for v in values], dtype=np.float64), mask
    text = [v if isinstance(v, str) or v is None else json.dumps(v, separators=(",", ":"), ensure_ascii=False)
            for v in values]
    return np.array(text, dtype=object), mask


def _layers(features: list[dict]) -> dict[str, list[dict]]:
    layers: dict[str, list[dict]] = {}
    for f in features:
        kind = (f.get("properties") or {}).get("kind") or f["geometry"]["type"].lower()
        layers.setdefault(LAYER_NAMES.get(kind, kind), []).append(f)
    return layers


def write_geopackage(path: str | os.PathLike, features, metadata: dict | None = None) -> Path:
    """Write ``features`` (GeoJSON dicts, WGS84) to a GeoPackage at ``path``; ``metadata`` → dataset metadata."""
    from pyogrio.raw import write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    layers = _layers(list(features))
    if not layers:
        raise InputError("no features to write to a GeoPackage", path=path)
    meta = {str(k): v if isinstance(v, str) else json.dumps(v, ensure_ascii=False)
            for k, v in (metadata or {}).items()}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".gpkg", dir=path.parent)
    os.close(fd)
    os.unlink(tmp)  # GDAL creates the file itself
    try:
        for i, (name, feats) in enumerate(sorted(layers.items())):
            geoms = [shape(f["geometry"]) for f in feats]
            gtypes = {_GEOMETRY_TYPES.get(g.geom_type, g.geom_type) for g in geoms}
            gtype = gtypes.pop() if len(gtypes) == 1 else "Unknown"
            if gtype == "MultiPolygon":
                geoms = [shapely.MultiPolygon([g]) if isinstance(g, shapely.Polygon) else g for g in geoms]
            keys = list(dict.fromkeys(k for f in feats for k in (f.get("properties") or {}) if k != "kind"))
            columns = [_column([(f.get("properties") or {}).get(k) for f in feats]) for k in keys]
            write(tmp, np.array(shapely.to_wkb(geoms), dtype=object), [c for c, _ in columns], keys,
                  field_mask=[m for _, m in columns], layer=name, driver="GPKG",
                  geometry_type=gtype, crs="EPSG:4326", append=i > 0,
                  dataset_metadata=meta if i == 0 and meta else None,
                  dataset_options={"VERSION": GPKG_VERSION} if i == 0 else None)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return path
