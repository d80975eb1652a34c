"""Classical offline aligners on OpenCV detectors: RootSIFT, SIFT-NN, ORB, AKAZE.

Keypoints are returned in the pixel-centre convention of :mod:`geoloc.aligners.base`. OpenCV
needs two corrections to get there (both measured by matching an image against its exact 180°
rotation, where a true point x maps to W − 1 − x; see ``tests/aligners/test_classical.py``):

- SIFT's default 2× upsampling of the first octave shifts every keypoint by +0.25 px;
  ``enable_precise_upscale=True`` removes that bias.
- ORB reports pyramid-level points as ``pt_level · scale`` while each level is a pixel-centre
  resize to ``round(W / scale)`` columns; the exact original coordinate is
  ``(pt / scale + 0.5) · W / round(W / scale) − 0.5`` (up to 1.7 px off at level 6 otherwise).

Masks: detection uses the valid mask eroded by ``mask_border`` px, and a keypoint is kept only
when its own support disc (radius ``size / 2``) lies inside the valid area, so the artificial
edge of a nodata border neither creates keypoints nor steals the keypoint budget. The
``max_keypoints`` strongest (by detector response) are kept *after* masking.

Matching: float descriptors by a chunked dot-product nearest-neighbour search in NumPy (exact,
faster than ``cv2.BFMatcher`` here), binary descriptors by ``cv2.BFMatcher(NORM_HAMMING)``.
Confidence is ``1 − d1/d2`` (Lowe ratio margin) when a ratio test runs, else ``1 − d/d_max``.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np

from geoloc.aligners.base import Availability, Correspondences, DetectorAligner, Features
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import ConfigError

_MIN_SIDE = 16  # smaller images give no keypoints (and some OpenCV detectors reject them)
UNBOUNDED_KEYPOINTS = 2**31 - 1  # a budget no image reaches (OpenCV takes an int)


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


@dataclasses.dataclass(frozen=True)
class _MatchConfig(FrozenConfig):
    max_keypoints: int = 4096
    ratio: float = 0.8  # Lowe ratio d1/d2 < ratio; 1.0 disables the test
    mutual: bool = True  # keep only mutual nearest neighbours
    mask_border: int = 2  # px the valid mask is eroded by before detection

    def __post_init__(self):
        _check(isinstance(self.max_keypoints, int) and self.max_keypoints > 0, "max_keypoints must be a positive int")
        _check(0.0 < self.ratio <= 1.0, "ratio must be in (0, 1]")
        _check(isinstance(self.mask_border, int) and self.mask_border >= 0, "mask_border must be an int >= 0")


@dataclasses.dataclass(frozen=True)
class SiftConfig(_MatchConfig):
    """RootSIFT + mutual nearest neighbour + Lowe ratio.

    ``contrast_threshold`` is OpenCV's (divided by ``n_octave_layers`` internally); 0.04 is the
    OpenCV default, lower it (0.01) for low-texture imagery such as farmland or water.
    """

    root_sift: bool = True
    upright: bool = False  # orientation 0 for every keypoint: not rotation invariant, more distinctive
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    n_octave_layers: int = 3
    sigma: float = 1.6

    def __post_init__(self):
        super().__post_init__()
        _check(self.contrast_threshold >= 0, "contrast_threshold must be >= 0")
        _check(self.edge_threshold > 0 and self.sigma > 0, "edge_threshold and sigma must be > 0")
        _check(isinstance(self.n_octave_layers, int) and self.n_octave_layers > 0, "n_octave_layers must be > 0")


@dataclasses.dataclass(frozen=True)
class SiftNNConfig(SiftConfig):
    """EarthMatch's SIFT-NN as its matcher library runs it: 2048 SIFT keypoints on the min-max normalized gray
    image, nearest neighbour with Lowe's ratio test at 0.75, no mutual check, plain (not Root) SIFT."""

    max_keypoints: int = 2048
    ratio: float = 0.75
    mutual: bool = False
    root_sift: bool = False
    minmax_gray: bool = True  # stretch the gray image to its full 0–255 range before detection


