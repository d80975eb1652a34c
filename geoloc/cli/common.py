"""Shared CLI plumbing: stderr console, one-line errors with exit codes, progress bars, output formats, and
the options every pipeline command shares, declared once (``Annotated`` types; a command gives the default).

Conventions: data goes to stdout, logs and progress to stderr; ``--format json`` output is always
parseable; a GeolocError prints one line (``error: <file>: <cause>`` + ``hint: …``) and exits 1;
usage errors exit 2 (typer), with the JSON error on stdout too under ``--format json``; tracebacks only with
``GEOLOC_DEBUG=1``.
"""

from __future__ import annotations

import contextlib
import enum
import errno
import functools
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Annotated, Callable, Iterator, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from typer.core import TyperGroup

from geoloc.config.cascade import parse_chain
from geoloc.config.match import parse_rotation_search
from geoloc.errors import ConfigError, GeolocError, InputError
from geoloc.run.atomicio import jsonable
from geoloc.run.loop import DUPLICATE_SKIPPED, FINISHED_EARLIER, RunOptions, check_pipeline, finished_records

err_console = Console(stderr=True)


class OutputFormat(str, enum.Enum):
    table = "table"
    json = "json"


def debug_enabled() -> bool:
    return os.environ.get("GEOLOC_DEBUG", "") not in ("", "0")


# Usage errors raised inside a command (typer.BadParameter...) must keep click's exit code 2. Typer ≥ 0.26
# bundles its own click, so the base classes are found through typer rather than imported.
_CLICK_EXCEPTION = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
_USAGE_ERROR = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


_FULL = "free space on that disk, then rerun with --resume: the finished items are kept"
_NOT_WRITABLE = "give an --out folder you can write to"
#: What to do about the OS errors an output write meets.
_OS_HINTS = {
    errno.ENOSPC: _FULL,
    errno.EDQUOT: _FULL,
    errno.EROFS: f"the file system is read-only: {_NOT_WRITABLE}",
    errno.EACCES: f"no permission to write there: {_NOT_WRITABLE}",
    errno.EPERM: f"no permission to write there: {_NOT_WRITABLE}",
}


