"""Aligner cascades: ``sift+loretta`` tries the aligners in order; ``loretta>sift`` localizes, then registers:
the aligner after ``>`` starts from the placements of the one before it and matches only where they predict
(guided matching, :mod:`geoloc.localization.guided`), so what decides is what the second, independent aligner
confirms.

Mode ``first`` stops at the first aligner whose own acceptance rule accepts (so the cheap one goes first and
the others run only when it fails); mode ``best`` runs them all and keeps the result with the highest score
(calibrated probability, or the fixed rule's margin). An aligner that is unavailable here, or that fails on
an input, is one logged reason in the attempts, and the cascade goes on to the next.
"""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Callable, Iterable

from geoloc.aligners.base import Aligner
from geoloc.aligners.registry import create_aligner, get_aligner_class, resolve_device
from geoloc.config.cascade import chain_name, parse_aligner_spec, parse_chain
from geoloc.errors import AlignerUnavailableError, ConfigError, GeolocError
from geoloc.localization.record import Status

MODES = ("first", "best")


@dataclasses.dataclass
class ChainEntry:
    name: str
    aligner: Aligner | None
    unavailable: str = ""
    guided: bool = False  # starts from the previous entry's placements (localize, then register)


@dataclasses.dataclass
class AlignerChain:
    """Aligners in the order they are tried; ``name`` is the ``+``-joined spec (what records and run files show)."""

    entries: list[ChainEntry]
    mode: str = "first"

    def __post_init__(self):
        if self.mode not in MODES:
            raise ConfigError(f"cascade mode must be one of {', '.join(MODES)}, not {self.mode!r}")

    @property
    def name(self) -> str:
        return chain_name((e.name, e.guided) for e in self.entries)

    @property
    def aligners(self) -> list[Aligner]:
        return [e.aligner for e in self.entries if e.aligner is not None]

    @property
    def device(self) -> str:
        return next((a.device for a in self.aligners), "cpu")

    @property
    def config(self) -> dict:
        """The :func:`~geoloc.config.cascade.cascade_config` this chain is rebuilt from (a Dask worker builds its
        own)."""
        return {
            "cascade": self.mode,
            "aligners": {e.name: e.aligner.config.to_dict() for e in self.entries if e.aligner is not None},
        }

    @classmethod
    def of(cls, aligner, mode: str = "first") -> "AlignerChain":
        """``aligner`` as a chain: a chain is returned as is, one aligner becomes a chain of one."""
        if isinstance(aligner, AlignerChain):
            return aligner
        return cls([ChainEntry(aligner.name, aligner)], mode)


def build_chain(
    spec, config_for: Callable[[str], dict | None], device: str = "cpu", mode: str = "first"
) -> AlignerChain:
    """Create the aligners of ``spec``; ``config_for(name)`` gives each one's settings.

    A single aligner that is unavailable raises (nothing could run); inside a cascade it becomes an entry with
    its reason. Unknown names always raise.
    """
    parsed = parse_chain(spec)
    names = parse_aligner_spec(spec)
    made: dict[str, ChainEntry] = {}
    for name in names:
        get_aligner_class(name)  # UnknownNameError for a typo, in any position
        try:
            made[name] = ChainEntry(name, create_aligner(name, config_for(name), device))
        except (AlignerUnavailableError, ImportError) as exc:
            if len(parsed) == 1:
                raise
            made[name] = ChainEntry(name, None, str(getattr(exc, "message", exc)))
    if not any(e.aligner for e in made.values()):
        raise AlignerUnavailableError(
            f"no aligner of {chain_name(parsed)} is available: "
            + "; ".join(f"{e.name}: {e.unavailable}" for e in made.values())
        )
    entries = [dataclasses.replace(made[name], guided=guided) for name, guided in parsed]
    return AlignerChain(entries, mode)


def create_aligners(spec: str, config: dict | None = None, device: str = "cpu"):
    """An aligner, or for ``a+b`` an :class:`AlignerChain`, from the config
    :func:`~geoloc.config.cascade.cascade_config` gives."""
    parsed = parse_chain(spec)
    if len(parsed) == 1:
        return create_aligner(parsed[0][0], config, device)
    config = config or {}
    return build_chain(spec, lambda n: config.get("aligners", {}).get(n), device, config.get("cascade", "first"))


