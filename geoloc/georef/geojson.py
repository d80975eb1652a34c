"""GeoJSON (RFC 7946) writing: WGS84 [lon, lat], CCW exterior rings, bbox, fixed precision, written atomically."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

import shapely
from shapely.geometry import mapping
from shapely.geometry.polygon import orient

from geoloc.run.atomicio import TMP_SUFFIX, atomic_writer, jsonable

PRECISION = 7  # decimals: ~1 cm at the equator


def _round(obj, nd: int):
    if isinstance(obj, float):
        return round(obj, nd)
    if isinstance(obj, (list, tuple)):
        return [_round(o, nd) for o in obj]
    return obj


def _oriented(geom):
    if isinstance(geom, shapely.Polygon):
        return orient(geom, 1.0)
    if isinstance(geom, shapely.MultiPolygon):
        return shapely.MultiPolygon([orient(g, 1.0) for g in geom.geoms])
    return geom


def feature(geometry, properties: dict | None = None, precision: int = PRECISION) -> dict:
    """One Feature from a shapely geometry in WGS84 (lon, lat)."""
    geom = _oriented(geometry)
    g = mapping(geom)
    g = {"type": g["type"], "coordinates": _round(g["coordinates"], precision)}
    parts = list(getattr(geom, "geoms", [geom]))
    boxes = [p.bounds for p in parts if not p.is_empty] or [geom.bounds]
    return {
        "type": "Feature",
        "bbox": _round(_union_bbox(boxes), precision),
        "geometry": g,
        "properties": jsonable(dict(properties or {})),
    }


def footprint_feature(footprint, properties: dict | None = None, precision: int = PRECISION) -> dict:
    """A Feature for a :class:`~geoloc.georef.footprint.Footprint`, with ``centre_lon``, ``centre_lat``
    and ``area_m2`` added to ``properties`` (see data_specs/footprints.md)."""
    props = {
        "centre_lon": footprint.center[0],
        "centre_lat": footprint.center[1],
        "area_m2": footprint.area_m2,
        **(properties or {}),
    }
    return feature(footprint.geometry, props, precision)


class BBoxUnion:
    """Running union of [west, south, east, north] boxes on the longitude circle, holding only the merged
    longitude intervals (plus a bounded batch of new ones): the same box as over the whole list at once.

    RFC 7946 §5.2: a box crossing the antimeridian has west > east, so footprints split at ±180°
    get a box around the split, not one spanning the whole world.
    """

    _BATCH = 4096

    def __init__(self):
        self._merged: list[list[float]] = []
        self._pending: list[tuple[float, float]] = []
        self._south, self._north = math.inf, -math.inf

    def add(self, box) -> None:
        w, s, e, n = box
        self._pending += [(w, 180.0), (-180.0, e)] if w > e else [(w, e)]
        if s < self._south:
            self._south = s
        if n > self._north:
            self._north = n
        if len(self._pending) >= self._BATCH:
            self._merge()

    def _merge(self) -> None:
        intervals = sorted([tuple(m) for m in self._merged] + self._pending)
        self._pending = []
        merged = [list(intervals[0])]
        for w, e in intervals[1:]:
            if w <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], e)
            else:
                merged.append([w, e])
        self._merged = merged

    def result(self) -> list[float] | None:
        """The union box, or None when no box was added."""
        if self._pending:
            self._merge()
        merged = self._merged
        if not merged:
            return None
        # The largest gap between covered longitudes (the wrap-around one included) is left outside the box.
        gaps = [(merged[0][0] + 360.0 - merged[-1][1], merged[0][0], merged[-1][1])]
        gaps += [(b[0] - a[1], b[0], a[1]) for a, b in zip(merged, merged[1:])]
        _, west, east = max(gaps)
        return [west, self._south, east, self._north]


def _union_bbox(boxes) -> list[float]:
    """Smallest [west, south, east, north] covering (west, south, east, north) boxes (see :class:`BBoxUnion`)."""
    union = BBoxUnion()
    for b in boxes:
        union.add(b)
    return union.result()


def feature_collection(features: Iterable[dict], precision: int = PRECISION) -> dict:
    feats = list(features)
    boxes = [f["bbox"] for f in feats if f.get("bbox")]
    fc: dict[str, Any] = {"type": "FeatureCollection", "features": feats}
    if boxes:
        fc["bbox"] = _round(_union_bbox(boxes), precision)
    return fc


class FeatureSpool:
    """Features kept on disk as JSON lines (a hidden temporary in ``folder``, removed on exit), read back as often
    as needed: a run's features are built once for its GeoJSON and then re-read for its GeoPackage's passes,
    without holding them. Use as a context manager; :meth:`tee` records features as they go by."""

    def __init__(self, folder: str | os.PathLike):
        fd, self.path = tempfile.mkstemp(prefix=".features.", suffix=TMP_SUFFIX, dir=folder)
        self._fh = os.fdopen(fd, "w+b")
        self.count = 0

    def tee(self, features: Iterable[dict]) -> Iterator[dict]:
        for f in features:
            try:
                self._fh.write(json.dumps(f, ensure_ascii=False).encode() + b"\n")
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, self.path) from exc
            self.count += 1
            yield f

    def __iter__(self) -> Iterator[dict]:
        try:
            self._fh.flush()
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, self.path) from exc
        with open(self.path, "rb") as fh:
            for line in fh:
                yield json.loads(line)

    def __enter__(self) -> "FeatureSpool":
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._fh.close()
        except OSError:  # a full disk: the spool is thrown away anyway
            pass
        Path(self.path).unlink(missing_ok=True)


def write_geojson(path: str | os.PathLike, features: Iterable[dict], precision: int = PRECISION) -> Path:
    """Write a FeatureCollection atomically (``.geojson``, UTF-8), feature by feature as ``features`` yields
    them (any iterable, consumed once): the bytes of ``json.dumps(feature_collection(features))``."""
    union = BBoxUnion()
    with atomic_writer(path) as fh:
        fh.write(b'{"type": "FeatureCollection", "features": [')
        for i, f in enumerate(features):
            fh.write((", " if i else "").encode() + json.dumps(f, ensure_ascii=False).encode())
            if f.get("bbox"):
                union.add(f["bbox"])
        fh.write(b"]")
        box = union.result()
        if box is not None:
            fh.write(b', "bbox": ' + json.dumps(_round(box, precision)).encode())
        fh.write(b"}")
    return Path(path)