@dataclasses.dataclass(frozen=True)
class OrbConfig(_MatchConfig):
    """ORB (oriented FAST + rotated BRIEF), Hamming mutual nearest neighbour + ratio."""

    ratio: float = 0.9
    scale_factor: float = 1.2
    n_levels: int = 8
    fast_threshold: int = 20  # lower (5) for low-texture imagery
    edge_threshold: int = 31  # also the BRIEF patch size

    def __post_init__(self):
        super().__post_init__()
        _check(self.scale_factor > 1.0, "scale_factor must be > 1")
        _check(isinstance(self.n_levels, int) and self.n_levels > 0, "n_levels must be a positive int")
        _check(isinstance(self.edge_threshold, int) and self.edge_threshold >= 3, "edge_threshold must be an int >= 3")
        _check(isinstance(self.fast_threshold, int) and self.fast_threshold >= 0, "fast_threshold must be an int >= 0")


@dataclasses.dataclass(frozen=True)
class AkazeConfig(_MatchConfig):
    """AKAZE with binary MLDB descriptors, Hamming mutual nearest neighbour + ratio."""

    ratio: float = 0.9
    threshold: float = 0.001  # detector response threshold; lower for low texture
    n_octaves: int = 4
    n_octave_layers: int = 4

    def __post_init__(self):
        super().__post_init__()
        _check(self.threshold >= 0, "threshold must be >= 0")
        _check(self.n_octaves > 0 and self.n_octave_layers > 0, "n_octaves and n_octave_layers must be > 0")


# ----------------------------------------------------------------------------------- matching
def _match_float(dq: np.ndarray, dr: np.ndarray, mutual: bool, chunk: int = 2048):
    """Nearest neighbours of unit-norm rows ``dq`` (N, D) in ``dr`` (M, D).

    Returns (query index, ref index, best distance, second distance (inf when M = 1)) for every
    query row, or only the mutual ones. Memory: one (chunk, M) float32 similarity block.
    """
    n, m = len(dq), len(dr)
    best = np.empty(n, np.int64)
    s1 = np.empty(n, np.float32)
    s2 = np.full(n, -np.inf, np.float32)
    col_best = np.full(m, -np.inf, np.float32)
    for start in range(0, n, chunk):
        sim = dq[start : start + chunk] @ dr.T
        rows = np.arange(len(sim))
        idx = np.argmax(sim, axis=1)
        best[start : start + len(sim)] = idx
        s1[start : start + len(sim)] = sim[rows, idx]
        if mutual:  # a column maximum is cheaper than a column argmax; equality identifies the pair
            np.maximum(col_best, sim.max(axis=0), out=col_best)
        if m > 1:
            sim[rows, idx] = -np.inf
            s2[start : start + len(sim)] = sim.max(axis=1)
    q = np.arange(n)
    keep = s1 >= col_best[best] if mutual else np.ones(n, bool)
    d1 = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * s1))
    d2 = np.where(np.isfinite(s2), np.sqrt(np.maximum(0.0, 2.0 - 2.0 * s2)), np.inf)
    return q[keep], best[keep], d1[keep], d2[keep]


def _match_hamming(dq: np.ndarray, dr: np.ndarray, mutual: bool):
    import cv2

    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    knn = bf.knnMatch(dq, dr, k=2)
    q = np.array([k[0].queryIdx for k in knn], np.int64)
    r = np.array([k[0].trainIdx for k in knn], np.int64)
    d1 = np.array([k[0].distance for k in knn], np.float32)
    d2 = np.array([k[1].distance if len(k) > 1 else np.inf for k in knn], np.float32)
    if mutual:
        back = np.full(len(dr), -1, np.int64)
        for mt in bf.match(dr, dq):
            back[mt.queryIdx] = mt.trainIdx
        keep = back[r] == q
        q, r, d1, d2 = q[keep], r[keep], d1[keep], d2[keep]
    return q, r, d1, d2


