"""The aligner contract shared by every matcher.

Coordinates: keypoints are (x, y) = (column, row) in each image's own pixel frame, pixel-centre
convention — (0, 0) is the centre of the top-left pixel; the image's outer corner is (-0.5, -0.5).
"""

from __future__ import annotations

import abc
import dataclasses
import time
from typing import ClassVar

import numpy as np

from geoloc.config.frozen import FrozenConfig
from geoloc.errors import AlignerUnavailableError, ConfigError, InputError
from geoloc.imaging import prepare_image


@dataclasses.dataclass(frozen=True)
class Availability:
    ok: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.ok


def _points(a, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float32).reshape(-1, 2) if np.size(a) else np.zeros((0, 2), np.float32)
    if not np.isfinite(arr).all():
        raise InputError(f"{name} contains non-finite coordinates")
    return arr


@dataclasses.dataclass(frozen=True)
class Correspondences:
    """Matches between a query and a reference image.

    - ``kpts_query`` (N, 2) float32 and ``kpts_ref`` (N, 2) float32: matched points;
    - ``confidence`` (N,) float32 in [0, 1] (or the matcher's own score, higher is better);
    - ``warp`` (Hq, Wq, 2) float32, optional: dense map from every query pixel to reference pixel
      coordinates (NaN where undefined);
    - ``matchability`` (Hq, Wq) float32 in [0, 1], optional, on the same grid as ``warp``;
    - ``affine_prior`` (2, 3) float64, optional: query pixel → reference pixel affine;
    - ``pair_confidence``: optional, in [0, 1]: the aligner's own evidence that the two images show the same
      place. Dense aligners set it: their correspondences are mutually consistent even when wrong, so inlier
      counts and ratios are no evidence for them; None for sparse aligners;
    - ``timing``: seconds per stage (``total`` at least, when produced by :meth:`Aligner.align`);
    - ``query_size`` / ``ref_size``: (width, height) of the images the points live in.

    An empty result is ``Correspondences.empty(...)`` (N = 0), never ``None``.
    """

    kpts_query: np.ndarray
    kpts_ref: np.ndarray
    confidence: np.ndarray
    query_size: tuple[int, int] = (0, 0)
    ref_size: tuple[int, int] = (0, 0)
    warp: np.ndarray | None = None
    matchability: np.ndarray | None = None
    affine_prior: np.ndarray | None = None
    timing: dict = dataclasses.field(default_factory=dict)
    pair_confidence: float | None = None

    def __post_init__(self):
        q = _points(self.kpts_query, "kpts_query")
        r = _points(self.kpts_ref, "kpts_ref")
        c = np.asarray(self.confidence, dtype=np.float32).reshape(-1)
        if not (len(q) == len(r) == len(c)):
            raise InputError(f"correspondence arrays disagree in length: {len(q)}, {len(r)}, {len(c)}")
        object.__setattr__(self, "kpts_query", q)
        object.__setattr__(self, "kpts_ref", r)
        object.__setattr__(self, "confidence", c)

    @classmethod
    def empty(cls, query_size=(0, 0), ref_size=(0, 0), **extra) -> "Correspondences":
        z = np.zeros((0, 2), np.float32)
        return cls(z, z.copy(), np.zeros(0, np.float32), query_size, ref_size, **extra)

    def __len__(self) -> int:
        return len(self.kpts_query)

    @property
    def is_empty(self) -> bool:
        return len(self) == 0

    def subset(self, index) -> "Correspondences":
        """Keep a boolean mask or integer index of the matches (dense fields are kept)."""
        return dataclasses.replace(
            self, kpts_query=self.kpts_query[index], kpts_ref=self.kpts_ref[index], confidence=self.confidence[index]
        )

    def swapped(self) -> "Correspondences":
        """The same matches with query and reference exchanged (dense fields dropped)."""
        return Correspondences(
            self.kpts_ref, self.kpts_query, self.confidence, self.ref_size, self.query_size, timing=dict(self.timing)
        )


