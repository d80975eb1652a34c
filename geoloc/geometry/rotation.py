"""Rotations: quarter turns of images, in-plane rotation homographies, camera rotation matrices.

Pixel-centre convention: (0, 0) is the centre of the top-left pixel, the image's outer corner is
(−0.5, −0.5); all 3×3 maps here act on pixel-centre coordinates. Angles of in-plane rotations are
counter-clockwise *on screen* (y points down), the sense of ``np.rot90``.
"""

from __future__ import annotations

import math

import numpy as np

from geoloc.errors import InputError


def rotate90(image, k: int) -> np.ndarray:
    """``image`` (H, W) or (H, W, C) turned by ``k`` quarter-turns counter-clockwise (contiguous copy)."""
    return np.ascontiguousarray(np.rot90(np.asarray(image), k % 4, axes=(0, 1)))


def rot90_matrix(k: int, size) -> np.ndarray:
    """3×3 map from pixel centres of a ``size`` = (width, height) image to those of ``rotate90(image, k)``.

    One quarter-turn sends (x, y) to (y, W − 1 − x).
    """
    w, h = int(size[0]), int(size[1])
    k %= 4
    if k == 0:
        return np.eye(3)
    if k == 1:
        return np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, w - 1.0], [0.0, 0.0, 1.0]])
    if k == 2:
        return np.array([[-1.0, 0.0, w - 1.0], [0.0, -1.0, h - 1.0], [0.0, 0.0, 1.0]])
    return np.array([[0.0, -1.0, h - 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def quarter_turns(angle_deg: float) -> int | None:
    """``angle_deg`` as a quarter-turn count 0–3 when it is a multiple of 90° (to 1e-9), else None."""
    q = float(angle_deg) / 90.0
    k = round(q)
    return int(k) % 4 if abs(q - k) < 1e-9 else None


def rotation_homography(size, angle_deg: float) -> tuple[np.ndarray, tuple[int, int]]:
    """In-plane rotation of a ``size`` = (width, height) image by ``angle_deg`` onto a canvas that holds all of it.

    Returns (R, (out_w, out_h)): R 3×3 maps source pixel centres to canvas pixel centres. Multiples of
    90° give exactly :func:`rot90_matrix` (the canvas is the turned image, no border).
    """
    w, h = float(size[0]), float(size[1])
    if not (w > 0 and h > 0) or not math.isfinite(float(angle_deg)):
        raise InputError(f"need a positive size and a finite angle, got size={size}, angle={angle_deg}")
    k = quarter_turns(angle_deg)
    if k is not None:
        return rot90_matrix(k, size), ((int(w), int(h)) if k % 2 == 0 else (int(h), int(w)))
    t = math.radians(float(angle_deg))
    c, s = math.cos(t), math.sin(t)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    out_w = int(math.ceil(abs(w * c) + abs(h * s) - 1e-9))
    out_h = int(math.ceil(abs(w * s) + abs(h * c) - 1e-9))
    # y points down, so counter-clockwise on screen is [[c, s], [-s, c]].
    R = np.array(
        [[c, s, (out_w - 1) / 2 - c * cx - s * cy], [-s, c, (out_h - 1) / 2 + s * cx - c * cy], [0.0, 0.0, 1.0]]
    )
    return R, (out_w, out_h)


def scale_homography(sx: float, sy: float | None = None) -> np.ndarray:
    """3×3 map from pixel centres of an image to those of the image resampled by ``sx`` × ``sy`` (default sx).

    Outer corners stay corners: (−0.5, −0.5) ↦ (−0.5, −0.5), so x ↦ sx·(x + 0.5) − 0.5 (``cv2.resize``'s
    map with sx = new width / old width).
    """
    sx = float(sx)
    sy = sx if sy is None else float(sy)
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def rot_x(angle_rad: float) -> np.ndarray:
    """Right-handed 3×3 rotation about the x axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """Right-handed 3×3 rotation about the y axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """Right-handed 3×3 rotation about the z axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
