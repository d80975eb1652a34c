"""Crash-safe per-item result logs (JSON Lines) shared by the pipelines.

Every record is one line, appended and flushed as soon as its item finishes, so a killed process loses
at most the item in flight; it is fsynced too, at most every ``FSYNC_INTERVAL_S`` (and on close), so a
power cut loses at most that much more while thousands of tiny items a second do not each wait for the
disk. On reopen a torn last line (a crash mid-write) is cut off; a resuming run also drops any other line that
is not a record and says how many (:meth:`RunLog.read_back`). A line that is a JSON object but not a valid
record of its log (data_specs schema) is an error naming the file and line, or skipped on request. The log is
opened without following a symbolic link.
Records are addressed by the byte offset of their line, so a run can read them back in any order
without holding them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import BinaryIO, Iterator

from geoloc.errors import InputError
from geoloc.run.atomicio import atomic_writer, jsonable, open_nofollow, refuse_link
from geoloc.run.schemas import log_schema, problem

FSYNC_INTERVAL_S = 0.1


class RunLog:
    """Append-only JSONL file whose records carry a key field (e.g. ``"query_id"``).

    Every line is a JSON object holding the key; any other line (a torn write, garbage, a bare ``42``) is
    unreadable: :meth:`scan` skips it and :meth:`drop_unreadable` removes it. A write that fails (a full disk)
    is cut back, so the log stays whole up to its last record, and raises an OSError naming the log.
    """

    def __init__(self, path: str | os.PathLike, key: str, resume: bool = False, schema: str | None = ...):
        self.path = Path(path)
        self.key = key
        #: data_specs schema every record must match (default: the log's, by its file name; None: any object).
        self.schema = log_schema(self.path) if schema is ... else schema
        #: Line numbers of the invalid records the last :meth:`read_back` / :meth:`keep_only` skipped.
        self.skipped: list[int] = []
        #: Keys of the invalid records the last :meth:`keep_only` skipped.
        self.bad_keys: set[str] = set()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            if resume and self.path.exists():
                refuse_link(self.path)
                self._drop_torn_tail()
            else:
                os.close(open_nofollow(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC))
            # unbuffered: a record is on its way once written
            self._fh = os.fdopen(open_nofollow(self.path, os.O_WRONLY | os.O_APPEND), "ab", buffering=0)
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

    def _check(self, rec: dict, line_no: int, skip_bad: bool) -> bool:
        """Whether ``rec`` (line ``line_no``) matches the log's schema; an :class:`InputError` naming the file and
        line when it does not, unless ``skip_bad`` (then it is counted in :attr:`skipped`)."""
        why = None if self.schema is None else problem(rec, self.schema)
        if why is None:
            return True
        if not skip_bad:
            raise InputError(
                f"line {line_no} is not a valid record ({why})",
                path=self.path,
                hint="fix or delete that line: its item then runs again with --resume (uav: or --skip-bad-records)",
            )
        self.skipped.append(line_no)
        return False

    def read_back(self, finished=lambda rec: True, skip_bad: bool = False) -> tuple[dict[str, int], list[str]]:
        """The log's finished records, for a resumed run: (key → byte offset, keys that had more than one record).

        The whole log is checked before anything changes: a record that does not match the schema is an
        :class:`InputError` naming its line (with ``skip_bad``: skipped, its item unfinished). Of several records
        of one key the last is kept; a record for which ``finished`` is false (its export failed) is dropped, so
        its item runs again. When anything is dropped (also lines that are not records) the log is rewritten,
        atomically, with the kept records alone."""
        self.skipped = []
        kept: dict[str, tuple[int, bool]] = {}
        duplicates, lines = [], 0
        with open(self.path, "rb") as fh:
            offset = 0
            for line_no, line in enumerate(fh, 1):
                lines += bool(line.strip())
                rec = parse_record(line, self.key)
                if rec is not None and self._check(rec, line_no, skip_bad):
                    k = str(rec[self.key])
                    if k in kept:
                        duplicates.append(k)
                    kept[k] = (offset, bool(finished(rec)))
                offset += len(line)
        keep = {off for off, ok in kept.values() if ok}
        if len(keep) == lines:
            return {k: off for k, (off, _) in kept.items()}, duplicates
        self._fh.close()
        moved = {}
        try:
            with open(self.path, "rb") as src, atomic_writer(self.path) as dst:
                offset = 0
                for line in src:
                    if offset in keep:
                        moved[offset] = dst.tell()
                        dst.write(line)
                    offset += len(line)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
        finally:
            self._fh = os.fdopen(open_nofollow(self.path, os.O_WRONLY | os.O_APPEND), "ab", buffering=0)
        return {k: moved[off] for k, (off, ok) in kept.items() if ok}, duplicates

    def keep_only(self, keys=None, skip_bad: bool = False) -> dict[str, tuple[int, int]]:
        """Rewrite the log (atomically) with only its readable records, of the keys in ``keys`` (None: all);
        returns key → (start, end) byte range of each key's records, which must be contiguous. A record that
        does not match the schema is an :class:`InputError` naming its line; with ``skip_bad`` it is dropped with
        the other rows of its key (:attr:`skipped` lists its line, :attr:`bad_keys` its key)."""
        ranges: dict[str, tuple[int, int]] = {}
        self.skipped = []
        self.bad_keys = bad = set()
        with open(self.path, "rb") as src:  # checked whole before anything is rewritten
            for line_no, line in enumerate(src, 1):
                rec = parse_record(line, self.key)
                if rec is None or (keys is not None and str(rec[self.key]) not in keys):
                    continue  # unreadable, or the row of an unfinished item: dropped, whatever it holds
                if not self._check(rec, line_no, skip_bad):
                    bad.add(str(rec[self.key]))
        self._fh.close()
        try:
            with open(self.path, "rb") as src, atomic_writer(self.path) as dst:
                for line in src:
                    rec = parse_record(line, self.key)
                    k = None if rec is None else str(rec[self.key])
                    if k is not None and k not in bad and (keys is None or k in keys):
                        start = dst.tell()
                        dst.write(line)
                        ranges[k] = (ranges.get(k, (start, 0))[0], dst.tell())
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from exc
        finally:
            self._fh = os.fdopen(open_nofollow(self.path, os.O_WRONLY | os.O_APPEND), "ab", buffering=0)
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


def iter_records(path: str | os.PathLike, schema: str | None = ...) -> Iterator[dict]:
    """Every complete record of a log file, in file order (a torn or unparseable line is skipped); a record that
    does not match ``schema`` (default: the log's, by its file name) is an :class:`InputError` naming the file
    and line."""
    schema = log_schema(path) if schema is ... else schema
    with open(path, "rb") as fh:
        for line_no, line in enumerate(fh, 1):
            if not line.endswith(b"\n"):
                break  # torn last line
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if not isinstance(record, dict):
                continue
            if schema is not None and (why := problem(record, schema)) is not None:
                raise InputError(
                    f"line {line_no} is not a valid record ({why})",
                    path=path,
                    hint="fix or delete that line: its item then runs again with --resume",
                )
            yield record


def read_line(fh: BinaryIO, offset: int) -> dict:
    """The record at ``offset`` of an open log."""
    fh.seek(offset)
    return json.loads(fh.readline())


def read_range(fh: BinaryIO, start: int, end: int) -> list[dict]:
    """The records in the byte range [start, end) of an open log."""
    fh.seek(start)
    return [json.loads(line) for line in fh.read(end - start).splitlines() if line.strip()]
