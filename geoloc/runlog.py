"""Crash-safe per-item result logs (JSON Lines) shared by the pipelines.

Every record is one line, appended and flushed as soon as its item finishes, so a killed process loses
at most the item in flight; it is fsynced too, at most every ``FSYNC_INTERVAL_S`` (and on close), so a
power cut loses at most that much more while thousands of tiny items a second do not each wait for the
disk. On reopen a torn last line (a crash mid-write) is cut off; a resuming run also drops any other line that
is not a record (:meth:`RunLog.keep_only`) and says how many.
Records are addressed by the byte offset of their line, so a run can read them back in any order
without holding them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import BinaryIO, Iterator

from geoloc.atomicio import atomic_writer, jsonable

FSYNC_INTERVAL_S = 0.1


class RunLog:
    """Append-only JSONL file whose records carry a key field (e.g. ``"query_id"``).

    Every line is a JSON object holding the key; any other line (a torn write, garbage, a bare ``42``) is
    unreadable: :meth:`scan` skips it and :meth:`drop_unreadable` removes it. A write that fails (a full disk)
    is cut back, so the log stays whole up to its last record, and raises an OSError naming the log.
    """

    def __init__(self, path: str | os.PathLike, key: str, resume: bool = False):
        self.path = Path(path)
        self.key = key
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            if resume and self.path.exists():
                self._drop_torn_tail()
            else:
                self.path.write_bytes(b"")
            self._fh = open(self.path, "ab", buffering=0)  # unbuffered: a record is on its way once written
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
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
        """(byte offset, record) of every readable record, in file order (unreadable lines are skipped)."""
        with open(self.path, "rb") as fh:
            offset = 0
            for line in fh:
                rec = parse_record(line, self.key)
                if rec is not None:
                    yield offset, rec
                offset += len(line)

    def append(self, record: dict) -> int:
        """Write one record durably; returns its byte offset."""
        offset = self._fh.tell()
        data = memoryview((json.dumps(jsonable(record), ensure_ascii=False) + "\n").encode("utf-8"))
        try:
            while data:
                data = data[self._fh.write(data) :]
            if time.monotonic() - self._synced >= FSYNC_INTERVAL_S:
                self.sync()
        except OSError as exc:
            try:  # a partial line (ENOSPC mid-write) is cut back off
                os.ftruncate(self._fh.fileno(), offset)
            except OSError:
                pass  # resume cuts a torn last line anyway
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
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

    def unreadable(self) -> int:
        """How many non-blank lines are not records (see the class docstring)."""
        with open(self.path, "rb") as fh:
            return sum(1 for line in fh if line.strip() and parse_record(line, self.key) is None)

    def keep_only(self, keys=None) -> dict[str, tuple[int, int]]:
        """Rewrite the log (atomically) with only its readable records, of the keys in ``keys`` (None: all);
        returns key → (start, end) byte range of each key's records, which must be contiguous."""
        ranges: dict[str, tuple[int, int]] = {}
        self._fh.close()
        try:
            with open(self.path, "rb") as src, atomic_writer(self.path) as dst:
                for line in src:
                    rec = parse_record(line, self.key)
                    k = None if rec is None else str(rec[self.key])
                    if k is not None and (keys is None or k in keys):
                        start = dst.tell()
                        dst.write(line)
                        ranges[k] = (ranges.get(k, (start, 0))[0], dst.tell())
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
        finally:
            self._fh = open(self.path, "ab", buffering=0)
        return ranges

    def close(self) -> None:
        if not self._fh.closed:
            self.sync()
            self._fh.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def parse_record(line: bytes, key: str) -> dict | None:
    """The record on ``line``: a JSON object holding ``key``; None for anything else."""
    try:
        rec = json.loads(line)
    except ValueError:
        return None
    return rec if isinstance(rec, dict) and key in rec else None


def iter_records(path: str | os.PathLike) -> Iterator[dict]:
    """Every complete record of a log file, in file order (a torn or unparseable line is skipped)."""
    with open(path, "rb") as fh:
        for line in fh:
            if not line.endswith(b"\n"):
                break  # torn last line
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                yield record


def read_line(fh: BinaryIO, offset: int) -> dict:
    """The record at ``offset`` of an open log."""
    fh.seek(offset)
    return json.loads(fh.readline())


def read_range(fh: BinaryIO, start: int, end: int) -> list[dict]:
    """The records in the byte range [start, end) of an open log."""
    fh.seek(start)
    return [json.loads(line) for line in fh.read(end - start).splitlines() if line.strip()]