def fail(message: str, hint: str | None = None, code: int = 1, json_error: dict | None = None):
    """Print ``error: message`` (+ ``hint: …``) on stderr and exit with ``code``.

    ``json_error``: also write ``{"ok": false, "error": json_error}`` on stdout, for ``--format json``
    callers whose stdout must always parse.
    """
    if json_error is not None:
        print_json({"ok": False, "error": json_error})
    err_console.print(f"[red]error:[/red] {escape(message)}", highlight=False, markup=True, soft_wrap=True)
    if hint:
        err_console.print(f"[dim]hint:[/dim] {escape(hint)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def print_warning(line: str) -> None:
    """``warning: line`` on stderr (printed verbatim: file names may look like markup)."""
    err_console.print(f"[yellow]warning:[/yellow] {escape(line)}", highlight=False, soft_wrap=True)


def _wants_json(args, kwargs) -> bool:
    return any(v is OutputFormat.json for v in (*args, *kwargs.values()))


def handle_errors(fn: Callable) -> Callable:
    """Decorator for command functions: GeolocError and OS errors → one line + exit 1.

    When the command was called with ``OutputFormat.json`` the error is also written to stdout as
    ``{"ok": false, "error": {"type", "message", "path", "hint"}}``.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        as_json = _wants_json(args, kwargs)

        def report(exc: BaseException, message: str, path, hint):
            err = {"type": type(exc).__name__, "message": message, "path": path, "hint": hint}
            where = f"{path}: " if path else ""
            fail(f"{where}{message}", hint, json_error=err if as_json else None)

        try:
            return fn(*args, **kwargs)
        except KeyboardInterrupt as exc:
            signum = getattr(exc, "signum", signal.SIGINT)
            name = signal.Signals(signum).name
            fail(
                f"interrupted ({name}): the items that finished are kept, the outputs written from them",
                "rerun with --resume to continue",
                code=128 + signum,
                json_error={"type": "Interrupted", "message": name, "path": None, "hint": None} if as_json else None,
            )
        except (typer.Exit, typer.Abort, _CLICK_EXCEPTION):
            raise
        except GeolocError as exc:
            if debug_enabled():
                raise
            report(exc, exc.message, exc.path, exc.hint)
        except OSError as exc:
            if debug_enabled():
                raise
            report(
                exc,
                str(exc.strerror or exc),
                getattr(exc, "filename", None),
                _OS_HINTS.get(exc.errno, "check the path and permissions"),
            )
        except Exception as exc:  # last resort: still one line, traceback on demand
            if debug_enabled():
                raise
            report(
                exc, f"internal error: {type(exc).__name__}: {exc}", None, "rerun with GEOLOC_DEBUG=1 for the traceback"
            )

    return wrapper


def _json_requested(args) -> bool:
    args = list(args or ())
    return "--format=json" in args or any(a == "--format" and b == "json" for a, b in zip(args, args[1:]))


class JsonUsageErrors(TyperGroup):
    """The app's group: a usage error (exit 2) of a command called with ``--format json`` also writes
    ``{"ok": false, "error": {...}}`` on stdout, so that stdout always parses; click prints the usage on stderr."""

    def make_context(self, info_name, args, parent=None, **extra):
        try:
            ctx = super().make_context(info_name, list(args), parent=parent, **extra)
        except _USAGE_ERROR as exc:
            self._report(exc, args)
            raise
        ctx.meta["geoloc.args"] = list(args)
        return ctx

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except _USAGE_ERROR as exc:
            self._report(exc, ctx.meta.get("geoloc.args"))
            raise

    @staticmethod
    def _report(exc, args) -> None:
        if _json_requested(args):
            sub = exc.ctx.command_path.split()[1:] if exc.ctx is not None else []
            print_json(
                {
                    "ok": False,
                    "error": {
                        "type": type(exc).__name__,
                        "message": exc.format_message(),
                        "path": None,
                        "hint": f"see {' '.join(['geoloc', *sub])} --help",
                    },
                }
            )


def print_json(obj) -> None:
    """Machine-readable output on stdout (numpy values and NaN made JSON-safe)."""
    sys.stdout.write(json.dumps(jsonable(obj), indent=2, ensure_ascii=False) + "\n")
    sys.stdout.flush()


@contextlib.contextmanager
def progress_bar(description: str, total: int | None, enabled: bool = True) -> Iterator[Callable[..., None]]:
    """A rich progress bar on stderr; yields ``advance(n=1, status="")``."""
    if not enabled:
        yield lambda n=1, status="": None
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[status]}"),
        console=err_console,
        transient=False,
    ) as prog:
        task = prog.add_task(description, total=total, status="")

        def advance(n: int = 1, status: str = "") -> None:
            prog.update(task, advance=n, status=status)

        yield advance


@contextlib.contextmanager
def run_progress(description: str, total: int | None, enabled: bool = True) -> Iterator[Callable[[str, str], None]]:
    """A progress bar for a pipeline run; yields the run loop's ``progress(key, status)`` callback."""
    with progress_bar(description, total, enabled) as advance:
        yield lambda key, status: advance(1, f"{key}: {status}")


class Throughput:
    """The items a command ran (not those finished earlier, nor duplicates skipped) over the run's wall time: what
    several items at a time (``--threads``, ``--workers``) buy, which the records' per-item seconds do not show.
    Starts when made; :meth:`counting` wraps the run's ``progress(key, status)``."""

    def __init__(self, executor):
        self.at_a_time = getattr(executor, "workers", None)
        self.items, self.seconds = 0, 0.0
        self._t0 = time.perf_counter()

    def counting(self, progress: Callable[[str, str], None]) -> Callable[[str, str], None]:
        def counted(key: str, status: str) -> None:
            if status not in (FINISHED_EARLIER, DUPLICATE_SKIPPED):
                self.items += 1
            progress(key, status)

        return counted

    def stop(self) -> "Throughput":
        self.seconds = time.perf_counter() - self._t0
        return self

    @property
    def per_second(self) -> float | None:
        return self.items / self.seconds if self.items and self.seconds > 0 else None

    def to_dict(self) -> dict:
        rate = self.per_second
        return {
            "items": self.items,
            "seconds": round(self.seconds, 3),
            "items_per_s": None if rate is None else round(rate, 4),
            "at_a_time": self.at_a_time,
        }

    def line(self, noun: str) -> str:
        """``this run: 18 frames in 13.2 s, 1.37 frames / s, 2 at a time``."""
        rate = self.per_second
        at = f", {self.at_a_time} at a time" if self.at_a_time else ""
        return f"this run: {self.items} {noun} in {self.seconds:.1f} s" + (
            f", {rate:.2f} {noun} / s{at}" if rate is not None else ""
        )


class Cascade(str, enum.Enum):
    first = "first"
    best = "best"


DEVICES = ("auto", "cpu", "cuda")


def check_device(device: str) -> str:
    """``auto``, ``cpu``, ``cuda`` or ``cuda:N``."""
    base, _, index = device.partition(":")
    if base not in DEVICES or (index and (base != "cuda" or not index.isdigit())):
        raise ConfigError(f"--device must be auto, cpu, cuda or cuda:N, not {device!r}")
    if base == "cuda":
        import torch

        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if int(index or 0) >= n:
            seen = f"{n} CUDA device(s)" if n else f"no CUDA device (torch {torch.__version__})"
            raise ConfigError(f"--device {device}: this machine's torch sees {seen}", hint="use --device cpu or auto")
    return device


def _parsed_by(parse: Callable[[str], object]) -> Callable[[str | None], str | None]:
    """A typer callback that keeps a value ``parse`` accepts and makes its ConfigError a usage error."""

    def check(value: str | None) -> str | None:
        if value is not None:
            try:
                parse(value)
            except ConfigError as exc:
                raise typer.BadParameter(exc.message) from None
        return value

    return check


#: The rotation search (geoloc.localization.rotation), for every command that matches.
RotationSearchOpt = Annotated[
    Optional[str],
    typer.Option(
        "--rotation-search",
        callback=_parsed_by(parse_rotation_search),
        help="In-plane turns of the query tried: none, hint, quarter (four 90° turns from the hint), auto (the "
        "angles the aligner needs), or quarter turns from the hint like 0,180. Default: the protocol's "
        "(align: hint).",
    ),
]


def shared_overrides(aligner, cascade, rotation_search, export, export_crs, **more) -> dict:
    """The preset keys the options every pipeline command has override (None: the preset's), and ``more``."""
    return {
        "aligner": aligner,
        "cascade": cascade.value if cascade else None,
        "match.rotation_search": rotation_search,
        "export.formats": export,
        "export.crs": export_crs,
        **more,
    }


def run_options(
    out: Path,
    device: str,
    resume: bool,
    limit: int | None,
    plot: bool,
    skip_bad: bool,
    *,
    executor=None,
    progress: Callable[[str, str], None] | None = None,
) -> RunOptions:
    """The run's options, from the shared options and the ``executor`` and ``progress`` bar the command opened."""
    return RunOptions(
        resume=resume,
        limit=limit,
        skip_bad=skip_bad,
        device=device,
        plot_dir=plot_dir(out, plot),
        progress=progress,
        executor=executor,
    )


def plot_dir(out: Path | None, plot: bool) -> Path | None:
    """``OUT/plots`` with ``--plot`` (None without); ``--plot`` without an output folder is a usage error."""
    if not plot:
        return None
    if out is None:
        raise typer.BadParameter("--plot writes into OUT/plots: give --out too", param_hint="--plot")
    return Path(out) / "plots"


# ------------------------------------------------------------------- options shared by the commands
AlignerOpt = Annotated[
    Optional[str],
    typer.Option(
        "--aligner",
        "-a",
        callback=_parsed_by(parse_chain),
        help="Aligner name (see `geoloc aligners`) or a cascade such as sift+xfeat "
        "(default: the protocol's; align: sift).",
    ),
]
ProtocolOpt = Annotated[str, typer.Option("--protocol", help="Protocol preset name or .toml path.")]


def finite(value: float | None) -> float | None:
    """Option callback: a number option must be finite (click's ranges let ``inf`` and ``nan`` through)."""
    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"must be a finite number, got {value}")
    return value


