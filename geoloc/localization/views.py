"""Query views: the query photometrically normalized, rescaled and turned in plane, matched, and its keypoints
mapped back to the original query pixels.

A view is ``(angle_deg, scale)``: the query is first resampled by ``scale`` (both axes; ``cv2.resize``'s
pixel-centre map), then turned counter-clockwise by ``angle_deg`` on a canvas that holds all of it. ``M``
(3×3) maps original query pixel centres to view pixel centres, so every homography fitted on the mapped-back
keypoints speaks of the original query: the normalization is undone exactly.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import numpy as np

from geoloc.aligners.base import Aligner, DetectorAligner, Features
from geoloc.config.match import MatchSettings
from geoloc.errors import InputError
from geoloc.geometry.verify import GeometricModel, estimate_homography, project_points
from geoloc.imaging.photometric import normalize
from geoloc.imaging.warp import resize_image, rotate_image

#: Scale factors outside this range are clamped: below, too few pixels are left; above, upsampling adds nothing.
SCALE_RANGE = (1 / 16, 2.0)
#: The ``[match]`` settings of a call that gives none.
DEFAULT_MATCH = MatchSettings()
#: Coarse-ranked angles after the best one that :func:`best_view` matches at full resolution when the best
#: one's full fit is weak (``recheck_below``).
RECHECKS = 2


def footprint_scale(query_size, footprint_side_px: float | None) -> float:
    """Resampling factor that gives the query the pixel size of the reference, from the expected side of its
    footprint in reference pixels (None: 1)."""
    if not footprint_side_px or footprint_side_px <= 0:
        return 1.0
    s = float(footprint_side_px) / math.sqrt(float(query_size[0]) * float(query_size[1]))
    return float(np.clip(s, *SCALE_RANGE))


@dataclasses.dataclass(frozen=True)
class View:
    image: np.ndarray
    mask: np.ndarray
    M: np.ndarray  # original query pixels → view pixels


class QueryViews:
    """One query's views and, for detector aligners, each view's features (computed once, reused for every
    reference). ``image`` (H, W[, 3]) uint8, ``mask`` (H, W) bool."""

    def __init__(self, image: np.ndarray, mask: np.ndarray | None = None, photometric: str = "none"):
        mask = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
        self.image = normalize(image, mask, photometric)
        self.mask = mask
        self.photometric = photometric
        self._views: dict[tuple[float, float], View] = {}
        self._features: dict[tuple[int, float, float], object] = {}

    @property
    def size(self) -> tuple[int, int]:
        return self.image.shape[1], self.image.shape[0]

    def view(self, angle_deg: float = 0.0, scale: float = 1.0) -> View:
        key = (round(float(angle_deg) % 360.0, 6), round(float(scale), 6))
        if key not in self._views:
            img, mask, M = self.image, self.mask, np.eye(3)
            if key[1] != 1.0:
                w, h = self.size
                img, mask, M = resize_image(img, (max(8, round(w * key[1])), max(8, round(h * key[1]))), mask)
            if key[0]:
                img, mask, R = rotate_image(img, key[0], mask)
                M = R @ M
            self._views[key] = View(img, mask, M)
        return self._views[key]

    def features(self, aligner: DetectorAligner, angle_deg: float = 0.0, scale: float = 1.0):
        key = (id(aligner), round(float(angle_deg) % 360.0, 6), round(float(scale), 6))
        if key not in self._features:
            v = self.view(angle_deg, scale)
            self._features[key] = aligner.extract(v.image, v.mask)
        return self._features[key]


@dataclasses.dataclass(frozen=True)
class ViewMatch:
    """Matches of one view: ``kpts_query`` (N, 2) in *original* query pixels, ``kpts_ref`` (N, 2) reference
    pixels, the homography ``model`` fitted on them, the aligner's ``pair_confidence`` and ``seconds``."""

    angle_deg: float
    scale: float
    kpts_query: np.ndarray
    kpts_ref: np.ndarray
    model: GeometricModel
    pair_confidence: float | None
    seconds: float


