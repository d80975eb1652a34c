"""Evidence that a fitted homography is a true localization, beyond its inlier count.

Every feature is a float, or None when it cannot be measured for this fit (the acceptance rules treat None as
"no evidence either way"):

- ``inliers``, ``matches``, ``inlier_ratio``: of the final robust fit;
- ``spread``: area of the convex hull of the inliers in the query over the query's area, in [0, 1] (a fit
  supported by one corner of the photo is weak);
- ``pair_confidence``: the aligner's own evidence (dense aligners);
- ``stability``: how far the footprint moved at the last iteration, as a fraction of its width (iterative
  coregistration; a true candidate converges, a wrong one wanders);
- ``area_log_ratio``: log of the projected footprint area over the area the camera geometry predicts;
- ``anisotropy_excess``: log of the homography's local stretch (σmax/σmin of its Jacobian at the query centre)
  minus the log stretch the view's tilt predicts (1/cos tilt);
- ``structure``: how well the warped query's gradients agree with the reference's, in [−1, 1]
  (:mod:`geoloc.localization.structure`; about 0 for unrelated ground, whatever the aligner says).
"""

from __future__ import annotations

import math

import numpy as np

from geoloc.geometry.polygon import polygon_area
from geoloc.geometry.verify import GeometricModel, homography_jacobian, image_corners, project_points

FEATURES = (
    "inliers",
    "matches",
    "inlier_ratio",
    "spread",
    "pair_confidence",
    "stability",
    "area_log_ratio",
    "anisotropy_excess",
    "structure",
)


def inlier_spread(points: np.ndarray, size) -> float:
    """Convex-hull area of ``points`` (N, 2) over the ``size`` = (width, height) image area."""
    import cv2

    pts = np.asarray(points, np.float32).reshape(-1, 2)
    if len(pts) < 3:
        return 0.0
    hull = cv2.convexHull(pts)[:, 0, :]
    return float(min(1.0, polygon_area(hull) / (float(size[0]) * float(size[1]))))


def local_anisotropy(H: np.ndarray, size) -> float:
    """log(σmax / σmin) of the Jacobian of ``H`` at the centre of a ``size`` image (0 for a similarity)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        J = homography_jacobian(H, (float(size[0]) - 1) / 2, (float(size[1]) - 1) / 2)
    if not np.isfinite(J).all():  # the centre maps to infinity
        return float("inf")
    s = np.linalg.svd(J, compute_uv=False)
    return float(math.log(s[0] / s[1])) if s[1] > 0 and np.isfinite(s).all() else float("inf")


def measure(
    model: GeometricModel,
    kpts_query: np.ndarray,
    query_size,
    *,
    pair_confidence: float | None = None,
    stability: float | None = None,
    expected_area: float | None = None,
    H: np.ndarray | None = None,
    tilt_deg: float | None = None,
    structure: float | None = None,
) -> dict:
    """The evidence dict for ``model`` fitted on ``kpts_query`` (N, 2) query pixels.

    ``H`` is the homography whose footprint is judged (default ``model.matrix``), in the frame where
    ``expected_area`` (pixels²) is given.
    """
    H = model.matrix if H is None else H
    ev = {k: None for k in FEATURES}
    ev.update(
        inliers=float(model.n_inliers),
        matches=float(model.n_matches),
        inlier_ratio=float(model.inlier_ratio),
        pair_confidence=None if pair_confidence is None else float(pair_confidence),
        stability=None if stability is None else float(stability),
        structure=None if structure is None else float(structure),
    )
    if model.n_matches:
        ev["spread"] = inlier_spread(np.asarray(kpts_query)[model.inliers], query_size)
    if H is not None:
        quad = project_points(H, image_corners(*query_size))
        area = polygon_area(quad) if np.isfinite(quad).all() else 0.0
        if expected_area and area > 0:
            ev["area_log_ratio"] = float(math.log(area / expected_area))
        aniso = local_anisotropy(H, query_size)
        if math.isfinite(aniso):
            expected = -math.log(max(math.cos(math.radians(tilt_deg)), 0.05)) if tilt_deg is not None else 0.0
            ev["anisotropy_excess"] = float(aniso - expected)
    return ev
