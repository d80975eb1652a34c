"""``[acceptance]`` of every protocol: the thresholds of the fixed acceptance rule and the calibrated rules to add
(how they judge a result: :mod:`geoloc.localization.acceptance`)."""

from __future__ import annotations

import dataclasses

from geoloc.config.frozen import FrozenConfig, setting


@dataclasses.dataclass(frozen=True)
class AcceptanceThresholds(FrozenConfig):
    """The fixed rule's thresholds (:class:`geoloc.localization.acceptance.FixedRule` judges with them)."""

    min_inliers: float = setting(30.0, ge=0)
    min_matches: float = setting(0.0, ge=0)
    min_inlier_ratio: float = setting(0.0, ge=0, le=1)
    min_pair_confidence: float = setting(0.0, ge=0, le=1)
    min_structure: float = setting(0.0, ge=0, le=1)  # dense aligners (0: not required)


@dataclasses.dataclass(frozen=True)
class AcceptanceSettings(AcceptanceThresholds):
    """``[acceptance]`` of every protocol: the fixed rule (its thresholds are this section's keys) and ``rules``,
    a calibration.json (``--calibrate-on``, bench/calibrate_acceptance.py) whose calibrated rules replace the
    fixed one for the aligners it names (:meth:`geoloc.localization.acceptance.AcceptancePolicy.from_settings`)."""

    rules: str = ""
