"""``geoloc bench``: every aligner scored as a dense registration system on a LEVIR-GM split."""

from __future__ import annotations

import json
from typing import List, Optional

import typer

from geoloc.aligners.registry import resolve_device
from geoloc.cli.common import (
    DeviceOpt,
    FormatOpt,
    LevirGMDataOpt,
    LimitOpt,
    Method,
    MethodOpt,
    NoReportOpt,
    OutOpt,
    OutputFormat,
    PlotOpt,
    QuietOpt,
    ThresholdOpt,
    check_device,
    err_console,
    handle_errors,
    plot_dir,
    print_json,
    progress_bar,
)
from geoloc.cli.report import finish_run
from geoloc.errors import InputError, UnknownNameError
from geoloc.evaluation import report
from geoloc.evaluation.runner import BenchConfig, run_benchmark, summarize
from geoloc.levirgm.dataset import LevirGMDataset
from geoloc.levirgm.make import SplitPlan, default_cache_dir, make_dataset
from geoloc.run.atomicio import atomic_write_text
from geoloc.run.compute_threads import compute_threads


@handle_errors
def bench_command(
    data: LevirGMDataOpt = None,
    split: str = typer.Option("test", "--split", help="Split to score."),
    aligners: str = typer.Option("sift,sift-nn,orb,akaze", "--aligners", help="Comma-separated aligner names."),
    limit: LimitOpt = None,
    fmt: FormatOpt = OutputFormat.table,
    plot: PlotOpt = False,
    out: OutOpt = None,
    model: str = typer.Option("homography", "--model", help="Robust model before the TPS: homography|affine."),
    method: MethodOpt = Method.ransac,
    threshold: ThresholdOpt = 5.0,
    min_inliers: int = typer.Option(8, "--min-inliers", min=3, help="Fewer inliers: the pair is failed."),
    device: DeviceOpt = "auto",
    options: Optional[List[str]] = typer.Option(
        None,
        "--aligner-option",
        help="NAME:KEY=VALUE, an aligner config field (repeatable), e.g. loretta:weights=best.pt.",
    ),
    n_default: int = typer.Option(24, "--n-default", min=1, help="Size of the generated default test split."),
    n_threads: Optional[int] = typer.Option(
        None,
        "--compute-threads",
        min=1,
        help="OpenCV and torch compute threads of every aligner, so that their times compare (default: as "
        "installed; OpenCV then takes every core whatever OMP_NUM_THREADS says).",
    ),
    quiet: QuietOpt = False,
    no_report: NoReportOpt = False,
):
    """PCK@1/2/3/5/10, AUC and matcher time per aligner, with a robustness breakdown; with --out: results.json,
    pairs.jsonl, table.md and report.html there (and plots/pck.png with --plot). Without --data: a small test
    split (--n-default pairs) generated once into the cache."""
    check_device(device)
    plots = plot_dir(out, plot)
    aligner_configs: dict = {}
    for spec in options or []:
        name, sep1, rest = spec.partition(":")
        key, sep2, value = rest.partition("=")
        if not (sep1 and sep2 and name and key):
            raise InputError(f"--aligner-option expects NAME:KEY=VALUE, got {spec!r}")
        try:
            aligner_configs.setdefault(name.strip(), {})[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            aligner_configs.setdefault(name.strip(), {})[key.strip()] = value
    names = [a.strip() for a in aligners.split(",") if a.strip()]
    if not names:
        raise UnknownNameError("no aligner given", hint="e.g. --aligners sift,orb")
    cfg = BenchConfig.from_dict(
        {"model": model, "method": method.value, "threshold": threshold, "min_inliers": min_inliers}
    )
    if data is None:
        if split != "test":
            raise typer.BadParameter(f"the generated default data has only the test split, not {split!r}: give --data")
        data = default_cache_dir() / f"bench-default-n{n_default}"
        if not (data / "test" / "pairs.jsonl").is_file():
            err_console.print(f"no --data: generating {n_default} test pairs into {data}", highlight=False)
            with progress_bar("pairs", n_default, enabled=not quiet) as advance:
                make_dataset(data, SplitPlan(0, 0, n_default), progress=advance)
    ds = LevirGMDataset(data, split)
    pairs = [ds[i] for i in range(len(ds) if limit is None else min(limit, len(ds)))]
    with progress_bar("bench", len(pairs) * len(names), enabled=not quiet) as advance:
        results = run_benchmark(
            pairs,
            names,
            cfg,
            device=resolve_device(device),
            aligner_configs=aligner_configs,
            progress=advance,
            threads=n_threads,
        )
    summary = summarize(results)
    summary.update(
        data=str(data),
        split=split,
        n_pairs=len(pairs),
        config=cfg.to_dict(),
        aligner_options=aligner_configs,
        compute_threads=threads_used(n_threads),
    )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "results.json", json.dumps(summary, indent=2, default=float))
        atomic_write_text(out / "pairs.jsonl", "".join(json.dumps(r.to_dict(), default=float) + "\n" for r in results))
        atomic_write_text(out / "table.md", report.markdown_table(summary))
        if plots is not None:
            report.plot_pck(summary, plots / "pck.png")
        finish_run(out, no_report, stac=False)
    if fmt == OutputFormat.json:
        print_json(summary)
    else:
        from rich.console import Console

        console = Console()
        console.print(report.main_table(summary, f"LEVIR-GM {split} ({len(pairs)} pairs, {data})"))
        for t in report.breakdown_tables(summary):
            console.print(t)


def threads_used(requested: int | None) -> dict:
    """The compute threads the aligners ran with: OpenCV's and torch's (None when no aligner imported torch),
    the requested count for each where one was asked for."""
    used = compute_threads()
    return {k: None if v is None else requested or v for k, v in used.items()}


def register(app: typer.Typer) -> None:
    app.command("bench")(bench_command)
