"""Protocol presets for the astronaut pipeline (``pipelines/earthmatch-*.toml``)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.astronaut.camera import PriorSettings
from geoloc.astronaut.coregister import CoregConfig
from geoloc.config import FrozenConfig, setting
from geoloc.export.item import ExportSettings
from geoloc.presets import read_preset
from geoloc.protocol import PipelineProtocol, parse_protocol


@dataclasses.dataclass(frozen=True)
class AcceptConfig(FrozenConfig):
    """``[acceptance]``: a candidate is accepted when its final inliers ≥ ``threshold_inliers``
    (unless calibrated), its inlier ratio ≥ ``min_inlier_ratio`` and, for aligners that report one (dense
    aligners), its pair confidence ≥ ``min_pair_confidence``. ``rules`` adds calibrated rules for the aligners
    it names (the fixed rule stays the fallback of the others)."""

    threshold_inliers: float = setting(30.0, ge=0)
    min_inlier_ratio: float = setting(0.0, ge=0, le=1)
    min_pair_confidence: float = setting(0.0, ge=0, le=1)
    rules: str = ""  # calibrated per-aligner rules: a calibration.json (--calibrate-on, bench/calibrate_acceptance.py)


@dataclasses.dataclass(frozen=True)
class EvalConfig(FrozenConfig):
    """``[evaluation]``: EarthMatch's success test scales the footprint by ``success_scale``."""

    success_scale: float = setting(3.0, gt=0)


@dataclasses.dataclass(frozen=True)
class Protocol(PipelineProtocol):
    """An astronaut protocol preset (``pipelines/earthmatch-*.toml``); read by :func:`geoloc.presets.parse_preset`."""

    coregistration: CoregConfig = CoregConfig()
    acceptance: AcceptConfig = AcceptConfig()
    evaluation: EvalConfig = EvalConfig()
    priors: PriorSettings = PriorSettings()
    export: ExportSettings = ExportSettings()  # what --export writes (not a resume key: see run.json "export")

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "aligner": self.aligner, "cascade": self.cascade,
                "aligners": self.aligners, "coregistration": self.coregistration.to_dict(),
                "acceptance": self.acceptance.to_dict(), "evaluation": self.evaluation.to_dict(),
                "priors": self.priors.to_dict()}


def load_protocol(name_or_path: str | os.PathLike) -> Protocol:
    return parse_protocol(Protocol, *read_preset(name_or_path), name_or_path)
