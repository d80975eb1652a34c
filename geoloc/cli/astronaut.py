"""``geoloc astronaut``: localize astronaut photos against retrieved satellite candidates, or (``--basemap``)
against the windows of a basemap that the photo's nadir point and lens allow (:mod:`geoloc.astronaut.search`).

Exit codes: 0 when every query was processed (even when some were not localized or had bad
input, which the logs and summary report); 1 on fatal errors (unknown aligner or protocol,
unreadable dataset, aligner unavailable, a calibration split that overlaps the evaluated one,
a --resume that does not match the earlier run); 2 on command-line syntax errors (typer).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from geoloc.astronaut.dataset import load_dataset
from geoloc.astronaut.evaluate import format_cell
from geoloc.astronaut.pipeline import run_astronaut
from geoloc.astronaut.pipeline_spec import PIPELINE
from geoloc.astronaut.protocol import Protocol
from geoloc.astronaut.search import SearchSettings, load_photos, run_search
from geoloc.cli.common import (
    AlignerOpt,
    CascadeOpt,
    DeviceOpt,
    ExportCrsOpt,
    ExportOpt,
    FormatOpt,
    LimitOpt,
    NoReportOpt,
    OutOpt,
    OutputFormat,
    OverwriteOpt,
    PlotOpt,
    ProtocolOpt,
    ResumeOpt,
    RotationSearchOpt,
    SchedulerOpt,
    SkipBadRecordsOpt,
    ThreadsOpt,
    WorkersOpt,
    check_device,
    check_rerun,
    err_console,
    handle_errors,
    print_json,
    print_warning,
    run_options,
    run_progress,
    shared_overrides,
)
from geoloc.cli.report import finish_run
from geoloc.config.protocol import resolve_protocol
from geoloc.demo.astronaut import ensure_demo
from geoloc.run.lock import hold_folder
from geoloc.run.parallel import open_executor


@handle_errors
def astronaut_command(
    queries: Annotated[
        Optional[Path],
        typer.Option(
            "--queries",
            help="EarthMatch folder (one folder per query), a queries.csv manifest, or a folder holding "
            "one. Default: the demo set.",
        ),
    ] = None,
    aligner: AlignerOpt = None,
    cascade: CascadeOpt = None,
    rotation_search: RotationSearchOpt = None,
    protocol: ProtocolOpt = "earthmatch-aims",
    out: OutOpt = Path("out/astronaut"),
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    skip_bad_records: SkipBadRecordsOpt = False,
    plot: PlotOpt = False,
    fmt: FormatOpt = OutputFormat.table,
    device: DeviceOpt = "auto",
    calibrate_on: Annotated[
        Optional[Path],
        typer.Option(
            "--calibrate-on", help="Calibration split (never the evaluated one): fit the acceptance threshold on it."
        ),
    ] = None,
    limit: LimitOpt = None,
    workers: WorkersOpt = None,
    threads: ThreadsOpt = None,
    scheduler: SchedulerOpt = None,
    export: ExportOpt = None,
    export_crs: ExportCrsOpt = None,
    no_report: NoReportOpt = False,
    basemap: Annotated[
        Optional[Path],
        typer.Option(
            "--basemap",
            help="Search mode: find each photo's candidates on this basemap (a GDAL raster: GeoTIFF, COG, "
            "VRT; or an XYZ tile folder z/x/y.jpg) from its nadir point and lens, no retrieval.",
        ),
    ] = None,
    top_k: Annotated[int, typer.Option("--top-k", min=1, help="Search mode: windows verified per photo.")] = 10,
    max_tilt: Annotated[
        float,
        typer.Option("--max-tilt", min=1.0, max=89.0, help="Search mode: largest look angle from nadir (degrees)."),
    ] = 50.0,
):
    """Verify retrieved candidates (or, with --basemap, search them), localize each photo's footprint, report
    AIMS-subset success rates."""
    check_device(device)
    if basemap is not None and queries is None:
        raise typer.BadParameter("the search mode (--basemap) needs the photos", param_hint="--queries")
    preset = resolve_protocol(  # a wrong preset is refused before anything is written
        Protocol,
        protocol,
        shared_overrides(aligner, cascade, rotation_search, export, export_crs),
    )
    with hold_folder(out, print_warning):  # before the demo set, the cluster and the run: one run per folder
        check_rerun(out, resume, overwrite, "astronaut")
        if queries is None:
            demo_dir = out / "demo-data"
            err_console.print(f"[dim]no --queries: using the demo set in {demo_dir} (generated once)[/dim]")
            queries = ensure_demo(demo_dir)
        dataset = load_dataset(queries) if basemap is None else load_photos(queries)
        n = len(dataset.queries) if limit is None else min(limit, len(dataset.queries))
        with (
            open_executor(workers, scheduler, threads) as executor,
            run_progress("astronaut", n, enabled=fmt is OutputFormat.table) as progress,
        ):
            options = run_options(
                out, device, resume, limit, plot, skip_bad_records, executor=executor, progress=progress
            )
            if basemap is None:
                result = run_astronaut(dataset, preset, out_dir=out, calibrate_on=calibrate_on, options=options)
            else:
                settings = SearchSettings(top_k=top_k, max_tilt_deg=max_tilt)
                result = run_search(
                    dataset, basemap, preset, out_dir=out, settings=settings, calibrate_on=calibrate_on, options=options
                )
        for w in result.warnings:
            print_warning(w)
        finish_run(out, no_report, stac=preset.export.enabled)
        if fmt is OutputFormat.json:
            print_json(result.summary)
            return
        _print_table(result.summary, out)


def _print_table(summary: dict, out: Path) -> None:
    console = Console()
    rule = (
        f"threshold {summary['threshold']:.4g} inliers"
        if summary["threshold_source"] == "protocol"
        else "calibrated acceptance"
    ) + f" ({summary['threshold_source']})"
    table = Table(title=f"Success rate — {summary['aligner']}, protocol {summary['protocol']['name']}, {rule}")
    table.add_column("subset")
    table.add_column("over localizable", justify="right")
    table.add_column("over all", justify="right")
    for row in summary["subsets"]:
        loc, al = row["localizable"], row["all"]
        table.add_row(row["subset"], format_cell(loc["success"], loc["n"]), format_cell(al["success"], al["n"]))
    console.print(table)
    status = ", ".join(f"{v} {k}" for k, v in sorted(summary["query_status"].items()))
    console.print(f"{summary['queries']} queries: {status}; {summary['localizable']} localizable")
    if summary.get("iou"):
        console.print(
            f"IoU mean {summary['iou']['mean']:.3f} (n={summary['iou']['n']}); centre error median "
            f"{summary['centre_error_m']['median']:.0f} m"
        )
    if summary["queries"]:
        console.print(
            f"{summary['seconds_per_query']:.2f} s/query, {summary['aligner_seconds_per_query']:.2f} aligner-s/query"
        )
    if summary.get("search"):
        s = summary["search"]
        recall = ", ".join(f"@{k} {v:.0%}" for k, v in s["recall_at"].items() if v is not None)
        console.print(
            f"search: {s['photos']} photos, median {s['windows']['median']:g} windows each, "
            f"{s['seconds_per_photo']:.2f} s/photo" + (f"; recall {recall} (n={s['with_truth']})" if recall else "")
        )
    for reason, k in sorted(summary["query_errors"].items()):
        console.print(f"[yellow]{k} × error:[/yellow] {reason}", highlight=False)
    exports = ", exports/" if summary.get("export", {}).get("formats") else ""
    names = (PIPELINE.geojson, PIPELINE.gpkg, *PIPELINE.logs, PIPELINE.summary)
    searched = ", search/" if summary.get("search") else ""
    console.print(
        f"[dim]results in {out}: {', '.join(n for n in names if (out / n).exists())}{exports}{searched}[/dim]"
    )


def register(app: typer.Typer) -> None:
    app.command("astronaut")(astronaut_command)