def _out_folder(value: Path | None) -> Path | None:
    if value is not None and str(value) in ("", "."):
        raise typer.BadParameter("give the output folder a name (not empty, not the current directory)")
    return value


OutOpt = Annotated[Optional[Path], typer.Option("--out", callback=_out_folder, help="Output folder.")]
ResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume", help="Skip items already finished in --out (refused when the earlier run used other settings)."
    ),
]
OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Discard the finished results of an earlier run in --out and start again (without it, or --resume, "
        "a folder holding finished results is refused).",
    ),
]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]


class Method(str, enum.Enum):
    """Robust estimators (:func:`geoloc.geometry.verify.estimate_homography`)."""

    magsac = "magsac"
    ransac = "ransac"
    lmeds = "lmeds"


MethodOpt = Annotated[Optional[Method], typer.Option("--method", help="Robust estimator of the geometric model.")]
ThresholdOpt = Annotated[
    Optional[float],
    typer.Option("--threshold", min=0.01, callback=finite, help="Inlier threshold, in reference pixels."),
]
SkipBadRecordsOpt = Annotated[
    bool,
    typer.Option(
        "--skip-bad-records",
        help="With --resume: skip log lines that are not valid records (counted in a warning); their items run again.",
    ),
]


def check_rerun(out: Path, resume: bool, overwrite: bool, pipeline: str) -> None:
    """Refuse a folder of another pipeline, and a run over an earlier run's finished results in ``out`` without
    ``--resume`` or ``--overwrite``; with ``--overwrite`` say what is discarded."""
    if resume and overwrite:
        raise typer.BadParameter("--resume continues the earlier run, --overwrite discards it: give one")
    check_pipeline(out, pipeline)
    if resume:
        return
    found = finished_records(out)
    if not found:
        return
    n, where = sum(found.values()), ", ".join(f"{v} in {k}" for k, v in found.items())
    if overwrite:
        print_warning(f"--overwrite: {n} finished record(s) of the earlier run in {out} discarded ({where})")
        return
    raise InputError(
        f"this folder holds {n} finished result(s) of an earlier run ({where})",
        path=out,
        hint="--resume continues that run, --overwrite discards its results",
    )


