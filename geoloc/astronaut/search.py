"""Search mode: astronaut photos without retrieved candidates, found on a basemap from their own metadata.

Per photo (:func:`search_photo`):

1. **Reachable region**: the ground points whose distance from the nadir point lies in the range the photo's
   tilt allows (:func:`geoloc.astronaut.camera.photo_prior` with ``max_tilt_deg``, default 50°, and the
   tilt's tolerance), intersected with the basemap.
2. **Windows**: squares of the footprint size the lens predicts (``scales`` × the expected footprint's side),
   on a grid of ``1 − overlap`` window sides. Their count is computed before any pixel is read; a photo whose
   region needs more than ``max_windows`` gets an error record. Windows whose disk is less than ``min_valid``
   basemap pixels (outside the basemap, nodata) are skipped.
3. **Screening** (:mod:`geoloc.astronaut.screening`): a rotation-aware coarse correlation scores every
   position; each grid cell's best position becomes its window's centre, and the best angle its rotation hint.
   Windows are ranked by score; one within half a window side of a better one is dropped (they would verify
   the same ground).
4. The ``top_k`` windows become the photo's candidates (:class:`~geoloc.astronaut.specs.CandidateSpec` whose
   footprint is the window, read from the basemap raster) for the existing verification
   (:func:`geoloc.astronaut.pipeline.run_astronaut`), unchanged.

:func:`run_search` runs the search through the run loop into ``out/search`` (``search.jsonl``, one record per
photo with its windows' ranks and, where the photo's centre is known, the rank of the first window that holds
it; ``summary.json`` with recall@K), then the verification into ``out`` as any astronaut run. Both resume.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from pyproj import Geod

from geoloc.astronaut import layout
from geoloc.astronaut.camera import PriorSettings, photo_prior
from geoloc.astronaut.dataset import bounds_polygon, load_dataset, read_query_folder
from geoloc.astronaut.pipeline import job_aligner, run_astronaut
from geoloc.astronaut.protocol import Protocol
from geoloc.astronaut.screening import block_peaks, ncc_map, photo_templates
from geoloc.astronaut.specs import CandidateSpec, Dataset, QuerySpec
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import ConfigError, GeolocError, InputError
from geoloc.georef.basemap import Basemap, metres_per_unit, open_basemap, resize_valid
from geoloc.georef.crs import from_wgs84, to_wgs84
from geoloc.georef.raster import GeoRaster
from geoloc.imaging.stretch import PreparedImage, prepare_image
from geoloc.localization.record import Status, status_fields
from geoloc.run.atomicio import atomic_write_text
from geoloc.run.loop import Job, Output, Records, RunOptions, RunResult, run_job

SEARCH_DIR = "search"
#: A search record's reason code → its status (data_specs/records.md).
SEARCH_REASON_CODES = {"out_of_reach": Status.NOT_LOCALIZED, "bad_input": Status.ERROR, "task_failed": Status.ERROR}
SEARCH_LOG = "search.jsonl"
RECALL_AT = (1, 5, 10)
_GEOD = Geod(ellps="WGS84")


@dataclasses.dataclass(frozen=True)
class SearchSettings(FrozenConfig):
    """How the search generates and screens windows (see the module docstring)."""

    max_tilt_deg: float = 50.0
    tilt_tolerance_deg: float = 25.0
    scales: tuple[float, ...] = (0.7, 1.0, 1.4)
    overlap: float = 0.5
    max_windows: int = 20000
    min_valid: float = 0.5
    template_px: int = 32
    angle_step_deg: float = 10.0
    nms_frac: float = 0.5
    top_k: int = 10

    def __post_init__(self):
        if not (0 < self.max_tilt_deg < 90) or self.tilt_tolerance_deg < 0:
            raise ConfigError("search max_tilt_deg must be in (0, 90) and tilt_tolerance_deg ≥ 0")
        if not self.scales or any(s <= 0 for s in self.scales):
            raise ConfigError("search scales must be positive factors of the expected footprint side")
        if not (0 <= self.overlap < 1) or not (0 < self.min_valid <= 1) or self.nms_frac < 0:
            raise ConfigError("search overlap must be in [0, 1), min_valid in (0, 1], nms_frac ≥ 0")
        if self.template_px < 8 or not (0 < self.angle_step_deg <= 360):
            raise ConfigError("search template_px must be ≥ 8 and angle_step_deg in (0, 360]")
        if self.top_k < 1 or self.max_windows < 1:
            raise ConfigError("search top_k and max_windows must be ≥ 1")

    @property
    def step_px(self) -> int:
        """Window grid step in screening pixels."""
        return max(1, int(round(self.template_px * (1 - self.overlap))))

    def priors(self) -> PriorSettings:
        return PriorSettings(max_tilt_deg=self.max_tilt_deg, tilt_tolerance_deg=self.tilt_tolerance_deg)


# ---------------------------------------------------------------------------------------------- photos
def load_photos(path: str | Path) -> Dataset:
    """Photos for the search: a folder of ``@…@.jpg`` photos (EarthMatch names; each photo's id is its MRF,
    however many there are), EarthMatch query folders (their candidates are ignored) or a ``queries.csv`` manifest
    (no ``candidates.csv`` needed)."""
    path = Path(path)
    if path.is_dir() and not (path / "queries.csv").is_file():
        files = [p for p in path.iterdir() if p.is_file()]
        photos = sorted(p for p in files if layout.is_query_name(p.name))
        query_folder = len(photos) == 1 and any(layout.is_candidate_name(p.name) for p in files)
        if photos and not query_folder:
            return Dataset(path, "earthmatch", tuple(_flat_photo(p) for p in photos))
    return load_dataset(path, need_candidates=False)


def _flat_photo(photo: Path) -> QuerySpec:
    """One photo of a flat folder: read as a query folder of its own, named by its MRF."""
    spec = read_query_folder(photo.parent, need_candidates=False, photo=photo)
    return dataclasses.replace(spec, query_id=spec.mrf or photo.stem, candidates=())


# ---------------------------------------------------------------------------------------------- windows
@dataclasses.dataclass
class _Windows:
    """Screened windows of one photo, as parallel arrays: centres in the basemap CRS, side in metres."""

    x: np.ndarray
    y: np.ndarray
    side_m: np.ndarray
    score: np.ndarray
    angle_deg: np.ndarray
    scale: np.ndarray


def reachable_bounds(basemap: Basemap, nadir: tuple[float, float], distance_max_km: float):
    """CRS bounds of the basemap part within ``distance_max_km`` of ``nadir`` (lon, lat), or None."""
    az = np.arange(0.0, 360.0, 5.0)
    lon, lat, _ = _GEOD.fwd(
        np.full(az.shape, nadir[0]), np.full(az.shape, nadir[1]), az, np.full(az.shape, distance_max_km * 1000.0)
    )
    x, y = from_wgs84(basemap.crs, np.append(lon, nadir[0]), np.append(lat, nadir[1]))
    bl, bb, br, bt = basemap.bounds
    if np.isfinite(x).all() and np.isfinite(y).all() and np.ptp(lon) < 180:
        bl, bb, br, bt = max(bl, x.min()), max(bb, y.min()), min(br, x.max()), min(bt, y.max())
    if br <= bl or bt <= bb:
        return None
    return float(bl), float(bb), float(br), float(bt)


def _scale_grid(region, side_m: float, settings: SearchSettings, k: tuple[float, float]):
    """The screening grid of one scale: (pixel size x, y in CRS units, rows, cols, number of windows)."""
    t, step = settings.template_px, settings.step_px
    px, py = side_m / t / k[0], side_m / t / k[1]
    cols = max(t, math.ceil((region[2] - region[0]) / px))
    rows = max(t, math.ceil((region[3] - region[1]) / py))
    n = -(-(rows - t + 1) // step) * -(-(cols - t + 1) // step)
    return px, py, rows, cols, n


def screen_windows(
    basemap: Basemap, photo: PreparedImage, prior, settings: SearchSettings, tilt_deg: float = 0.0
) -> tuple[_Windows, dict, tuple[float, float]]:
    """Every window of the photo's reachable region, screened and sorted best first (see the module docstring);
    the counts; the ground metres per CRS unit (x, y) at the region's centre."""
    region = reachable_bounds(basemap, prior.nadir, prior.distance_max_km)
    info = {
        "region": None if region is None else [round(v, 3) for v in region],
        "n_windows": 0,
        "windows_per_scale": [],
        "side_m": [],
    }
    empty = _Windows(*(np.zeros(0) for _ in range(6)))
    if region is None:
        return empty, info, (1.0, 1.0)
    cx, cy = (region[0] + region[2]) / 2, (region[1] + region[3]) / 2
    k = metres_per_unit(basemap.crs, cx, cy)
    side0 = prior.expected_side_km * 1000.0
    grids = [_scale_grid(region, s * side0, settings, k) for s in settings.scales]
    info["windows_per_scale"] = [g[4] for g in grids]
    info["side_m"] = [round(s * side0, 1) for s in settings.scales]
    total = sum(g[4] for g in grids)
    if total > settings.max_windows:
        raise InputError(
            f"the reachable region needs {total:,} windows > max_windows {settings.max_windows:,}",
            hint="clip the basemap to the photo's region, or raise the window bound",
        )
    clon, clat = to_wgs84(basemap.crs, cx, cy)
    look = 90.0 - float(_GEOD.inv(float(clon), float(clat), prior.nadir[0], prior.nadir[1])[0])
    templates = photo_templates(photo.image, photo.mask, settings.template_px, settings.angle_step_deg, tilt_deg, look)
    t, parts = settings.template_px, []
    # One read at the finest scale; the coarser scales are averaged down from it.
    fine = int(np.argmin(settings.scales))
    px, py, rows, cols, _ = grids[fine]
    level = basemap.level_for(settings.scales[fine] * side0 / t, cx, cy)
    image0, valid0 = basemap.read_region(
        level, (cx - cols * px / 2, cy - rows * py / 2, cx + cols * px / 2, cy + rows * py / 2), (rows, cols)
    )
    for scale, (px, py, rows, cols, _) in zip(settings.scales, grids):
        side = scale * side0
        left, top = cx - cols * px / 2, cy + rows * py / 2
        image, valid = resize_valid(image0, valid0, (rows, cols))
        score, arg = ncc_map(image, valid, templates, settings.min_valid)
        r, c, v = block_peaks(score, settings.step_px)
        keep = np.isfinite(v)
        r, c, v = r[keep], c[keep], v[keep]
        x, y = left + (c + t / 2) * px, top - (r + t / 2) * py
        parts.append((x, y, np.full(len(v), side), v, templates.angles_deg[arg[r, c]], np.full(len(v), scale)))
    w = _Windows(*(np.concatenate([p[i] for p in parts]) for i in range(6)))
    lon, lat = to_wgs84(basemap.crs, w.x, w.y)
    d = np.asarray(_GEOD.inv(np.full(lon.shape, prior.nadir[0]), np.full(lat.shape, prior.nadir[1]), lon, lat)[2])
    inside = (d >= prior.distance_min_km * 1000.0) & (d <= prior.distance_max_km * 1000.0)
    w = _Windows(*(a[inside] for a in dataclasses.astuple(w)))
    order = np.argsort(-w.score, kind="stable")
    info["n_windows"] = int(len(order))
    return _Windows(*(a[order] for a in dataclasses.astuple(w))), info, k


