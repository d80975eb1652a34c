"""Crash-safe per-item result logs (JSON Lines) shared by the pipelines.

Every record is one line, appended, flushed and fsynced as soon as its item finishes, so a killed
run loses at most the item in flight. On reopen a torn last line (a crash mid-write) is cut off,
and :meth:`RunLog.done` tells which items are finished so ``--resume`` can skip them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

from geoloc.atomicio import jsonable


class RunLog:
    """Append-only JSONL file keyed by ``key`` (e.g. ``"query_id"``)."""

    def __init__(self, path: str | os.PathLike, key: str, resume: bool = False):
        self.path = Path(path)
        self.key = key
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume and self.path.exists():
            self._drop_torn_tail()
        else:
            self.path.write_text("", encoding="utf-8")
        self._fh = open(self.path, "a", encoding="utf-8")

    def _drop_torn_tail(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)

    def records(self) -> Iterator[dict]:
        """Every complete record written so far (including earlier runs when resuming)."""
        self._fh.flush()
        with open(self.path, encoding="utf-8") as fh:
            for line in fh:
                line = line.strip()
                if line:
                    try:
                        yield json.loads(line)
                    except json.JSONDecodeError:
                        continue

    def done(self) -> set[str]:
        return {str(r[self.key]) for r in self.records() if self.key in r}

    def append(self, record: dict) -> None:
        self._fh.write(json.dumps(jsonable(record), ensure_ascii=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
