"""The UAV protocol preset (``pipelines/uavloc-m3.toml``), in the vocabulary every protocol shares
(:mod:`geoloc.config.protocol`): ``aligner``, ``[aligners.<name>]``, ``[match]`` (homography), ``[acceptance]`` (when a
frame is a valid alignment), and its own ``[localize]`` (the crop around the GPS position),
``[sequence]`` (each flight smoothed into a trajectory) and ``[evaluation]`` (accuracy thresholds)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.aligners.registry import config_class
from geoloc.config.acceptance import AcceptanceSettings
from geoloc.config.frozen import FrozenConfig, setting
from geoloc.config.protocol import PipelineProtocol, load_protocol
from geoloc.export.item import ExportSettings
from geoloc.uav.localize import LocalizeConfig
from geoloc.uav.metrics import DEFAULT_THRESHOLDS_M
from geoloc.uav.sequence import SequenceConfig


@dataclasses.dataclass(frozen=True)
class UavEvaluation(FrozenConfig):
    """``[evaluation]``: centre accuracy is reported within each of ``thresholds_m`` metres."""

    thresholds_m: tuple[float, ...] = setting(DEFAULT_THRESHOLDS_M, gt=0)


@dataclasses.dataclass(frozen=True)
class UavProtocol(PipelineProtocol):
    #: UAVLoc-M3: a valid alignment has ≥ 1000 correspondences and an inlier ratio ≥ 0.8.
    acceptance: AcceptanceSettings = AcceptanceSettings(min_inliers=10.0, min_matches=1000.0, min_inlier_ratio=0.8)
    localize: LocalizeConfig = LocalizeConfig()
    evaluation: UavEvaluation = UavEvaluation()
    export: ExportSettings = ExportSettings()
    sequence: SequenceConfig = SequenceConfig()

    default_preset = "uavloc-m3"
    aligner_config_class = staticmethod(config_class)


def load_uav_protocol(name_or_path: str | os.PathLike) -> UavProtocol:
    return load_protocol(UavProtocol, name_or_path)
