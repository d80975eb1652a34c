"""Interrupts held back for a few statements: a record and the index entry that points to it are written together.

Ctrl-C (and SIGTERM, which the CLI turns into :class:`geoloc.errors.Interrupted`) raises where the main thread
happens to be. Between a record's append to its log and its entry in the run's index, that would leave a
record on disk that the outputs written on the way out do not count.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def interrupts_held() -> Iterator[None]:
    """Inside the block, SIGINT and SIGTERM are only noted; the first one noted is handed to its own handler
    (so raised) when the block ends. Only signals whose handler is a Python function are held (the default
    SIGTERM still ends the process at once), and only in the main thread, the one Python runs handlers in."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[tuple[int, object]] = []

    def note(signum, frame):
        noted.append((signum, frame))

    handlers = {s: h for s in _HELD if callable(h := signal.getsignal(s))}
    for s in handlers:
        signal.signal(s, note)
    try:
        yield
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        if noted:
            signum, frame = noted[0]
            handlers[signum](signum, frame)
