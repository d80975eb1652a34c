"""What every pipeline preset shares (``pipelines/*.toml``): its name, the aligner or cascade it runs and the
per-aligner settings; each pipeline's protocol adds its own sections (:mod:`geoloc.presets` validates them)."""

from __future__ import annotations

import dataclasses
import os
from typing import TypeVar

from geoloc.aligners.registry import get_aligner_class, list_aligners
from geoloc.errors import ConfigError
from geoloc.localization.cascade import cascade_config
from geoloc.presets import parse_preset

P = TypeVar("P", bound="PipelineProtocol")


@dataclasses.dataclass(frozen=True)
class PipelineProtocol:
    name: str = ""
    description: str = ""
    aligner: str = "sift"  # one name, or a cascade: "sift+loretta"
    cascade: str = "first"  # a cascade's mode: first accepted, or best score
    aligners: dict[str, dict] = dataclasses.field(default_factory=dict)

    def replace(self: P, **changes) -> P:
        return dataclasses.replace(self, **changes)

    def aligner_config(self, name: str, cascade: str | None = None) -> dict:
        """Settings of aligner ``name``; for a cascade (``a+b``) the cascade's, in mode ``cascade`` (default: the
        preset's) — see :func:`geoloc.localization.cascade.cascade_config`."""
        return cascade_config(name, self.aligners, cascade or self.cascade)


def parse_protocol(schema: type[P], values: dict, where: str, name_or_path: str | os.PathLike) -> P:
    """The preset ``values`` read from ``where`` as ``schema``, named after ``name_or_path`` when it has no name;
    each ``[aligners.<name>]`` table of a registered aligner is checked against that aligner's Config."""
    protocol = parse_preset(schema, values, where)
    for name, table in protocol.aligners.items():
        if name in list_aligners():
            try:
                get_aligner_class(name).Config.from_dict(table)
            except ConfigError as exc:
                raise ConfigError(f"[aligners.{name}] {exc.message}", path=where, hint=exc.hint) from None
    return protocol if protocol.name else dataclasses.replace(protocol, name=str(name_or_path))
