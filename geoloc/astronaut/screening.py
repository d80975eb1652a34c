"""Cheap screening of basemap windows against a photo: a coarse, rotation-aware normalized cross-correlation.

The photo is squashed to ``size²`` gray pixels (as the verification squashes it), reduced to its local contrast
(:func:`feature`), masked to its inscribed disk (the part that stays inside the frame whatever the turn) less its
clouds, and turned through every angle of a full circle. Each turn is correlated with the same feature of a
coarse gray rendering of the basemap (one pixel = a window side / ``size``) at every position. Over the turn's
mask ``M`` (``n`` pixels) at position ``x``, with ``T'`` the turned template minus its mean on ``M`` (0 outside)::

    NCC(x) = Σ T'·I / sqrt(Σ T'² · (Σ_M I² − (Σ_M I)² / n))

Each turn costs three (FFT) correlations over the coarse basemap. Positions where less than ``min_valid`` of the
disk holds basemap pixels score −inf.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Floor of the basemap's local standard deviation (feature units): flat ground (water, haze) cannot score high.
MIN_STD = 2.0
#: Photo pixels brighter than this in every band (of 255) are cloud, and so are their neighbours.
CLOUD_MIN_RGB = 200
#: Fewer valid template pixels than this fraction of the disk: the photo's clouds are ignored (nothing else left).
MIN_TEMPLATE_FRACTION = 0.15


@dataclasses.dataclass(frozen=True)
class Templates:
    """The photo turned through ``angles_deg`` (counter-clockwise): ``stack`` (A, size, size) float32, zero-mean
    on its ``masks`` (A, size, size) float32 {0, 1} (the disk, less clouds) and zero outside them."""

    stack: np.ndarray
    masks: np.ndarray
    angles_deg: np.ndarray

    @property
    def size(self) -> int:
        return self.stack.shape[1]


def disk_mask(size: int) -> np.ndarray:
    r = (size - 1) / 2
    yy, xx = np.mgrid[0:size, 0:size]
    return (((xx - r) ** 2 + (yy - r) ** 2) <= r * r).astype(np.float32)


def feature(gray: np.ndarray, valid: np.ndarray, size: int) -> np.ndarray:
    """What is correlated: gray minus its local mean (a difference of Gaussians at a sixth of the template),
    so that haze, gain and slow shading do not count; invalid pixels are filled from their valid neighbours
    first (so their edges add nothing) and give 0."""
    import cv2

    g = gray.astype(np.float32)
    v = valid.astype(np.float32)
    fine = cv2.GaussianBlur(g * v, (0, 0), 0.6) / np.maximum(cv2.GaussianBlur(v, (0, 0), 0.6), 1e-3)
    coarse = cv2.GaussianBlur(g * v, (0, 0), size / 6) / np.maximum(cv2.GaussianBlur(v, (0, 0), size / 6), 1e-3)
    return np.where(valid, fine - coarse, 0.0).astype(np.float32)


def cloud_mask(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: white pixels of an RGB uint8 photo (every band ≥ ``CLOUD_MIN_RGB``), grown by 1 % of the
    photo's side (cloud edges are blended)."""
    import cv2

    if image.ndim != 3:
        return np.zeros(image.shape[:2], bool)
    white = (image.min(axis=2) >= CLOUD_MIN_RGB).astype(np.uint8)
    r = max(1, int(round(0.01 * max(image.shape[:2]))))
    return cv2.dilate(white, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0


def photo_templates(
    image: np.ndarray, mask: np.ndarray, size: int, angle_step_deg: float, tilt_deg: float = 0.0, look_deg: float = 0.0
) -> Templates:
    """A photo (H, W[, 3]) uint8 with its valid ``mask`` → its turned, disk-masked templates, one every
    ``angle_step_deg`` degrees; clouds (:func:`cloud_mask`) are left out of the masks.

    An oblique photo's ground is stretched along the look direction by 1 / cos(tilt) (flat ground, at the centre)
    relative to across it: each turn is stretched so along ``look_deg`` (the map direction from the ground toward
    the nadir point, counter-clockwise from east), at the same area."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    valid = mask & ~cloud_mask(image)
    small = cv2.resize(gray.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    ok = cv2.resize(valid.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA) > 0.5
    if ok.mean() < MIN_TEMPLATE_FRACTION:
        ok = cv2.resize(mask.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA) > 0.5
    feat = feature(small, ok, size)
    disk = disk_mask(size)
    angles = np.arange(0.0, 360.0, angle_step_deg)
    c = np.array([(size - 1) / 2, (size - 1) / 2])
    s = 1.0 / max(np.cos(np.radians(min(abs(tilt_deg), 75.0))), 0.25)
    u = np.array([np.cos(np.radians(look_deg)), -np.sin(np.radians(look_deg))])  # image rows point south
    stretch = (np.eye(2) + (s - 1.0) * np.outer(u, u)) / np.sqrt(s)
    out = np.zeros((len(angles), size, size), np.float32)
    masks = np.zeros_like(out)
    for i, a in enumerate(angles):
        M = stretch @ cv2.getRotationMatrix2D(tuple(c), float(a), 1.0)[:, :2]
        A = np.column_stack([M, c - M @ c])
        t = cv2.warpAffine(feat, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        m = (
            cv2.warpAffine(
                ok.astype(np.float32), A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
            )
            > 0.99
        ) & (disk > 0)
        if m.sum() < 8:
            continue
        masks[i] = m
        out[i] = np.where(m, t - t[m].mean(), 0.0)
    return Templates(out, masks, angles)


def ncc_map(
    image: np.ndarray, valid: np.ndarray, templates: Templates, min_valid: float
) -> tuple[np.ndarray, np.ndarray]:
    """Best NCC over the turns at every template position of ``image`` (H, W) gray float32 with ``valid`` (H, W)
    bool: (score (H − size + 1, W − size + 1) float32, −inf where the disk is under ``min_valid`` valid; index of
    the best angle, same shape)."""
    import cv2

    size = templates.size
    disk = disk_mask(size)
    img = feature(image, valid, size)
    img2 = img * img
    frac = cv2.matchTemplate(valid.astype(np.float32), disk, cv2.TM_CCORR) / float(disk.sum())
    best = np.full(frac.shape, -np.inf, np.float32)
    arg = np.zeros(frac.shape, np.int16)
    for i, (t, m) in enumerate(zip(templates.stack, templates.masks)):
        n = float(m.sum())
        norm = float(np.sqrt((t * t).sum()))
        if n < 8 or norm == 0:
            continue
        s1 = cv2.matchTemplate(img, m, cv2.TM_CCORR)
        s2 = cv2.matchTemplate(img2, m, cv2.TM_CCORR)
        std_sum = np.sqrt(np.maximum(s2 - s1 * s1 / n, n * MIN_STD**2))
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
