"""Aligner cascades: ``sift+loretta`` tries the aligners in order; ``loretta>sift`` localizes, then registers:
the aligner after ``>`` starts from the placements of the one before it and matches only where they predict
(guided matching, :mod:`geoloc.localization.guided`), so what decides is what the second, independent aligner
confirms.

Mode ``first`` stops at the first aligner whose own acceptance rule accepts (so the cheap one goes first and
the others run only when it fails); mode ``best`` runs them all and keeps the result with the highest score
(calibrated probability, or the fixed rule's margin). An aligner that is unavailable here, or that fails on
an input, is one logged reason in the attempts, and the cascade goes on to the next.

An aligner that searches the orientation and scale itself (``at_known_pose``: loretta) after another one in a
``+`` cascade first runs at the pose of that aligner's placement, when it has one (:meth:`AlignerChain.posed`,
``loretta@sift`` in the attempts): what the cheap aligner found is not searched again, and the search runs only
where that is not accepted.
"""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Callable, Iterable, Mapping

from geoloc.aligners.base import Aligner
from geoloc.aligners.registry import get_aligner_class
from geoloc.config.cascade import chain_name, parse_aligner_spec, parse_chain
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import AlignerUnavailableError, ConfigError, GeolocError
from geoloc.localization.record import Status

MODES = ("first", "best")


def check_mode(mode: str) -> None:
    """A :class:`ConfigError` for a cascade mode that is not one of :data:`MODES`."""
    if mode not in MODES:
        raise ConfigError(f"cascade mode must be one of {', '.join(MODES)}, not {mode!r}")


@dataclasses.dataclass
class ChainEntry:
    name: str
    aligner: Aligner | None
    unavailable: str = ""
    guided: bool = False  # starts from the previous entry's placements (localize, then register)
    pose_from: str = ""  # runs at the pose of the placement of the earlier entry of this name (AlignerChain.posed)


@dataclasses.dataclass
class AlignerChain:
    """Aligners in the order they are tried; ``name`` is the ``+``-joined spec (what records and run files show)."""

    entries: list[ChainEntry]
    mode: str = "first"

    def __post_init__(self):
        check_mode(self.mode)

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
    def aligner(self) -> Aligner:
        """The one aligner of a one-entry chain (what code that calls ``align`` itself needs)."""
        if len(self.entries) != 1:
            raise ConfigError(
                f"{self.name} is a cascade of {len(self.entries)} aligners, not one aligner",
                hint="give one aligner name, or run the chain through geoloc.localization.localize",
            )
        entry = self.entries[0]
        if entry.aligner is None:
            raise AlignerUnavailableError(f"aligner {entry.name!r} is unavailable: {entry.unavailable}")
        return entry.aligner

    def posed(self) -> "AlignerChain":
        """This chain with, before each aligner that searches its pose itself (``at_known_pose``, not already at a
        known pose) and follows, with ``+``, an aligner that does not, that aligner at the pose of the placement of
        the last such aligner before it (named ``<name>@<that one>``; run by the caller, who knows the
        placement)."""
        entries: list[ChainEntry] = []
        placer = None  # the last entry so far whose aligner does not take a pose
        for e in self.entries:
            takes_pose = hasattr(e.aligner, "at_known_pose")
            if takes_pose and getattr(e.aligner, "known", None) is None and placer is not None and not e.guided:
                entries.append(dataclasses.replace(e, name=f"{e.name}@{placer.name}", pose_from=placer.name))
            entries.append(e)
            if not takes_pose:
                placer = e
        return AlignerChain(entries, self.mode)

    @classmethod
    def of(cls, aligner, mode: str = "first") -> "AlignerChain":
        """``aligner`` as a chain: a chain is returned as is, one aligner becomes a chain of one."""
        if isinstance(aligner, AlignerChain):
            return aligner
        return cls([ChainEntry(aligner.name, aligner)], mode)

    @classmethod
    def from_spec(
        cls,
        spec: str,
        configs: Mapping[str, dict | FrozenConfig] | None = None,
        device: str | None = "cpu",
        mode: str = "first",
    ) -> "AlignerChain":
        """The aligners of ``spec`` (``sift``, ``sift+loretta``, ``loretta>sift``), each with its settings from
        ``configs`` (name → dict or Config, a protocol's ``aligners`` table; a name absent: its defaults), on
        ``device`` (``"auto"``/None: each aligner that uses a device resolves it, so a SIFT chain never imports
        torch), tried in ``mode`` (``first`` or ``best``).

        Unknown names raise in any position. A single aligner that is unavailable raises (nothing could run);
        inside a cascade it becomes an entry with its reason, and a cascade with none available raises.
        """
        parsed = parse_chain(spec)
        configs = configs or {}
        device = "auto" if device is None else device
        made: dict[str, ChainEntry] = {}
        for name in parse_aligner_spec(spec):
            aligner_class = get_aligner_class(name)  # UnknownNameError for a typo, in any position
            try:
                made[name] = ChainEntry(name, aligner_class(configs.get(name), device=device))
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
        return cls(entries, mode)


