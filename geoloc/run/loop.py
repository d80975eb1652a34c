"""One run loop for every per-item pipeline: reader → task → record → summary.

A pipeline describes its run as a :class:`Job` — the items (any iterable, consumed once, lazily), each
item's key, the task that turns an item into its :class:`Output`, the output of an item whose task crashed,
and ``finish``, which writes the outputs (GeoJSON, summary) from the records in item order and returns the
summary. :func:`run_job` owns the rest, identically for every pipeline, as the run's :class:`RunOptions` say
(resume, limit, skip_bad, progress, executor):

- the output folder is held for the run (:mod:`geoloc.run.lock`): a second run into it is refused, and a
  killed run's lock is taken over;
- ``run.json`` holds the run's settings; ``resume`` refuses a folder whose earlier run used other settings;
- every record is appended and flushed to its log as its item finishes (fsynced within 0.1 s, see
  :mod:`geoloc.run.log`); related rows (the astronaut candidates) go to further logs, contiguously per item;
- ``run.json`` records the pipeline: a folder another pipeline wrote is refused;
- ``resume`` reads the main log once into the set of finished keys, cuts a torn last line, drops the lines that
  are not records (and says how many), checks every record against its schema (an invalid one is an error
  naming its line, or skipped with ``skip_bad``), keeps the last record of a key written twice (with a warning),
  redoes items whose record ``Job.unfinished`` calls unfinished (exports that could not be written) and drops
  related rows of items that did not finish;
- every run first removes the hidden temporaries a killed writer left anywhere under the folder;
- keys are unique: an item whose key an earlier item of the input had is skipped, with one warning line;
- items run through a :mod:`geoloc.run.parallel` executor (serial, or Dask); a crashed task still gives its item
  a record; ``limit`` keeps the first N items of the input, finished ones included;
- the outputs are built in item order whatever the executor, from an index of byte offsets into the logs,
  so the run holds no records: memory stays flat in the number of items;
- ``finish`` runs at the end and, on long runs, in between once 10× its last duration has passed.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import time
from array import array
from contextlib import ExitStack
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from geoloc.errors import ExportFailedError, InputError
from geoloc.run.atomicio import atomic_write_text, remove_stale_tmp
from geoloc.run.interrupts import interrupts_held
from geoloc.run.lock import hold_folder
from geoloc.run.log import RunLog, read_line, read_range
from geoloc.run.parallel import DaskExecutor, SerialExecutor, ThreadExecutor
from geoloc.run.schemas import LOG_SCHEMAS

RUN_FILE = "run.json"
#: Duplicate keys named in the warning (its count covers all).
_NAMED_DUPLICATES = 5
#: Resumed items are registered after every item of the input (in log order): ``index`` offset for them.
_LEFTOVER = 1 << 62


@dataclasses.dataclass(frozen=True)
class Output:
    """What a task gives for one item: its record (main log) and one list of rows per related log."""

    record: dict
    related: tuple[list[dict], ...] = ()


@dataclasses.dataclass(frozen=True)
class Job:
    """A pipeline's run. ``task(aligner, item, *shared)`` must be a module-level function (Dask pickles it)."""

    items: Iterable
    key: Callable[[Any], str]
    task: Callable[..., Output]
    failed: Callable[[Any, str], Output]
    finish: Callable[["Records"], dict]
    shared: tuple = ()
    #: Why a logged record is not a finished item ("" when it is): the run ends in an error naming it, and a
    #: resumed run redoes it (e.g. its exports could not be written).
    unfinished: Callable[[dict], str] = lambda record: ""
    #: Passed to every task: an aligner, or a :class:`geoloc.run.parallel.Recipe` the executor builds on its workers.
    aligner: Any = None


