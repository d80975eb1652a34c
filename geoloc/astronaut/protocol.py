"""Protocol presets for the astronaut pipeline (``pipelines/earthmatch-*.toml``)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.aligners.registry import config_class
from geoloc.astronaut.camera import PriorSettings
from geoloc.astronaut.coregister import CoregConfig
from geoloc.config.acceptance import AcceptanceSettings
from geoloc.config.frozen import FrozenConfig, setting
from geoloc.config.match import MatchSettings
from geoloc.config.protocol import PipelineProtocol
from geoloc.config.protocol import load_protocol as load_schema
from geoloc.export.item import ExportSettings


@dataclasses.dataclass(frozen=True)
class EvalConfig(FrozenConfig):
    """``[evaluation]``: EarthMatch's success test scales the footprint by ``success_scale``."""

    success_scale: float = setting(3.0, gt=0)


@dataclasses.dataclass(frozen=True)
class Protocol(PipelineProtocol):
    """An astronaut protocol preset (``pipelines/earthmatch-*.toml``); read by
    :func:`geoloc.config.presets.parse_preset`."""

    match: MatchSettings = MatchSettings(min_inliers=1)  # EarthMatch: a candidate with no inliers is dropped
    coregistration: CoregConfig = CoregConfig()
    acceptance: AcceptanceSettings = AcceptanceSettings()
    evaluation: EvalConfig = EvalConfig()
    priors: PriorSettings = PriorSettings()
    export: ExportSettings = ExportSettings()  # what --export writes (not a resume key: see run.json "export")

    default_preset = "earthmatch-aims"
    aligner_config_class = staticmethod(config_class)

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
