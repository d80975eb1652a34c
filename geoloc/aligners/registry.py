"""Aligners by name: built-ins (imported lazily) and third-party ones from the ``geoloc.aligners`` entry point."""

from __future__ import annotations

import importlib
import importlib.metadata

from geoloc.aligners.base import Aligner, Availability
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import UnknownNameError

# name -> "module:Class"; modules are imported only when the aligner is asked for.
_BUILTIN: dict[str, str] = {
    "sift": "geoloc.aligners.classical:SiftAligner",
    "sift-nn": "geoloc.aligners.classical:SiftNNAligner",
    "orb": "geoloc.aligners.classical:OrbAligner",
    "akaze": "geoloc.aligners.classical:AkazeAligner",
    "aliked-lg": "geoloc.aligners.learned:AlikedLightGlueAligner",
    "disk-lg": "geoloc.aligners.learned:DiskLightGlueAligner",
    "xfeat": "geoloc.aligners.learned:XFeatAligner",
    "xfeat-lg": "geoloc.aligners.learned:XFeatLighterGlueAligner",
    "loretta": "geoloc.aligners.loretta:LorettaAligner",
}
_REGISTERED: dict[str, type[Aligner]] = {}


def register(name: str):
    """Class decorator registering an :class:`Aligner` subclass under ``name``."""

    def deco(cls: type[Aligner]) -> type[Aligner]:
        cls.name = name
        _REGISTERED[name] = cls
        return cls

    return deco


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group="geoloc.aligners")}


def list_aligners() -> list[str]:
    """Every known aligner name, built-in and third-party, sorted."""
    return sorted(set(_BUILTIN) | set(_REGISTERED) | set(_entry_points()))


def get_aligner_class(name: str) -> type[Aligner]:
    if name in _REGISTERED:
        return _REGISTERED[name]
    if name in _BUILTIN:
        module, cls = _BUILTIN[name].split(":")
        return getattr(importlib.import_module(module), cls)
    eps = _entry_points()
    if name in eps:
        cls = eps[name].load()
        _REGISTERED.setdefault(name, cls)
        return cls
    raise UnknownNameError(f"unknown aligner {name!r}", hint=f"known aligners: {', '.join(list_aligners())}")


def config_class(name: str) -> type[FrozenConfig] | None:
    """The Config of aligner ``name``; None when no aligner of that name is registered (a plugin not installed
    here): what a preset's ``[aligners.<name>]`` table is checked against."""
    return get_aligner_class(name).Config if name in list_aligners() else None


def available(name: str, config=None) -> Availability:
    """Whether aligner ``name`` can run here, with the reason when not."""
    try:
        cls = get_aligner_class(name)
    except ImportError as exc:
        return Availability(False, f"cannot import: {exc}")
    cfg = cls.Config.from_dict(config) if isinstance(config, dict) or config is None else config
    return cls.availability(cfg)


def resolve_device(device: str | None) -> str:
    """``"auto"``/None → ``"cuda"`` when torch sees a GPU, else ``"cpu"``; anything else is returned as is."""
    if device not in (None, "auto"):
        return device
    try:
        import torch
    except ImportError:
        return "cpu"
    return "cuda" if torch.cuda.is_available() else "cpu"