PlotOpt = Annotated[bool, typer.Option("--plot", help="Write PNG plots into OUT/plots.")]
FormatOpt = Annotated[OutputFormat, typer.Option("--format", help="Output as a table (rich) or JSON (stdout).")]
DeviceOpt = Annotated[str, typer.Option("--device", help="auto, cpu, cuda or cuda:N.")]
NoReportOpt = Annotated[
    bool,
    typer.Option(
        "--no-report", help="Do not write OUT/report.html (the interactive map report) at the end of the run."
    ),
]
#: A LEVIR-GM dataset (``geoloc bench``, ``geoloc train``); ``geoloc uav --data`` is a UAV dataset, its own option.
LevirGMDataOpt = Annotated[
    Optional[Path], typer.Option("--data", help="LEVIR-GM dataset folder (data_specs/levirgm_pair.md).")
]
LimitOpt = Annotated[
    Optional[int],
    typer.Option("--limit", min=0, help="Only the first N items of the input (items finished earlier included)."),
]
WorkersOpt = Annotated[
    Optional[int], typer.Option("--workers", min=1, help="Run items on a local Dask cluster of N worker processes.")
]
ThreadsOpt = Annotated[
    Optional[int],
    typer.Option(
        "--threads",
        min=1,
        help="Items run at a time on threads of this process (default: one per core, at most 8; 1: one by one).",
    ),
]
SchedulerOpt = Annotated[
    Optional[str], typer.Option("--scheduler", help="Run items on the Dask cluster at ADDRESS (tcp://host:8786).")
]
CascadeOpt = Annotated[
    Optional[Cascade],
    typer.Option(
        "--cascade", help="With --aligner a+b: first accepted (cheap first) or best score (default: the preset's)."
    ),
]
ExportOpt = Annotated[
    Optional[str],
    typer.Option(
        "--export",
        help="GIS files per localized item in OUT/exports: geotiff (COG + GCP VRT + QGIS .points), "
        "or none (default: the preset's [export]).",
    ),
]
ExportCrsOpt = Annotated[
    Optional[str],
    typer.Option(
        "--export-crs", help="CRS of the exported GeoTIFFs, e.g. EPSG:32633 or EPSG:3857 (default: the reference's)."
    ),
]
