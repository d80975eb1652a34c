"""The UAV run: regions → frames → tile → crop → aligner → homography → records, metrics, GeoJSON, plots.

Outputs in ``out_dir``: ``frames.jsonl`` (one record per frame, written as each finishes; at the end rewritten
with each frame's ``smoothed`` position from the sequence step, :mod:`geoloc.uav.sequence`), ``matches/`` (each
placed frame's inlier sample, :mod:`geoloc.export.matches`), ``uav.geojson``
and ``summary.json`` (rebuilt from the log in frame order), ``<region>_overview.png`` with ``plot``. The run
goes through :func:`geoloc.run.loop.run_job`: with ``resume`` the frames already in ``frames.jsonl`` are
skipped, and a folder whose earlier run used another aligner, aligner config, localization settings,
dataset or tile table is refused.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from shapely.geometry import mapping

from geoloc.aligners.registry import resolve_device
from geoloc.errors import GeolocError, RasterReadError
from geoloc.export.item import Exporter, export_failed
from geoloc.export.matches import write_inliers
from geoloc.localization.acceptance import AcceptancePolicy
from geoloc.localization.cascade import AlignerSpec
from geoloc.localization.record import SCHEMA_VERSION, PlacedFit, Status, distance_m, placed_fields, status_fields
from geoloc.run.atomicio import atomic_write_text, jsonable
from geoloc.run.lock import hold_folder
from geoloc.run.loop import Job, Output, Records, RunOptions, RunResult, run_job
from geoloc.run.parallel import SerialExecutor
from geoloc.uav.frames import Frame, Region
from geoloc.uav.localize import NO_YAW_ROTATIONS, gps_pixel, localize_frame, read_frame
from geoloc.uav.metrics import summarize
from geoloc.uav.outputs import write_outputs, write_smoothed
from geoloc.uav.pipeline_spec import PIPELINE
from geoloc.uav.plot import plot_region
from geoloc.uav.protocol import UavProtocol
from geoloc.uav.region import Regions, open_regions
from geoloc.uav.sequence import smoothed_fields

LOG_NAME, GEOJSON_NAME, GPKG_NAME, SUMMARY_NAME = PIPELINE.log, PIPELINE.geojson, PIPELINE.gpkg, PIPELINE.summary
#: run.json keys that must match for ``--resume``.
RESUME_KEYS = ("aligner", "aligner_config", "match", "localize", "acceptance", "data", "tile_table")


def _base_record(region: Region, frame: Frame, aligner_name: str) -> dict:
    return {
        "key": frame.key,
        "region": region.name,
        "id": frame.id,
        "flight": frame.flight,
        "image": str(frame.path),
        "aligner": aligner_name,
        "gps_source": frame.gps_source,
        "gps": [frame.lon, frame.lat] if frame.has_gps else None,
        "alt": frame.alt,
        "roll": frame.roll,
        "pitch": frame.pitch,
        "yaw": frame.yaw,
        "valid": False,
        "matches": 0,
        **({"time": frame.time} if frame.time else {}),
    }


def process_frame(
    region: Region,
    frame: Frame,
    aligner,
    protocol: UavProtocol,
    exporter: Exporter | None = None,
    matches: Path | None = None,
) -> dict:
    """One frame → its record (never raises for bad input: the status says what happened) with ``aligner`` and
    the ``protocol``'s settings; ``exporter`` writes the localized frame's GIS files; ``matches``: the run folder
    that keeps a placed frame's inlier sample (:mod:`geoloc.export.matches`)."""
    t0 = time.perf_counter()
    rec = _base_record(region, frame, protocol.aligner)
    cfg, match = protocol.localize, protocol.match

    def done(status: Status, code: str | None, reason: str = "") -> dict:
        rec.update(status_fields(status, code, reason), seconds=time.perf_counter() - t0)
        return rec

    if not frame.has_gps:
        return done(Status.SKIPPED, "no_gps", frame.problem or "no GPS")
    if frame.problem:  # the reader refused the frame (e.g. its path leaves the flight folder)
        return done(Status.ERROR, "bad_input", frame.problem)
    try:
        tile = region.tiles.select(frame.id, frame.lon, frame.lat)
        gps_px = gps_pixel(tile, frame.lon, frame.lat)
    except GeolocError as exc:
        return done(Status.SKIPPED, "outside_tiles", exc.message)
    rec["tile"] = tile.name
    truth = None
    if frame.truth_problem:
        rec["truth_problem"] = frame.truth_problem
    try:
        if frame.truth_px is not None:
            truth = tile.release_pixel_to_lonlat(*frame.truth_px)
        elif frame.truth_lonlat is not None:
            truth = frame.truth_lonlat
    except GeolocError as exc:
        rec["truth_problem"] = str(exc)
    if truth is not None:
        rec["truth"] = [float(truth[0]), float(truth[1])]
        u, v = tile.raster.lonlat_to_pixel(truth[0], truth[1])
        rec["truth_px"] = [float(u), float(v)]
    rec["gps_error_m"] = distance_m(rec["gps"], rec.get("truth"))
    try:
        image = read_frame(frame.path)
    except RasterReadError as exc:
        return done(Status.ERROR, "corrupt_frame", exc.one_line())
    rec["frame_size"] = [image.shape[1], image.shape[0]]
    if cfg.yaw_prior and frame.yaw is None:  # no attitude for this frame: localize_frame searches the rotation
        rec["rotation_search"] = NO_YAW_ROTATIONS
    try:
        loc = localize_frame(
            image, tile, frame.pose, aligner, cfg, match, AcceptancePolicy.from_settings(protocol.acceptance)
        )
    except GeolocError as exc:
        return done(Status.ERROR, "aligner_error", exc.one_line())
    except Exception as exc:  # an aligner crash on one frame must not end the run
        return done(Status.ERROR, "aligner_error", f"{type(exc).__name__}: {exc}")
    place, valid = loc.placement, loc.status == Status.LOCALIZED
    rec.update(
        loc.to_record(),
        aligner=rec["aligner"],  # the aligner (or cascade) that ran; decided_by: the one that decided
        decided_by=loc.aligner,
        gps_px=list(gps_px),
        crop=list(place.window),
        structure=loc.evidence.get("structure"),
        valid=valid,
        timing=loc.timing,
        scale=loc.scale,
    )
    if loc.H is not None:
        rec["H_crop"] = [float(x) for x in loc.H.ravel()]
    if place.centre_lonlat is not None:
        rec.update(
            placed_fields(
                PlacedFit(loc.H, loc.inliers_query, loc.inliers_ref, rec["frame_size"], loc.georef),  # the crop's
                centre=place.centre_lonlat,
                truth=rec.get("truth"),
                exporter=exporter if valid else None,  # a weak frame is placed, not delivered
                key=frame.key,
                photo=image,
                photo_path=frame.path,
                tags={"region": region.name},
            ),
            centre_px=list(place.centre_px),
            footprint=mapping(loc.footprint.geometry),  # GeoJSON, as every record's footprint
            footprint_px=place.corners_px.tolist(),
        )
        if matches is not None and loc.inliers_query is not None:
            write_inliers(
                matches,
                frame.key,
                loc.H,
                rec["frame_size"],
                loc.inliers_query,
                loc.inliers_ref,
                loc.georef.transform,
                loc.georef.crs,
            )
    rec["seconds"] = time.perf_counter() - t0
    return rec