# What ``progress(key, status)`` says of an item this run does not run.
FINISHED_EARLIER = "finished earlier"
DUPLICATE_SKIPPED = "duplicate key: skipped"


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How a run goes, whatever its pipeline: what the command line's shared options set (``--resume``, ``--limit``,
    ``--skip-bad-records``, ``--device``, ``--plot``, the executor of ``--threads``/``--workers``/``--scheduler``
    and the progress bar); the default is a fresh serial run of every item on the ``auto`` device.

    ``resume``: skip the items a log of ``out_dir`` already holds (refused when the earlier run used other settings).
    ``limit``: the first N items of the input only (finished ones included), ≥ 0.
    ``skip_bad``: a resumed log's records that do not match their schema are skipped (their items run again)
    instead of refused.
    ``device``: where a pipeline builds its aligner (``auto``, ``cpu``, ``cuda``, ``cuda:N``).
    ``plot_dir``: the folder a pipeline writes its PNG plots into (None: no plots).
    ``progress(key, status)``: called once per item of the input, finished-earlier ones included.
    ``executor``: a :func:`geoloc.run.parallel.open_executor` result, opened by the caller (None: serial, in this
    process).
    """

    resume: bool = False
    limit: int | None = None
    skip_bad: bool = False
    device: str = "auto"
    plot_dir: Path | None = None
    progress: Callable[[str, str], None] | None = None
    executor: SerialExecutor | ThreadExecutor | DaskExecutor | None = None

    def __post_init__(self):
        if self.limit is not None and self.limit < 0:
            raise InputError(f"limit must be ≥ 0, got {self.limit}")
        if self.plot_dir is not None:
            object.__setattr__(self, "plot_dir", Path(self.plot_dir))


class Records:
    """The run's outputs in item order, read back from the logs; iterable any number of times."""

    def __init__(self, logs: list[Path], index: "_Index"):
        self._logs = logs
        self._order = index.ordered()

    def __len__(self) -> int:
        return len(self._order[0])

    def __iter__(self) -> Iterator[Output]:
        main, spans = self._order
        with ExitStack() as stack:
            fhs = [stack.enter_context(open(p, "rb")) for p in self._logs]
            for i, offset in enumerate(main):
                related = tuple(read_range(fhs[j + 1], int(s[i, 0]), int(s[i, 1])) for j, s in enumerate(spans))
                yield Output(read_line(fhs[0], int(offset)), related)

    def records(self) -> Iterator[dict]:
        """The main log's records alone (the related rows are not read)."""
        with open(self._logs[0], "rb") as fh:
            for offset in self._order[0]:
                yield read_line(fh, int(offset))


