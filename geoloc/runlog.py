"""Crash-safe per-item result logs (JSON Lines) shared by the pipelines.

Every record is one line, appended and flushed as soon as its item finishes, so a killed process loses
at most the item in flight; it is fsynced too, at most every ``FSYNC_INTERVAL_S`` (and on close), so a
power cut loses at most that much more while thousands of tiny items a second do not each wait for the
disk. On reopen a torn last line (a crash mid-write) is cut off.
Records are addressed by the byte offset of their line, so a run can read them back in any order
without holding them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import BinaryIO, Iterator

from geoloc.atomicio import TMP_SUFFIX, jsonable

FSYNC_INTERVAL_S = 0.1


class RunLog:
    """Append-only JSONL file whose records carry a key field (e.g. ``"query_id"``)."""

    def __init__(self, path: str | os.PathLike, key: str, resume: bool = False):
        self.path = Path(path)
        self.key = key
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume and self.path.exists():
            self._drop_torn_tail()
        else:
            self.path.write_bytes(b"")
        self._fh = open(self.path, "ab")
        self._synced = time.monotonic()

    def _drop_torn_tail(self) -> None:
        size = self.path.stat().st_size
        if not size:
            return
        with open(self.path, "r+b") as fh:
            fh.seek(size - 1)
            if fh.read(1) == b"\n":
                return
            # Search backwards for the last complete line (reading the file from the end, in blocks).
            pos = size
            while pos > 0:
                step = min(pos, 1 << 16)
                fh.seek(pos - step)
                cut = fh.read(step).rfind(b"\n")
                if cut >= 0:
                    fh.truncate(pos - step + cut + 1)
                    return
                pos -= step
            fh.truncate(0)

    def scan(self) -> Iterator[tuple[int, dict]]:
        """(byte offset, record) of every complete record, in file order (unparseable lines are skipped)."""
        self._fh.flush()
        with open(self.path, "rb") as fh:
            yield from _scan(fh)

    def append(self, record: dict) -> int:
        """Write one record durably; returns its byte offset."""
        offset = self._fh.tell()
        self._fh.write((json.dumps(jsonable(record), ensure_ascii=False) + "\n").encode("utf-8"))
        self._fh.flush()
        if time.monotonic() - self._synced >= FSYNC_INTERVAL_S:
            self.sync()
        return offset

    def sync(self) -> None:
        os.fsync(self._fh.fileno())
        self._synced = time.monotonic()

    def append_many(self, records) -> tuple[int, int]:
        """Write records durably, one after the other; returns their byte range [start, end)."""
        start = self._fh.tell()
        for r in records:
            self.append(r)
        return start, self._fh.tell()

    def keep_only(self, keys) -> dict[str, tuple[int, int]]:
        """Rewrite the log with only the records whose key is in ``keys`` (atomically);
        returns key → (start, end) byte range of each key's records, which must be contiguous."""
        ranges: dict[str, tuple[int, int]] = {}
        tmp = self.path.with_name(f".{self.path.name}.keep{TMP_SUFFIX}")
        self._fh.close()
        with open(self.path, "rb") as src, open(tmp, "wb") as dst:
            for line in src:
                try:
                    k = str(json.loads(line)[self.key])
                except (ValueError, KeyError, TypeError):
                    continue
                if k in keys:
                    start = dst.tell()
                    dst.write(line)
                    ranges[k] = (ranges.get(k, (start, 0))[0], dst.tell())
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, self.path)
        self._fh = open(self.path, "ab")
        return ranges

    def close(self) -> None:
        if not self._fh.closed:
            self.sync()
            self._fh.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _scan(fh: BinaryIO) -> Iterator[tuple[int, dict]]:
    offset = fh.tell()
    for line in fh:
        if line.strip():
            try:
                yield offset, json.loads(line)
            except ValueError:
                pass
        offset += len(line)


def iter_records(path: str | os.PathLike) -> Iterator[dict]:
    """Every complete record of a log file, in file order (a torn or unparseable line is skipped)."""
    with open(path, "rb") as fh:
        for _, record in _scan(fh):
            yield record


def read_line(fh: BinaryIO, offset: int) -> dict:
    """The record at ``offset`` of an open log."""
    fh.seek(offset)
    return json.loads(fh.readline())


def read_range(fh: BinaryIO, start: int, end: int) -> list[dict]:
    """The records in the byte range [start, end) of an open log."""
    fh.seek(start)
    return [json.loads(line) for line in fh.read(end - start).splitlines() if line.strip()]
