"""Per-query candidate verification: coregister every candidate, score, accept, pick the best.

One :func:`verify_query` call gives the query's record and one record per candidate and aligner (JSON-ready
dicts, the lines of the run logs). Nothing here raises for bad input: the record carries ``status`` and
``reason``. With a cascade (``sift+loretta``) each aligner verifies all candidates in turn, through
:func:`geoloc.localization.cascade.run_chain`; the query record names the aligner that decided and lists the
attempts.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from shapely.geometry import mapping

from geoloc.astronaut.coregister import CoregResult, PreparedQuery, Surround, coregister, load_query, load_surround
from geoloc.astronaut.dataset import QuerySpec, footprint_contains, nominal_footprint, open_candidate
from geoloc.astronaut.evaluate import subset_tags
from geoloc.astronaut.protocol import Protocol
from geoloc.errors import GeolocError
from geoloc.georef.footprint import Footprint, distance_km, footprint_from_homography, iou
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule
from geoloc.localization.cascade import AlignerChain, run_chain
from geoloc.localization.evidence import inlier_spread, local_anisotropy

#: ISS orbit height and the full-frame sensor of the station's cameras: what a photo's footprint should cover.
ISS_ALTITUDE_KM = 410.0
SENSOR_MM = (36.0, 24.0)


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


@dataclasses.dataclass
class _Run:
    """One aligner over all candidates: their records, and the best one's sort key and match."""

    candidates: list[dict]
    key: tuple | None = None
    best: BestMatch | None = None


def expected_area_km2(focal_mm: float | None, tilt_deg: float | None) -> float | None:
    """Ground area a photo covers from the ISS at ``focal_mm`` and ``tilt_deg`` off nadir (flat ground: the
    nadir footprint grows as 1/cos³ of the tilt); None without a focal length."""
    if not focal_mm or focal_mm <= 0:
        return None
    w, h = (ISS_ALTITUDE_KM * s / focal_mm for s in SENSOR_MM)
    c = math.cos(math.radians(min(abs(tilt_deg or 0.0), 80.0)))
    return w * h / c ** 3


def acceptance_policy(threshold, protocol: Protocol) -> AcceptancePolicy:
    """``threshold``: an :class:`AcceptancePolicy` (calibrated rules) as is, or the fixed inlier threshold."""
    if isinstance(threshold, AcceptancePolicy):
        return threshold
    a = protocol.acceptance
    return AcceptancePolicy(FixedRule(min_inliers=float(threshold), min_inlier_ratio=a.min_inlier_ratio,
                                      min_pair_confidence=a.min_pair_confidence))


def candidate_evidence(res: CoregResult, query_size, area_km2: float, spec: QuerySpec) -> dict:
    """The acceptance evidence of a matched candidate (see :mod:`geoloc.localization.evidence`)."""
    want = expected_area_km2(spec.focal_mm, spec.tilt_deg)
    aniso = local_anisotropy(res.H, query_size)
    tilt = -math.log(max(math.cos(math.radians(spec.tilt_deg)), 0.05)) if spec.tilt_deg is not None else 0.0
    ev = {"inliers": res.inliers, "matches": res.matches, "inlier_ratio": res.inlier_ratio,
          "spread": inlier_spread(res.inlier_query, query_size) if res.inlier_query is not None else None,
          "pair_confidence": res.pair_confidence, "stability": res.stability,
          "area_log_ratio": math.log(area_km2 / want) if want and area_km2 > 0 else None,
          "anisotropy_excess": aniso - tilt if math.isfinite(aniso) else None}
    return {k: (None if v is None else round(float(v), 4)) for k, v in ev.items()}