def rank_windows(
    w: _Windows, k: tuple[float, float], top_k: int, nms_frac: float, truth: tuple[float, float] | None = None
) -> tuple[list[int], int | None]:
    """Greedy suppression over the score-sorted windows: the indices of the first ``top_k`` kept, and the rank
    (0-based, among kept windows) of the first kept one that contains ``truth`` (CRS x, y), None if none does."""

    def holds(i) -> bool:
        return abs(w.x[i] - truth[0]) * k[0] <= w.side_m[i] / 2 and abs(w.y[i] - truth[1]) * k[1] <= w.side_m[i] / 2

    any_holds = truth is not None and bool(
        np.any((np.abs(w.x - truth[0]) * k[0] <= w.side_m / 2) & (np.abs(w.y - truth[1]) * k[1] <= w.side_m / 2))
    )
    kept: list[int] = []
    truth_rank = None
    for i in range(len(w.score)):
        if len(kept) >= top_k and (not any_holds or truth_rank is not None):
            break
        if kept:
            j = np.array(kept)
            d = np.hypot((w.x[j] - w.x[i]) * k[0], (w.y[j] - w.y[i]) * k[1])
            if np.any(d < nms_frac * np.maximum(w.side_m[j], w.side_m[i])):
                continue
        kept.append(i)
        if any_holds and truth_rank is None and holds(i):
            truth_rank = len(kept) - 1
    return kept[:top_k], truth_rank


