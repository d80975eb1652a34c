"""Protocol presets for the astronaut pipeline (``pipelines/earthmatch-*.toml``)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.astronaut.coregister import CoregConfig
from geoloc.config import FrozenConfig
from geoloc.errors import ConfigError
from geoloc.presets import load_preset


@dataclasses.dataclass(frozen=True)
class AcceptConfig(FrozenConfig):
    """``[acceptance]``: a candidate is accepted when its final inliers ≥ ``threshold_inliers``
    (unless calibrated), its inlier ratio ≥ ``min_inlier_ratio`` and, for aligners that report one (dense
    aligners), its pair confidence ≥ ``min_pair_confidence``."""

    threshold_inliers: float = 30.0
    min_inlier_ratio: float = 0.0
    min_pair_confidence: float = 0.0


@dataclasses.dataclass(frozen=True)
class EvalConfig(FrozenConfig):
    """``[evaluation]``: EarthMatch's success test scales the footprint by ``success_scale``."""

    success_scale: float = 3.0


@dataclasses.dataclass(frozen=True)
class Protocol:
    name: str
    description: str
    aligner: str
    aligner_configs: dict
    coregistration: CoregConfig
    acceptance: AcceptConfig
    evaluation: EvalConfig

    def aligner_config(self, name: str) -> dict:
        return dict(self.aligner_configs.get(name, {}))

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "aligner": self.aligner,
                "aligners": self.aligner_configs, "coregistration": self.coregistration.to_dict(),
                "acceptance": self.acceptance.to_dict(), "evaluation": self.evaluation.to_dict()}


_KEYS = {"name", "description", "aligner", "aligners", "coregistration", "acceptance", "evaluation"}


def load_protocol(name_or_path: str | os.PathLike) -> Protocol:
    d = load_preset(name_or_path)
    unknown = sorted(set(d) - _KEYS)
    if unknown:
        raise ConfigError(f"unknown protocol key(s): {', '.join(unknown)}", path=str(name_or_path),
                          hint=f"known: {', '.join(sorted(_KEYS))}")
    aligners = d.get("aligners", {})
    if not isinstance(aligners, dict) or not all(isinstance(v, dict) for v in aligners.values()):
        raise ConfigError("[aligners.<name>] tables must hold aligner settings", path=str(name_or_path))
    return Protocol(name=str(d.get("name", name_or_path)), description=str(d.get("description", "")),
                    aligner=str(d.get("aligner", "sift")), aligner_configs=aligners,
                    coregistration=CoregConfig.from_dict(d.get("coregistration")),
                    acceptance=AcceptConfig.from_dict(d.get("acceptance")),
                    evaluation=EvalConfig.from_dict(d.get("evaluation")))
