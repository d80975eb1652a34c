"""GeoJSON and GeoPackage of a UAV run, streamed from the per-frame records (no record held).

Per frame: a footprint Polygon, a predicted-centre Point and the centre's 95 % uncertainty ellipse; per
frame with an annotated centre: a Point; per frame the sequence step placed (:mod:`geoloc.uav.sequence`): its
smoothed centre, a Point with ``radius_95_m`` and ``placed_by``; per flight: one trajectory LineString through
the GPS positions (in id order). Every feature carries ``kind`` (footprint, centre, uncertainty, truth,
smoothed, trajectory) and ``region``.
"""

from __future__ import annotations

from array import array
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import shapely

from geoloc.export.gpkg import write_geopackage
from geoloc.georef.geojson import FeatureSpool, feature, write_geojson
from geoloc.georef.uncertainty import ellipse_polygon
from geoloc.run.atomicio import atomic_path
from geoloc.run.log import RunLog
from geoloc.run.loop import Records

FRAME_PROPERTIES = (
    "key",
    "id",
    "region",
    "flight",
    "tile",
    "aligner",
    "decided_by",
    "status",
    "reason_code",
    "reason",
    "matches",
    "inliers",
    "inlier_ratio",
    "valid",
    "centre_error_m",
    "gps_error_m",
    "uncertainty_m",
    "uncertainty_corners_m",
)


def frame_properties(r: dict) -> dict:
    return {k: r.get(k) for k in FRAME_PROPERTIES}


def _frame_features(r: dict, smoothed: dict | None) -> Iterator[dict]:
    props = frame_properties(r)
    if r.get("footprint"):
        yield feature(shapely.geometry.shape(r["footprint"]), {"kind": "footprint", **props})
    if r.get("centre"):
        yield feature(shapely.Point(r["centre"]), {"kind": "centre", **props})
    if r.get("centre") and r.get("uncertainty_m"):
        e = r["uncertainty_ellipse"]
        yield feature(
            ellipse_polygon(r["centre"], (e["semi_major_m"], e["semi_minor_m"], e["azimuth_deg"])),
            {"kind": "uncertainty", **props, **e},
        )
    if r.get("truth"):
        yield feature(
            shapely.Point(r["truth"]),
            {"kind": "truth", "key": r.get("key"), "id": r.get("id"), "region": r.get("region")},
        )
    if smoothed:
        yield feature(
            shapely.Point(smoothed["centre"]),
            {
                "kind": "smoothed",
                **{k: r.get(k) for k in ("key", "id", "region", "flight", "status")},
                "radius_95_m": smoothed["radius_95_m"],
                "placed_by": smoothed["placed_by"],
            },
        )


class _Track:
    """A flight's GPS positions: per frame its position in the run, its id and lon/lat (32 bytes)."""

    def __init__(self):
        self.position, self.id, self.no_id, self.xy = array("q"), array("d"), array("b"), array("d")

    def add(self, position: int, r: dict) -> None:
        self.position.append(position)
        self.no_id.append(r.get("id") is None)
        self.id.append(r.get("id") or 0)
        self.xy.extend(r["gps"][:2])

    def order(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """Frame indices by (no id, id, run position), and the slices of it that share an id (longer than 1)."""
        ids, no_id = np.array(self.id), np.array(self.no_id, dtype=bool)
        order = np.lexsort((np.array(self.position), ids, no_id))
        same = (ids[order][1:] == ids[order][:-1]) & (no_id[order][1:] == no_id[order][:-1])
        runs = np.split(np.arange(order.size), np.flatnonzero(~same) + 1)
        return order, [r for r in runs if r.size > 1]


class RunFeatures:
    """The run's features, rebuilt on every iteration from ``records()`` (a fresh iterator of frame records each
    call, e.g. :meth:`geoloc.run.loop.Records.records`): each frame's features as its record comes, then one
    trajectory per flight through its GPS positions in id order (ties by key, read in one more pass over the
    records when a flight repeats an id). Of each frame only its :class:`_Track` entry is held; ``smoothed``: the
    sequence step's fields by key (:func:`geoloc.uav.sequence.smoothed_fields`)."""

    def __init__(self, records: Callable[[], Iterable[dict]], smoothed: dict[str, dict] | None = None):
        self._records = records
        self._smoothed = smoothed or {}

    def __iter__(self) -> Iterator[dict]:
        tracks: dict[tuple[str, str], _Track] = {}
        for n, r in enumerate(self._records()):
            yield from _frame_features(r, self._smoothed.get(r.get("key")))
            if r.get("gps"):
                tracks.setdefault((r.get("region", ""), r.get("flight", "")), _Track()).add(n, r)
        orders = {name: t.order() for name, t in tracks.items()}
        tied = {tracks[name].position[i] for name, (order, runs) in orders.items() for run in runs for i in order[run]}
        keys = {n: r.get("key", "") for n, r in enumerate(self._records()) if n in tied} if tied else {}
        for name, track in sorted(tracks.items()):
            order, runs = orders[name]
            for run in runs:
                order[run] = sorted(order[run], key=lambda i: keys[track.position[i]])
            if order.size >= 2:
                xy = np.array(track.xy).reshape(-1, 2)[order]
                yield feature(
                    shapely.LineString(xy),
                    {"kind": "trajectory", "region": name[0], "flight": name[1], "frames": int(order.size)},
                )


def features(records: Iterable[dict]) -> list[dict]:
    """Every feature of ``records`` (see :class:`RunFeatures`)."""
    records = list(records)
    return list(RunFeatures(lambda: records))


def write_run_geojson(path: str | Path, records: Iterable[dict]) -> Path:
    records = list(records)
    return write_geojson(path, RunFeatures(lambda: records))


def write_outputs(
    geojson: Path, gpkg: Path, records: Records, metadata: dict, smoothed: dict[str, dict] | None = None
) -> None:
    """The run's GeoJSON and, when it has features, GeoPackage (``metadata``: the run's settings), streamed
    from ``records`` (a fixed number of passes over the log, memory flat in the number of frames) with the
    sequence step's ``smoothed`` fields by key."""
    with FeatureSpool(geojson.parent) as spool:
        write_geojson(geojson, spool.tee(RunFeatures(records.records, smoothed)))
        if spool.count:
            write_geopackage(gpkg, spool, metadata=metadata)
        else:  # an earlier run's file would describe other results
            gpkg.unlink(missing_ok=True)


class _InOrder:
    """The index of a log written in item order, for :class:`~geoloc.run.loop.Records`: its records' offsets."""

    def __init__(self, offsets: list[int]):
        self._offsets = np.array(offsets, np.int64)

    def ordered(self) -> tuple[np.ndarray, list]:
        return self._offsets, []


def write_smoothed(log: Path, records: Records, smoothed: dict[str, dict]) -> Records:
    """Rewrite the frame log (atomically, in item order) with each record's ``smoothed`` field from ``smoothed``
    (by key; none: the field is dropped); the records read back from it."""
    offsets = []
    with atomic_path(log) as tmp:
        with RunLog(tmp, "key", schema=None) as out:
            for r in records.records():
                r.pop("smoothed", None)
                if r.get("key") in smoothed:
                    r["smoothed"] = smoothed[r["key"]]
                offsets.append(out.append(r))
    return Records([log], _InOrder(offsets))
