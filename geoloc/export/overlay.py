"""The placed photo drawn over a map thumbnail, so a person sees at a glance whether the placement is right."""

from __future__ import annotations

import numpy as np


def draw_photo(canvas: np.ndarray, photo: np.ndarray, H, opacity: float = 0.7) -> np.ndarray:
    """Blend ``photo`` ((h, w) or (h, w, 3) uint8) into ``canvas`` ((H, W, 3) uint8, in place) where ``H`` (3×3,
    photo pixel centres → canvas pixel centres) puts it; returns ``canvas``."""
    import cv2

    size = (canvas.shape[1], canvas.shape[0])
    H = np.asarray(H, dtype=np.float64)
    rgb = cv2.cvtColor(photo, cv2.COLOR_GRAY2RGB) if photo.ndim == 2 else photo
    # Shrinking a large photo onto a thumbnail: average first (area), so the overlay is not aliased.
    scale = np.sqrt(abs(np.linalg.det(H[:2, :2]))) / max(abs(H[2, 2]), 1e-12)
    if scale < 0.5:
        f = max(scale, 1.0 / max(rgb.shape[:2]))
        small = cv2.resize(
            rgb, (max(1, round(rgb.shape[1] * f)), max(1, round(rgb.shape[0] * f))), interpolation=cv2.INTER_AREA
        )
        back = np.array([[rgb.shape[1] / small.shape[1], 0, 0], [0, rgb.shape[0] / small.shape[0], 0], [0, 0, 1.0]])
        half = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
        H = H @ np.linalg.inv(half) @ back @ half  # small's pixel centres → photo's → canvas
        rgb = small
    warped = cv2.warpPerspective(
        np.ascontiguousarray(rgb), H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    inside = (
        cv2.warpPerspective(
            np.full(rgb.shape[:2], 255, np.uint8),
            H,
            size,
            flags=cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        > 0
    )
    canvas[inside] = (opacity * warped[inside] + (1.0 - opacity) * canvas[inside]).astype(np.uint8)
    return canvas