# ---------------------------------------------------------------------------------------------- per photo
def search_photo(spec: QuerySpec, basemap: Basemap, settings: SearchSettings, image_size: int) -> dict:
    """The search record of one photo (see data_specs/astronaut-search.md); never raises for bad input."""
    t0 = time.perf_counter()
    rec = {
        "query_id": spec.query_id,
        "mrf": spec.mrf,
        **status_fields(Status.ERROR, "bad_input", codes=SEARCH_REASON_CODES),
        "n_windows": 0,
        "windows_per_scale": [],
        "side_m": [],
        "region": None,
        "prior": None,
        "truth": list(spec.center) if spec.center else None,
        "truth_rank": None,
        "candidates": [],
    }
    try:
        if spec.error:
            raise InputError(spec.error)
        meta = spec.metadata
        if meta.nadir is None:
            raise InputError("no nadir point: the search needs it (EarthMatch name, or nadir_lat/nadir_lon)")
        prior = photo_prior(meta.focal_mm, meta.tilt_deg, meta.nadir, settings.priors(), spec.mrf, spec.date)
        if prior is None:
            raise InputError("no focal length: the search needs the lens to size its windows")
        rec["prior"] = prior.to_dict()
        photo = prepare_image(GeoRaster.open(spec.image))
        windows, info, k = screen_windows(basemap, photo, prior, settings, meta.tilt_deg or 0.0)
    except GeolocError as exc:
        rec.update(
            status_fields(Status.ERROR, "bad_input", exc.one_line(), SEARCH_REASON_CODES),
            seconds=round(time.perf_counter() - t0, 4),
        )
        return rec
    rec.update(info)
    truth = None
    if spec.center is not None:
        tx, ty = from_wgs84(basemap.crs, spec.center[0], spec.center[1])
        truth = (float(tx), float(ty)) if np.isfinite(tx) and np.isfinite(ty) else None
    kept, truth_rank = rank_windows(windows, k, settings.top_k, settings.nms_frac, truth)
    rec["truth_rank"] = truth_rank
    for rank, i in enumerate(kept):
        x, y, half = float(windows.x[i]), float(windows.y[i]), float(windows.side_m[i]) / 2
        bounds = (x - half / k[0], y - half / k[1], x + half / k[0], y + half / k[1])
        lon, lat = to_wgs84(basemap.crs, x, y)
        level = basemap.level_for(2 * half / image_size, x, y)
        angle = float(windows.angle_deg[i])
        rec["candidates"].append(
            {
                "rank": rank,
                "score": round(float(windows.score[i]), 4),
                "scale": float(windows.scale[i]),
                "side_m": round(2 * half, 1),
                "centre": [round(float(lon), 6), round(float(lat), 6)],
                "bounds": [round(v, 3) for v in bounds],
                "raster": level.path,
                "angle_deg": angle,
                "rotation_deg": int(round(angle / 90.0)) % 4 * 90,
                "contains_centre": None
                if truth is None
                else bool(abs(x - truth[0]) * k[0] <= half and abs(y - truth[1]) * k[1] <= half),
            }
        )
    rec.update(
        status_fields(Status.LOCALIZED)
        if kept
        else status_fields(
            Status.NOT_LOCALIZED, "out_of_reach", "no basemap window within the photo's reach", SEARCH_REASON_CODES
        )
    )
    rec["seconds"] = round(time.perf_counter() - t0, 4)
    return rec


