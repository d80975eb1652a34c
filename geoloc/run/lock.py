"""One run at a time per output folder: a lock file that names its holder and dies with it.

A run holds ``<out>/.geoloc.lock`` for its whole duration: an exclusive ``flock`` on the open file (the kernel
releases it when the process ends, however it ends) and, inside, who holds it (pid, host, start time, command).
A second run into the same folder is refused with :class:`~geoloc.errors.FolderInUseError` naming that holder.
A lock file that is no longer locked was left by a run that was killed: the next run takes it over (and says so).
A run that ends normally removes the file. Holding is per process and re-entrant: a pipeline that holds its folder
around the run loop does not lock itself out.
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from geoloc.errors import FolderInUseError
from geoloc.run.atomicio import open_nofollow

LOCK_NAME = ".geoloc.lock"

#: Folders this process holds (resolved path → depth), for re-entrant holding.
_HELD: dict[Path, int] = {}


def describe(holder: dict) -> str:
    """``pid 123 on host, started 2026-12-19T10:00:00Z`` from a lock file's content."""
    if not holder:
        return "holder unknown (the lock is being taken)"
    return f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, started {holder.get('started', '?')}"


def _read(fd: int) -> dict:
    try:
        data = os.pread(fd, 1 << 16, 0)
        holder = json.loads(data) if data.strip() else {}
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


def _acquire(path: Path, warn: Callable[[str], None]) -> tuple[int, dict]:
    """Lock ``path`` (created when missing); returns (fd, what the file held before: a killed run's holder or {})."""
    while True:
        try:
            fd = open_nofollow(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read(fd)
            os.close(fd)
            raise FolderInUseError(
                f"another geoloc run is writing this folder ({describe(holder)})",
                path=path.parent,
                hint="wait for it to end, or give another --out folder",
            ) from None
        except OSError as exc:  # a file system without locks (some FUSE mounts): run, unprotected, and say so
            warn(f"{path.parent}: cannot lock the folder ({exc.strerror}): a second run into it would not be refused")
            return fd, {}
        # The holder we waited on may have removed the file before we locked it: lock the file now at the path.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, _read(fd)
        os.close(fd)


@contextmanager
def hold_folder(folder: str | os.PathLike, warn: Callable[[str], None] | None = None) -> Iterator[Path]:
    """Hold ``folder`` (created when missing) for the block; :class:`FolderInUseError` when another run holds it.
    ``warn`` gets one line when a killed run's lock is taken over."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = folder.resolve()
    if key in _HELD:
        _HELD[key] += 1
        try:
            yield folder
        finally:
            _HELD[key] -= 1
        return
    path = folder / LOCK_NAME
    warn = warn or (lambda line: None)
    fd, before = _acquire(path, warn)
    try:
        if before:
            warn(f"{folder}: taking over the lock of a run that did not end ({describe(before)})")
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": " ".join(sys.argv[:8])[:500],
        }
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(me).encode("utf-8"), 0)
            os.fsync(fd)
        except OSError as exc:
            path.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        _HELD[key] = 1
        try:
            yield folder
        finally:
            del _HELD[key]
            path.unlink(missing_ok=True)  # while still locked: a run waiting on it re-checks the path (see _acquire)
    finally:
        os.close(fd)
