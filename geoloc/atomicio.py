"""Crash-safe file writes shared by the whole package, and JSON-safe values.

A file is written to a hidden temporary beside its target (``.<name>.<random>.tmp``, or
``.<name>.<random>.tmp.<ext>`` for writers such as GDAL that want the format's extension), fsynced and
renamed over it, so a reader sees the old or the new content, never half of one. A kill between the two
leaves only the hidden temporary (and what its writer put beside it, e.g. SQLite's ``-journal``), which
:func:`remove_stale_tmp` clears when a run resumes. Every writer names its temporaries with
:func:`temporary_beside`.
"""

from __future__ import annotations

import math
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np

TMP_SUFFIX = ".tmp"


def temporary_beside(path: str | os.PathLike, ext: str = "") -> Path:
    """A new empty hidden temporary file beside ``path``: ``.<name>.<random>.tmp`` + ``ext`` (e.g. ``".gpkg"``).

    An OSError names ``path``."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TMP_SUFFIX + ext, dir=path.parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    os.close(fd)
    return Path(tmp)


@contextmanager
def atomic_writer(path: str | os.PathLike) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into, piece by piece: a temporary beside ``path``,
    fsynced and renamed over it when the block ends without an exception (removed otherwise).

    An OSError names ``path`` (not the temporary file), so the CLI's one-line message is useful.
    """
    path = Path(path)
    tmp = temporary_beside(path)
    try:
        with open(tmp, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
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
    """Delete the hidden temporaries (``.*.tmp``, ``.*.tmp.*``) a killed writer left in ``folder`` (and its
    subfolders with ``recursive``); returns what was removed."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    find = folder.rglob if recursive else folder.glob
    stale = sorted({p for pattern in (f".*{TMP_SUFFIX}", f".*{TMP_SUFFIX}.*") for p in find(pattern) if p.is_file()})
    for p in stale:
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