class _Index:
    """Per finished item: its position in the input, the offset of its record, the byte span of its related rows."""

    def __init__(self, n_related: int):
        self.position, self.offset = array("q"), array("q")
        self.spans = [array("q") for _ in range(2 * n_related)]

    def add(self, position: int, offset: int, spans) -> None:
        self.position.append(position)
        self.offset.append(offset)
        for arr, v in zip(self.spans, itertools.chain.from_iterable(spans)):
            arr.append(v)

    def ordered(self) -> tuple[np.ndarray, list[np.ndarray]]:
        order = np.argsort(np.array(self.position, np.int64), kind="stable")
        spans = [
            np.stack(
                [np.array(self.spans[2 * j], np.int64)[order], np.array(self.spans[2 * j + 1], np.int64)[order]], axis=1
            ).reshape(-1, 2)
            for j in range(len(self.spans) // 2)
        ]
        return np.array(self.offset, np.int64)[order], spans


@dataclasses.dataclass
class RunResult:
    """What every pipeline run returns. ``rows``: the outputs in item order (read from the logs on demand)."""

    summary: dict
    out_dir: Path
    rows: Records
    warnings: list[str] = dataclasses.field(default_factory=list)
    plots: list[Path] = dataclasses.field(default_factory=list)
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def records(self) -> list[dict]:
        return list(self.rows.records())

    def related(self, which: int = 0) -> list[dict]:
        """The rows of related log ``which`` (astronaut: the candidates), in item order."""
        return [row for o in self.rows for row in o.related[which]]


def finished_records(out_dir: str | Path) -> dict[str, int]:
    """Records in the run logs (data_specs names: ``frames.jsonl``, ``queries.jsonl``…) of ``out_dir`` and its
    sub-folders, by relative path; empty for a folder without an earlier run."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return {}
    found = {}
    for path in sorted(p for p in out_dir.rglob("*.jsonl") if p.name in LOG_SCHEMAS and not p.is_symlink()):
        with open(path, "rb") as fh:
            if n := sum(1 for line in fh if line.strip()):
                found[str(path.relative_to(out_dir))] = n
    return found


def check_pipeline(out_dir: str | Path, pipeline: str) -> None:
    """Refuse a folder whose ``run.json`` names another pipeline (a folder without one, or unreadable, passes)."""
    try:
        old = json.loads((Path(out_dir) / RUN_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    _refuse_other_pipeline(Path(out_dir), old if isinstance(old, dict) else None, pipeline)


def _refuse_other_pipeline(out_dir: Path, old: dict | None, pipeline: str | None) -> None:
    if old is not None and pipeline is not None and old.get("pipeline", pipeline) != pipeline:
        raise InputError(
            f"this folder holds another pipeline's run ({old['pipeline']}, not {pipeline})",
            path=out_dir,
            hint="give another --out folder (or delete this one)",
        )


def check_settings(
    out_dir: Path, settings: dict, resume: bool, compare: Iterable[str] | None = None, pipeline: str | None = None
) -> None:
    """Write ``run.json`` (``settings`` and the ``pipeline`` that writes the folder); first refuse a folder that
    another pipeline wrote, and, with ``resume``, one whose earlier run's settings differ (``compare``: the keys
    that must match, default all)."""
    path = out_dir / RUN_FILE
    old = None
    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            if resume:
                raise InputError(
                    f"cannot resume: unreadable {RUN_FILE} ({exc})",
                    path=path,
                    hint="use a new --out folder or drop --resume",
                ) from None
        old = old if isinstance(old, dict) else None
    _refuse_other_pipeline(out_dir, old, pipeline)
    if resume and old is not None:
        if "schema_version" in settings and old.get("schema_version", 1) != settings["schema_version"]:
            raise InputError(
                f"cannot resume: the records in this folder are of schema version "
                f"{old.get('schema_version', 1)}, this version writes {settings['schema_version']}",
                path=out_dir,
                hint="use a new --out folder or drop --resume",
            )
        keys = list(compare) if compare is not None else sorted((set(old) | set(settings)) - {"pipeline"})
        new = json.loads(json.dumps(settings, default=str))  # compare as the file would store it
        diff = [k for k in keys if old.get(k) != new.get(k)]
        if diff:
            raise InputError(
                f"cannot resume: the run in this folder used a different {', '.join(diff)}",
                path=out_dir,
                hint="use a new --out folder or drop --resume",
            )
    stored = {**settings, "pipeline": pipeline} if pipeline is not None else settings
    atomic_write_text(path, json.dumps(stored, indent=2, ensure_ascii=False, default=str))


def run_job(
    job: Job,
    *,
    out_dir: str | Path,
    logs: tuple[str, ...],
    key_field: str,
    settings: dict,
    compare: Iterable[str] | None = None,
    options: RunOptions = RunOptions(),
    warn: Callable[[str], None] | None = None,
    pipeline: str | None = None,
) -> tuple[dict, Records]:
    """Run ``job`` as ``options`` say; returns (summary, records in item order). See the module docstring.

    ``logs``: file names under ``out_dir``, the main log first, then one per related list of :class:`Output`.
    ``settings``: what ``run.json`` records; ``compare``: the keys of it a resumed run must match (default all).
    ``warn(line)`` gets what the run reports about its input and folder (duplicate keys, unreadable log lines,
    a killed run's lock taken over), by the time ``finish`` runs. ``pipeline``: the name recorded in run.json
    (default: the main log's); a folder that another pipeline wrote is refused.
    Items whose record ``job.unfinished`` calls unfinished (exports that failed to write) get their record, and
    the run ends, once ``finish`` has run, with :class:`ExportFailedError` (a resumed run redoes them).
    """
    out_dir = Path(out_dir)
    warn = warn or (lambda line: None)
    with hold_folder(out_dir, warn):
        check_settings(out_dir, settings, options.resume, compare, pipeline or Path(logs[0]).stem)
        return _run_held(job, out_dir, logs, key_field, options, warn)


def _run_held(
    job: Job, out_dir: Path, logs: tuple[str, ...], key_field: str, options: RunOptions, warn: Callable[[str], None]
) -> tuple[dict, Records]:
    resume, limit, progress = options.resume, options.limit, options.progress
    remove_stale_tmp(out_dir, recursive=True)  # a killed run's temporaries: the folder is held, none is in use
    paths = [out_dir / name for name in logs]
    index = _Index(len(logs) - 1)
    with ExitStack() as stack:
        main = stack.enter_context(RunLog(paths[0], key_field, resume=resume))
        related = [stack.enter_context(RunLog(p, key_field, resume=resume)) for p in paths[1:]]
        done: dict[str, int] = {}
        spans: list[dict[str, tuple[int, int]]] = []
        if resume:
            done, spans = _read_back(main, related, options.skip_bad, warn, job.unfinished)
        empty = (0, 0)
        seen: set[str] = set()
        duplicates, named, unnamed = 0, {}, False

        def pending() -> Iterator[tuple[int, Any]]:
            nonlocal duplicates, unnamed
            items = job.items if limit is None else itertools.islice(job.items, limit)
            for position, item in enumerate(items):
                k = job.key(item)
                if k in seen:
                    duplicates += 1
                    if len(named) < _NAMED_DUPLICATES:
                        named[k] = None
                    unnamed = unnamed or k not in named
                    if progress is not None:
                        progress(k, DUPLICATE_SKIPPED)
                    continue
                seen.add(k)
                if k in done:
                    with interrupts_held():
                        index.add(position, done.pop(k), [s.get(k, empty) for s in spans])
                    if progress is not None:
                        progress(k, FINISHED_EARLIER)
                else:
                    yield position, item
            if duplicates:
                more = ", …" if unnamed else ""
                warn(
                    f"{duplicates} duplicate key(s) in the input, those items skipped (the first is kept): "
                    f"{', '.join(named)}{more}"
                )

        in_flight: dict[int, tuple[int, Any]] = {}

        def submitted() -> Iterator[Any]:
            for n, (position, item) in enumerate(pending()):
                in_flight[n] = (position, item)
                yield item

        executor = options.executor or SerialExecutor()
        next_write = 0.0
        failed_exports: list[str] = []
        try:
            for result in executor.map(job.task, submitted(), job.aligner, *job.shared):
                position, item = in_flight.pop(result.index)
                out = result.value if result.error is None else job.failed(item, f"task failed: {result.error}")
                with interrupts_held():  # a record on disk is a record in the outputs written on the way out
                    item_spans = [log.append_many(rows) for log, rows in zip(related, out.related)]
                    index.add(position, main.append(out.record), item_spans)
                if why := job.unfinished(out.record):
                    failed_exports.append(f"{job.key(item)}: {why}")
                if progress is not None:
                    progress(job.key(item), str(out.record.get("status", "")))
                if time.monotonic() >= next_write:
                    t0 = time.monotonic()
                    job.finish(Records(paths, index))
                    next_write = time.monotonic() + 10 * (time.monotonic() - t0)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM (geoloc.errors.Interrupted): the outputs of what finished
            _add_leftovers(index, done, spans)
            job.finish(Records(paths, index))
            raise
        _add_leftovers(index, done, spans)
    records = Records(paths, index)
    summary = job.finish(records)
    if failed_exports:
        raise ExportFailedError(
            f"{len(failed_exports)} item(s) could not be finished (first: {failed_exports[0]})",
            path=out_dir,
            hint="free space or fix the cause, then rerun with --resume: those items are redone",
        )
    return summary, records


def _add_leftovers(index: _Index, done: dict[str, int], spans: list[dict]) -> None:
    """Records of an earlier run whose items were not reached in this input (another --limit, an interrupted
    run) stay in the outputs, last, in log order."""
    for n, (k, off) in enumerate(sorted(done.items(), key=lambda kv: kv[1])):
        index.add(_LEFTOVER + n, off, [s.get(k, (0, 0)) for s in spans])


def _read_back(
    main: RunLog, related: list[RunLog], skip_bad: bool, warn, unfinished: Callable[[dict], str]
) -> tuple[dict, list[dict]]:
    """The finished items of a resumed run (key → offset of its record) and their related rows' byte ranges, the
    logs checked whole (see :meth:`RunLog.read_back`) and cleaned; one warning line per kind of line dropped."""
    torn = {log.path.name: n for log in (main, *related) if (n := log.unreadable())}
    redo = sum(1 for _, r in main.scan() if unfinished(r))
    done, duplicates = main.read_back(lambda r: not unfinished(r), skip_bad)
    spans = [log.keep_only(done, skip_bad) for log in related]
    bad = set().union(*(log.bad_keys for log in related))
    done = {k: off for k, off in done.items() if k not in bad}  # an item with an invalid related row runs again
    if torn:
        where = ", ".join(f"{v} in {k}" for k, v in torn.items())
        warn(
            f"resume: {sum(torn.values())} unreadable log line(s) skipped ({where}): treated as torn, "
            f"items without a record run again"
        )
    skipped = [f"{log.path.name} line {n}" for log in (main, *related) for n in log.skipped]
    if skipped:
        more = ", …" if len(skipped) > _NAMED_DUPLICATES else ""
        warn(
            f"resume: {len(skipped)} invalid record(s) skipped ({', '.join(skipped[:_NAMED_DUPLICATES])}{more}): "
            f"their items run again"
        )
    if duplicates:
        named = list(dict.fromkeys(duplicates))
        more = ", …" if len(named) > _NAMED_DUPLICATES else ""
        warn(
            f"resume: {len(duplicates)} duplicate record(s) in {main.path.name} "
            f"({', '.join(named[:_NAMED_DUPLICATES])}{more}): the last of each key is kept"
        )
    if redo:
        warn(f"resume: {redo} unfinished item(s) (exports not written) run again")
    return done, spans
