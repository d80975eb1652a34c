"""The UAV run: regions → frames → tile → crop → aligner → homography → records, metrics, GeoJSON, plots.

Outputs in ``out_dir``: ``frames.jsonl`` (one record per frame, written as each finishes),
``uav.geojson`` and ``summary.json`` (rewritten after every region), ``<region>_overview.png``
with ``plot``. With ``resume`` the frames already in ``frames.jsonl`` are skipped.
Frames run through a :mod:`geoloc.parallel` executor (serial, or Dask workers): records are logged
in the order they finish, and the GeoJSON / summary are built from the log in frame order, so they
are the same whatever the executor.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

from geoloc.errors import GeolocError, InputError, RasterReadError
from geoloc.uav.localize import LocalizeConfig, localize_frame, read_frame
from geoloc.uav.metrics import DEFAULT_THRESHOLDS_M, summarize
from geoloc.uav.region import Frame, Region, load_region, resolve_region_names

LOG_NAME = "frames.jsonl"
GEOJSON_NAME = "uav.geojson"
SUMMARY_NAME = "summary.json"
#: Statuses of frames that never reached alignment.
INPUT_STATUSES = ("no-gps", "outside-tiles", "corrupt-frame", "error")


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What the protocol preset fixes: aligner name and config, localization thresholds, metric thresholds."""

    aligner: str
    aligner_config: dict
    localize: LocalizeConfig
    thresholds_m: tuple[float, ...] = DEFAULT_THRESHOLDS_M

    @classmethod
    def from_preset(cls, preset: dict, aligner: str | None = None, crop_size: int | None = None,
                    **localize) -> "RunSettings":
        """Settings from a preset dict; ``crop_size`` and ``localize`` keys (None = keep) override it."""
        overrides = {k: v for k, v in {"crop_size": crop_size, **localize}.items() if v is not None}
        loc = LocalizeConfig.from_dict({**preset.get("localize", {}), **overrides})
        name = aligner or preset.get("aligner", {}).get("name", "sift")
        aligner_cfg = dict(preset.get("aligners", {}).get(name, {}))
        thresholds = tuple(float(t) for t in preset.get("metrics", {}).get("thresholds_m", DEFAULT_THRESHOLDS_M))
        return cls(name, aligner_cfg, loc, thresholds)


@dataclasses.dataclass
class RunResult:
    summary: dict
    records: list[dict]
    out_dir: Path
    warnings: list[str]
    plots: list[Path] = dataclasses.field(default_factory=list)


def _distance_m(a, b) -> float | None:
    if a is None or b is None:
        return None
    from geoloc.georef.footprint import distance_km

    return float(distance_km(a[0], a[1], b[0], b[1])) * 1000.0


def process_frame(region: Region, frame: Frame, aligner, aligner_name: str, cfg: LocalizeConfig) -> dict:
    """One frame → its record (never raises for bad input: the status says what happened)."""
    t0 = time.perf_counter()
    rec: dict = {"key": frame.key, "region": region.name, "id": frame.id, "flight": frame.flight,
                 "image": str(frame.path), "aligner": aligner_name, "gps_source": frame.gps_source,
                 "gps": [frame.lon, frame.lat] if frame.has_gps else None, "alt": frame.alt, "roll": frame.roll,
                 "pitch": frame.pitch, "yaw": frame.yaw, "valid": False, "correspondences": 0}

    def done(status: str, reason: str = "") -> dict:
        rec.update(status=status, reason=reason, seconds=time.perf_counter() - t0)
        return rec

    if not frame.has_gps:
        return done("no-gps", frame.problem or "no GPS")
    if frame.problem:  # the reader refused the frame (e.g. its path leaves the flight folder)
        return done("error", frame.problem)
    try:
        tile = region.tiles.select(frame.id, frame.lon, frame.lat)
    except InputError as exc:
        return done("outside-tiles", exc.message)
    rec["tile"] = tile.name
    truth = None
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
    rec["gps_error_m"] = _distance_m(rec["gps"], rec.get("truth"))
    try:
        image = read_frame(frame.path)
    except RasterReadError as exc:
        return done("corrupt-frame", exc.one_line())
    rec["frame_size"] = [image.shape[1], image.shape[0]]
    try:
        loc = localize_frame(image, tile, frame.lon, frame.lat, aligner, cfg, yaw=frame.yaw)
    except InputError as exc:
        return done("outside-tiles", exc.message)
    except GeolocError as exc:
        return done("error", exc.one_line())
    except Exception as exc:  # an aligner crash on one frame must not end the run
        return done("error", f"{type(exc).__name__}: {exc}")
    rec.update(gps_px=list(loc.gps_px), crop=list(loc.crop), correspondences=loc.correspondences,
               inliers=loc.inliers, inlier_ratio=loc.inlier_ratio, pair_confidence=loc.pair_confidence,
               valid=loc.valid, timing=loc.timing)
    if loc.H_crop is not None:
        rec["H_crop"] = [float(x) for x in loc.H_crop.ravel()]
    if loc.localized:
        rec.update(centre=list(loc.centre_lonlat), centre_px=list(loc.centre_px),
                   footprint=loc.footprint_lonlat, footprint_px=loc.footprint_px.tolist())
        rec["centre_error_m"] = _distance_m(rec["centre"], rec.get("truth"))
    return done(loc.status, loc.reason)


