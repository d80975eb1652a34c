"""Protocol presets: one TOML file per protocol in ``pipelines/``, selectable by name or path, read strictly.

One schema for every protocol: a pipeline declares its preset as a frozen dataclass whose fields are the
preset's keys. A field typed with a :class:`~geoloc.config.frozen.FrozenConfig` is a ``[section]`` validated against
that class's fields; a ``dict`` field is a table of tables (``[aligners.<name>]``); any other field is a
top-level value; a section's missing keys keep the schema's default for that section. An unknown key anywhere
is an error naming the key and the file, so a typo never passes
silently. A new setting is a new field (of the preset or of a section's config).

The vocabulary shared by every protocol: ``name``, ``description``, ``aligner`` (the default aligner),
``[aligners.<name>]`` (that aligner's config), ``[match]`` (how a query is matched and verified),
``[acceptance]`` (when a result counts), ``[evaluation]`` (how results are scored).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import os
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from geoloc.config.frozen import FrozenConfig, check_value
from geoloc.errors import ConfigError, UnknownNameError

P = TypeVar("P")


def _preset_dir():
    return importlib.resources.files("geoloc") / "pipelines"


def list_presets() -> list[str]:
    """Names of the shipped presets (file stems)."""
    return sorted(p.name[:-5] for p in _preset_dir().iterdir() if p.name.endswith(".toml"))


def read_preset(name_or_path: str | os.PathLike) -> tuple[dict, str]:
    """(TOML as a dict, the file it came from) of a shipped name (``earthmatch-aims``) or a user TOML path;
    not validated (:func:`parse_preset` does that). A preset without any setting is refused."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or len(path.parts) > 1:
        if not path.is_file():
            raise ConfigError(
                "preset file not found" if not path.exists() else "preset is not a file",
                path=path,
                hint=f"give a .toml file, or a shipped protocol: {', '.join(list_presets())}",
            )
        data, where = path.read_bytes(), str(path)
    else:
        res = _preset_dir() / f"{name_or_path}.toml"
        if not res.is_file():
            raise UnknownNameError(
                f"unknown protocol {str(name_or_path)!r}",
                hint=f"shipped protocols: {', '.join(list_presets())}, or give a .toml path",
            )
        data, where = res.read_bytes(), f"pipelines/{name_or_path}.toml"
    try:
        values = tomllib.loads(data.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML: {exc}", path=where) from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text: {exc}", path=where) from exc
    if not values:
        raise ConfigError(
            "empty preset: it sets nothing",
            path=where,
            hint="start from a shipped protocol (pipelines/*.toml) and change what differs",
        )
    return values, where


def load_preset(name_or_path: str | os.PathLike) -> dict:
    """A preset's TOML as a dict (not validated)."""
    return read_preset(name_or_path)[0]


def parse_preset(schema: type[P], values: dict, where: str) -> P:
    """``schema`` (a frozen dataclass) from a preset dict; ``where`` (the file) is named in every error."""
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(unknown)}", path=where, hint=f"known keys: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        kind = hints[name]
        if isinstance(kind, type) and issubclass(kind, FrozenConfig):
            if not isinstance(value, dict):
                raise ConfigError(f"{name} must be a [{name}] table", path=where)
            kwargs[name] = _section(kind, name, {**fields[name].default.to_dict(), **value}, where)
        elif typing.get_origin(kind) is dict or kind is dict:
            if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
                raise ConfigError(f"[{name}.<name>] tables must hold settings", path=where)
            kwargs[name] = {k: dict(v) for k, v in value.items()}
        else:
            kwargs[name] = _scalar(kind, name, value, where)
    try:
        return schema(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid preset: {exc}", path=where) from exc


def _section(kind: type[FrozenConfig], name: str, value: dict, where: str) -> FrozenConfig:
    try:
        return kind.from_dict(value)
    except ConfigError as exc:
        raise ConfigError(f"[{name}] {exc.message}", path=where, hint=exc.hint) from None


def _scalar(kind, name: str, value, where: str):
    try:
        return check_value(name, kind, value)
    except ConfigError as exc:
        raise ConfigError(exc.message, path=where) from None


C = TypeVar("C", bound=FrozenConfig)


def named_preset(schema: type[C], table: dict[str, dict], name: str, what: str, **overrides) -> C:
    """``schema`` from the preset ``name`` of a Python table of presets (the model's, the trainer's), read as
    strictly as a TOML preset: an unknown name lists the known ones, and an unknown key or a bad value of the
    preset or of ``overrides`` is an error naming the key and the preset (``what``: the kind of preset)."""
    if name not in table:
        raise UnknownNameError(f"unknown {what} preset {name!r}", hint=f"known presets: {', '.join(table)}")
    try:
        return schema.from_dict({**table[name], **overrides})
    except ConfigError as exc:
        raise ConfigError(exc.message, path=f"{what} preset {name}", hint=exc.hint) from None
