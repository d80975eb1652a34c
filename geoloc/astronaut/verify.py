"""Per-query candidate verification: coregister every candidate, score, accept, pick the best.

One :func:`verify_query` call gives the query's record and one record per candidate (JSON-ready
dicts, the lines of the run logs). Nothing here raises for bad input: the record carries
``status`` and ``reason``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from shapely.geometry import mapping

from geoloc.astronaut.coregister import CoregResult, PreparedQuery, Surround, coregister, load_query, load_surround
from geoloc.astronaut.dataset import QuerySpec, footprint_contains, nominal_footprint, open_candidate
from geoloc.astronaut.evaluate import subset_tags
from geoloc.astronaut.protocol import Protocol
from geoloc.errors import GeolocError
from geoloc.georef.footprint import Footprint, distance_km, footprint_from_homography, iou


@dataclasses.dataclass
class BestMatch:
    """What a plot needs about the winning (or best-scoring) candidate."""

    rank: int
    surround: Surround
    result: CoregResult
    footprint: Footprint | None


@dataclasses.dataclass
class QueryOutcome:
    record: dict
    candidates: list[dict]
    query: PreparedQuery | None = None
    best: BestMatch | None = None


def _rejection(rec: dict, threshold: float, acceptance) -> str:
    """Why a matched candidate is not accepted ("" when it is)."""
    if rec["inliers"] < threshold:
        return f"{rec['inliers']} inliers < threshold {threshold:g}"
    if rec["inlier_ratio"] < acceptance.min_inlier_ratio:
        return f"inlier ratio {rec['inlier_ratio']:.3f} < {acceptance.min_inlier_ratio:g}"
    conf = rec.get("pair_confidence")
    if conf is not None and conf < acceptance.min_pair_confidence:
        return f"pair confidence {conf:.3f} < {acceptance.min_pair_confidence:g}"
    return ""


def verify_query(spec: QuerySpec, aligner, protocol: Protocol, threshold: float) -> QueryOutcome:
    t0 = time.perf_counter()
    cfg = protocol.coregistration
    scale = protocol.evaluation.success_scale
    nominal = [nominal_footprint(c) for c in spec.candidates]
    localizable = any(footprint_contains(p, spec.center) for p in nominal) if spec.center else None
    record = {"query_id": spec.query_id, "mrf": spec.mrf, "image": spec.image.name if spec.image else None,
              "aligner": aligner.name, "status": "error", "reason": "", "rank": None, "inliers": 0,
              "inlier_ratio": 0.0, "iterations": 0, "success": False if spec.center else None,
              "localizable": localizable, "tags": subset_tags(spec.focal_mm, spec.tilt_deg, spec.cloud_pct),
              "focal_mm": spec.focal_mm, "tilt_deg": spec.tilt_deg, "cloud_pct": spec.cloud_pct,
              "gt_center": list(spec.center) if spec.center else None, "center": None, "area_km2": None,
              "footprint": None, "iou": None, "center_error_km": None, "n_candidates": len(spec.candidates),
              "threshold": threshold}
    outcome = QueryOutcome(record, [])
    if spec.error:
        record["reason"] = spec.error
    else:
        try:
            outcome.query = load_query(spec.image, cfg.image_size)
        except GeolocError as exc:
            record["reason"] = f"query photo: {exc.one_line()}"
    if outcome.query is None:
        outcome.candidates = [_candidate_record(spec, c.rank, "error", "query not processed: " + record["reason"])
                              for c in spec.candidates]
        return _finish(outcome, t0)

    best_key, best = None, None
    for cand, nom in zip(spec.candidates, nominal):
        c0 = time.perf_counter()
        try:
            opened = open_candidate(cand)
            surround = load_surround(opened.raster, opened.footprint_bounds, cfg.image_size, cfg.max_surround_factor)
        except GeolocError as exc:
            outcome.candidates.append(_candidate_record(spec, cand.rank, "error", exc.one_line()))
            continue
        try:
            res = coregister(aligner, outcome.query, surround, cfg, cand.rotation_deg)
        except GeolocError as exc:  # e.g. an aligner refusing these pixels; anything else is a bug → fatal
            outcome.candidates.append(_candidate_record(spec, cand.rank, "error", f"aligner: {exc.one_line()}"))
            continue
        rec = _candidate_record(spec, cand.rank, res.status, res.reason)
        rec.update(inliers=res.inliers, matches=res.matches, inlier_ratio=round(res.inlier_ratio, 4),
                   iterations=res.iterations_used, converged=res.converged, rotation_k=res.rotation_k,
                   inliers_per_iteration=[i.inliers for i in res.iterations], note=res.note,
                   aligner_s=round(res.aligner_s, 4),
                   pair_confidence=None if res.pair_confidence is None else round(res.pair_confidence, 4),
                   nominal_contains_center=footprint_contains(nom, spec.center) if spec.center else None)
        fp = None
        if res.status == "matched":
            try:
                fp = footprint_from_homography(res.H, outcome.query.size, surround.transform, surround.crs)
            except GeolocError as exc:
                rec.update(status="rejected", reason=f"footprint: {exc.message}")
        if fp is not None:
            rec.update(center=list(fp.center), area_km2=round(fp.area_km2, 3))
            if spec.center:
                rec["correct"] = fp.contains(*spec.center, scale=scale)
            why = _rejection(rec, threshold, protocol.acceptance)
            if why:
                rec.update(status="below_threshold", reason=why)
            else:
                rec["status"] = "accepted"
        rec["seconds"] = round(time.perf_counter() - c0, 4)
        outcome.candidates.append(rec)
        # Best = accepted first, then the aligner's pair confidence (dense aligners; their inlier counts are
        # all alike), then most inliers, then lower rank.
        conf = res.pair_confidence if res.pair_confidence is not None else 0.0
        key = (rec["status"] == "accepted", conf, res.inliers, -cand.rank)
        if best_key is None or key > best_key:
            best_key, best = key, BestMatch(cand.rank, surround, res, fp)
    outcome.best = best
    accepted = best is not None and best_key[0]
    if accepted:
        fp = best.footprint
        record.update(status="localized", rank=best.rank, inliers=best.result.inliers,
                      inlier_ratio=round(best.result.inlier_ratio, 4), iterations=best.result.iterations_used,
                      center=list(fp.center), area_km2=round(fp.area_km2, 3), footprint=mapping(fp.geometry))
        if spec.center:
            record["success"] = fp.contains(*spec.center, scale=scale)
            record["center_error_km"] = round(float(distance_km(*fp.center, *spec.center)), 4)
        if spec.footprint is not None:
            record["iou"] = round(iou(fp.geometry, spec.footprint), 4)
    else:
        record["status"] = "not_localized"
        counts: dict[str, int] = {}
        for c in outcome.candidates:
            counts[c["status"]] = counts.get(c["status"], 0) + 1
        record["reason"] = "no candidate accepted (" + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) + ")"
    return _finish(outcome, t0)


def _candidate_record(spec: QuerySpec, rank: int, status: str, reason: str) -> dict:
    return {"query_id": spec.query_id, "rank": rank, "status": status, "reason": reason, "inliers": 0,
            "matches": 0, "inlier_ratio": 0.0, "iterations": 0, "aligner_s": 0.0}


def _finish(outcome: QueryOutcome, t0: float) -> QueryOutcome:
    outcome.record["seconds"] = round(time.perf_counter() - t0, 4)
    outcome.record["aligner_s"] = round(float(np.sum([c.get("aligner_s", 0.0) for c in outcome.candidates])), 4)
    return outcome