class Reference:
    """A reference image (photometrically normalized like the query) with its features per aligner, cached.
    ``provider``: a function that gives a detector aligner's features of this image where it has them (None: it
    does not; the aligner then extracts them from the image), e.g. cut out of a larger image's
    (:class:`~geoloc.aligners.blocks.BlockFeatures`)."""

    def __init__(
        self,
        image: np.ndarray,
        mask: np.ndarray | None = None,
        photometric: str = "none",
        provider: Callable[[DetectorAligner], Features | None] | None = None,
    ):
        mask = np.ones(image.shape[:2], bool) if mask is None else np.asarray(mask, bool)
        self.image = normalize(image, mask, photometric)
        self.mask = mask
        self.provider = provider
        self._features: dict[int, object] = {}

    @property
    def size(self) -> tuple[int, int]:
        return self.image.shape[1], self.image.shape[0]

    def features(self, aligner: DetectorAligner):
        if id(aligner) not in self._features:
            given = self.provider(aligner) if self.provider is not None else None
            self._features[id(aligner)] = aligner.extract(self.image, self.mask) if given is None else given
        return self._features[id(aligner)]

    def downsampled(self, longest: int) -> tuple["Reference", np.ndarray]:
        """This reference with its longest side ≤ ``longest`` (itself when already small) and the 3×3 map from its
        pixels to the downsampled ones."""
        w, h = self.size
        f = min(1.0, longest / max(w, h))
        if f == 1.0:
            return self, np.eye(3)
        img, mask, S = resize_image(self.image, (max(8, round(w * f)), max(8, round(h * f))), self.mask)
        ref = Reference.__new__(Reference)
        ref.image, ref.mask, ref.provider, ref._features = img, mask, None, {}
        return ref, S


@dataclasses.dataclass(frozen=True)
class Guide:
    """A first placement that restricts where a detector aligner matches: ``H`` (3×3) maps original query
    pixels → reference pixels, and matches are searched within ``radius`` reference pixels of it
    (:func:`geoloc.localization.guided.guided_match`)."""

    H: np.ndarray
    radius: float


@dataclasses.dataclass(frozen=True)
class ViewSearch:
    """How :func:`best_view` searches the query's views: the in-plane ``angles`` (degrees, tried in this order;
    kept in [0, 360) without repeats) of the query resampled by ``scale``; ``reuse``: a detector aligner matches
    each view's features, computed once (else every view is aligned anew); ``guide``: a first placement, which
    fixes the angle; ``stop_inliers`` and ``recheck_below`` (0: off): see :func:`best_view`."""

    angles: tuple[float, ...]
    scale: float = 1.0
    reuse: bool = True
    guide: Guide | None = None
    stop_inliers: int = 0
    recheck_below: int = 0

    def __post_init__(self):
        angles = tuple(dict.fromkeys(float(a) % 360.0 for a in self.angles))
        if not angles:
            raise InputError("a view search needs at least one angle")
        if not self.scale > 0:
            raise InputError(f"a view search's scale must be > 0, not {self.scale!r}")
        if self.stop_inliers < 0 or self.recheck_below < 0:
            raise InputError("a view search's stop_inliers and recheck_below must be ≥ 0")
        object.__setattr__(self, "angles", angles)


def match_view(
    aligner: Aligner,
    query: QueryViews,
    reference: Reference,
    angle_deg: float = 0.0,
    scale: float = 1.0,
    *,
    settings: MatchSettings = DEFAULT_MATCH,
    reuse: bool = True,
    guide: Guide | None = None,
) -> ViewMatch:
    """Match one view of ``query`` against ``reference`` and fit the homography original query → reference
    (:func:`~geoloc.geometry.verify.estimate_homography` with the ``[match]`` ``settings``' ``method``,
    ``threshold``, ``max_iters``, ``confidence``). With a ``guide``, a detector aligner matches inside its windows
    only (other aligners ignore it: the reference they get is already warped by the placement)."""
    t0 = time.perf_counter()
    v = query.view(angle_deg, scale)
    if guide is not None and isinstance(aligner, DetectorAligner):
        from geoloc.localization.guided import DEFAULT_RATIO, guided_match

        corr = guided_match(
            query.features(aligner, angle_deg, scale),
            reference.features(aligner),
            guide.H @ np.linalg.inv(v.M),
            guide.radius,
            getattr(aligner.config, "ratio", DEFAULT_RATIO),
        )
    elif reuse and isinstance(aligner, DetectorAligner):
        corr = aligner.match(query.features(aligner, angle_deg, scale), reference.features(aligner))
    else:
        corr = aligner.align(v.image, reference.image, query_mask=v.mask, reference_mask=reference.mask)
    kq = corr.kpts_query.astype(np.float64)
    if len(kq) and not np.array_equal(v.M, np.eye(3)):
        kq = project_points(np.linalg.inv(v.M), kq)
    kr = corr.kpts_ref.astype(np.float64)
    model = estimate_homography(
        kq,
        kr,
        method=settings.method,
        threshold=settings.threshold,
        max_iters=settings.max_iters,
        confidence=settings.confidence,
    )
    return ViewMatch(float(angle_deg), float(scale), kq, kr, model, corr.pair_confidence, time.perf_counter() - t0)