def _verify_with(aligner, spec: QuerySpec, query: PreparedQuery, surrounds: dict, nominal: list,
                 protocol: Protocol, policy: AcceptancePolicy) -> _Run:
    """Every candidate of ``spec`` with one aligner."""
    cfg = protocol.coregistration
    rule = policy.rule(aligner.name)
    run = _Run([])
    for cand, nom in zip(spec.candidates, nominal):
        c0 = time.perf_counter()
        if cand.rank not in surrounds:
            try:
                opened = open_candidate(cand)
                surrounds[cand.rank] = load_surround(opened.raster, opened.footprint_bounds, cfg.image_size,
                                                     cfg.max_surround_factor)
            except GeolocError as exc:
                surrounds[cand.rank] = exc.one_line()
        surround = surrounds[cand.rank]
        if isinstance(surround, str):
            run.candidates.append(_candidate_record(spec, cand.rank, "error", surround, aligner.name))
            continue
        try:
            res = coregister(aligner, query, surround, cfg, cand.rotation_deg)
        except GeolocError as exc:  # e.g. an aligner refusing these pixels; anything else is a bug → fatal
            run.candidates.append(_candidate_record(spec, cand.rank, "error", f"aligner: {exc.one_line()}",
                                                    aligner.name))
            continue
        rec = _candidate_record(spec, cand.rank, res.status, res.reason, aligner.name)
        rec.update(inliers=res.inliers, matches=res.matches, inlier_ratio=round(res.inlier_ratio, 4),
                   iterations=res.iterations_used, converged=res.converged, rotation_k=res.rotation_k,
                   rotation_deg=round(res.rotation_deg, 3), inliers_per_iteration=[i.inliers for i in res.iterations],
                   note=res.note, aligner_s=round(res.aligner_s, 4),
                   pair_confidence=None if res.pair_confidence is None else round(res.pair_confidence, 4),
                   nominal_contains_center=footprint_contains(nom, spec.center) if spec.center else None)
        fp, score = None, None
        if res.status == "matched":
            try:
                fp = footprint_from_homography(res.H, query.size, surround.transform, surround.crs)
            except GeolocError as exc:
                rec.update(status="rejected", reason=f"footprint: {exc.message}")
        if fp is not None:
            rec.update(center=list(fp.center), area_km2=round(fp.area_km2, 3))
            if spec.center:
                rec["correct"] = fp.contains(*spec.center, scale=protocol.evaluation.success_scale)
            rec["evidence"] = candidate_evidence(res, query.size, fp.area_km2, spec)
            ok, why, score = rule.judge(rec["evidence"])
            rec["score"] = round(float(score), 4)
            rec.update(status="accepted", reason="") if ok else rec.update(status="below_threshold", reason=why)
        rec["seconds"] = round(time.perf_counter() - c0, 4)
        run.candidates.append(rec)
        # Best = accepted first, then the rule's score (calibrated probability, or the margin over the fixed
        # threshold: pair confidence for dense aligners, inliers for sparse ones), then most inliers, lower rank.
        key = (rec["status"] == "accepted", -1.0 if score is None else score, res.inliers, -cand.rank)
        if run.key is None or key > run.key:
            run.key, run.best = key, BestMatch(cand.rank, surround, res, fp)
    return run


def _judged(run: _Run) -> tuple[str, str, float | None]:
    if run.key is None:
        return "failed", "no candidate could be processed", None
    accepted = run.key[0]
    return ("accepted" if accepted else "rejected"), "" if accepted else "no candidate accepted", run.key[1]


