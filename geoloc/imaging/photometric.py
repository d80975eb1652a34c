"""Photometric normalizations applied to both images of a pair before matching (options, measured in
``bench/photometric.py``): CLAHE, per-channel standardization, gradient magnitude.

Each takes and returns an (H, W) or (H, W, 3) uint8 image with its (H, W) valid mask; statistics use valid
pixels only and invalid pixels stay 0.
"""

from __future__ import annotations

import numpy as np

from geoloc.config.match import PHOTOMETRIC_MODES
from geoloc.errors import ConfigError


def _channels(image: np.ndarray) -> list[np.ndarray]:
    return [image] if image.ndim == 2 else [image[..., c] for c in range(image.shape[2])]


def _stack(chans: list[np.ndarray], like: np.ndarray) -> np.ndarray:
    return chans[0] if like.ndim == 2 else np.stack(chans, axis=-1)


def clahe(image: np.ndarray, mask: np.ndarray, clip: float = 2.0, tiles: int = 8) -> np.ndarray:
    """Contrast-limited adaptive histogram equalization per channel (OpenCV, ``tiles``×``tiles`` grid)."""
    import cv2

    op = cv2.createCLAHE(clipLimit=clip, tileGridSize=(tiles, tiles))
    return _stack(
        [np.where(mask, op.apply(np.ascontiguousarray(c)), 0).astype(np.uint8) for c in _channels(image)], image
    )


def standardize(image: np.ndarray, mask: np.ndarray, spread: float = 2.5) -> np.ndarray:
    """Per channel: zero mean, unit deviation over valid pixels, ±``spread`` σ mapped to 0–255."""
    out = []
    for c in _channels(image):
        v = c[mask].astype(np.float64)
        mu, sd = (float(v.mean()), float(v.std())) if v.size else (0.0, 1.0)
        z = (c.astype(np.float64) - mu) / max(sd, 1e-6)
        out.append(np.where(mask, np.clip((z / spread + 1.0) * 127.5, 0, 255), 0).round().astype(np.uint8))
    return _stack(out, image)


def gradient(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Gray gradient magnitude (Sobel 3×3), scaled so its 99th percentile over valid pixels is 255."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    g = gray.astype(np.float32)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    inner = mask.copy()
    inner[[0, -1], :] = inner[:, [0, -1]] = False
    top = float(np.percentile(mag[inner], 99)) if inner.any() else 1.0
    return np.where(mask, np.clip(mag * (255.0 / max(top, 1e-6)), 0, 255), 0).astype(np.uint8)


def normalize(image: np.ndarray, mask: np.ndarray, mode: str) -> np.ndarray:
    """``image`` under photometric normalization ``mode`` (one of :data:`~geoloc.config.match.PHOTOMETRIC_MODES`)."""
    if mode == "none":
        return image
    ops = {"clahe": clahe, "standardize": standardize, "gradient": gradient}
    if mode not in ops:
        raise ConfigError(
            f"unknown photometric normalization {mode!r}", hint=f"choose one of {', '.join(PHOTOMETRIC_MODES)}"
        )
    return ops[mode](image, mask)
