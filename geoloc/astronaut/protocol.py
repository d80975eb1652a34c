"""Protocol presets for the astronaut pipeline (``pipelines/earthmatch-*.toml``)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.astronaut.camera import PriorSettings
from geoloc.astronaut.coregister import CoregConfig
from geoloc.config import FrozenConfig, setting
from geoloc.export.item import ExportSettings
from geoloc.localization.acceptance import AcceptanceSettings
from geoloc.localization.core import MatchSettings
from geoloc.protocol import PipelineProtocol
from geoloc.protocol import load_protocol as load_schema


@dataclasses.dataclass(frozen=True)
class EvalConfig(FrozenConfig):
    """``[evaluation]``: EarthMatch's success test scales the footprint by ``success_scale``."""

    success_scale: float = setting(3.0, gt=0)


@dataclasses.dataclass(frozen=True)
class Protocol(PipelineProtocol):
    """An astronaut protocol preset (``pipelines/earthmatch-*.toml``); read by :func:`geoloc.presets.parse_preset`."""

    match: MatchSettings = MatchSettings(min_inliers=1)  # EarthMatch: a candidate with no inliers is dropped
    coregistration: CoregConfig = CoregConfig()
    acceptance: AcceptanceSettings = AcceptanceSettings()
    evaluation: EvalConfig = EvalConfig()
    priors: PriorSettings = PriorSettings()
    export: ExportSettings = ExportSettings()  # what --export writes (not a resume key: see run.json "export")

    default_preset = "earthmatch-aims"

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "aligner": self.aligner,
            "cascade": self.cascade,
            "aligners": self.aligners,
            "match": self.match.to_dict(),
            "coregistration": self.coregistration.to_dict(),
            "acceptance": self.acceptance.to_dict(),
            "evaluation": self.evaluation.to_dict(),
            "priors": self.priors.to_dict(),
        }


def load_protocol(name_or_path: str | os.PathLike) -> Protocol:
    return load_schema(Protocol, name_or_path)
