"""Acceptance: does a fitted, geometrically sane homography localize the query?

Two rules, both judging an evidence dict (:mod:`geoloc.localization.evidence`) and returning
``(accepted, reason, score)``:

- :class:`FixedRule`, the fallback: sparse aligners need ``min_inliers`` inliers; dense aligners (the ones that
  report a pair confidence: their sampled correspondences agree with one homography even when the pair is
  wrong) need ``min_pair_confidence`` and ``min_structure`` (the warped query's edges on the reference's)
  instead; both need ``min_matches`` and ``min_inlier_ratio``. The score is the margin over the deciding
  threshold (≥ 1 when accepted).
- :class:`CalibratedRule`: a logistic classifier over all the evidence, fitted on a labelled calibration split
  (never the evaluated one) by :func:`fit_rule`; the score is its probability. Its operating point is the
  lowest probability ≥ ``min_probability`` that accepts no wrong candidate of the calibration split, and the
  true/false acceptances there are kept in ``operating_point``.

An :class:`AcceptancePolicy` holds one rule per aligner (the fixed rule for those without calibration);
:meth:`AcceptancePolicy.from_settings` makes it from a preset's ``[acceptance]``
(:class:`geoloc.config.acceptance.AcceptanceSettings`: the fixed rule's thresholds and the calibrated rules to add).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from pathlib import Path

import numpy as np

from geoloc.config.acceptance import AcceptanceSettings, AcceptanceThresholds
from geoloc.errors import InputError


def _log_stability(ev: dict) -> float | None:
    stab = ev.get("stability")
    return None if stab is None else math.log(max(stab, 1e-4))


def _abs(key: str):
    def f(ev: dict) -> float | None:
        v = ev.get(key)
        return None if v is None else abs(v)

    return f


#: Evidence the calibrated classifier can use (name → the transform that makes it roughly linear in the
#: log-odds; None where not measured): the fit's support, how it settled over the iterations, how plausible the
#: footprint is for the camera (area against the lens, centre against a recorded tilt), and how many placements
#: on other candidate tiles land inside it.
CLASSIFIER_INPUTS = {
    "log_inliers": lambda ev: math.log1p(ev.get("inliers") or 0.0),
    "inlier_ratio": lambda ev: ev.get("inlier_ratio"),
    "spread": lambda ev: ev.get("spread"),
    "pair_confidence": lambda ev: ev.get("pair_confidence"),
    "log_stability": _log_stability,
    "abs_area_log_ratio": _abs("area_log_ratio"),
    "abs_anisotropy_excess": _abs("anisotropy_excess"),
    "structure": lambda ev: ev.get("structure"),
    "inlier_growth": lambda ev: ev.get("inlier_growth"),
    "area_excess": lambda ev: ev.get("area_excess"),
    "look_tilt_gap_deg": lambda ev: ev.get("look_tilt_gap_deg"),
    "log_agreement": lambda ev: None if ev.get("agreement") is None else math.log1p(ev["agreement"]),
}
#: The inputs of a rule fitted without naming its own (and of every rule written before the others existed).
CLASSIFIER_FEATURES = tuple(list(CLASSIFIER_INPUTS)[:8])


@dataclasses.dataclass(frozen=True)
class FixedRule(AcceptanceThresholds):
    @classmethod
    def from_settings(cls, settings: AcceptanceThresholds, **changes) -> "FixedRule":
        """The fixed rule of a preset's ``[acceptance]``, with ``changes`` (e.g. ``min_inliers=math.inf``: nothing
        accepted)."""
        values = {f.name: getattr(settings, f.name) for f in dataclasses.fields(AcceptanceThresholds)}
        return cls(**{**values, **changes})

    def judge(self, ev: dict) -> tuple[bool, str, float]:
        conf = ev.get("pair_confidence")
        if ev["matches"] < self.min_matches:
            score = ev["matches"] / self.min_matches
            return False, f"{ev['matches']:.0f} correspondences < {self.min_matches:g}", score
        if ev["inlier_ratio"] < self.min_inlier_ratio:
            return (
                False,
                f"inlier ratio {ev['inlier_ratio']:.3f} < {self.min_inlier_ratio:g}",
                ev["inlier_ratio"] / self.min_inlier_ratio,
            )
        if conf is not None:
            score = conf / self.min_pair_confidence if self.min_pair_confidence > 0 else 1.0 + conf
            if conf < self.min_pair_confidence:
                return False, f"pair confidence {conf:.3f} < {self.min_pair_confidence:g}", score
            structure = ev.get("structure")
            if self.min_structure > 0 and (structure is None or structure < self.min_structure):
                told = "not measured" if structure is None else f"{structure:.3f}"
                return (
                    False,
                    f"structure agreement {told} < {self.min_structure:g}",
                    (structure or 0.0) / self.min_structure,
                )
            return True, "", score
        score = ev["inliers"] / self.min_inliers if self.min_inliers > 0 else 1.0 + ev["inliers"]
        if ev["inliers"] < self.min_inliers:
            return False, f"{ev['inliers']:.0f} inliers < threshold {self.min_inliers:g}", score
        return True, "", score


def classifier_inputs(ev: dict, features=CLASSIFIER_FEATURES) -> list[float | None]:
    """The evidence dict → the classifier's raw inputs ``features`` (names of :data:`CLASSIFIER_INPUTS`; None
    where not measured)."""
    unknown = [f for f in features if f not in CLASSIFIER_INPUTS]
    if unknown:
        raise InputError(f"unknown classifier input {unknown[0]!r}", hint=f"one of {', '.join(CLASSIFIER_INPUTS)}")
    return [CLASSIFIER_INPUTS[f](ev) for f in features]


@dataclasses.dataclass(frozen=True)
class CalibratedRule:
    """σ(w · (x − mean) / std + b) ≥ ``threshold`` accepts; features that did not vary on the calibration split
    (std 0) or were never measured get weight 0."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    weights: tuple[float, ...]
    bias: float
    threshold: float
    operating_point: dict
    features: tuple[str, ...] = CLASSIFIER_FEATURES

    def probability(self, ev: dict) -> float:
        x = classifier_inputs(ev, self.features)
        z = sum(
            w * ((v - m) / s)
            for v, m, s, w in zip(x, self.mean, self.std, self.weights)
            if v is not None and s > 0 and w != 0
        )
        return float(1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z + self.bias)))))

    def judge(self, ev: dict) -> tuple[bool, str, float]:
        p = self.probability(ev)
        if p < self.threshold:
            return False, f"calibrated probability {p:.3f} < {self.threshold:.3f}", p
        return True, "", p

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["kind"] = "calibrated"
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "CalibratedRule":
        return cls(
            tuple(d["mean"]),
            tuple(d["std"]),
            tuple(d["weights"]),
            float(d["bias"]),
            float(d["threshold"]),
            dict(d["operating_point"]),
            tuple(d.get("features", CLASSIFIER_FEATURES)),
        )


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1.0, iterations: int = 100) -> tuple[np.ndarray, float]:
    """Logistic regression p(y=1|x) = σ(w·x + b) by Newton's method with an L2 penalty on ``w`` (scikit-learn's
    default C = 1), so that separable data still give a finite fit. ``X`` (N, D), ``y`` (N,) in {0, 1}."""
    X = np.asarray(X, float).reshape(len(y), -1)
    y = np.asarray(y, float)
    d = X.shape[1]
    A = np.hstack([X, np.ones((len(X), 1))])
    theta = np.zeros(d + 1)
    reg = np.diag([l2] * d + [1e-9])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ theta, -50, 50)))
        g = A.T @ (p - y) + reg @ theta
        Hm = (A * (p * (1 - p))[:, None]).T @ A + reg
        step = np.linalg.solve(Hm, g)
        theta -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return theta[:d], float(theta[d])


