"""Run outputs, rebuilt from the run logs whenever the run loop calls ``finish`` (atomic writes), streamed: a
fixed number of passes over the logs, no record held:

- ``footprints.geojson``: one Polygon feature per localized query, its centre's 95 % uncertainty ellipse, and
  one Point per ground-truth centre; ``footprints.gpkg``: the same, one layer per kind, run settings as metadata;
- ``summary.json``: counts, reasons, subset table, IoU / centre errors, timings;
- ``queries.jsonl`` / ``candidates.jsonl`` (written by the pipeline as items finish).
"""

from __future__ import annotations

import json
from array import array
from collections import Counter
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np
import shapely
from shapely.geometry import shape

from geoloc.astronaut.evaluate import SubsetCounts
from geoloc.astronaut.pipeline_spec import PIPELINE
from geoloc.export.gpkg import write_geopackage
from geoloc.georef.geojson import FeatureSpool, feature, write_geojson
from geoloc.georef.uncertainty import ellipse_polygon
from geoloc.localization.record import Status
from geoloc.run.atomicio import atomic_write_text, jsonable
from geoloc.run.loop import Records

FOOTPRINT_PROPS = (
    "query_id",
    "mrf",
    "rank",
    "aligner",
    "inliers",
    "inlier_ratio",
    "iterations",
    "success",
    "localizable",
    "tags",
    "centre",
    "area_m2",
    "iou",
    "centre_error_m",
    "uncertainty_m",
    "uncertainty_corners_m",
)


class FootprintFeatures:
    """The run's features, rebuilt on every iteration from ``records()`` (a fresh iterator of query records
    each call, e.g. :meth:`geoloc.run.loop.Records.records`): per query its footprint and uncertainty
    ellipse, then every ground-truth centre (two passes over the records, none held)."""

    def __init__(self, records: Callable[[], Iterable[dict]]):
        self._records = records

    def __iter__(self) -> Iterator[dict]:
        for r in self._records():
            if r.get("footprint"):
                props = {"kind": "footprint", **{k: r.get(k) for k in FOOTPRINT_PROPS}}
                yield feature(shape(r["footprint"]), props)
            if r.get("centre") and r.get("uncertainty_m"):
                e = r["uncertainty_ellipse"]
                yield feature(
                    ellipse_polygon(r["centre"], (e["semi_major_m"], e["semi_minor_m"], e["azimuth_deg"])),
                    {"kind": "uncertainty", "query_id": r["query_id"], "uncertainty_m": r["uncertainty_m"], **e},
                )
        for r in self._records():
            if r.get("truth"):
                yield feature(
                    shapely.Point(*r["truth"]), {"kind": "truth", "query_id": r["query_id"], "mrf": r.get("mrf")}
                )


def _stats(values) -> dict | None:
    v = np.asarray(values, float)
    if not v.size:
        return None
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max())}


class Summary:
    """``summary.json`` built one query (and its candidates) at a time. Besides counters it keeps the numeric
    columns whose medians and means it reports, as float64 arrays: at most 4 numbers (32 bytes) per query and
    one (8 bytes) per matched candidate."""

    def __init__(self):
        self.queries = self.candidates = self.localized = self.localizable = self.evaluated = self.success = 0
        self.query_status, self.query_errors = Counter(), Counter()
        self.candidate_status, self.candidate_reasons = Counter(), Counter()
        self.localized_by_aligner = Counter()
        self.subsets = SubsetCounts()
        self.iou, self.centre_error_m, self.seconds, self.aligner_s, self.iterations = (array("d") for _ in range(5))

    def add(self, r: dict, candidates: Iterable[dict] = ()) -> None:
        self.queries += 1
        self.query_status[r["status"]] += 1
        if r["status"] == Status.ERROR:
            self.query_errors[r["reason"]] += 1
        if r["status"] == Status.LOCALIZED:
            self.localized += 1
            self.localized_by_aligner[r["aligner"]] += 1
        self.localizable += bool(r.get("localizable"))
        self.evaluated += r.get("success") is not None
        self.success += bool(r.get("success"))
        self.subsets.add(r)
        for column, key in ((self.iou, "iou"), (self.centre_error_m, "centre_error_m")):
            if r.get(key) is not None:
                column.append(r[key])
        self.seconds.append(r["seconds"])
        self.aligner_s.append(r["aligner_s"])
        for c in candidates:
            self.add_candidate(c)

    def add_candidate(self, c: dict) -> None:
        self.candidates += 1
        self.candidate_status[c["status"]] += 1
        failed = c["status"] in (Status.ERROR, Status.NOT_LOCALIZED)
        self.candidate_reasons[c["reason"].split(":")[0] if failed else c["status"]] += 1
        if c["status"] in (Status.LOCALIZED, Status.WEAK) and c["iterations"] is not None:
            self.iterations.append(c["iterations"])

    def result(self, run: dict) -> dict:
        n = self.queries
        return jsonable(
            {
                **run,
                "queries": n,
                "query_status": dict(self.query_status),
                "query_errors": dict(self.query_errors),
                "candidates": self.candidates,
                "candidate_status": dict(self.candidate_status),
                "candidate_reasons": dict(self.candidate_reasons),
                "localized": self.localized,
                "localized_by_aligner": dict(self.localized_by_aligner),
                "localizable": self.localizable,
                "evaluated": self.evaluated,
                "success": self.success,
                "subsets": [row.to_dict() for row in self.subsets.rows()],
                "iou": _stats(self.iou),
                "centre_error_m": _stats(self.centre_error_m),
                "seconds_per_query": float(np.mean(self.seconds)) if n else None,
                "aligner_seconds_per_query": float(np.mean(self.aligner_s)) if n else None,
                "iterations_per_matched_candidate": _stats(self.iterations),
            }
        )


def summarize(records: Iterable[dict], candidates: Iterable[dict], run: dict) -> dict:
    """The summary of query records and their candidates, in any grouping (see :class:`Summary`)."""
    summary = Summary()
    for r in records:
        summary.add(r)
    for c in candidates:
        summary.add_candidate(c)
    return summary.result(run)


def write_outputs(out_dir: Path, records: Records, run: dict) -> dict:
    """Rewrite ``footprints.geojson``, ``footprints.gpkg`` and ``summary.json`` from the run's records, streamed
    (a fixed number of passes over the logs, memory flat in the number of queries)."""
    with FeatureSpool(out_dir) as spool:
        write_geojson(out_dir / PIPELINE.geojson, spool.tee(FootprintFeatures(records.records)))
        if spool.count:
            write_geopackage(out_dir / PIPELINE.gpkg, spool, metadata=run)
        else:  # an earlier run's file would describe other results
            (out_dir / PIPELINE.gpkg).unlink(missing_ok=True)
    summary = Summary()
    for o in records:
        summary.add(o.record, o.related[0])
    result = summary.result(run)
    atomic_write_text(out_dir / PIPELINE.summary, json.dumps(result, indent=2, ensure_ascii=False))
    return result