@dataclasses.dataclass(frozen=True)
class Features:
    """Detector output for one image: keypoints (N, 2), descriptors (N, D), scores (N,), image (width, height)."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scores: np.ndarray
    image_size: tuple[int, int]
    extra: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.keypoints)


class Aligner(abc.ABC):
    """Base class. Subclasses set ``name``, ``kind`` and ``Config`` and implement :meth:`_align`.

    ``kind`` is ``"sparse"`` (detector + matcher), ``"semi-dense"`` or ``"dense"``.
    Heavy imports (torch, weights) belong inside methods, never at module import.
    """

    name: ClassVar[str] = ""
    kind: ClassVar[str] = "sparse"
    Config: ClassVar[type[FrozenConfig]] = FrozenConfig
    #: In-plane rotations the aligner copes with by itself: 0 = any angle (rotation-invariant descriptors),
    #: 90 = any quarter turn (its own quarter-turn search), 360 = none. Pipelines search the rest of the
    #: circle at ``rotation_step_deg`` (geoloc.localization.rotation), measured by ``bench/rotation_tolerance.py``.
    rotation_period_deg: ClassVar[float] = 360.0
    rotation_step_deg: ClassVar[float] = 45.0

    def __init__(self, config: FrozenConfig | dict | None = None, device: str = "cpu"):
        if config is None or isinstance(config, dict):
            config = self.Config.from_dict(config)
        elif not isinstance(config, self.Config):
            raise ConfigError(f"{self.name}: config must be {self.Config.__name__}, not {type(config).__name__}")
        self.config = config
        self.device = device
        status = self.availability(config)
        if not status:
            raise AlignerUnavailableError(f"aligner {self.name!r} is unavailable: {status.reason}")

    @classmethod
    def availability(cls, config: FrozenConfig | None = None) -> Availability:
        """Whether the aligner can run here; override to check weights or optional dependencies."""
        return Availability(True)

    def align(self, query, reference, *, query_mask=None, reference_mask=None) -> Correspondences:
        """Match ``query`` against ``reference``.

        Images: (H, W) or (H, W, 3) uint8 arrays or :class:`~geoloc.imaging.PreparedImage`; masks
        (H, W) bool, True where pixels are valid (matches outside are dropped).
        """
        q = prepare_image(query)
        r = prepare_image(reference)
        qm = q.mask if query_mask is None else (q.mask & np.asarray(query_mask, bool))
        rm = r.mask if reference_mask is None else (r.mask & np.asarray(reference_mask, bool))
        t0 = time.perf_counter()
        result = self._align(q.image, r.image, qm, rm)
        timing = {**result.timing, "total": time.perf_counter() - t0}
        return dataclasses.replace(result, query_size=q.size, ref_size=r.size, timing=timing)

    @abc.abstractmethod
    def _align(
        self, query: np.ndarray, reference: np.ndarray, query_mask: np.ndarray, reference_mask: np.ndarray
    ) -> Correspondences:
        """Images are uint8 (H, W) or (H, W, 3); masks (H, W) bool."""


class DetectorAligner(Aligner):
    """An aligner made of a per-image detector and a pairwise matcher.

    Pipelines call :meth:`extract` once per image and :meth:`match` per pair, so a query's
    features are reused across all candidates.
    """

    def extract(self, image, mask=None) -> Features:
        prep = prepare_image(image)
        m = prep.mask if mask is None else (prep.mask & np.asarray(mask, bool))
        return self._extract(prep.image, m)

    @abc.abstractmethod
    def _extract(self, image: np.ndarray, mask: np.ndarray) -> Features:
        """Image uint8 (H, W) or (H, W, 3), mask (H, W) bool → Features."""

    def block_detector(self) -> "DetectorAligner | None":
        """This detector without a keypoint budget, where its keypoints and descriptors depend only on a
        neighbourhood of each keypoint, so that a large image can be extracted block by block
        (:mod:`geoloc.aligners.blocks`); None (the default) where they depend on the whole image."""
        return None

    @abc.abstractmethod
    def match(self, query: Features, reference: Features) -> Correspondences:
        """Match two feature sets; returns points in each image's pixel frame."""

    def _align(self, query, reference, query_mask, reference_mask) -> Correspondences:
        t0 = time.perf_counter()
        fq = self._extract(query, query_mask)
        fr = self._extract(reference, reference_mask)
        t1 = time.perf_counter()
        result = self.match(fq, fr)
        return dataclasses.replace(result, timing={"extract": t1 - t0, "match": time.perf_counter() - t1})