@dataclasses.dataclass
class Attempt:
    """One aligner's try inside a cascade. ``status``: :attr:`Status.LOCALIZED` (its rule accepts),
    :attr:`Status.WEAK` (placed, not accepted), :attr:`Status.NOT_LOCALIZED` (not placed), :attr:`Status.ERROR`
    (the aligner raised) or :attr:`Status.SKIPPED` (the aligner is unavailable here)."""

    aligner: str
    status: Status
    reason: str = ""
    score: float | None = None
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return {
            "aligner": self.aligner,
            "status": self.status,
            "reason": self.reason,
            "score": None if self.score is None else round(float(self.score), 4),
            "seconds": round(self.seconds, 4),
        }


def run_chain(
    chain: AlignerChain,
    attempt: Callable[[ChainEntry], object],
    outcome: Callable[[object], tuple[Status, str, float | None]],
) -> tuple[object | None, str, list[Attempt]]:
    """Run ``attempt(entry)`` along the chain (a guided entry's attempt starts from the previous results);
    ``outcome(result)`` → (status, reason, score) with status LOCALIZED | WEAK | NOT_LOCALIZED.

    Returns (deciding result or None, deciding aligner name or "", attempts). The deciding result is the first
    localized (mode first) or the localized one with the highest score (mode best; ties keep the earlier); when
    none is localized, the weak one with the highest score, else None. A :class:`GeolocError` raised by
    ``attempt`` (in a cascade: any exception) is that aligner's failure reason.
    """
    attempts: list[Attempt] = []
    best = None  # (accepted, score, -index, result, name)
    for i, entry in enumerate(chain.entries):
        if entry.aligner is None:
            attempts.append(Attempt(entry.name, Status.SKIPPED, entry.unavailable))
            continue
        t0 = time.perf_counter()
        try:
            result = attempt(entry)
        except GeolocError as exc:
            attempts.append(
                Attempt(entry.name, Status.ERROR, f"{entry.name}: {exc.one_line()}", seconds=time.perf_counter() - t0)
            )
            continue
        except Exception as exc:  # inside a cascade an aligner's crash is its failure, the next one still runs
            if len(chain.entries) == 1:
                raise
            attempts.append(
                Attempt(
                    entry.name,
                    Status.ERROR,
                    f"{entry.name}: {type(exc).__name__}: {exc}",
                    seconds=time.perf_counter() - t0,
                )
            )
            continue
        status, reason, score = outcome(result)
        attempts.append(Attempt(entry.name, status, reason, score, time.perf_counter() - t0))
        if status == Status.NOT_LOCALIZED:
            continue
        key = (status == Status.LOCALIZED, -1e300 if score is None else float(score), -i)
        if best is None or key > best[0]:
            best = (key, result, entry.name)
        if status == Status.LOCALIZED and chain.mode == "first":
            break
    if best is None:
        return None, "", attempts
    return best[1], best[2], attempts


def summarize_attempts(attempts: Iterable[Attempt]) -> str:
    """One line: ``sift: weak (12 inliers < threshold 30); loretta: localized``."""
    return "; ".join(f"{a.aligner}: {a.status}" + (f" ({a.reason})" if a.reason else "") for a in attempts)


@dataclasses.dataclass(frozen=True)
class AlignerSpec:
    """What a worker needs to build an aligner (a :class:`geoloc.run.parallel.Recipe`): registry name (or cascade),
    config (canonical JSON) and device."""

    name: str
    config_json: str = "{}"
    device: str = "cpu"

    @classmethod
    def of(cls, name: str, config=None, device: str = "cpu") -> "AlignerSpec":
        cfg = config.to_dict() if hasattr(config, "to_dict") else dict(config or {})
        return cls(name, json.dumps(cfg, sort_keys=True, default=list), device)

    @classmethod
    def from_aligner(cls, aligner) -> "AlignerSpec":
        return cls.of(aligner.name, aligner.config, aligner.device)

    def create(self):
        """The aligner, on this machine's device (``"auto"`` resolves where it runs)."""
        return create_aligners(self.name, json.loads(self.config_json), device=resolve_device(self.device))

    def check(self) -> None:
        """Every name known and every config valid (a cascade's each), before any worker builds one."""
        cfg = json.loads(self.config_json)
        for name in parse_aligner_spec(self.name):
            get_aligner_class(name).Config.from_dict(cfg["aligners"].get(name) if "+" in self.name else cfg)
