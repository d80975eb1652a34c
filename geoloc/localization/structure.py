"""Structure agreement: do the photo's edges fall on the reference's edges once the photo is warped by ``H``?

A dense aligner's sampled correspondences agree with one homography even on a wrong pair, so its inlier count
says nothing; this check looks at the pixels instead. Both images are smoothed at a common scale, no finer than
the coarser of the two pixel sizes (the photo is area-averaged to the reference's pixel size first), and
their gradient fields are compared over the overlap:

    agreement = |Σ ∇q · ∇r| / sqrt(Σ |∇q|² · Σ |∇r|²)    in [0, 1]

1 means the same edges in the same places, about 0 unrelated ground: the gradients of unrelated places are
uncorrelated, and a shift of parallel structure (field rows, streets) flips as many of them as it keeps, which
an orientation-only comparison would count as agreement. The absolute value keeps a photo whose contrast is
inverted as a whole (snow, another band). The measure depends neither on brightness and contrast nor on the
number of correspondences, and costs one warp.
"""

from __future__ import annotations

import math

import numpy as np

from geoloc.geometry.verify import homography_jacobian

#: Side (px) of the working grid: the comparison runs at this size or below.
WORK_SIDE = 512
#: Gaussian smoothing (working pixels) before the gradients: removes resampling noise and small misalignment.
SIGMA = 2.0
#: An overlap below this fraction of the working reference is too small to judge (None).
MIN_OVERLAP = 0.02


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    g = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return g.astype(np.float32)


def structure_agreement(
    query: np.ndarray,
    query_mask: np.ndarray | None,
    reference: np.ndarray,
    reference_mask: np.ndarray | None,
    H: np.ndarray,
) -> float | None:
    """Gradient agreement in [−1, 1] of ``query`` (H, W[, 3] uint8) warped by ``H`` (3×3, query pixels →
    reference pixels) with ``reference``, over the valid overlap; None when the overlap is too small or ``H``
    degenerate."""
    import cv2

    from geoloc.imaging.warp import resize_image

    H = np.asarray(H, float)
    # Reference pixels per query pixel at the query's centre.
    with np.errstate(divide="ignore", invalid="ignore"):
        det = abs(np.linalg.det(homography_jacobian(H, (query.shape[1] - 1) / 2, (query.shape[0] - 1) / 2)))
    s = math.sqrt(det) if np.isfinite(det) else 0.0
    if not 1e-3 < s < 1e3:
        return None
    r, rm, S = reference, reference_mask, np.eye(3)
    f = min(1.0, WORK_SIDE / max(reference.shape[:2]))
    if f < 1.0:
        r, rm, S = resize_image(reference, (round(reference.shape[1] * f), round(reference.shape[0] * f)), rm)
    q, qm, M = query, query_mask, np.eye(3)
    if s * f < 1.0:  # the photo is finer than the working grid: area-average it to that pixel size first
        size = (max(8, round(query.shape[1] * s * f)), max(8, round(query.shape[0] * s * f)))
        q, qm, M = resize_image(query, size, query_mask)
    W = S @ H @ np.linalg.inv(M)
    h, w = r.shape[:2]
    qm = np.ones(q.shape[:2], bool) if qm is None else np.asarray(qm, bool)
    rm = np.ones(r.shape[:2], bool) if rm is None else np.asarray(rm, bool)
    warped = cv2.warpPerspective(_gray(q), W, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    inside = cv2.warpPerspective(qm.astype(np.uint8), W, (w, h), flags=cv2.INTER_NEAREST, borderValue=0) > 0
    # Gradients next to a mask edge see the border, not the scene.
    k = np.ones((2 * math.ceil(2 * SIGMA) + 3,) * 2, np.uint8)
    valid = cv2.erode((inside & rm).astype(np.uint8), k) > 0
    if valid.mean() < MIN_OVERLAP:
        return None

    def gradient(img):
        img = cv2.GaussianBlur(img, (0, 0), SIGMA)
        return cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)[valid], cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)[valid]

    ax, ay = gradient(warped)
    bx, by = gradient(_gray(r))
    na, nb = float(np.dot(ax, ax) + np.dot(ay, ay)), float(np.dot(bx, bx) + np.dot(by, by))
    if na <= 0 or nb <= 0:
        return None
    return abs(float(np.dot(ax, bx) + np.dot(ay, by))) / math.sqrt(na * nb)