def _frame_task(aligner, frame: Frame, region: Region, aligner_name: str, cfg: LocalizeConfig) -> dict:
    """:func:`process_frame` as a :mod:`geoloc.parallel` task (runs on a worker)."""
    return process_frame(region, frame, aligner, aligner_name, cfg)


def _failed_record(region: Region, frame: Frame, aligner_name: str, error: str) -> dict:
    """The record of a frame whose task crashed (an aligner bug, a dead worker)."""
    return {"key": frame.key, "region": region.name, "id": frame.id, "flight": frame.flight,
            "image": str(frame.path), "aligner": aligner_name, "gps_source": frame.gps_source,
            "gps": [frame.lon, frame.lat] if frame.has_gps else None, "valid": False, "correspondences": 0,
            "status": "error", "reason": f"task failed: {error}"}


def run_uav(data_root: str | Path, out_dir: str | Path, settings: RunSettings, regions: list[str] | None = None,
            device: str = "auto", resume: bool = False, limit: int | None = None, plot: bool = False,
            tile_table: str | Path | None = None,
            progress: Callable[[int], Callable[..., None]] | None = None, executor=None) -> RunResult:
    """Run every frame of the chosen regions (``limit`` frames per region at most).

    ``executor``: a :func:`geoloc.parallel.open_executor` result (default: serial, in this process).
    """
    from geoloc.aligners.registry import resolve_device
    from geoloc.georef.geojson import atomic_write_text
    from geoloc.parallel import AlignerSpec, SerialExecutor
    from geoloc.runlog import RunLog
    from geoloc.uav.outputs import write_run_geojson

    out_dir = Path(out_dir)
    names = resolve_region_names(data_root, regions)
    loaded, warnings = [], []
    for n in names:
        try:
            loaded.append(load_region(data_root, n, tile_table=tile_table))
        except (GeolocError, OSError) as exc:  # one unreadable region must not stop the others
            warnings.append(f"{n}: region skipped: {exc}")
    executor = executor or SerialExecutor()
    aligner = AlignerSpec.of(settings.aligner, settings.aligner_config, device)
    if not executor.distributed:  # built here, so an unavailable aligner fails before any frame
        aligner = executor.aligner(AlignerSpec.of(settings.aligner, settings.aligner_config, resolve_device(device)))
    warnings += [f"{r.name}: {w}" for r in loaded for w in r.warnings]
    log = RunLog(out_dir / LOG_NAME, key="key", resume=resume)
    done_keys = log.done() if resume else set()
    todo = [(r, [f for f in r.frames[: limit if limit else None] if f.key not in done_keys]) for r in loaded]
    total = sum(len(fs) for _, fs in todo)
    advance = progress(total) if progress else (lambda n=1, status="": None)

    order = {f.key: i for r in loaded for i, f in enumerate(r.frames)}
    region_order = {r.name: i for i, r in enumerate(loaded)}

    def flush() -> tuple[list[dict], dict]:
        records = sorted(log.records(), key=lambda r: (region_order.get(r.get("region"), len(region_order)),
                                                        order.get(r.get("key"), len(order)), str(r.get("key"))))
        summary = summarize(records, settings.thresholds_m)
        write_run_geojson(out_dir / GEOJSON_NAME, records)
        atomic_write_text(out_dir / SUMMARY_NAME, json.dumps(
            {"aligner": settings.aligner, "localize": settings.localize.to_dict(), "regions": summary,
             "warnings": warnings}, indent=2, default=_json_default))
        return records, summary

    try:
        for region, frames in todo:
            for done in executor.map(_frame_task, frames, aligner, region, settings.aligner, settings.localize):
                rec = done.value if done.error is None else \
                    _failed_record(region, frames[done.index], settings.aligner, done.error)
                log.append(rec)
                advance(1, status=f"{rec['key']}: {rec['status']}")
            records, summary = flush()
        records, summary = flush()
    finally:
        log.close()
    plots = []
    if plot:
        from geoloc.uav.plot import plot_region

        for region in loaded:
            rs = [r for r in records if r.get("region") == region.name]
            if rs:
                plots += (plot_region(region, rs, out_dir / f"{region.name}_overview.png"))
    return RunResult(summary, records, out_dir, warnings, plots)


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
