"""Match plots drawn with OpenCV: query and reference side by side, matches as lines, projected outline.

Colours (RGB): inlier matches green, outliers red, the query outline projected through the
homography onto the reference yellow. Large images are scaled down so the plot fits ``max_height``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from geoloc.errors import InputError
from geoloc.run.atomicio import atomic_write_bytes

INLIER = (0, 200, 0)
OUTLIER = (220, 40, 40)
OUTLINE = (255, 220, 0)


def _rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"plot images must be uint8, got {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise InputError(f"plot images must be (H, W) or (H, W, 3), got shape {image.shape}")


def _resized(image: np.ndarray, scale: float) -> np.ndarray:
    import cv2

    if scale == 1.0:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)


def draw_matches(
    query: np.ndarray,
    reference: np.ndarray,
    kpts_query,
    kpts_ref,
    inliers=None,
    outline=None,
    max_height: int = 900,
    max_lines: int = 400,
) -> np.ndarray:
    """An (H, Wq + Wr, 3) uint8 RGB canvas.

    ``query``/``reference``: (H, W) or (H, W, 3) uint8; ``kpts_*``: (N, 2) pixel-centre (x, y);
    ``inliers``: (N,) bool (all inliers when None); ``outline``: (M, 2) reference pixel coordinates of
    the projected query outline, or None. At most ``max_lines`` matches are drawn (evenly subsampled,
    outliers first so that inliers stay on top).
    """
    import cv2

    q, r = _rgb(query), _rgb(reference)
    scale = min(1.0, max_height / max(q.shape[0], r.shape[0]))
    q, r = _resized(q, scale), _resized(r, scale)
    height = max(q.shape[0], r.shape[0])
    canvas = np.zeros((height, q.shape[1] + r.shape[1], 3), np.uint8)
    canvas[: q.shape[0], : q.shape[1]] = q
    canvas[: r.shape[0], q.shape[1] :] = r
    offset = np.array([q.shape[1], 0.0])

    def to_canvas(pts) -> np.ndarray:  # pixel-centre coordinates → canvas pixel positions
        return (np.asarray(pts, np.float64).reshape(-1, 2) + 0.5) * scale - 0.5

    pq, pr = to_canvas(kpts_query), to_canvas(kpts_ref) + offset
    if len(pq) != len(pr):
        raise InputError(f"keypoint arrays differ in length: {len(pq)} vs {len(pr)}")
    inl = np.ones(len(pq), bool) if inliers is None else np.asarray(inliers, bool).reshape(-1)
    order = np.concatenate([np.flatnonzero(~inl), np.flatnonzero(inl)])
    if len(order) > max_lines:
        order = order[np.linspace(0, len(order) - 1, max_lines).round().astype(int)]
    for i in order:
        color = INLIER if inl[i] else OUTLIER
        a, b = tuple(int(c) for c in np.round(pq[i])), tuple(int(c) for c in np.round(pr[i]))
        cv2.line(canvas, a, b, color, 1, cv2.LINE_AA)
        cv2.circle(canvas, a, 2, color, -1, cv2.LINE_AA)
        cv2.circle(canvas, b, 2, color, -1, cv2.LINE_AA)
    if outline is not None:
        ring = to_canvas(outline) + offset
        if np.isfinite(ring).all():
            cv2.polylines(canvas, [np.round(ring).astype(np.int32).reshape(-1, 1, 2)], True, OUTLINE, 2, cv2.LINE_AA)
    return canvas


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG, atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise InputError("PNG encoding failed", path=path)
    return atomic_write_bytes(path, buf.tobytes())
