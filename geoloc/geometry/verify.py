"""Homography / affine estimation with inlier statistics and degeneracy checks.

Points are (N, 2) pixel-centre coordinates, query → reference. Estimation uses OpenCV's USAC
MAGSAC++ by default (``method="magsac"``); ``"ransac"`` selects classic RANSAC (EarthMatch's
pinned default). ``threshold`` is the inlier reprojection threshold in reference pixels.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from geoloc.errors import InputError
from geoloc.geometry.polygon import signed_area

MIN_MATCHES_H = 5  # EarthMatch: fewer than 5 matches give no homography
MIN_MATCHES_A = 3


@dataclasses.dataclass(frozen=True)
class GeometricModel:
    """Result of a robust fit.

    ``matrix`` is 3×3 (affine models have last row [0, 0, 1]) or None when no model was found,
    in which case ``reason`` says why; ``inliers`` (N,) bool; ``errors`` (N,) reprojection error in
    reference pixels (inf where no model).
    """

    matrix: np.ndarray | None
    kind: str
    inliers: np.ndarray
    errors: np.ndarray
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.matrix is not None

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def n_matches(self) -> int:
        return len(self.inliers)

    @property
    def inlier_ratio(self) -> float:
        return self.n_inliers / self.n_matches if self.n_matches else 0.0

    @classmethod
    def failed(cls, n: int, kind: str, reason: str) -> "GeometricModel":
        return cls(None, kind, np.zeros(n, bool), np.full(n, np.inf), reason)


def project_points(H: np.ndarray, pts) -> np.ndarray:
    """Apply a 3×3 homography to (N, 2) points; points mapped to infinity come back as inf."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ np.asarray(H, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = h[:, :2] / h[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.inf
    return out


def homography_jacobian(H: np.ndarray, x: float, y: float) -> np.ndarray:
    """The 2×2 Jacobian of the homography ``H`` at point (x, y) (its local linear map)."""
    H = np.asarray(H, dtype=np.float64)
    p = H @ np.array([x, y, 1.0])
    return (H[:2, :2] * p[2] - np.outer(p[:2], H[2, :2])) / p[2] ** 2


def local_turn_and_scale(H: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """The homography ``H`` (image A → image B pixels) near point (x, y) of A as a turn and a scale:
    (degrees in [0, 360) that A shows B's content turned counter-clockwise on screen (y down), B pixels per A
    pixel: the square root of the Jacobian's absolute determinant). The turn is that of the scaled rotation
    nearest the Jacobian (least squares), so unequal scales along the image axes do not move it."""
    J = homography_jacobian(H, x, y)
    turn = math.degrees(math.atan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1])) % 360.0
    return turn, math.sqrt(abs(float(np.linalg.det(J))))


def image_corners(width: float, height: float) -> np.ndarray:
    """(4, 2) outer corners TL, TR, BR, BL of a width×height image in pixel-centre coordinates."""
    return np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]])


def _check_points(src, dst) -> tuple[np.ndarray, np.ndarray]:
    src = np.asarray(src, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(dst, dtype=np.float64).reshape(-1, 2)
    if len(src) != len(dst):
        raise InputError(f"point arrays differ in length: {len(src)} vs {len(dst)}")
    return src, dst


def _method_flag(method: str) -> int:
    import cv2

    flags = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC, "lmeds": cv2.LMEDS}
    if method not in flags:
        raise InputError(f"unknown estimation method {method!r}", hint=f"choose one of {', '.join(flags)}")
    return flags[method]


def estimate_homography(
    src, dst, method: str = "magsac", threshold: float = 3.0, confidence: float = 0.999, max_iters: int = 10000
) -> GeometricModel:
    """Robust homography ``dst ~ H @ src``."""
    import cv2

    src, dst = _check_points(src, dst)
    flag = _method_flag(method)
    n = len(src)
    if n < MIN_MATCHES_H:
        return GeometricModel.failed(n, "homography", f"too few matches ({n} < {MIN_MATCHES_H})")
    try:
        H, mask = cv2.findHomography(src, dst, flag, threshold, maxIters=max_iters, confidence=confidence)
    except cv2.error as exc:
        return GeometricModel.failed(n, "homography", f"estimation failed: {str(exc).strip()[:120]}")
    if H is None or not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        return GeometricModel.failed(n, "homography", "no homography found")
    errors = np.linalg.norm(project_points(H, src) - dst, axis=1)
    return GeometricModel(H / H[2, 2], "homography", mask.ravel().astype(bool), errors)


def estimate_affine(
    src, dst, method: str = "magsac", threshold: float = 3.0, confidence: float = 0.999, max_iters: int = 10000
) -> GeometricModel:
    """Robust 6-dof affine ``dst ~ A @ src``, returned as a 3×3 matrix."""
    import cv2

    src, dst = _check_points(src, dst)
    flag = _method_flag(method)
    n = len(src)
    if n < MIN_MATCHES_A:
        return GeometricModel.failed(n, "affine", f"too few matches ({n} < {MIN_MATCHES_A})")
    try:
        A, mask = cv2.estimateAffine2D(
            src, dst, method=flag, ransacReprojThreshold=threshold, maxIters=max_iters, confidence=confidence
        )
    except cv2.error as exc:
        return GeometricModel.failed(n, "affine", f"estimation failed: {str(exc).strip()[:120]}")
    if A is None or not np.isfinite(A).all():
        return GeometricModel.failed(n, "affine", "no affine found")
    M = np.vstack([A, [0.0, 0.0, 1.0]])
    errors = np.linalg.norm(project_points(M, src) - dst, axis=1)
    return GeometricModel(M, "affine", mask.ravel().astype(bool), errors)


def check_homography(
    H: np.ndarray | None,
    width: float,
    height: float,
    *,
    reference_area: float | None = None,
    max_area_ratio: float = 9.0,
    min_area_ratio: float = 1e-4,
    max_condition: float = 1e10,
    allow_reflection: bool = False,
) -> str | None:
    """Return why ``H`` (query width×height → reference) is degenerate, or None when it is usable.

    Checks: finite and non-singular (condition number), the projected query quadrilateral on one side of the
    horizon (then it is convex: a projective map keeps a convex quad convex unless its line at infinity crosses
    it), not mirrored (a photo of the ground can't be a reflection of the map, unless ``allow_reflection``),
    and its area within [min_area_ratio, max_area_ratio] × ``reference_area`` (default: the query
    area itself).
    """
    if H is None:
        return "no homography"
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        return "homography is not a finite 3×3 matrix"
    if np.linalg.cond(H) > max_condition:
        return "homography is near-singular"
    quad = project_points(H, image_corners(width, height))
    if not np.isfinite(quad).all():
        return "projected quadrilateral reaches infinity"
    # A corner mapped behind the projection centre flips the sign of w.
    w = np.hstack([image_corners(width, height), np.ones((4, 1))]) @ H[2]
    if not ((w > 0).all() or (w < 0).all()):
        return "projected quadrilateral folds through the horizon"
    signed = signed_area(quad)
    if signed < 0 and not allow_reflection:  # the corners run clockwise → orientation reversed
        return "homography mirrors the image"
    area = abs(signed)
    ref = float(reference_area if reference_area is not None else width * height)
    if area > max_area_ratio * ref:
        return f"projected area {area / ref:.1f}× the crop area exceeds {max_area_ratio:g}×"
    if area < min_area_ratio * ref:
        return f"projected area {area / ref:.2g}× the crop area is below {min_area_ratio:g}×"
    return None
