"""``geoloc uav``: localize UAV frames in satellite tiles (UAVLoc-M3 protocol), or run the embedded demo.

With ``--data`` it reads the regions found there (UAVLoc-M3 release layout, UAV-VisLoc, or any
drone/ + georeferenced satellite/ folder); without it, a demo region is generated once from real
imagery (cached) and run. Outputs: ``--out``/frames.jsonl, uav.geojson, summary.json, overview PNGs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, List, Optional

import typer
from rich.console import Console
from rich.table import Table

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
    Throughput,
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
from geoloc.demo.uav import demo_config, ensure_demo
from geoloc.errors import InputError
from geoloc.run.lock import hold_folder
from geoloc.run.parallel import open_executor
from geoloc.uav.pipeline import GEOJSON_NAME, GPKG_NAME, LOG_NAME, SUMMARY_NAME, open_regions, run_uav
from geoloc.uav.protocol import UavProtocol
from geoloc.uav.tiles import load_table, shipped_table


def _fmt(v, spec: str = ".1f", unit: str = "") -> str:
    return "–" if v is None else f"{v:{spec}}{unit}"


def _table(summary: dict, thresholds, throughput: str) -> None:
    """Metrics as rows, regions as columns (fits a terminal whatever the number of thresholds), then the run's own
    ``throughput`` line."""
    t = Table(title="UAV localization (UAVLoc-M3 protocol)", title_justify="left")
    t.add_column("metric")
    for name in summary:
        t.add_column(name, justify="right")
    rows = [
        ("frames", lambda s: str(s["frames"])),
        ("attempted (reached alignment)", lambda s: str(s["attempted"])),
        ("valid alignments", lambda s: f"{s['valid']} ({_fmt(s['valid_rate'])} %)"),
        ("median correspondences", lambda s: _fmt(s["median_correspondences"], ".0f")),
        ("median inlier ratio", lambda s: _fmt(s["median_inlier_ratio"], ".3f")),
        ("median centre error (m)", lambda s: _fmt(s["centre_error"]["median_m"], ".2f")),
        *[(f"centre within {x:g} m (%)", lambda s, x=x: _fmt(s["accuracy_pct"].get(f"{x:g}"))) for x in thresholds],
        ("median GPS error (m)", lambda s: _fmt(s["gps_error"]["median_m"], ".2f")),
        *[(f"GPS within {x:g} m (%)", lambda s, x=x: _fmt(s["gps_accuracy_pct"].get(f"{x:g}"))) for x in thresholds],
        ("frames / s, one at a time", lambda s: _fmt(s["fps"], ".2f")),
        ("by status", lambda s: ", ".join(f"{k} {v}" for k, v in s["status"].items())),
    ]
    for label, fn in rows:
        t.add_row(label, *[fn(s) for s in summary.values()])
    Console().print(t)
    Console().print(throughput, highlight=False)


def _demo_region(regions: list[str]) -> str | None:
    """The demo region's name; a real UAVLoc-M3 region asked for without --data is an error."""
    if len(regions) > 1:
        raise typer.BadParameter("the demo has one region: give at most one --region")
    demo = demo_config().region
    real = {name.lower(): name for name in shipped_table()}
    if regions and regions[0].lower() in real:
        raise InputError(
            f"{real[regions[0].lower()]} is a UAVLoc-M3 region and needs its data",
            hint=f"pass --data <the folder holding {real[regions[0].lower()]}>; without --data "
            f"the demo region {demo} runs (omit --region)",
        )
    return regions[0] if regions else None


