"""Run outputs, rebuilt from the per-query log after every query (atomic writes):

- ``footprints.geojson``: one Polygon feature per localized query, its centre's 95 % uncertainty ellipse, and
  one Point per ground-truth centre; ``footprints.gpkg``: the same, one layer per kind, run settings as metadata;
- ``summary.json``: counts, reasons, subset table, IoU / centre errors, timings;
- ``queries.jsonl`` / ``candidates.jsonl`` (written by the pipeline as items finish).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import shape

from geoloc.astronaut.evaluate import subset_table
from geoloc.atomicio import atomic_write_text, jsonable
from geoloc.export.gpkg import write_geopackage
from geoloc.georef.geojson import feature, write_geojson
from geoloc.georef.uncertainty import ellipse_polygon

FOOTPRINT_PROPS = ("query_id", "mrf", "rank", "aligner", "inliers", "inlier_ratio", "iterations", "success",
                   "localizable", "tags", "center", "area_km2", "iou", "center_error_km", "uncertainty_m",
                   "uncertainty_corners_m")


def footprint_features(records: list[dict]) -> list[dict]:
    feats = []
    for r in records:
        if r.get("footprint"):
            props = {"kind": "footprint", **{k: r.get(k) for k in FOOTPRINT_PROPS}}
            feats.append(feature(shape(r["footprint"]), props))
        if r.get("center") and r.get("uncertainty_m"):
            e = r["uncertainty_ellipse"]
            feats.append(feature(ellipse_polygon(r["center"], (e["semi_major_m"], e["semi_minor_m"], e["azimuth_deg"])),
                                 {"kind": "uncertainty", "query_id": r["query_id"], "uncertainty_m": r["uncertainty_m"],
                                  **e}))
    for r in records:
        if r.get("gt_center"):
            feats.append(feature(shapely.Point(*r["gt_center"]),
                                 {"kind": "ground_truth_center", "query_id": r["query_id"], "mrf": r.get("mrf")}))
    return feats


def _stats(values: list[float]) -> dict | None:
    v = np.asarray([x for x in values if x is not None], float)
    if not v.size:
        return None
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max())}


def summarize(records: list[dict], candidates: list[dict], run: dict) -> dict:
    n = len(records)
    reasons = Counter(r["reason"] for r in records if r["status"] == "error")
    cand_reasons = Counter(c["reason"].split(":")[0] if c["status"] in ("error", "rejected") else c["status"]
                           for c in candidates)
    return jsonable({
        **run,
        "queries": n,
        "query_status": dict(Counter(r["status"] for r in records)),
        "query_errors": dict(reasons),
        "candidates": len(candidates),
        "candidate_status": dict(Counter(c["status"] for c in candidates)),
        "candidate_reasons": dict(cand_reasons),
        "localized": sum(r["status"] == "localized" for r in records),
        "localized_by_aligner": dict(Counter(r["aligner"] for r in records if r["status"] == "localized")),
        "localizable": sum(bool(r.get("localizable")) for r in records),
        "evaluated": sum(r.get("success") is not None for r in records),
        "success": sum(bool(r.get("success")) for r in records),
        "subsets": [row.to_dict() for row in subset_table(records)],
        "iou": _stats([r.get("iou") for r in records]),
        "center_error_km": _stats([r.get("center_error_km") for r in records]),
        "seconds_per_query": float(np.mean([r["seconds"] for r in records])) if n else None,
        "aligner_seconds_per_query": float(np.mean([r["aligner_s"] for r in records])) if n else None,
        "iterations_per_matched_candidate": _stats([c["iterations"] for c in candidates
                                                    if c["status"] in ("accepted", "below_threshold")]),
    })


def write_outputs(out_dir: Path, records: list[dict], candidates: list[dict], run: dict) -> dict:
    feats = footprint_features(records)
    write_geojson(out_dir / "footprints.geojson", feats)
    if feats:
        write_geopackage(out_dir / "footprints.gpkg", feats, metadata=run)
    summary = summarize(records, candidates, run)
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2, ensure_ascii=False))
    return summary