def _view_key(m: ViewMatch) -> tuple:
    conf = m.pair_confidence if m.pair_confidence is not None else 0.0
    return conf, m.model.n_inliers


def best_view(
    aligner: Aligner,
    query: QueryViews,
    reference: Reference,
    search: ViewSearch,
    *,
    settings: MatchSettings = DEFAULT_MATCH,
) -> tuple[ViewMatch, dict[float, int]]:
    """Search ``search``'s angles (ties keep the first) and return the full-resolution match of the best one
    and the inliers of every angle tried, each fitted with the ``[match]`` ``settings``.

    With its ``coarse_size`` > 0 and several angles the search runs on query and reference downsampled alike, so
    that the smaller of the two (the query as resampled by the search's ``scale``, the reference) has
    ``coarse_size`` as its longest side (the threshold scaled alike), and only the best angle is matched at full
    resolution. Best: highest pair confidence (dense aligners), then most inliers. A ``guide`` fixes the angle:
    only the first is matched. ``stop_inliers`` > 0 ends the search at the first angle of a sparse aligner (no
    pair confidence) with that many inliers: the angles come nearest the hint first, and such a fit leaves no
    doubt.

    A coarse ranking of weak fits is close to noise (a handful of inliers each), so with ``recheck_below`` > 0
    a sparse aligner's best angle that keeps fewer inliers than that at full resolution is followed by the next
    :data:`RECHECKS` angles of the ranking, each matched at full resolution, and the best full match is
    returned. A strong first fit costs nothing more.
    """
    angles, scale, reuse = search.angles, search.scale, search.reuse
    stop_inliers, recheck_below = search.stop_inliers, search.recheck_below
    if len(angles) == 1 or search.guide is not None:
        m = match_view(aligner, query, reference, angles[0], scale, settings=settings, reuse=reuse, guide=search.guide)
        return m, {angles[0]: m.model.n_inliers}
    coarse_size = settings.coarse_size
    smaller = min(max(query.size) * scale, max(reference.size))
    f_wanted = min(1.0, coarse_size / smaller) if coarse_size > 0 else 1.0
    coarse, S = (
        reference.downsampled(round(max(reference.size) * f_wanted)) if f_wanted < 1.0 else (reference, np.eye(3))
    )
    f = float(S[0, 0])
    coarse_settings = settings.replace(threshold=settings.threshold * f)
    tried: dict[float, int] = {}
    coarse_matches, seconds = [], 0.0
    for a in angles:
        m = match_view(aligner, query, coarse, a, scale * f, settings=coarse_settings, reuse=reuse)
        tried[a] = m.model.n_inliers
        seconds += m.seconds
        coarse_matches.append(m)
        if stop_inliers and m.pair_confidence is None and m.model.n_inliers >= stop_inliers:
            break
    ranked = sorted(coarse_matches, key=_view_key, reverse=True)  # stable: ties keep the search order
    if coarse is reference:
        return dataclasses.replace(ranked[0], seconds=seconds), tried
    best = None
    for m in ranked[: 1 + (RECHECKS if recheck_below > 0 else 0)]:
        full = match_view(aligner, query, reference, m.angle_deg, scale, settings=settings, reuse=reuse)
        seconds += full.seconds
        if best is None or _view_key(full) > _view_key(best):
            best = full
        if recheck_below <= 0 or full.pair_confidence is not None or full.model.n_inliers >= recheck_below:
            break
    return dataclasses.replace(best, seconds=seconds), tried
