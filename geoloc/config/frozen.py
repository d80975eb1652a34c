"""Frozen configuration dataclasses, validated from their annotations: unknown keys, wrong types, values out of range.

Every setting is typed by its annotation (``int``, ``float``, ``str``, ``bool``, ``X | None``, ``tuple[float, ...]``,
unions of those); :meth:`FrozenConfig.from_dict` refuses a value of another type naming the key and the type it
expects (an ``int`` is a number, a ``bool`` is neither; a ``float`` must be finite). A field's allowed range is
declared next to it with :func:`setting`::

    threshold: float = setting(3.0, gt=0)          # pixels
    min_inlier_ratio: float = setting(0.8, ge=0, le=1)
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import types
import typing
from typing import Any, Mapping, TypeVar

from geoloc.errors import ConfigError

C = TypeVar("C", bound="FrozenConfig")


@dataclasses.dataclass(frozen=True)
class Range:
    """Bounds of a number (or of each number of a tuple): ``ge`` ≤, ``gt`` <, ``le`` ≥, ``lt`` > (None: open);
    ``finite=False`` admits ±inf."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    finite: bool = True

    def problem(self, v: float) -> str | None:
        for bound, ok, word in (
            (self.ge, lambda b: v >= b, "≥"),
            (self.gt, lambda b: v > b, ">"),
            (self.le, lambda b: v <= b, "≤"),
            (self.lt, lambda b: v < b, "<"),
        ):
            if bound is not None and not ok(bound):
                return f"must be {word} {bound:g}, got {v!r}"
        return None


def setting(default: Any, **bounds) -> Any:
    """A dataclass field with ``default`` whose values must lie in :class:`Range` (``ge``, ``gt``, ``le``, ``lt``,
    ``finite``)."""
    return dataclasses.field(default=default, metadata={"range": Range(**bounds)})


def _describe(kind) -> str:
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if kind is type(None):
        return "none"
    if origin is tuple or kind is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_PLURAL.get(args[0], _describe(args[0]))}"
        return f"a list of {len(args)} ({', '.join(_describe(a) for a in args)})" if args else "a list"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(kind, str(kind))


_PLURAL = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


class _Mismatch(Exception):
    """A value that does not fit an annotation (the caller names the key)."""


def _coerce(kind, value, rng: Range | None):
    """``value`` as annotation ``kind`` (int → float, list → tuple), or :class:`_Mismatch`."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            try:
                return _coerce(a, value, rng)
            except _Mismatch:
                continue
        raise _Mismatch
    if kind is type(None):
        if value is None:
            return None
        raise _Mismatch
    if origin is tuple or kind is tuple:
        if not isinstance(value, (list, tuple)):
            raise _Mismatch
        if not args:
            return tuple(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, rng) for v in value)
        if len(args) != len(value):
            raise _Mismatch
        return tuple(_coerce(a, v, rng) for a, v in zip(args, value))
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch
    if kind is int or kind is float:
        ok = isinstance(value, numbers.Integral) if kind is int else isinstance(value, numbers.Real)
        if not ok or isinstance(value, bool):
            raise _Mismatch
        value = kind(value)
        rng = rng or Range()
        if kind is float and rng.finite and not math.isfinite(value):
            raise _Mismatch
        if (why := rng.problem(value)) is not None:
            raise ValueError(why)
        return value
    if kind is str:
        if isinstance(value, str):
            return value
        raise _Mismatch
    return value  # other annotations (dict, Any, classes): taken as given


def check_value(name: str, kind, value, rng: Range | None = None):
    """``value`` of setting ``name`` checked against its annotation ``kind`` and range (coerced: int → float,
    list → tuple); :class:`ConfigError` naming the key otherwise."""
    try:
        return _coerce(kind, value, rng)
    except _Mismatch:
        finite = " (finite)" if isinstance(value, float) and not math.isfinite(value) else ""
        raise ConfigError(f"{name} must be {_describe(kind)}{finite}, got {value!r} ({type(value).__name__})") from None
    except ValueError as exc:
        raise ConfigError(f"{name} {exc}") from None


@functools.lru_cache(maxsize=None)
def _fields(cls) -> dict[str, tuple[Any, Range | None]]:
    hints = typing.get_type_hints(cls)
    return {f.name: (hints[f.name], f.metadata.get("range")) for f in dataclasses.fields(cls)}


@dataclasses.dataclass(frozen=True)
class FrozenConfig:
    """Base for every stage configuration.

    Build one with ``Cls.from_dict({...})`` (unknown keys, ill-typed and out-of-range values raise
    :class:`ConfigError` naming the key) and derive variants with ``cfg.replace(key=value)``; a module-level
    default is never mutated.
    """

    @classmethod
    def from_dict(cls: type[C], values: Mapping[str, Any] | None = None) -> C:
        values = dict(values or {})
        fields = _fields(cls)
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ConfigError(
                f"unknown {cls.__name__} key(s): {', '.join(unknown)}",
                hint=f"known keys: {', '.join(sorted(fields))}",
            )
        coerced = {k: check_value(k, fields[k][0], v, fields[k][1]) for k, v in values.items()}
        try:
            return cls(**coerced)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"invalid {cls.__name__}: {exc}") from exc

    def replace(self: C, **changes: Any) -> C:
        return type(self).from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