def verify_query(spec: QuerySpec, aligner, protocol: Protocol, threshold) -> QueryOutcome:
    """Verify every candidate of ``spec`` with ``aligner`` (an aligner or an :class:`AlignerChain`).

    ``threshold``: the fixed inlier threshold, or an :class:`AcceptancePolicy` (calibrated rules per aligner).
    """
    t0 = time.perf_counter()
    cfg = protocol.coregistration
    chain = AlignerChain.of(aligner)
    cascade = len(chain.entries) > 1
    policy = acceptance_policy(threshold, protocol)
    nominal = [nominal_footprint(c) for c in spec.candidates]
    localizable = any(footprint_contains(p, spec.center) for p in nominal) if spec.center else None
    record = {"query_id": spec.query_id, "mrf": spec.mrf, "image": spec.image.name if spec.image else None,
              "aligner": chain.name, "status": "error", "reason": "", "rank": None, "inliers": 0,
              "inlier_ratio": 0.0, "iterations": 0, "success": False if spec.center else None,
              "localizable": localizable, "tags": subset_tags(spec.focal_mm, spec.tilt_deg, spec.cloud_pct),
              "focal_mm": spec.focal_mm, "tilt_deg": spec.tilt_deg, "cloud_pct": spec.cloud_pct,
              "gt_center": list(spec.center) if spec.center else None, "center": None, "area_km2": None,
              "footprint": None, "iou": None, "center_error_km": None, "n_candidates": len(spec.candidates),
              "threshold": threshold if not isinstance(threshold, AcceptancePolicy) else policy.source}
    if cascade:
        record.update(cascade=chain.name, cascade_mode=chain.mode)
    outcome = QueryOutcome(record, [])
    if spec.error:
        record["reason"] = spec.error
    else:
        try:
            outcome.query = load_query(spec.image, cfg.image_size, cfg.photometric)
        except GeolocError as exc:
            record["reason"] = f"query photo: {exc.one_line()}"
    if outcome.query is None:
        outcome.candidates = [_candidate_record(spec, c.rank, "error", "query not processed: " + record["reason"])
                              for c in spec.candidates]
        return _finish(outcome, t0)

    surrounds: dict = {}  # rank → Surround, or why it could not be read (read once for every aligner)
    runs: list[_Run] = []

    def attempt(al) -> _Run:
        runs.append(_verify_with(al, spec, outcome.query, surrounds, nominal, protocol, policy))
        return runs[-1]

    decided, name, attempts = run_chain(chain, attempt, _judged)
    for run in runs:
        outcome.candidates.extend(run.candidates)
    if cascade:
        record["attempts"] = [a.to_dict() for a in attempts]
    outcome.best = decided.best if decided is not None else None
    if decided is not None and decided.key[0]:
        best, fp = decided.best, decided.best.footprint
        record.update(status="localized", aligner=name, rank=best.rank, inliers=best.result.inliers,
                      inlier_ratio=round(best.result.inlier_ratio, 4), iterations=best.result.iterations_used,
                      center=list(fp.center), area_km2=round(fp.area_km2, 3), footprint=mapping(fp.geometry))
        if spec.center:
            record["success"] = fp.contains(*spec.center, scale=protocol.evaluation.success_scale)
            record["center_error_km"] = round(float(distance_km(*fp.center, *spec.center)), 4)
        if spec.footprint is not None:
            record["iou"] = round(iou(fp.geometry, spec.footprint), 4)
    else:
        record["status"] = "not_localized"
        counts: dict[str, int] = {}
        for c in outcome.candidates:
            counts[c["status"]] = counts.get(c["status"], 0) + 1
        failed = [a.reason for a in attempts if a.status in ("failed", "unavailable")]
        record["reason"] = "no candidate accepted (" + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) \
            + ")" + "".join(f"; {r}" for r in failed)
    return _finish(outcome, t0)


def _candidate_record(spec: QuerySpec, rank: int, status: str, reason: str, aligner: str | None = None) -> dict:
    rec = {"query_id": spec.query_id, "rank": rank, "status": status, "reason": reason, "inliers": 0,
           "matches": 0, "inlier_ratio": 0.0, "iterations": 0, "aligner_s": 0.0}
    if aligner is not None:
        rec["aligner"] = aligner
    return rec


def _finish(outcome: QueryOutcome, t0: float) -> QueryOutcome:
    outcome.record["seconds"] = round(time.perf_counter() - t0, 4)
    outcome.record["aligner_s"] = round(float(np.sum([c.get("aligner_s", 0.0) for c in outcome.candidates])), 4)
    return outcome
