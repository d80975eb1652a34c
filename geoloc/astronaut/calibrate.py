"""Acceptance calibration on a labelled split (``--calibrate-on``): one calibrated classifier per aligner over
the candidates' evidence (:func:`geoloc.localization.acceptance.fit_rule`), the protocol's fixed rule as the
fallback for an aligner the split cannot calibrate (it has no correct, or no wrong, matched candidate).

EarthMatch fits its threshold on the evaluation data itself; here the calibration split must be a different
set of queries (:func:`check_disjoint` refuses overlapping query ids or the same folder).
"""

from __future__ import annotations

from pathlib import Path

from geoloc.errors import InputError
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule, fit_rule
from geoloc.localization.record import Status


def calibrate_candidates(candidates: list[dict], fallback: FixedRule, source: str = "calibrated") -> AcceptancePolicy:
    """Fit each aligner's rule on the calibration split's candidate records.

    A candidate with a footprint counts with its ``evidence`` and label (``correct``); one of a labelled query
    that geometry rejected counts as wrong, with its inlier statistics as its only evidence (as EarthMatch's
    inlier-count calibration counts it). Raises :class:`InputError` when no aligner can be calibrated.
    """
    by_aligner: dict[str, tuple[list, list]] = {}
    for c in candidates:
        if c.get("evidence") is not None and c.get("correct") is not None:
            sample = (c["evidence"], bool(c["correct"]))
        elif c.get("status") == Status.NOT_LOCALIZED and c.get("nominal_contains_centre") is not None:
            sample = ({"inliers": c["inliers"], "matches": c["matches"], "inlier_ratio": c["inlier_ratio"]}, False)
        else:
            continue
        ev, y = by_aligner.setdefault(c.get("aligner", ""), ([], []))
        ev.append(sample[0])
        y.append(sample[1])
    rules, skipped = {}, []
    for name, (ev, y) in sorted(by_aligner.items()):
        if all(y) or not any(y):
            skipped.append(f"{name}: {sum(y)} correct of {len(y)}")
            continue
        rules[name] = fit_rule(ev, y)
    if not rules:
        raise InputError(
            "calibration needs both correct and wrong matched candidates for some aligner ("
            + ("; ".join(skipped) or "no matched candidate")
            + ")",
            hint="use a larger calibration split",
        )
    return AcceptancePolicy(fallback, rules, source)


def check_disjoint(
    calibration_root: Path, calibration_ids: set[str], evaluated_root: Path, evaluated_ids: set[str]
) -> None:
    """Refuse a calibration split that is (or overlaps) the evaluated split."""
    if Path(calibration_root).resolve() == Path(evaluated_root).resolve():
        raise InputError(
            "the calibration split is the evaluated split",
            path=calibration_root,
            hint="calibrate on a separate set of queries",
        )
    common = sorted(calibration_ids & evaluated_ids)
    if common:
        raise InputError(
            f"calibration and evaluated splits share {len(common)} query id(s), e.g. {common[0]!r}",
            path=calibration_root,
            hint="calibrate on a separate set of queries",
        )
