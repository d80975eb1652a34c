"""Crash-safe file writes shared by the whole package, and JSON-safe values.

A file is written to a hidden temporary beside its target (``.<name>.<random>.tmp``, or
``.<name>.<random>.tmp.<ext>`` for writers such as GDAL that want the format's extension), fsynced and
renamed over it, so a reader sees the old or the new content, never half of one. A kill between the two
leaves only the hidden temporary (and what its writer put beside it, e.g. SQLite's ``-journal``), which
:func:`remove_stale_tmp` clears when a run resumes. Every replaced file goes through :func:`atomic_writer`
(written here) or :func:`atomic_path` (written by a library that wants a path: GDAL, numpy), every replaced
folder through :func:`atomic_folder`. Their files and folders get the modes of ``open``/``mkdir`` under the
process's umask, not the private ones of ``mkstemp``/``mkdtemp``.
"""

from __future__ import annotations

import errno
import math
import os
import shutil
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np

from geoloc.errors import InputError

TMP_SUFFIX = ".tmp"
_UMASK_LOCK = threading.Lock()


def umask() -> int:
    """The process's umask (read by setting it and putting it back: there is no other portable way)."""
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def temporary_beside(path: str | os.PathLike, ext: str = "") -> Path:
    """A new empty hidden temporary file beside ``path``: ``.<name>.<random>.tmp`` + ``ext`` (e.g. ``".gpkg"``),
    with the mode a new file gets under the umask (``mkstemp`` would make it 0600).

    An OSError names ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX + ext, dir=path.parent)
        try:
            os.fchmod(fd, 0o666 & ~umask())
        finally:
            os.close(fd)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    return Path(tmp)


def refuse_link(path: str | os.PathLike) -> None:
    """:class:`InputError` when ``path`` is a symbolic link: a run writes the files of its folder in place, never
    through a link to somewhere else."""
    if os.path.islink(path):
        raise InputError(
            "is a symbolic link: a run folder's files are written in place, never through a link",
            path=path,
            hint="remove the link (or give another --out folder)",
        )


def open_nofollow(path: str | os.PathLike, flags: int, mode: int = 0o666) -> int:
    """``os.open`` that does not follow a symbolic link at ``path`` (:func:`refuse_link`'s error instead)."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP and os.path.islink(path):
            refuse_link(path)
        raise


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


@contextmanager
def atomic_path(path: str | os.PathLike, ext: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` (see :func:`temporary_beside`; it exists, empty) for a writer that wants
    a file name (GDAL, numpy, SQLite): fsynced and renamed over ``path`` when the block ends without an
    exception, removed in every case otherwise. ``ext``: the format's extension the writer expects.

    An OSError names ``path``."""
    path = Path(path)
    tmp = temporary_beside(path, ext)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def atomic_writer(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into, piece by piece: a temporary beside ``path``,
    fsynced and renamed over it when the block ends without an exception (removed otherwise).

    An OSError names ``path`` (not the temporary file), so the CLI's one-line message is useful.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        yield fh
        fh.flush()


@contextmanager
def atomic_folder(path: str | os.PathLike, replace: bool = True) -> Iterator[Path]:
    """A new hidden staging folder beside ``path`` (``.<name>.<random>.tmp``) to build ``path``'s new content
    in; when the block ends without an exception it takes ``path``'s place (the old folder removed first), or,
    with ``replace=False``, is dropped when ``path`` exists by then (another process finished first). Removed
    on an exception. The folder's mode is ``mkdir``'s under the umask."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX, dir=path.parent))
    try:
        os.chmod(staging, 0o777 & ~umask())
        yield staging
        if path.exists() and not replace:
            shutil.rmtree(staging)
            return
        shutil.rmtree(path, ignore_errors=True)
        os.replace(staging, path)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, fsync, then rename over it (see :func:`atomic_writer`)."""
    with atomic_writer(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) atomically, as :func:`atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_tmp(folder: str | os.PathLike, recursive: bool = False) -> list[Path]:
    """Delete the hidden temporaries (``.*.tmp``, ``.*.tmp.*``) and staging folders (``.*.tmp``) a killed writer
    left in ``folder`` (and its subfolders with ``recursive``); returns what was removed."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    find = folder.rglob if recursive else folder.glob
    stale = sorted(
        {
            p
            for pattern in (f".*{TMP_SUFFIX}", f".*{TMP_SUFFIX}.*")
            for p in find(pattern)
            if p.is_file() or (p.is_dir() and p.name.endswith(TMP_SUFFIX))
        }
    )
    for p in stale:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return stale


def jsonable(value: Any) -> Any:
    """numpy arrays and scalars → Python values, non-finite floats → None (JSON has no NaN), recursively."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif hasattr(value, "item") and not isinstance(value, (list, dict, str)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value
