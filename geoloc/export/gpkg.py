"""A run's layers as one GeoPackage (pyogrio): one layer per geometry kind, typed fields, run settings as metadata.

Input is the run's GeoJSON features (each with a ``kind`` property, as the astronaut and UAV outputs write
them); features of one kind become one layer (``footprint`` → ``footprints``, ``centre`` → ``centres``...),
EPSG:4326. A layer's fields are the union of its features' properties, typed from their values: all booleans
→ boolean, all integers → int64, numbers → float64 (missing → null), anything else text (lists and objects as
compact JSON). Polygon layers are written as MultiPolygon (a footprint split at the antimeridian is one).
The file is written beside its target and renamed over it, so readers never see half a GeoPackage.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from geoloc.errors import InputError
from geoloc.run.atomicio import atomic_path, temporary_beside

#: GeoPackage 1.2, not the newest 1.4 that pyogrio's GDAL writes by default: GDAL before 3.7 (QGIS builds
#: among them) warns on 1.4 files.
GPKG_VERSION = "1.2"
LAYER_NAMES = {
    "footprint": "footprints",
    "centre": "centres",
    "truth": "truth_centres",
    "trajectory": "trajectories",
    "uncertainty": "uncertainty",
}
_GEOMETRY_TYPES = {
    "Polygon": "MultiPolygon",
    "MultiPolygon": "MultiPolygon",
    "Point": "Point",
    "LineString": "LineString",
    "MultiLineString": "MultiLineString",
    "MultiPoint": "MultiPoint",
}


#: Features per write of one layer: what the writer holds at a time, whatever the run's size.
CHUNK = 1000


class _FieldType:
    """A field's type from its values, seen one at a time (None: missing)."""

    def __init__(self):
        self.present = False
        self.bool = self.int = self.number = True

    def add(self, v) -> None:
        if v is None:
            return
        self.present = True
        self.bool = self.bool and isinstance(v, bool)
        self.int = self.int and isinstance(v, int) and not isinstance(v, bool)
        self.number = self.number and isinstance(v, (int, float)) and not isinstance(v, bool)

    def column(self, values: list) -> tuple[np.ndarray, np.ndarray | None]:
        """``values`` as this field (values, null mask or None)."""
        missing = np.array([v is None for v in values], dtype=bool)
        mask = missing if missing.any() else None
        if self.present and self.bool:
            return np.array([bool(v) if v is not None else False for v in values], dtype=bool), mask
        if self.present and self.int:
            return np.array([v if v is not None else 0 for v in values], dtype=np.int64), mask
        if self.present and self.number:
            return np.array([float(v) if v is not None else np.nan for v in values], dtype=np.float64), mask
        text = [
            v if isinstance(v, str) or v is None else json.dumps(v, separators=(",", ":"), ensure_ascii=False)
            for v in values
        ]
        return np.array(text, dtype=object), mask


class _Layer:
    """One layer's schema (fields in order of first appearance, their types, the geometry type), from a first
    pass over its features."""

    def __init__(self):
        self.fields: dict[str, _FieldType] = {}
        self.gtypes: set[str] = set()

    def add(self, f: dict) -> None:
        self.gtypes.add(_GEOMETRY_TYPES.get(f["geometry"]["type"], f["geometry"]["type"]))
        for k, v in (f.get("properties") or {}).items():
            if k != "kind":
                self.fields.setdefault(k, _FieldType()).add(v)

    @property
    def gtype(self) -> str:
        return next(iter(self.gtypes)) if len(self.gtypes) == 1 else "Unknown"

    def arrays(self, feats: list[dict]) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray | None]]:
        """WKB geometries, field values and null masks of ``feats``."""
        geoms = [shape(f["geometry"]) for f in feats]
        if self.gtype == "MultiPolygon":
            geoms = [shapely.MultiPolygon([g]) if isinstance(g, shapely.Polygon) else g for g in geoms]
        columns = [t.column([(f.get("properties") or {}).get(k) for f in feats]) for k, t in self.fields.items()]
        return np.array(shapely.to_wkb(geoms), dtype=object), [c for c, _ in columns], [m for _, m in columns]


def _layer_name(f: dict) -> str:
    kind = (f.get("properties") or {}).get("kind") or f["geometry"]["type"].lower()
    return LAYER_NAMES.get(kind, kind)


def write_geopackage(path: str | os.PathLike, features, metadata: dict | None = None) -> Path:
    """Write ``features`` (GeoJSON dicts, WGS84) to a GeoPackage at ``path``; ``metadata`` → dataset metadata.

    ``features`` is read twice (the layers' schemas, then the rows, :data:`CHUNK` features per write), so a
    re-iterable that rebuilds them streams a run of any size; a one-shot iterator is first turned into a list.
    """
    from pyogrio.errors import DataLayerError, DataSourceError
    from pyogrio.raw import write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if iter(features) is features:
        features = list(features)
    layers: dict[str, _Layer] = {}
    for f in features:
        layers.setdefault(_layer_name(f), _Layer()).add(f)
    if not layers:
        raise InputError("no features to write to a GeoPackage", path=path)
    meta = {str(k): v if isinstance(v, str) else json.dumps(v, ensure_ascii=False) for k, v in (metadata or {}).items()}

    def put(name: str, feats: list[dict], create: bool = False) -> None:
        new_file = create and name == names[0]
        geoms, values, masks = layers[name].arrays(feats)
        write(
            tmp,
            geoms,
            values,
            list(layers[name].fields),
            field_mask=masks,
            layer=name,
            driver="GPKG",
            geometry_type=layers[name].gtype,
            crs="EPSG:4326",
            append=not new_file,
            dataset_metadata=meta if new_file and meta else None,
            dataset_options={"VERSION": GPKG_VERSION} if new_file else None,
        )

    names = sorted(layers)
    with atomic_path(path, ".gpkg") as tmp:
        tmp.unlink()  # GDAL creates the file itself
        try:
            for name in names:  # every layer created (empty) in name order, then filled chunk by chunk
                put(name, [], create=True)
            pending: dict[str, list[dict]] = {name: [] for name in names}
            for f in features:
                rows = pending[_layer_name(f)]
                rows.append(f)
                if len(rows) >= CHUNK:
                    put(_layer_name(f), rows)
                    rows.clear()
            for name, rows in pending.items():
                if rows:
                    put(name, rows)
        except (DataSourceError, DataLayerError) as exc:
            raise _cause(path, tmp, exc) from exc
    return path


def _cause(path: Path, tmp: Path, exc: Exception) -> OSError:
    """The OSError behind a failed GeoPackage write, naming ``path``. GDAL reports it in its own words only
    ("Failed to commit transaction"), and SQLite has rolled back by then: the cause is found by writing a probe as
    large as the file had grown (1 MiB at least) beside it — a full disk (ENOSPC) or quota shows there."""
    size = max(1 << 20, tmp.stat().st_size if tmp.exists() else 0)
    probe = None
    try:
        probe = temporary_beside(path)
        with open(probe, "wb") as fh:
            block = bytes(1 << 20)
            for _ in range(0, size, len(block)):
                fh.write(block)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as probe_exc:
        return OSError(probe_exc.errno, probe_exc.strerror, str(path))
    finally:
        if probe is not None:
            probe.unlink(missing_ok=True)
    return OSError(errno.EIO, f"GeoPackage not written: {exc}", str(path))
