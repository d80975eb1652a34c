"""Cheap screening of basemap windows against a photo: a coarse, rotation-aware normalized cross-correlation.

The photo is squashed to ``size²`` gray pixels (as the verification squashes it), masked to its inscribed disk
(the part that stays inside the frame whatever the turn) and turned through every angle of a full circle. Each
turn is correlated with a coarse gray rendering of the basemap (one pixel = a window side / ``size``) at every
position. Over the disk ``D`` at position ``x``, with ``T'`` the turned template minus its disk mean (0 outside
the disk)::

    NCC(x) = Σ T'·I / sqrt(Σ T'² · (Σ_D I² − (Σ_D I)² / n))

The disk does not turn, so the basemap's local disk statistics are computed once for every angle and each angle
costs one (FFT) correlation. Positions where less than ``min_valid`` of the disk holds basemap pixels score −inf.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Floor of the basemap's local standard deviation (gray levels): flat ground (water, haze) cannot score high.
MIN_STD = 4.0


@dataclasses.dataclass(frozen=True)
class Templates:
    """The photo turned through ``angles_deg`` (counter-clockwise): ``stack`` (A, size, size) float32, zero-mean
    on ``disk`` (size, size) float32 {0, 1} and zero outside it."""

    stack: np.ndarray
    disk: np.ndarray
    angles_deg: np.ndarray

    @property
    def size(self) -> int:
        return self.disk.shape[0]


def disk_mask(size: int) -> np.ndarray:
    r = (size - 1) / 2
    yy, xx = np.mgrid[0:size, 0:size]
    return (((xx - r) ** 2 + (yy - r) ** 2) <= r * r).astype(np.float32)


def photo_templates(gray: np.ndarray, size: int, angle_step_deg: float, tilt_deg: float = 0.0,
                    look_deg: float = 0.0) -> Templates:
    """``gray`` (H, W) photo → its turned, disk-masked templates, one every ``angle_step_deg`` degrees.

    An oblique photo's ground is stretched along the look direction by 1 / cos(tilt) (flat ground, at the centre)
    relative to across it: each turn is stretched so along ``look_deg`` (the map direction from the ground toward
    the nadir point, counter-clockwise from east), at the same area."""
    import cv2

    small = cv2.resize(gray.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    disk = disk_mask(size)
    on = disk > 0
    angles = np.arange(0.0, 360.0, angle_step_deg)
    c = np.array([(size - 1) / 2, (size - 1) / 2])
    s = 1.0 / max(np.cos(np.radians(min(abs(tilt_deg), 75.0))), 0.25)
    u = np.array([np.cos(np.radians(look_deg)), -np.sin(np.radians(look_deg))])  # image rows point south
    stretch = (np.eye(2) + (s - 1.0) * np.outer(u, u)) / np.sqrt(s)
    out = np.empty((len(angles), size, size), np.float32)
    for i, a in enumerate(angles):
        M = stretch @ cv2.getRotationMatrix2D(tuple(c), float(a), 1.0)[:, :2]
        A = np.column_stack([M, c - M @ c])
        t = cv2.warpAffine(small, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        out[i] = np.where(on, t - t[on].mean(), 0.0)
    return Templates(out, disk, angles)


def ncc_map(image: np.ndarray, valid: np.ndarray, templates: Templates, min_valid: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Best NCC over the turns at every template position of ``image`` (H, W) gray float32 with ``valid`` (H, W)
    bool: (score (H − size + 1, W − size + 1) float32, −inf where the disk is under ``min_valid`` valid; index of
    the best angle, same shape)."""
    import cv2

    disk = templates.disk
    n = float(disk.sum())
    ok = valid.astype(np.float32)
    mean = float(image[valid].mean()) if valid.any() else 0.0
    img = np.where(valid, image - mean, 0.0).astype(np.float32)  # nodata at the mean: no pull on the sums
    s1 = cv2.matchTemplate(img, disk, cv2.TM_CCORR)
    s2 = cv2.matchTemplate(img * img, disk, cv2.TM_CCORR)
    frac = cv2.matchTemplate(ok, disk, cv2.TM_CCORR) / n
    std_sum = np.sqrt(np.maximum(s2 - s1 * s1 / n, n * MIN_STD ** 2))
    best = np.full(s1.shape, -np.inf, np.float32)
    arg = np.zeros(s1.shape, np.int16)
    for i, t in enumerate(templates.stack):
        norm = float(np.sqrt((t * t).sum())) or 1.0
        score = cv2.matchTemplate(img, t, cv2.TM_CCORR) / (std_sum * norm)
        better = score > best
        best[better] = score[better]
        arg[better] = i
    best[frac < min_valid] = -np.inf
    return best, arg


def block_peaks(score: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split ``score`` into ``step × step`` blocks; per block its best position: (rows, cols, values), flat, in
    row-major block order (blocks with no finite score included, value −inf)."""
    h, w = score.shape
    bh, bw = -(-h // step), -(-w // step)
    padded = np.full((bh * step, bw * step), -np.inf, np.float32)
    padded[:h, :w] = score
    blocks = padded.reshape(bh, step, bw, step).transpose(0, 2, 1, 3).reshape(bh * bw, step * step)
    k = blocks.argmax(axis=1)
    values = blocks[np.arange(len(k)), k]
    bi, bj = np.divmod(np.arange(bh * bw), bw)
    return bi * step + k // step, bj * step + k % step, values