def _frame_task(
    aligner,
    item: tuple[str, Frame],
    regions: dict[str, Region],
    protocol: UavProtocol,
    exporter: Exporter | None = None,
    matches: Path | None = None,
) -> Output:
    """:func:`process_frame` as a run-loop task (runs on a worker)."""
    return Output(process_frame(regions[item[0]], item[1], aligner, protocol, exporter, matches))


def _failed_record(region: Region, frame: Frame, aligner_name: str, error: str) -> dict:
    """The record of a frame whose task crashed (an aligner bug, a dead worker)."""
    return {**_base_record(region, frame, aligner_name), **status_fields(Status.ERROR, "task_failed", error)}


def run_uav(
    data: str | Path | Regions,
    out_dir: str | Path,
    protocol: UavProtocol,
    regions: list[str] | None = None,
    tile_table: str | Path | None = None,
    *,
    options: RunOptions = RunOptions(),
) -> RunResult:
    """Run every frame of the chosen regions with ``protocol`` (its aligner and every setting:
    :func:`geoloc.config.protocol.resolve_protocol` merges a preset and the command line), as ``options`` say
    (:class:`geoloc.run.loop.RunOptions`: resume, the first ``limit`` frames of the run, ``progress(key, status)``
    as each frame finishes, one overview PNG per region in ``plot_dir``, the aligner's device, the executor);
    ``data`` is a dataset folder (read with ``regions`` and ``tile_table``) or :func:`open_regions`' result.
    """
    out_dir = Path(out_dir)
    opened = data if isinstance(data, Regions) else open_regions(data, regions, tile_table)
    loaded, warnings = list(opened.regions), list(opened.warnings)
    executor = options.executor or SerialExecutor()
    aligner_config = protocol.aligner_config()
    thresholds_m = tuple(float(t) for t in protocol.evaluation.thresholds_m)
    aligner = AlignerSpec.of(protocol.aligner, protocol.aligners, options.device, protocol.cascade)
    if not executor.distributed:  # built here, so an unavailable aligner fails before any frame
        aligner = AlignerSpec.of(protocol.aligner, protocol.aligners, resolve_device(options.device), protocol.cascade)
        executor.aligner(aligner)  # the executor keeps it for the first items
    by_name = {r.name: dataclasses.replace(r, frames=[]) for r in loaded}  # sent to the workers once
    exporter = Exporter.for_run(out_dir, protocol.export, options.resume)
    settings = {
        "match": protocol.match.to_dict(),
        "localize": protocol.localize.to_dict(),
        "acceptance": protocol.acceptance.to_dict(),
        "sequence": protocol.sequence.to_dict(),
    }

    smoothed: dict[str, dict] = {}

    def finish(records: Records) -> dict:
        if protocol.sequence.enabled:
            smoothed.clear()
            smoothed.update(smoothed_fields(records.records(), protocol.sequence))
        summary = summarize(records.records(), thresholds_m)
        write_outputs(out_dir / GEOJSON_NAME, out_dir / GPKG_NAME, records, run_info, smoothed)
        atomic_write_text(
            out_dir / SUMMARY_NAME,
            json.dumps(
                jsonable(
                    {
                        "schema_version": SCHEMA_VERSION,
                        "aligner": protocol.aligner,
                        **settings,
                        "regions": summary,
                        "warnings": warnings,
                    }
                ),
                indent=2,
            ),
        )
        return summary

    job = Job(
        items=((r.name, f) for r in loaded for f in r.frames),
        key=lambda item: item[1].key,
        task=_frame_task,
        failed=lambda item, err: Output(_failed_record(by_name[item[0]], item[1], protocol.aligner, err)),
        finish=finish,
        shared=(by_name, protocol, exporter, out_dir),
        unfinished=export_failed,
        aligner=aligner,
    )
    run_info = {
        "schema_version": SCHEMA_VERSION,
        "aligner": protocol.aligner,
        "aligner_config": aligner_config,
        **settings,
        "thresholds_m": list(thresholds_m),
        "export": protocol.export.to_dict(),
        "data": str(opened.root.resolve()),
        "regions": [r.name for r in loaded],
        "tile_table": str(opened.tile_table.resolve()) if opened.tile_table else None,
    }
    with hold_folder(out_dir, warnings.append):  # the plots too: nothing else writes the folder until the end
        if exporter is not None:
            exporter.prepare()
        summary, records = run_job(
            job,
            out_dir=out_dir,
            logs=PIPELINE.logs,
            key_field=PIPELINE.key,
            settings=run_info,
            compare=RESUME_KEYS,
            options=dataclasses.replace(options, executor=executor),  # the executor holding the aligner built here
            warn=warnings.append,
            pipeline=PIPELINE.name,
        )
        if protocol.sequence.enabled:
            records = write_smoothed(out_dir / LOG_NAME, records, smoothed)
        plots = []
        if options.plot_dir is not None:
            rows = list(records.records())
            for region in loaded:
                rs = [r for r in rows if r.get("region") == region.name]
                if rs:
                    plots += plot_region(region, rs, options.plot_dir / f"{region.name}_overview.png")
    return RunResult(summary, out_dir, records, warnings, plots)
