"""The UAV protocol preset (``pipelines/uavloc-m3.toml``), in the vocabulary every protocol shares
(:mod:`geoloc.presets`): ``aligner``, ``[aligners.<name>]``, ``[localize]`` (crop and homography),
``[acceptance]`` (when a frame is a valid alignment), ``[evaluation]`` (accuracy thresholds)."""

from __future__ import annotations

import dataclasses
import os

from geoloc.config import FrozenConfig, setting
from geoloc.errors import ConfigError
from geoloc.export.item import ExportSettings
from geoloc.presets import read_preset
from geoloc.protocol import PipelineProtocol, parse_protocol
from geoloc.uav.localize import LocalizeConfig
from geoloc.uav.metrics import DEFAULT_THRESHOLDS_M


@dataclasses.dataclass(frozen=True)
class UavAcceptance(FrozenConfig):
    """``[acceptance]``: a localized frame is a valid alignment with ≥ ``min_correspondences`` correspondences,
    inlier ratio ≥ ``min_inlier_ratio`` and, for aligners that report one, pair confidence ≥
    ``min_pair_confidence`` (UAVLoc-M3: 1000 and 0.8)."""

    min_correspondences: int = setting(1000, ge=0)
    min_inlier_ratio: float = setting(0.8, ge=0, le=1)
    min_pair_confidence: float = setting(0.0, ge=0, le=1)


@dataclasses.dataclass(frozen=True)
class UavEvaluation(FrozenConfig):
    """``[evaluation]``: centre accuracy is reported within each of ``thresholds_m`` metres."""

    thresholds_m: tuple[float, ...] = setting(DEFAULT_THRESHOLDS_M, gt=0)


@dataclasses.dataclass(frozen=True)
class UavProtocol(PipelineProtocol):
    localize: LocalizeConfig = LocalizeConfig()
    acceptance: UavAcceptance = UavAcceptance()
    evaluation: UavEvaluation = UavEvaluation()
    export: ExportSettings = ExportSettings()

    def localize_config(self) -> LocalizeConfig:
        """``[localize]`` with the ``[acceptance]`` thresholds: what :func:`geoloc.uav.localize.localize_frame` takes."""
        return self.localize.replace(**self.acceptance.to_dict())


def load_uav_protocol(name_or_path: str | os.PathLike) -> UavProtocol:
    values, where = read_preset(name_or_path)
    section = values.get("localize")
    moved = sorted(set(section) & {f.name for f in dataclasses.fields(UavAcceptance)}) if isinstance(section, dict) \
        else []
    if moved:
        raise ConfigError(f"[localize] {', '.join(moved)}: acceptance thresholds belong in [acceptance]", path=where)
    return parse_protocol(UavProtocol, values, where, name_or_path)