def fit_rule(
    evidence: list[dict],
    correct: list[bool],
    min_probability: float = 0.5,
    *,
    features=CLASSIFIER_FEATURES,
    threshold: float | None = None,
    base_rate: float | None = None,
) -> CalibratedRule:
    """Fit the calibrated rule on a calibration split's candidates (their evidence and whether each is correct)
    over ``features`` (names of :data:`CLASSIFIER_INPUTS`). Its operating point: ``threshold`` when given (a
    stated precision), else the lowest probability ≥ ``min_probability`` that accepts no wrong candidate.

    ``base_rate``: the fraction of correct candidates where the rule will be used, when the split's own fraction
    is another (negatives added to teach the evidence): the intercept is moved by the difference of their
    log-odds, the prior correction of a case–control sample, so that probabilities speak of the real mix."""
    y = np.asarray(correct, bool)
    if len(evidence) != len(y) or len(y) == 0:
        raise InputError("calibration needs evidence and labels of equal, non-zero length")
    if y.all() or not y.any():
        raise InputError(
            f"calibration needs both correct and wrong candidates (got {int(y.sum())} correct of {len(y)})",
            hint="use a larger calibration split",
        )
    features = tuple(features)
    raw = np.array([[np.nan if v is None else v for v in classifier_inputs(ev, features)] for ev in evidence], float)
    measured = ~np.isnan(raw)
    mean = np.array([raw[measured[:, j], j].mean() if measured[:, j].any() else 0.0 for j in range(raw.shape[1])])
    std = np.array([raw[measured[:, j], j].std() if measured[:, j].any() else 0.0 for j in range(raw.shape[1])])
    use = std > 1e-9
    Z = np.where(measured, (raw - mean) / np.where(use, std, 1.0), 0.0)[:, use]
    w_used, b = fit_logistic(Z, y.astype(float))
    if base_rate is not None:
        if not 0 < base_rate < 1:
            raise InputError(f"base_rate must lie in (0, 1), not {base_rate}")
        split = float(y.mean())
        b += math.log(base_rate / (1 - base_rate)) - math.log(split / (1 - split))
    weights = np.zeros(raw.shape[1])
    weights[use] = w_used
    probe = CalibratedRule(tuple(mean), tuple(np.where(use, std, 0.0)), tuple(weights), b, 0.0, {}, features)
    p = np.array([probe.probability(ev) for ev in evidence])
    if threshold is None:
        threshold = max(min_probability, math.nextafter(float(p[~y].max()), 1.0))
    acc = p >= threshold
    op = {
        "threshold": threshold,
        "true_accepted": int((acc & y).sum()),
        "true_rejected": int((~acc & y).sum()),
        "false_accepted": int((acc & ~y).sum()),
        "false_rejected": int((~acc & ~y).sum()),
        "n_true": int(y.sum()),
        "n_false": int((~y).sum()),
    }
    return dataclasses.replace(probe, threshold=threshold, operating_point=op)


