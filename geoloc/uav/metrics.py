"""Per-region metrics from per-frame records (the JSONL log rows).

- valid-alignment rate: frames whose alignment met the thresholds / frames attempted (frames that
  never reached alignment — no GPS, outside tiles, corrupt — are counted separately and also in
  the denominator of ``valid_rate_all``);
- centre error (m) against the annotated centre, and accuracy within each threshold as UAVLoc-M3
  reports it: share of the frames that have an annotated centre (a frame without a prediction
  counts as a miss);
- the same error for the raw GPS position, to show what matching adds.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

DEFAULT_THRESHOLDS_M = (100.0, 200.0, 300.0)
ATTEMPTED = ("valid", "weak", "failed")


def _stats(errors: list[float]) -> dict:
    if not errors:
        return {"n": 0, "median_m": None, "mean_m": None, "rmse_m": None}
    e = np.asarray(errors, float)
    return {"n": int(e.size), "median_m": float(np.median(e)), "mean_m": float(e.mean()),
            "rmse_m": float(math.sqrt(float((e ** 2).mean())))}


def _accuracy(errors: list[float | None], thresholds) -> dict:
    n = len(errors)
    out = {}
    for t in thresholds:
        hits = sum(1 for e in errors if e is not None and e <= t)
        out[f"{t:g}"] = 100.0 * hits / n if n else None
    return out


def region_summary(records: list[dict], thresholds=DEFAULT_THRESHOLDS_M) -> dict:
    """Summary of one region's records (each with ``status``, ``centre_error_m``, ``gps_error_m``...)."""
    status = Counter(r.get("status", "error") for r in records)
    attempted = sum(status[s] for s in ATTEMPTED)
    with_truth = [r for r in records if r.get("truth") is not None]
    centre_all = [r.get("centre_error_m") for r in with_truth]
    centre_valid = [r["centre_error_m"] for r in with_truth if r.get("status") == "valid"
                    and r.get("centre_error_m") is not None]
    gps = [r.get("gps_error_m") for r in with_truth]
    seconds = [r["seconds"] for r in records if r.get("status") in ATTEMPTED and r.get("seconds")]
    corr = [r.get("correspondences", 0) for r in records if r.get("status") in ATTEMPTED]
    ratios = [r.get("inlier_ratio", 0.0) for r in records if r.get("status") in ATTEMPTED]
    return {
        "frames": len(records),
        "status": dict(sorted(status.items())),
        "attempted": attempted,
        "valid": status["valid"],
        "valid_rate": 100.0 * status["valid"] / attempted if attempted else None,
        "valid_rate_all": 100.0 * status["valid"] / len(records) if records else None,
        "localized": status["valid"] + status["weak"],
        "valid_by_aligner": dict(Counter(r.get("decided_by") or r.get("aligner") for r in records
                                         if r.get("status") == "valid")),
        "with_truth": len(with_truth),
        "centre_error": _stats([e for e in centre_all if e is not None]),
        "centre_error_valid": _stats(centre_valid),
        "accuracy_pct": _accuracy(centre_all, thresholds),
        "gps_error": _stats([e for e in gps if e is not None]),
        "gps_accuracy_pct": _accuracy(gps, thresholds),
        "median_correspondences": float(np.median(corr)) if corr else None,
        "median_inlier_ratio": float(np.median(ratios)) if ratios else None,
        "fps": len(seconds) / sum(seconds) if seconds and sum(seconds) > 0 else None,
    }


def summarize(records: list[dict], thresholds=DEFAULT_THRESHOLDS_M) -> dict:
    """Region name → summary, plus ``"all"`` over every record."""
    by_region: dict[str, list[dict]] = {}
    for r in records:
        by_region.setdefault(r.get("region", "?"), []).append(r)
    out = {name: region_summary(rs, thresholds) for name, rs in sorted(by_region.items())}
    if len(by_region) > 1:
        out["all"] = region_summary(records, thresholds)
    return out
