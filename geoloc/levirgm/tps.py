"""Thin-plate spline warps fitted from point correspondences (scipy ``RBFInterpolator``).

Robust against the known pitfalls (FACTS, numerical pitfalls): duplicate source points with
conflicting targets are merged (their targets averaged), the number of centres is capped by a
spatially stratified subsample, a ridge ``smoothing`` keeps noisy points from exploding the fit,
and evaluation runs in chunks. Coordinates are normalized by the point cloud's extent inside, so
``smoothing`` does not depend on image size.
"""

from __future__ import annotations

import numpy as np

from geoloc.errors import DegenerateGeometryError, InputError
from geoloc.imaging.warp import coarse_grid, densify

MIN_POINTS = 3


def _dedup(src: np.ndarray, dst: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge source points closer than ``tol`` (same grid cell): mean source, mean target."""
    keys = np.floor(src / tol).astype(np.int64) if tol > 0 else src.view(np.int64).reshape(len(src), -1)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    n = len(counts)
    s = np.zeros((n, 2))
    d = np.zeros((n, 2))
    np.add.at(s, inv, src)
    np.add.at(d, inv, dst)
    return s / counts[:, None], d / counts[:, None]


def _stratified(src: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of at most ``cap`` points spread over the point cloud (one per grid bin first)."""
    n = len(src)
    if n <= cap:
        return np.arange(n)
    order = rng.permutation(n)
    g = max(1, int(np.ceil(np.sqrt(cap))))
    lo, hi = src.min(0), src.max(0)
    cell = np.floor((src[order] - lo) / np.maximum(hi - lo, 1e-9) * (g - 1e-9)).astype(np.int64)
    _, first = np.unique(cell[:, 0] * g + cell[:, 1], return_index=True)
    chosen = order[np.sort(first)][:cap]
    if len(chosen) < cap:
        rest = np.setdiff1d(order, chosen, assume_unique=True)
        chosen = np.concatenate([chosen, rng.choice(rest, cap - len(chosen), replace=False)])
    return chosen


class ThinPlateSpline:
    """A 2-D → 2-D thin-plate spline ``dst ≈ f(src)`` (affine part + TPS kernel on the displacement).

    ``src``/``dst``: (N, 2) points (any units, e.g. pixels). ``smoothing``: ridge weight in
    normalized units (0 interpolates exactly). ``max_centres``: cap on kernel centres.
    Raises :class:`InputError` with fewer than 3 distinct points and
    :class:`DegenerateGeometryError` when they are collinear.
    """

    def __init__(
        self,
        src,
        dst,
        *,
        smoothing: float = 1e-3,
        max_centres: int = 500,
        dedup_tol: float = 0.5,
        seed: int = 0,
        chunk: int = 32768,
    ):
        from scipy.interpolate import RBFInterpolator

        src = np.asarray(src, np.float64).reshape(-1, 2)
        dst = np.asarray(dst, np.float64).reshape(-1, 2)
        if len(src) != len(dst):
            raise InputError(f"TPS point arrays differ in length: {len(src)} vs {len(dst)}")
        keep = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
        src, dst = _dedup(src[keep], dst[keep], dedup_tol) if keep.any() else (src[:0], dst[:0])
        if len(src) < MIN_POINTS:
            raise InputError(f"a thin-plate spline needs at least {MIN_POINTS} distinct points, got {len(src)}")
        idx = _stratified(src, max_centres, np.random.default_rng(seed))
        src, dst = src[idx], dst[idx]
        self._mean = src.mean(0)
        self._scale = float(max(np.ptp(src, axis=0).max(), 1e-9))
        self.n_centres = len(src)
        self.chunk = chunk
        try:
            self._rbf = RBFInterpolator(
                self._norm(src), (dst - src) / self._scale, kernel="thin_plate_spline", smoothing=smoothing, degree=1
            )
        except np.linalg.LinAlgError as exc:
            raise DegenerateGeometryError(
                f"thin-plate spline fit failed: {exc}", hint="points are collinear or degenerate"
            ) from exc

    def _norm(self, pts: np.ndarray) -> np.ndarray:
        return (pts - self._mean) / self._scale

    def __call__(self, pts) -> np.ndarray:
        """(M, 2) points → (M, 2) mapped points (float64)."""
        pts = np.asarray(pts, np.float64).reshape(-1, 2)
        out = np.empty_like(pts)
        for i in range(0, len(pts), self.chunk):
            p = pts[i : i + self.chunk]
            out[i : i + self.chunk] = p + self._rbf(self._norm(p)) * self._scale
        return out

    def dense(self, width: int, height: int, step: int = 4) -> np.ndarray:
        """(height, width, 2) float32 map at every pixel centre, evaluated every ``step`` px and
        bilinearly interpolated between (the spline is smooth; ``step=1`` evaluates everywhere)."""
        xs, ys = coarse_grid(width, height, step)
        gx, gy = np.meshgrid(xs, ys)
        coarse = self(np.stack([gx.ravel(), gy.ravel()], 1)).reshape(len(ys), len(xs), 2).astype(np.float32)
        return coarse if step == 1 else densify(coarse, xs, ys, width, height)