#: The source of a policy that is its fixed rule alone.
FIXED = "fixed"


@dataclasses.dataclass
class AcceptancePolicy:
    """One acceptance rule per aligner name; ``default`` for every aligner without its own; ``source`` says where
    the rules come from (:data:`FIXED`: the fixed rule alone)."""

    default: FixedRule
    rules: dict = dataclasses.field(default_factory=dict)
    source: str = FIXED

    def rule(self, aligner: str):
        return self.rules.get(aligner, self.default)

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "default": {"kind": "fixed", **self.default.to_dict()},
            "aligners": {k: v.to_dict() for k, v in self.rules.items()},
        }

    @classmethod
    def from_settings(cls, settings: AcceptanceSettings, **changes) -> "AcceptancePolicy":
        """The policy of a preset's ``[acceptance]``: its fixed rule (with ``changes``) and the calibrated
        ``rules``, when given."""
        fixed = cls(FixedRule.from_settings(settings, **changes))
        return fixed.with_rules(load_policy(settings.rules)) if settings.rules else fixed

    def with_rules(self, other: "AcceptancePolicy") -> "AcceptancePolicy":
        """This policy's default with ``other``'s per-aligner rules added (``other`` wins for an aligner in both)."""
        return AcceptancePolicy(self.default, {**self.rules, **other.rules}, other.source)


#: Where the shipped acceptance rules live: a ``rules`` value that is a bare file name found here names one.
SHIPPED_RULES = Path(__file__).resolve().parent.parent / "data"


def never_accept() -> AcceptancePolicy:
    """The policy of a calibration run: every candidate is judged and none is accepted (no rule of any kind,
    dense or sparse, meets an infinite number of correspondences), so every aligner of a cascade runs."""
    return AcceptancePolicy(FixedRule(min_inliers=math.inf, min_matches=math.inf), source="calibration")


@functools.lru_cache(maxsize=16)
def load_policy(path: str | os.PathLike) -> AcceptancePolicy:
    """A policy written by :meth:`AcceptancePolicy.to_dict` (a ``calibration.json``): a path, or the bare name of
    one shipped with the package (:data:`SHIPPED_RULES`)."""
    p = Path(path)
    if not p.exists() and p.name == str(path) and (SHIPPED_RULES / p.name).is_file():
        p = SHIPPED_RULES / p.name
    try:
        d = json.loads(p.read_text())
        rules = {k: CalibratedRule.from_dict(v) for k, v in d.get("aligners", {}).items()}
        default = FixedRule.from_dict({k: v for k, v in d["default"].items() if k != "kind"})
    except FileNotFoundError:
        raise InputError(
            "acceptance rules not found",
            path=path,
            hint="give a calibration.json written by --calibrate-on or bench/calibrate_acceptance.py",
        ) from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"unreadable acceptance rules ({type(exc).__name__}: {exc})", path=p) from None
    return AcceptancePolicy(default, rules, d.get("source", str(path)))