def _search_task(aligner, spec: QuerySpec, basemap: Basemap, settings: SearchSettings, image_size: int) -> Output:
    """:func:`search_photo` as a run-loop task (the aligner is the verification's: unused here)."""
    return Output(search_photo(spec, basemap, settings, image_size))


def _search_failed(spec: QuerySpec, error: str) -> Output:
    return Output(
        {
            "query_id": spec.query_id,
            "mrf": spec.mrf,
            **status_fields(Status.ERROR, "task_failed", error, SEARCH_REASON_CODES),
            "n_windows": 0,
            "truth": list(spec.center) if spec.center else None,
            "truth_rank": None,
            "candidates": [],
        }
    )


def search_summary(records, run: dict) -> dict:
    """Counts, window numbers and recall@K (over the photos whose centre is known) of search records."""
    n, status, windows, seconds, ranks, with_truth = 0, {}, [], [], [], 0
    for r in records:
        n += 1
        status[r["status"]] = status.get(r["status"], 0) + 1
        windows.append(r.get("n_windows", 0))
        seconds.append(r.get("seconds", 0.0))
        if r.get("truth") is not None:
            with_truth += 1
            ranks.append(r["truth_rank"])
    top_k = run["search"]["top_k"]
    recall = {
        str(K): (sum(1 for x in ranks if x is not None and x < K) / with_truth if with_truth else None)
        for K in sorted(set(RECALL_AT) | {top_k})
    }
    return {
        **run,
        "photos": n,
        "status": status,
        "with_truth": with_truth,
        "recall_at": recall,
        "windows": {
            "median": float(np.median(windows)) if windows else None,
            "max": int(max(windows)) if windows else None,
        },
        "seconds_per_photo": float(np.mean(seconds)) if seconds else None,
    }


