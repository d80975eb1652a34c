"""What every pipeline preset shares (``pipelines/*.toml``): its name, the aligner or cascade it runs, the
per-aligner settings, ``[match]`` (how a query is matched and verified) and ``[acceptance]`` (when a result
counts); each pipeline's protocol adds its own sections (:mod:`geoloc.config.presets` validates them).

A run takes one resolved protocol: :func:`resolve_protocol` merges a preset and the command line's overrides,
the only place where the two meet.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any, Callable, ClassVar, Mapping, TypeVar

from geoloc.config.acceptance import AcceptanceSettings
from geoloc.config.cascade import parse_aligner_spec, parse_chain
from geoloc.config.frozen import FrozenConfig, check_value
from geoloc.config.match import MatchSettings
from geoloc.config.presets import parse_preset, read_preset
from geoloc.errors import ConfigError

P = TypeVar("P", bound="PipelineProtocol")

#: Keys of earlier presets ("section.key") → their name now; a preset that still uses one is refused.
RENAMED_KEYS = {
    "coregistration.method": "match.method",
    "coregistration.threshold_px": "match.threshold",
    "coregistration.min_inliers": "match.min_inliers",
    "coregistration.max_area_ratio": "match.max_area_ratio",
    "coregistration.rotation_search": "match.rotation_search",
    "coregistration.rotation_step_deg": "match.rotation_step_deg",
    "coregistration.max_iters": "match.max_iters",
    "coregistration.confidence": "match.confidence",
    "coregistration.guided_radius_px": "match.guided_radius",
    "coregistration.photometric": "match.photometric",
    "localize.method": "match.method",
    "localize.threshold": "match.threshold",
    "localize.min_inliers": "match.min_inliers",
    "localize.max_area_ratio": "match.max_area_ratio",
    "localize.rotations": "match.rotation_search",
    "localize.photometric": "match.photometric",
    "localize.min_correspondences": "acceptance.min_matches",
    "localize.min_inlier_ratio": "acceptance.min_inlier_ratio",
    "localize.min_pair_confidence": "acceptance.min_pair_confidence",
    "acceptance.threshold_inliers": "acceptance.min_inliers",
    "acceptance.min_correspondences": "acceptance.min_matches",
}


@dataclasses.dataclass(frozen=True)
class PipelineProtocol:
    name: str = ""
    description: str = ""
    aligner: str = "sift"  # one name, or a cascade: "sift+loretta"
    cascade: str = "first"  # a cascade's mode: first accepted, or best score
    aligners: dict[str, dict] = dataclasses.field(default_factory=dict)
    match: MatchSettings = MatchSettings()
    acceptance: AcceptanceSettings = AcceptanceSettings()

    #: The preset this protocol reads by default.
    default_preset: ClassVar[str] = ""
    #: Aligner name → the Config its ``[aligners.<name>]`` table is checked against (None: a name not registered
    #: here, its table kept as given). A pipeline's protocol sets the aligner registry's,
    #: :func:`geoloc.aligners.registry.config_class`; None checks no table.
    aligner_config_class: ClassVar[Callable[[str], type[FrozenConfig] | None] | None] = None

    def replace(self: P, **changes) -> P:
        return dataclasses.replace(self, **changes)

    def aligner_config(self) -> dict:
        """What a run file records of the aligner's settings (a UAV ``run.json``'s ``aligner_config``, compared on
        resume): one aligner's table, or for a cascade ``{"cascade": mode, "aligners": {name: table, ...}}``."""
        names = parse_aligner_spec(self.aligner)
        if len(parse_chain(self.aligner)) == 1:
            return dict(self.aligners.get(names[0], {}))
        return {"cascade": self.cascade, "aligners": {n: dict(self.aligners.get(n, {})) for n in names}}


def parse_protocol(schema: type[P], values: dict, where: str, name_or_path: str | os.PathLike) -> P:
    """The preset ``values`` read from ``where`` as ``schema``, named after ``name_or_path`` when it has no name;
    a key of an earlier version is refused with its new name, and each ``[aligners.<name>]`` table of a
    registered aligner is checked against that aligner's Config (``schema.aligner_config_class``)."""
    for old, new in RENAMED_KEYS.items():
        section, key = old.split(".")
        if isinstance(values.get(section), dict) and key in values[section]:
            to_section, to_key = new.split(".")
            raise ConfigError(
                f"[{section}] {key} is now [{to_section}] {to_key}",
                path=where,
                hint="rename it in the preset (shipped presets: pipelines/*.toml)",
            )
    protocol = parse_preset(schema, values, where)
    config_class = schema.aligner_config_class
    for name, table in protocol.aligners.items():
        config = config_class(name) if config_class is not None else None
        if config is not None:
            try:
                config.from_dict(table)
            except ConfigError as exc:
                raise ConfigError(f"[aligners.{name}] {exc.message}", path=where, hint=exc.hint) from None
    return protocol if protocol.name else dataclasses.replace(protocol, name=str(name_or_path))


def load_protocol(schema: type[P], name_or_path: str | os.PathLike) -> P:
    """A shipped preset (by name) or a TOML file, read as ``schema``."""
    return parse_protocol(schema, *read_preset(name_or_path), name_or_path)


def resolve_protocol(
    schema: type[P], protocol: str | os.PathLike | P | None = None, overrides: Mapping[str, Any] | None = None
) -> P:
    """The one settings object a run takes: ``protocol`` (a preset name or path, default the schema's
    ``default_preset``, or a protocol already read) with ``overrides`` merged in.

    ``overrides`` keys are the preset's: top-level keys (``aligner``, ``cascade``) or ``section.key``
    (``match.rotation_search``, ``localize.crop_size``, ``export.formats``); a None value keeps the preset's.
    Each value is validated as it would be in the preset.
    """
    if not isinstance(protocol, schema):
        protocol = load_protocol(schema, protocol if protocol is not None else schema.default_preset)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {}
    for path, value in (overrides or {}).items():
        if value is None:
            continue
        section, _, key = path.rpartition(".")
        name = section or key
        if name not in fields:
            raise ConfigError(f"unknown setting {path!r}", hint=f"known: {', '.join(sorted(fields))}")
        if section:
            sections.setdefault(section, {})[key] = value
        else:
            top[key] = value
    for section, values in sections.items():
        current = getattr(protocol, section)
        if not isinstance(current, FrozenConfig):
            raise ConfigError(f"{section!r} is not a [section] of the preset")
        try:
            top[section] = current.replace(**values)
        except ConfigError as exc:
            raise ConfigError(f"[{section}] {exc.message}", hint=exc.hint) from None
    for key, value in list(top.items()):
        if not isinstance(getattr(protocol, key), FrozenConfig):
            top[key] = check_value(key, type(getattr(protocol, key)), value)
    return dataclasses.replace(protocol, **top)