class SkipAttempt(Exception):
    """Raised by a cascade's attempt that has nothing to do (a posed entry whose placing aligner placed
    nothing): the attempt is :attr:`Status.SKIPPED` with the message as its reason."""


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
    """Run ``attempt(entry)`` along the chain (a guided entry's attempt starts from the previous results; one
    that raises :class:`SkipAttempt` is skipped); ``outcome(result)`` → (status, reason, score) with status
    LOCALIZED | WEAK | NOT_LOCALIZED.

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
        except SkipAttempt as exc:
            attempts.append(Attempt(entry.name, Status.SKIPPED, str(exc)))
            continue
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
    """What a worker or thread builds its own :class:`AlignerChain` from (a :class:`geoloc.run.parallel.Recipe`):
    the aligner spec, each of its aligners' settings (name → settings, canonical JSON), the device and the
    cascade mode — the arguments of :meth:`AlignerChain.from_spec`."""

    spec: str
    configs_json: str = "{}"
    device: str = "cpu"
    mode: str = "first"

    @classmethod
    def of(
        cls,
        spec: str,
        configs: Mapping[str, dict | FrozenConfig] | None = None,
        device: str = "cpu",
        mode: str = "first",
    ) -> "AlignerSpec":
        """The recipe of ``AlignerChain.from_spec(spec, configs, device, mode)``, canonical (recipes of the same
        chain are equal): the spec as the chain names it, and only the settings of its own aligners (a name
        without settings: its defaults)."""
        configs = configs or {}
        kept = {n: configs[n] for n in parse_aligner_spec(spec) if configs.get(n)}
        canonical = {n: c.to_dict() if isinstance(c, FrozenConfig) else dict(c) for n, c in kept.items()}
        return cls(chain_name(parse_chain(spec)), json.dumps(canonical, sort_keys=True, default=list), device, mode)

    @classmethod
    def from_aligner(cls, aligner) -> "AlignerSpec":
        """The recipe of a built :class:`AlignerChain` or a bare aligner (its name, config and device)."""
        chain = AlignerChain.of(aligner)
        configs = {e.name: e.aligner.config for e in chain.entries if e.aligner is not None}
        return cls.of(chain.name, configs, chain.device, chain.mode)

    @property
    def name(self) -> str:
        """The chain's name (what records and run files show)."""
        return chain_name(parse_chain(self.spec))

    def create(self) -> AlignerChain:
        """The chain, on this machine's device (``"auto"`` resolves where it runs)."""
        return AlignerChain.from_spec(self.spec, json.loads(self.configs_json), self.device, self.mode)

    def check(self) -> None:
        """Every name known, every config valid and the mode known, before any worker builds one."""
        check_mode(self.mode)
        configs = json.loads(self.configs_json)
        for name in parse_aligner_spec(self.spec):
            get_aligner_class(name).Config.from_dict(configs.get(name))
