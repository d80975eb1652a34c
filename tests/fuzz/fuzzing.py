"""Helpers of the fuzz tests: the "clear error or valid result" contract, a hard time limit, write detection."""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path

from hypothesis import HealthCheck, settings

from geoloc.errors import GeolocError

#: Examples per property: the whole fuzz suite stays well under a minute on 2 loaded cores.
FUZZ = settings(
    max_examples=80,
    deadline=5000,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
#: A hung call fails the example after this long (a deadline only measures calls that return).
HANG_S = 20.0


class Hang(Exception):
    pass


@contextlib.contextmanager
def hard_limit(seconds: float = HANG_S):
    """Raise :class:`Hang` in the main thread when the block runs longer than ``seconds``."""

    def on_alarm(signum, frame):
        raise Hang(f"no result after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def clean_call(fn, *args, **kwargs):
    """``fn(*args)``: its value, or the GeolocError it raised — which must carry a one-line message
    (the ``path`` part is the file's own name, which may hold anything but "/" and NUL).

    Any other exception (a traceback for the user) propagates and fails the property.
    """
    with hard_limit():
        try:
            return fn(*args, **kwargs)
        except GeolocError as exc:
            assert exc.message.strip(), f"{type(exc).__name__} without a message"
            assert "\n" not in exc.message, f"multi-line message: {exc.message!r}"
            return exc


def snapshot(root: Path) -> dict[str, int]:
    """Every file under ``root`` with its size (to see what a call wrote)."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            out[str(p)] = p.lstat().st_size
    return out


def written(before: dict[str, int], after: dict[str, int]) -> list[str]:
    """Files created or resized between two snapshots."""
    return sorted(p for p, size in after.items() if before.get(p) != size)
