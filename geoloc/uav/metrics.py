"""Per-region metrics from per-frame records (the JSONL log rows).

- valid-alignment rate: frames localized (the alignment met the thresholds) / frames attempted (frames
  that never reached alignment — skipped for no GPS or outside the tiles, a corrupt frame — are counted
  separately and also in the denominator of ``valid_rate_all``);
- centre error (m) against the annotated centre, and accuracy within each threshold as UAVLoc-M3
  reports it: share of the frames that have an annotated centre (a frame without a prediction
  counts as a miss);
- the same error for the raw GPS position, to show what matching adds.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from typing import Iterable

import numpy as np

from geoloc.localization.record import Status

DEFAULT_THRESHOLDS_M = (100.0, 200.0, 300.0)
ATTEMPTED = (Status.LOCALIZED, Status.WEAK, Status.NOT_LOCALIZED)


def _stats(errors) -> dict:
    e = np.asarray(errors, float)
    if not e.size:
        return {"n": 0, "median_m": None, "mean_m": None, "rmse_m": None}
    return {
        "n": int(e.size),
        "median_m": float(np.median(e)),
        "mean_m": float(e.mean()),
        "rmse_m": float(math.sqrt(float((e**2).mean()))),
    }


class _Column:
    """Numbers in record order, each with its region's code (float64 + int32: 12 bytes a value)."""

    def __init__(self):
        self.values, self.codes = array("d"), array("i")

    def add(self, code: int, value) -> None:
        self.values.append(value)
        self.codes.append(code)

    def get(self, code: int | None) -> np.ndarray:
        values = np.array(self.values, dtype=np.float64)
        return values if code is None else values[np.array(self.codes, dtype=np.int32) == code]


class _Tally:
    """One group's counters."""

    def __init__(self, thresholds):
        self.thresholds = thresholds
        self.frames = self.with_truth = self.seconds_n = 0
        self.seconds_sum = 0
        self.status, self.valid_by_aligner = Counter(), Counter()
        self.hits, self.gps_hits = [0] * len(thresholds), [0] * len(thresholds)

    def add(self, r: dict) -> None:
        self.frames += 1
        self.status[r.get("status", Status.ERROR)] += 1
        if r.get("status") == Status.LOCALIZED:
            self.valid_by_aligner[r.get("decided_by") or r.get("aligner")] += 1
        if r.get("truth") is not None:
            self.with_truth += 1
            for hits, e in ((self.hits, r.get("centre_error_m")), (self.gps_hits, r.get("gps_error_m"))):
                for i, t in enumerate(self.thresholds):
                    hits[i] += e is not None and e <= t
        if r.get("status") in ATTEMPTED and r.get("seconds"):
            self.seconds_sum += r["seconds"]
            self.seconds_n += 1

    def accuracy(self, hits: list[int]) -> dict:
        return {
            f"{t:g}": 100.0 * k / self.with_truth if self.with_truth else None for t, k in zip(self.thresholds, hits)
        }


class Summary:
    """Per-region summaries built one frame record at a time. Besides counters it keeps the columns whose
    medians and means it reports (centre errors, GPS errors, matches, inlier ratios), each value as
    float64 with an int32 region code: at most 5 × 12 = 60 bytes per frame."""

    _COLUMNS = ("centre", "centre_valid", "gps", "matches", "inlier_ratio")

    def __init__(self, thresholds=DEFAULT_THRESHOLDS_M):
        self.thresholds = tuple(thresholds)
        self._codes: dict[str, int] = {}
        self._tallies: list[_Tally] = []
        self._all = _Tally(self.thresholds)
        self._columns = {name: _Column() for name in self._COLUMNS}

    def add(self, r: dict) -> None:
        code = self._codes.setdefault(r.get("region", "?"), len(self._codes))
        if code == len(self._tallies):
            self._tallies.append(_Tally(self.thresholds))
        self._tallies[code].add(r)
        self._all.add(r)
        col = self._columns
        if r.get("truth") is not None:
            if r.get("centre_error_m") is not None:
                col["centre"].add(code, r["centre_error_m"])
                if r.get("status") == Status.LOCALIZED:
                    col["centre_valid"].add(code, r["centre_error_m"])
            if r.get("gps_error_m") is not None:
                col["gps"].add(code, r["gps_error_m"])
        if r.get("status") in ATTEMPTED:
            col["matches"].add(code, r.get("matches", 0))
            col["inlier_ratio"].add(code, r.get("inlier_ratio", 0.0))

    def group(self, region: str | None = None) -> dict:
        """The summary of one region, or of every record (``None``)."""
        code = None if region is None else self._codes[region]
        t = self._all if code is None else self._tallies[code]
        corr, ratios = (self._columns[c].get(code) for c in ("matches", "inlier_ratio"))
        attempted = sum(t.status[s] for s in ATTEMPTED)
        return {
            "frames": t.frames,
            "status": dict(sorted(t.status.items())),
            "attempted": attempted,
            "valid": t.status[Status.LOCALIZED],
            "valid_rate": 100.0 * t.status[Status.LOCALIZED] / attempted if attempted else None,
            "valid_rate_all": 100.0 * t.status[Status.LOCALIZED] / t.frames if t.frames else None,
            "placed": t.status[Status.LOCALIZED] + t.status[Status.WEAK],
            "valid_by_aligner": dict(t.valid_by_aligner),
            "with_truth": t.with_truth,
            "centre_error": _stats(self._columns["centre"].get(code)),
            "centre_error_valid": _stats(self._columns["centre_valid"].get(code)),
            "accuracy_pct": t.accuracy(t.hits),
            "gps_error": _stats(self._columns["gps"].get(code)),
            "gps_accuracy_pct": t.accuracy(t.gps_hits),
            "median_correspondences": float(np.median(corr)) if corr.size else None,
            "median_inlier_ratio": float(np.median(ratios)) if ratios.size else None,
            "fps": t.seconds_n / t.seconds_sum if t.seconds_n and t.seconds_sum > 0 else None,
        }

    def result(self) -> dict:
        """Region name → summary, plus ``"all"`` over every record when there are several regions."""
        out = {name: self.group(name) for name in sorted(self._codes)}
        if len(self._codes) > 1:
            out["all"] = self.group(None)
        return out


def summarize(records: Iterable[dict], thresholds=DEFAULT_THRESHOLDS_M) -> dict:
    """Region name → summary, plus ``"all"`` over every record (one pass, see :class:`Summary`)."""
    summary = Summary(thresholds)
    for r in records:
        summary.add(r)
    return summary.result()
