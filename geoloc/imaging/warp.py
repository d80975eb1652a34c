"""Resampling an image together with its valid mask, returning the pixel map applied.

Every function returns ``(image, mask, M)`` with ``M`` the 3×3 map from source pixel centres to output
pixel centres, so keypoints found in the output go back with ``inv(M)``.
"""

from __future__ import annotations

import numpy as np

from geoloc.geometry.rotation import quarter_turns, rot90_matrix, rotate90, rotation_homography, scale_homography


def _mask(image: np.ndarray, mask) -> np.ndarray:
    return np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)


def rotate_image(image: np.ndarray, angle_deg: float, mask=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``image`` (H, W[, C]) turned counter-clockwise by ``angle_deg`` on a canvas that holds all of it.

    Multiples of 90° are exact quarter turns; other angles are bilinear, the new border masked out.
    """
    import cv2

    mask = _mask(image, mask)
    k = quarter_turns(angle_deg)
    if k is not None:
        return rotate90(image, k), rotate90(mask, k), rot90_matrix(k, (image.shape[1], image.shape[0]))
    R, (w, h) = rotation_homography((image.shape[1], image.shape[0]), angle_deg)
    out = cv2.warpAffine(
        np.ascontiguousarray(image),
        R[:2],
        (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    m = (
        cv2.warpAffine(
            mask.astype(np.uint8), R[:2], (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        > 0
    )
    return out, m, R


def resize_image(image: np.ndarray, size, mask=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``image`` resampled to ``size`` = (width, height): area averaging when shrinking, bilinear when growing."""
    import cv2

    mask = _mask(image, mask)
    h0, w0 = image.shape[:2]
    w, h = max(1, int(size[0])), max(1, int(size[1]))
    if (w, h) == (w0, h0):
        return image, mask, np.eye(3)
    interp = cv2.INTER_AREA if w * h < w0 * h0 else cv2.INTER_LINEAR
    out = cv2.resize(np.ascontiguousarray(image), (w, h), interpolation=interp)
    m = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    return out, m, scale_homography(w / w0, h / h0)


def coarse_grid(width: int, height: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixel columns and rows every ``step`` px, the last column and row included (float64): where a smooth
    map is evaluated before :func:`densify` fills in the pixels between."""
    xs = np.unique(np.append(np.arange(0, width, step), width - 1)).astype(np.float64)
    ys = np.unique(np.append(np.arange(0, height, step), height - 1)).astype(np.float64)
    return xs, ys


def densify(values: np.ndarray, xs: np.ndarray, ys: np.ndarray, width: int, height: int) -> np.ndarray:
    """``values`` (len(ys), len(xs)[, C], float32) given on :func:`coarse_grid`'s ``xs``/``ys`` → every pixel of a
    ``width`` × ``height`` image, bilinear (the grid's last step may be shorter than the others)."""
    import cv2

    fx, fy = np.meshgrid(
        np.interp(np.arange(width), xs, np.arange(len(xs))).astype(np.float32),
        np.interp(np.arange(height), ys, np.arange(len(ys))).astype(np.float32),
    )
    return cv2.remap(values, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
