"""How an aligner spec is spelled, in a preset's ``aligner`` and on the command line (``--aligner``): one name,
``sift+loretta`` (a cascade: tried in order) or ``loretta>sift`` (the one after ``>`` starts from the placements
of the one before it); :mod:`geoloc.localization.cascade` builds and runs it."""

from __future__ import annotations

import re

from geoloc.errors import ConfigError


def parse_chain(spec) -> list[tuple[str, bool]]:
    """``"sift+loretta"``, ``"loretta>sift"``, ``["sift", "loretta"]`` or ``"sift"`` → (name, guided) in order,
    guided meaning "starts from the previous aligner's placements" (no repeated entries)."""
    if isinstance(spec, str):
        entries, guided = [], False
        tokens = re.split(r"([+>])", spec)
        if len(tokens) > 1 and any(not t.strip() for t in tokens[::2]):
            raise ConfigError(
                f"aligner cascade {spec!r} has an empty name beside a '+' or '>'",
                hint="e.g. --aligner sift+loretta or --aligner loretta>sift",
            )
        for token in tokens:
            if token in ("+", ">"):
                guided = token == ">"
            elif token.strip():
                entries.append((token.strip(), guided and bool(entries)))
    else:
        entries = [(str(s).strip(), False) for s in spec if str(s).strip()]
    entries = list(dict.fromkeys(entries))
    if not entries:
        raise ConfigError(
            f"no aligner named in {spec!r}",
            hint="e.g. --aligner sift, --aligner sift+loretta or --aligner loretta>sift",
        )
    return entries


def parse_aligner_spec(spec) -> list[str]:
    """The aligner names of a spec (:func:`parse_chain`), in order, each once."""
    return list(dict.fromkeys(name for name, _ in parse_chain(spec)))


def chain_name(entries) -> str:
    """(name, guided) pairs → the spec they spell: ``sift+loretta>sift``."""
    return "".join(("" if i == 0 else ">" if guided else "+") + name for i, (name, guided) in enumerate(entries))