# ----------------------------------------------------------------------------------- aligners
class _OpenCVAligner(DetectorAligner):
    kind = "sparse"
    _binary = False
    _descriptor_dim = 128

    @abc.abstractmethod
    def _detector(self, masked: bool):
        """The OpenCV Feature2D; ``masked`` says whether keypoints will be dropped after detection."""

    def _gray(self, gray: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Hook on the uint8 gray image before detection."""
        return gray

    def _adjust(self, keypoints: list) -> list:
        """Hook between masking and the budget (upright SIFT resets orientations here)."""
        return keypoints

    def _keypoint_xy(self, keypoints, image_size) -> np.ndarray:
        """(N, 2) pixel-centre coordinates of OpenCV keypoints."""
        return np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2)

    def _descriptors(self, desc: np.ndarray) -> np.ndarray:
        return desc

    def _empty_features(self, size) -> Features:
        dtype = np.uint8 if self._binary else np.float32
        return Features(
            np.zeros((0, 2), np.float32), np.zeros((0, self._descriptor_dim), dtype), np.zeros(0, np.float32), size
        )

    def _extract(self, image: np.ndarray, mask: np.ndarray) -> Features:
        import cv2

        size = (image.shape[1], image.shape[0])
        gray = self._gray(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), mask)
        if min(gray.shape) < _MIN_SIDE or not mask.any():
            return self._empty_features(size)
        full = bool(mask.all())
        det_mask = None
        if not full:
            det_mask = mask.astype(np.uint8)
            if self.config.mask_border:
                k = 2 * self.config.mask_border + 1
                det_mask = cv2.erode(det_mask, np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=1)
        detector = self._detector(masked=not full)
        if full and self._one_pass():
            # Nothing to drop: the detector's own budget applies and the pyramid is built once.
            kps, desc = detector.detectAndCompute(gray, None)
            if desc is None or not kps:
                return self._empty_features(size)
            kps, desc = self._strongest(list(kps), desc)
        else:
            kps = list(detector.detect(gray, det_mask))
            if not full and kps:
                dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
                h, w = gray.shape
                kps = [
                    k
                    for k in kps
                    if dist[min(h - 1, int(round(k.pt[1]))), min(w - 1, int(round(k.pt[0])))] >= k.size / 2
                ]
            kps, _ = self._strongest(self._adjust(kps), None)
            if not kps:
                return self._empty_features(size)
            kps, desc = detector.compute(gray, kps)
            if desc is None or not kps:
                return self._empty_features(size)
        return Features(
            self._keypoint_xy(kps, size),
            self._descriptors(desc),
            np.array([k.response for k in kps], np.float32),
            size,
            extra={"diameter": np.array([k.size for k in kps], np.float32)},
        )

    def _one_pass(self) -> bool:
        """Whether detect-and-describe in one call is equivalent (no keypoint adjustment needed)."""
        return True

    def _strongest(self, kps: list, desc):
        """Keep the ``max_keypoints`` highest responses (in detection order), with their descriptor rows."""
        if len(kps) <= self.config.max_keypoints:
            return kps, desc
        order = np.sort(np.argsort([-k.response for k in kps], kind="stable")[: self.config.max_keypoints])
        return [kps[i] for i in order], (None if desc is None else desc[order])

    def match(self, query: Features, reference: Features) -> Correspondences:
        if len(query) == 0 or len(reference) == 0:
            return Correspondences.empty(query.image_size, reference.image_size)
        cfg = self.config
        if self._binary:
            iq, ir, d1, d2 = _match_hamming(query.descriptors, reference.descriptors, cfg.mutual)
            d_max = 8.0 * query.descriptors.shape[1]
        else:
            iq, ir, d1, d2 = _match_float(query.descriptors, reference.descriptors, cfg.mutual)
            d_max = np.sqrt(2.0)  # unit vectors with non-negative entries
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(d2 > 0, d1 / d2, 1.0)
        if cfg.ratio < 1.0:
            keep = ratio < cfg.ratio
            iq, ir, ratio = iq[keep], ir[keep], ratio[keep]
            conf = 1.0 - ratio
        else:
            conf = 1.0 - d1 / d_max
        conf = np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0).astype(np.float32)
        return Correspondences(
            query.keypoints[iq], reference.keypoints[ir], conf, query.image_size, reference.image_size
        )


class SiftAligner(_OpenCVAligner):
    """RootSIFT (L1-normalise, square root) with mutual nearest neighbour + Lowe ratio 0.8."""

    name = "sift"
    Config = SiftConfig

    @property
    def rotation_period_deg(self) -> float:
        return 360.0 if self.config.upright else 0.0

    def _detector(self, masked: bool):
        import cv2

        c = self.config
        # With a mask (or upright), nfeatures=0: the budget is applied after masking / deduplication
        # (OpenCV would cut before its own mask filter).
        budget = 0 if masked or c.upright else c.max_keypoints
        return cv2.SIFT_create(
            budget, c.n_octave_layers, c.contrast_threshold, c.edge_threshold, c.sigma, enable_precise_upscale=True
        )

    def _one_pass(self) -> bool:
        return not self.config.upright

    def block_detector(self) -> "SiftAligner":
        # difference-of-Gaussian extrema and their descriptors see a neighbourhood of the keypoint only
        return type(self)(dataclasses.replace(self.config, max_keypoints=UNBOUNDED_KEYPOINTS))

    def _adjust(self, keypoints: list) -> list:
        if not self.config.upright:
            return keypoints
        seen, out = set(), []
        for k in keypoints:  # SIFT repeats a keypoint once per dominant orientation
            key = (k.pt, k.size)
            if key not in seen:
                seen.add(key)
                k.angle = 0.0
                out.append(k)
        return out

    def _descriptors(self, desc: np.ndarray) -> np.ndarray:
        desc = desc.astype(np.float32)
        if self.config.root_sift:
            desc = np.sqrt(desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-12))
        else:
            desc = desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
        return np.ascontiguousarray(desc, dtype=np.float32)


class SiftNNAligner(SiftAligner):
    """Plain SIFT descriptors, nearest neighbour + Lowe ratio 0.75 (EarthMatch's SIFT-NN).

    Left different from EarthMatch's matcher library: keypoints without OpenCV's +0.25 px upscale bias
    (``enable_precise_upscale``), descriptors L2-normalized before the (scale-free) ratio test, and the
    valid mask (EarthMatch has none) applied as for every aligner here.
    """

    name = "sift-nn"
    Config = SiftNNConfig

    def block_detector(self) -> "SiftNNAligner | None":
        return None if self.config.minmax_gray else super().block_detector()  # a stretch over the whole image

    def _gray(self, gray: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if not self.config.minmax_gray or not mask.any():
            return gray
        lo, hi = int(gray[mask].min()), int(gray[mask].max())
        if hi <= lo:
            return gray
        out = (gray.astype(np.float32) - lo) * (255.0 / (hi - lo))
        return np.clip(out, 0, 255).astype(np.uint8)


class OrbAligner(_OpenCVAligner):
    """ORB with level-exact pixel-centre keypoints, Hamming mutual nearest neighbour + ratio 0.9."""

    name = "orb"
    Config = OrbConfig
    rotation_period_deg = 0.0
    _binary = True
    _descriptor_dim = 32

    def _detector(self, masked: bool):
        import cv2

        c = self.config
        # With a mask, detect more than the budget: masking drops some before the strongest are kept.
        return cv2.ORB_create(
            nfeatures=(2 if masked else 1) * c.max_keypoints,
            scaleFactor=c.scale_factor,
            nlevels=c.n_levels,
            edgeThreshold=c.edge_threshold,
            patchSize=c.edge_threshold,
            fastThreshold=c.fast_threshold,
        )

    def _keypoint_xy(self, keypoints, image_size) -> np.ndarray:
        w, h = image_size
        out = np.empty((len(keypoints), 2), np.float64)
        for i, k in enumerate(keypoints):
            s = self.config.scale_factor**k.octave
            wl, hl = round(w / s), round(h / s)
            out[i] = ((k.pt[0] / s + 0.5) * w / wl - 0.5, (k.pt[1] / s + 0.5) * h / hl - 0.5)
        return out.astype(np.float32)


class AkazeAligner(_OpenCVAligner):
    """AKAZE (needs an OpenCV that still ships it: 4.x, or 5.x with the contrib modules).

    Its keypoints are already pixel-centre (checked with OpenCV 4.11: zero bias against the exact
    180° turn, no correction needed); ``test_keypoints_are_pixel_centre`` re-checks it wherever
    AKAZE is available.
    """

    name = "akaze"
    Config = AkazeConfig
    rotation_period_deg = 0.0
    _binary = True
    _descriptor_dim = 61

    @classmethod
    def availability(cls, config=None) -> Availability:
        import cv2

        if not hasattr(cv2, "AKAZE_create"):
            return Availability(
                False, f"OpenCV {cv2.__version__} has no AKAZE (OpenCV 5 moved it to the contrib modules)"
            )
        return Availability(True)

    def _detector(self, masked: bool):
        import cv2

        c = self.config
        return cv2.AKAZE_create(
            descriptor_type=cv2.AKAZE_DESCRIPTOR_MLDB,
            threshold=c.threshold,
            nOctaves=c.n_octaves,
            nOctaveLayers=c.n_octave_layers,
        )
