"""Paths named inside datasets (manifests, CSV indexes) resolved without leaving the dataset folder, and file
names made from item keys."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

from geoloc.errors import PathEscapeError


def resolve_inside(root: Path, relative: str) -> Path:
    """``root / relative``, refusing paths (absolute, with ``..``, through links, with NUL) that leave ``root``."""
    root = Path(root).resolve()
    if "\x00" in str(relative):
        raise PathEscapeError("path contains a NUL character", path=root)
    try:
        target = (root / relative).resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # symlink loops, over-long names
        raise PathEscapeError(f"path {relative!r} cannot be resolved ({exc})", path=root) from exc
    if target != root and root not in target.parents:
        raise PathEscapeError(
            f"path {relative!r} escapes the dataset folder",
            path=root,
            hint="keep images and rasters inside the dataset's folder",
        )
    return target


#: Longest stem kept as is: a file name (stem, hash, extension) stays far below the usual 255-byte limit.
MAX_STEM = 100


def safe_stem(key: str, fallback: str = "item") -> str:
    """A file-name stem for an item key: the key itself when it is a plain name (``[A-Za-z0-9._-]``, no leading or
    trailing dot or ``_``, at most :data:`MAX_STEM` characters); otherwise the unsafe characters → ``_``, cut to
    :data:`MAX_STEM`, plus a short hash of the key, so a file never lands outside its folder, its name is never
    too long, and two keys never share one."""
    key = str(key)
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("._") or fallback
    if safe != key or len(safe) > MAX_STEM:
        safe = f"{safe[:MAX_STEM]}-{hashlib.sha1(key.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"
    return safe