@handle_errors
def uav_command(
    region: Annotated[
        Optional[List[str]],
        typer.Option(
            "--region", "-r", help="Region name(s) under --data (default: all); names the demo region without --data."
        ),
    ] = None,
    data: Annotated[
        Optional[Path], typer.Option("--data", help="Dataset root (or one region folder). Default: the demo region.")
    ] = None,
    aligner: AlignerOpt = None,
    cascade: CascadeOpt = None,
    protocol: ProtocolOpt = "uavloc-m3",
    out: OutOpt = Path("out/uav"),
    resume: ResumeOpt = False,
    overwrite: OverwriteOpt = False,
    skip_bad_records: SkipBadRecordsOpt = False,
    plot: PlotOpt = False,
    fmt: FormatOpt = OutputFormat.table,
    device: DeviceOpt = "auto",
    crop_size: Annotated[
        Optional[int], typer.Option("--crop-size", help="Crop side in tile pixels (default: the protocol's).")
    ] = None,
    yaw_prior: Annotated[
        Optional[bool],
        typer.Option(
            "--yaw-prior/--no-yaw-prior",
            help="Rotate frames north-up by their yaw before matching (frames without yaw get a rotation search).",
        ),
    ] = None,
    rotation_search: RotationSearchOpt = None,
    limit: LimitOpt = None,
    tile_table: Annotated[
        Optional[Path], typer.Option("--tile-table", help="Extra tile corner table (JSON, data_specs/uav.md).")
    ] = None,
    workers: WorkersOpt = None,
    threads: ThreadsOpt = None,
    scheduler: SchedulerOpt = None,
    export: ExportOpt = None,
    export_crs: ExportCrsOpt = None,
    no_report: NoReportOpt = False,
):
    """Localize UAV frames in satellite tiles: GPS crop → aligner → homography → centre, footprint, metrics."""
    check_device(device)
    own = {"localize.crop_size": crop_size, "localize.yaw_prior": yaw_prior}
    shared = shared_overrides(aligner, cascade, rotation_search, export, export_crs, **own)
    settings = resolve_protocol(UavProtocol, protocol, shared)
    if tile_table is not None:
        load_table(tile_table)  # a missing or bad table is an error, not a region skipped
    regions = list(region or [])
    if data is None:
        cfg = demo_config(region=_demo_region(regions))
        err_console.print(f"[dim]no --data: using the demo region {cfg.region!r} (generated once, cached)[/dim]")
        data = ensure_demo(cfg)
        regions = [cfg.region]
    opened = open_regions(data, regions, tile_table)
    total = opened.frames if limit is None else min(opened.frames, limit)
    with hold_folder(out, print_warning):
        check_rerun(out, resume, overwrite, "uav")
        with (
            open_executor(workers, scheduler, threads) as executor,
            run_progress("frames", total, enabled=fmt is OutputFormat.table) as progress,
        ):
            clock = Throughput(executor)
            options = run_options(
                out, device, resume, limit, plot, skip_bad_records, executor=executor, progress=clock.counting(progress)
            )
            result = run_uav(opened, out, settings, options=options)
            clock.stop()
    finish_run(
        out,
        no_report,
        stac=settings.export.enabled,
        references=[t.raster for r in opened.regions for t in r.tiles.tiles],
    )
    for w in result.warnings:
        print_warning(w)
    if fmt == OutputFormat.json:
        print_json(
            {
                "aligner": settings.aligner,
                "data": str(data),
                "out": str(result.out_dir),
                "regions": result.summary,
                "warnings": result.warnings,
                "plots": [str(p) for p in result.plots],
                "run": clock.to_dict(),
            }
        )
    else:
        _table(result.summary, settings.evaluation.thresholds_m, clock.line("frames"))
        written = [n for n in (LOG_NAME, GEOJSON_NAME, GPKG_NAME, SUMMARY_NAME) if (result.out_dir / n).exists()]
        err_console.print(
            f"[dim]results: {result.out_dir}/{', '.join(written)}"
            + (", exports/" if settings.export.enabled else "")
            + (f"; plots: {', '.join(p.name for p in result.plots)}" if result.plots else "")
            + "[/dim]",
            highlight=False,
        )


def register(app: typer.Typer) -> None:
    app.command("uav")(uav_command)