def _write_summary(out_dir: Path, records: Records, run: dict) -> dict:
    summary = search_summary(records.records(), run)
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2, ensure_ascii=False))
    return summary


def with_candidates(spec: QuerySpec, record: dict, crs) -> QuerySpec:
    """The photo with its screened windows as candidates for the verification (or the search's error)."""
    if record["status"] != Status.LOCALIZED:
        return dataclasses.replace(spec, candidates=(), error=record["reason"] or record["status"])
    cands = tuple(
        CandidateSpec(c["rank"], Path(c["raster"]), c["rotation_deg"], footprint=bounds_polygon(c["bounds"], crs))
        for c in record["candidates"]
    )
    return dataclasses.replace(spec, candidates=cands, error=None)


# ---------------------------------------------------------------------------------------------- run
def run_search(
    queries: str | Path | Dataset,
    basemap: str | Path | Basemap,
    protocol: Protocol,
    *,
    out_dir: str | Path,
    settings: SearchSettings = SearchSettings(),
    aligner=None,
    calibrate_on: str | Path | Dataset | None = None,
    options: RunOptions = RunOptions(),
) -> RunResult:
    """Search every photo's windows on ``basemap`` (``out_dir/search``), then verify its top ``settings.top_k``
    with :func:`run_astronaut` into ``out_dir``, both as ``options`` say (the first ``options.limit`` photos).
    The result's ``summary["search"]`` (and ``extra["search"]``) is the search summary. ``options.progress``
    follows the verification, and ``options.skip_bad`` applies to it (the search log is read back strictly)."""
    photos = queries if isinstance(queries, Dataset) else load_photos(queries)
    out_dir = Path(out_dir)
    search_dir = out_dir / SEARCH_DIR
    bm = basemap if isinstance(basemap, Basemap) else open_basemap(basemap, search_dir / "basemap")
    aligner = job_aligner(protocol, aligner, options.device, options.executor)
    image_size = protocol.coregistration.image_size
    info = {
        "basemap": bm.source,
        "levels": [lv.path for lv in bm.levels],
        "search": settings.to_dict(),
        "dataset": str(photos.root.resolve()),
        "image_size": image_size,
    }
    job = Job(
        items=photos.queries,
        key=lambda q: q.query_id,
        task=_search_task,
        failed=_search_failed,
        finish=lambda records: _write_summary(search_dir, records, info),
        shared=(bm, settings, image_size),
        aligner=aligner,
    )
    summary, records = run_job(
        job,
        out_dir=search_dir,
        logs=(SEARCH_LOG,),
        key_field="query_id",
        settings=info,
        options=RunOptions(resume=options.resume, limit=options.limit, executor=options.executor),
        pipeline="astronaut-search",
    )
    by_id = {r["query_id"]: r for r in records.records()}
    chosen = photos.queries if options.limit is None else photos.queries[: options.limit]
    dataset = Dataset(photos.root, "search", tuple(with_candidates(q, by_id[q.query_id], bm.crs) for q in chosen))
    search_info = {
        k: summary[k]
        for k in ("basemap", "search", "photos", "status", "with_truth", "recall_at", "windows", "seconds_per_photo")
    }
    result = run_astronaut(
        dataset,
        protocol,
        out_dir=out_dir,
        aligner=aligner,
        calibrate_on=calibrate_on,
        run_extra={"search": search_info},
        options=dataclasses.replace(options, limit=None),  # the dataset holds the chosen photos only
    )
    result.extra["search"] = search_info
    return result
