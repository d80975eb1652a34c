"""Score aligners as dense registration systems on a LEVIR-GM split.

Per pair: the dataset's reference R is the aligner's *query* and S its *reference*, so matches go
R-pixels → S-pixels. Matches → robust model fit (RANSAC, homography by default) → a thin-plate
spline fitted from the inliers (deduplicated, capped, smoothed) → dense warp on the R grid → EPE
on pixels with M̄ = 1. Fewer than ``min_inliers`` inliers (or a failing fit) scores the pair as
failed: every pixel wrong. Time is the aligner's own ``align`` time (``timing["total"]``); one
untimed warm-up call precedes the timed ones, on pair 0's query upside down: no timed call reuses what an aligner
keeps of an image it saw.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import numpy as np

from geoloc.config.frozen import FrozenConfig, setting
from geoloc.errors import GeolocError
from geoloc.evaluation import metrics as M
from geoloc.geometry.verify import estimate_affine, estimate_homography
from geoloc.levirgm.tps import ThinPlateSpline
from geoloc.localization.cascade import AlignerChain
from geoloc.run.compute_threads import set_compute_threads


@dataclasses.dataclass(frozen=True)
class BenchConfig(FrozenConfig):
    model: str = "homography"  # robust model before the TPS: homography | affine
    method: str = "ransac"  # ransac | magsac | lmeds (geoloc.geometry.verify)
    threshold: float = setting(5.0, gt=0)  # inlier threshold in sensed pixels (512² pairs)
    min_inliers: int = 8
    tps_max_points: int = 500
    tps_smoothing: float = 1e-3
    tps_step: int = 4  # TPS evaluated every tps_step px, bilinear in between

    def __post_init__(self):
        if self.model not in ("homography", "affine"):
            raise ValueError("model must be 'homography' or 'affine'")
        if self.min_inliers < 3:
            raise ValueError("min_inliers must be at least 3 (a thin-plate spline needs 3 points)")


@dataclasses.dataclass
class PairResult:
    pair_id: str
    method: str
    pck: list  # at metrics.PCK_THRESHOLDS
    auc: float
    curve: list  # PCK at metrics.CURVE_THRESHOLDS
    ms: float
    n_matches: int
    n_inliers: int
    n_eval: int  # pixels with M̄ = 1
    failed: str = ""  # reason, empty when the pair was registered
    meta: dict = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def dense_warp(kpts_ref, kpts_sen, size: tuple[int, int], cfg: BenchConfig = BenchConfig()):
    """Matches R → S ((N, 2) each, pixels) → (warp (H, W, 2) sensed pixels or None, n_inliers, reason)."""
    w, h = size
    fit = estimate_homography if cfg.model == "homography" else estimate_affine
    gm = fit(kpts_ref, kpts_sen, method=cfg.method, threshold=cfg.threshold)
    if not gm.ok:
        return None, 0, gm.reason
    if gm.n_inliers < cfg.min_inliers:
        return None, gm.n_inliers, f"too few inliers ({gm.n_inliers} < {cfg.min_inliers})"
    src = np.asarray(kpts_ref, np.float64)[gm.inliers]
    dst = np.asarray(kpts_sen, np.float64)[gm.inliers]
    try:
        tps = ThinPlateSpline(src, dst, smoothing=cfg.tps_smoothing, max_centres=cfg.tps_max_points)
    except GeolocError as exc:
        return None, gm.n_inliers, f"thin-plate spline: {exc.message}"
    warp = tps.dense(w, h, step=cfg.tps_step)
    if not np.isfinite(warp).all():
        return None, gm.n_inliers, "thin-plate spline produced non-finite values"
    return warp, gm.n_inliers, ""


def score_warp(pred, gt_px, mask) -> tuple[list, float, list, int]:
    e = M.endpoint_errors(pred, gt_px, mask)
    return (M.pck(e, M.PCK_THRESHOLDS).tolist(), M.auc(e), M.pck(e, M.CURVE_THRESHOLDS).tolist(), int(e.size))


def evaluate_pair(aligner, pair, method: str, cfg: BenchConfig = BenchConfig()) -> PairResult:
    """One aligner on one :class:`~geoloc.levirgm.dataset.LevirPair`."""
    h, w = pair.ref.shape[:2]
    gt = pair.warp_pixels()
    mask = pair.matchability.astype(bool)
    meta = {k: pair.meta.get(k) for k in ("source", "rotation_deg", "shear_deg", "scale", "positive_ratio")}
    try:
        corr = aligner.align(pair.ref, pair.sen)
    except GeolocError as exc:
        p, a, c, n = score_warp(None, gt, mask)
        return PairResult(pair.id, method, p, a, c, float("nan"), 0, 0, n, f"aligner: {exc.one_line()}", meta)
    ms = 1000.0 * float(corr.timing.get("total", float("nan")))
    warp, n_in, reason = dense_warp(corr.kpts_query, corr.kpts_ref, (w, h), cfg)
    p, a, c, n = score_warp(warp, gt, mask)
    return PairResult(pair.id, method, p, a, c, ms, len(corr), n_in, n, reason, meta)


def warm_up(aligner, pair) -> None:
    """One untimed call (lazy imports, weights, kernels) on ``pair``'s query upside down: an image no timed call
    sees, so none of them reuses what the aligner keeps of an image it saw. A GeolocError is ignored."""
    try:
        aligner.align(np.ascontiguousarray(pair.ref[::-1]), pair.sen)
    except GeolocError:
        pass


def run_benchmark(
    dataset,
    methods: Sequence[str],
    cfg: BenchConfig = BenchConfig(),
    device: str = "cpu",
    aligner_configs: dict | None = None,
    progress: Callable[..., None] | None = None,
    threads: int | None = None,
) -> list[PairResult]:
    """Every method on every pair of ``dataset`` (a LevirGMDataset or a list of LevirPair); ``threads``: every
    aligner runs with that many OpenCV and torch compute threads (None: as they are)."""
    pairs = list(dataset)
    results = []
    restore = set_compute_threads(threads) if threads else lambda: None
    try:
        for name in methods:
            aligner = AlignerChain.from_spec(name, aligner_configs, device).aligner
            if threads:
                set_compute_threads(threads)  # the aligner may have imported torch
            if pairs:
                warm_up(aligner, pairs[0])
            for pair in pairs:
                results.append(evaluate_pair(aligner, pair, name, cfg))
                if progress:
                    progress(1, name)
    finally:
        restore()
    return results


BREAKDOWNS = {
    "rotation_deg": ("|rotation| (deg)", [0, 45, 90, 135, 180.001], True),
    "shear_deg": ("|shear| (deg)", [0, 10, 20, 30.001], True),
    "scale": ("scale", [0, 1.5, 2.5, 10], False),
    "positive_ratio": ("positive matchability", [0, 0.25, 0.5, 0.75, 1.001], False),
}


def _mean(rows, key, idx=None):
    vals = [r.pck[idx] if idx is not None else getattr(r, key) for r in rows]
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    return float(np.mean(vals)) if vals else float("nan")


def summarize(results: Sequence[PairResult]) -> dict:
    """Per method: mean PCK@{1,2,3,5,10} and AUC over pairs (×100), mean ms, failures; plus the
    robustness breakdown (AUC and PCK@3 per bin) and the mean PCK curve."""
    methods = list(dict.fromkeys(r.method for r in results))
    out = {
        "thresholds": list(M.PCK_THRESHOLDS),
        "auc_thresholds": list(M.AUC_THRESHOLDS),
        "curve_thresholds": list(M.CURVE_THRESHOLDS),
        "methods": {},
        "breakdown": {},
    }
    for m in methods:
        rows = [r for r in results if r.method == m and r.n_eval > 0]
        times = [r.ms for r in rows if np.isfinite(r.ms)]
        out["methods"][m] = {
            "pck": {f"{t:g}": 100 * _mean(rows, "pck", i) for i, t in enumerate(M.PCK_THRESHOLDS)},
            "auc": 100 * _mean(rows, "auc"),
            "ms": float(np.mean(times)) if times else float("nan"),
            "ms_median": float(np.median(times)) if times else float("nan"),
            "pairs": len(rows),
            "failed": sum(1 for r in rows if r.failed),
            "skipped_no_positive": sum(1 for r in results if r.method == m and r.n_eval == 0),
            "curve": (100 * np.mean([r.curve for r in rows], axis=0)).tolist() if rows else [],
        }
    for key, (label, edges, absolute) in BREAKDOWNS.items():
        bins = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            entry = {"range": [lo, min(hi, edges[-1])], "label": f"{lo:g}–{round(hi, 2):g}", "methods": {}}
            for m in methods:
                rows = []
                for r in results:
                    v = r.meta.get(key)
                    if r.method != m or r.n_eval == 0 or v is None:
                        continue
                    v = abs(v) if absolute else v
                    if lo <= v < hi:
                        rows.append(r)
                entry["methods"][m] = {
                    "n": len(rows),
                    "auc": 100 * _mean(rows, "auc"),
                    "pck3": 100 * _mean(rows, "pck", M.PCK_THRESHOLDS.index(3.0)),
                }
            bins.append(entry)
        out["breakdown"][key] = {"label": label, "bins": bins}
    sources = sorted({str(r.meta.get("source")) for r in results if r.n_eval > 0})
    out["by_source"] = {
        src: {
            m: {
                "n": len(rows),
                "auc": 100 * _mean(rows, "auc"),
                "pck3": 100 * _mean(rows, "pck", M.PCK_THRESHOLDS.index(3.0)),
            }
            for m in methods
            for rows in [[r for r in results if r.method == m and r.n_eval > 0 and str(r.meta.get("source")) == src]]
        }
        for src in sources
    }
    return out
