"""Quarter-turn rotation search for aligners that are not rotation invariant.

The query is rotated by k quarter-turns counter-clockwise (``np.rot90``'s sense), matched, and
its keypoints are mapped back to the *unrotated* query frame, so every result, and the model
fitted on it, speaks of the original query pixels. Pixel-centre convention throughout: a
quarter-turn maps pixel centres onto pixel centres exactly.

``rotations`` is a pipeline option, not part of any aligner's Config: pipelines and the CLI take
it as a string (``"0,90,180,270"``, ``"all"``, ``"none"``) through :func:`parse_rotations`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from geoloc.aligners.base import Aligner, Correspondences, DetectorAligner, Features
from geoloc.errors import InputError
from geoloc.geometry.rotation import rot90_matrix, rotate90
from geoloc.geometry.verify import GeometricModel, estimate_homography, project_points

ALL_ROTATIONS = (0, 1, 2, 3)


def rotate_points(pts, k: int, size) -> np.ndarray:
    """(N, 2) points of the original ``size`` = (width, height) image → their place in ``rotate90(image, k)``."""
    return project_points(rot90_matrix(k, size), pts).astype(np.float32)


def unrotate_points(pts, k: int, size) -> np.ndarray:
    """(N, 2) points found in ``rotate90(image, k)`` → the original image's frame.

    ``size`` is the original (width, height).
    """
    return project_points(np.linalg.inv(rot90_matrix(k, size)), pts).astype(np.float32)


def parse_rotations(spec) -> tuple[int, ...]:
    """Rotation option → quarter-turn counts.

    Accepts ``None``/``"none"``/``"0"`` (no search), ``"all"`` (0, 90, 180, 270), a comma-separated
    string of degrees (``"0,180"``) or an iterable of degrees; degrees must be multiples of 90.
    """
    if spec is None:
        return (0,)
    if isinstance(spec, str):
        s = spec.strip().lower()
        if s in ("", "none"):
            return (0,)
        if s == "all":
            return ALL_ROTATIONS
        parts = [p for p in s.replace(" ", "").split(",") if p]
    else:
        parts = list(spec)
    ks = []
    for p in parts:
        try:
            deg = float(p)
        except (TypeError, ValueError):
            raise InputError(f"bad rotation {p!r}", hint="use degrees in multiples of 90, 'all' or 'none'") from None
        if deg % 90:
            raise InputError(f"rotation {p!r} is not a multiple of 90°", hint="use 0, 90, 180, 270, 'all' or 'none'")
        k = int(deg // 90) % 4
        if k not in ks:
            ks.append(k)
    return tuple(ks) or (0,)


@dataclasses.dataclass(frozen=True)
class RotationResult:
    """Best rotation: ``correspondences`` in the unrotated query frame, the ``k`` quarter-turns the
    query was rotated by to get them, the homography ``model`` (unrotated query → reference) and the
    inlier count of every rotation tried (``inliers_by_k``)."""

    correspondences: Correspondences
    k: int
    model: GeometricModel
    inliers_by_k: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class RotatedQuery:
    """A query's features for each rotation tried, from :func:`extract_rotations` (reusable across references)."""

    features: dict  # k -> Features in the rotated frame
    size: tuple[int, int]  # (width, height) of the unrotated query


def extract_rotations(aligner: DetectorAligner, query, *, rotations=ALL_ROTATIONS, query_mask=None) -> RotatedQuery:
    """Extract the query's features once per rotation, for :func:`align_best_rotation` over many references."""
    from geoloc.imaging import prepare_image

    q = prepare_image(query)
    mask = q.mask if query_mask is None else (q.mask & np.asarray(query_mask, bool))
    feats = {k: aligner.extract(rotate90(q.image, k), rotate90(mask, k)) for k in _check_rotations(rotations)}
    return RotatedQuery(feats, q.size)


def _check_rotations(rotations) -> tuple[int, ...]:
    ks = tuple(dict.fromkeys(int(k) % 4 for k in rotations))
    if not ks:
        raise InputError("no rotation to try", hint="pass e.g. rotations=(0, 1, 2, 3)")
    return ks


def _unrotated(c: Correspondences, k: int, size) -> Correspondences:
    kq = unrotate_points(c.kpts_query, k, size) if len(c) else c.kpts_query
    return dataclasses.replace(c, kpts_query=kq, query_size=tuple(size), warp=None, matchability=None,
                               affine_prior=None) if k else c


def align_best_rotation(aligner: Aligner, query, reference, *, rotations=ALL_ROTATIONS, query_mask=None,
                        reference_mask=None, method: str = "magsac", threshold: float = 3.0) -> RotationResult:
    """Try each quarter-turn of ``query`` against ``reference`` and keep the one with most homography inliers.

    ``query`` is an image (or a :class:`RotatedQuery` from :func:`extract_rotations`, whose
    rotations are then the ones tried). For a :class:`DetectorAligner` the reference features are
    extracted once. Ties keep the rotation listed first. Dense outputs (warp, matchability,
    affine prior) are kept only for k = 0, where they still refer to the unrotated query grid.
    """
    from geoloc.imaging import prepare_image

    r = prepare_image(reference)
    rmask = r.mask if reference_mask is None else (r.mask & np.asarray(reference_mask, bool))
    detector = isinstance(aligner, DetectorAligner)
    t0 = time.perf_counter()
    if isinstance(query, RotatedQuery):
        if not detector:
            raise InputError("a RotatedQuery needs a DetectorAligner")
        rq = query
    elif detector:
        rq = extract_rotations(aligner, query, rotations=rotations, query_mask=query_mask)
    else:
        q = prepare_image(query)
        qmask = q.mask if query_mask is None else (q.mask & np.asarray(query_mask, bool))
        rq = None
    ref_features: Features | None = aligner.extract(r.image, rmask) if detector else None
    ks = tuple(rq.features) if rq is not None else _check_rotations(rotations)
    size = rq.size if rq is not None else q.size

    best: RotationResult | None = None
    inliers_by_k = {}
    for k in ks:
        if detector:
            c = aligner.match(rq.features[k], ref_features)
        else:
            c = aligner.align(rotate90(q.image, k), r.image, query_mask=rotate90(qmask, k), reference_mask=rmask)
        c = _unrotated(c, k, size)
        model = estimate_homography(c.kpts_query, c.kpts_ref, method=method, threshold=threshold)
        inliers_by_k[k] = model.n_inliers
        if best is None or model.n_inliers > best.model.n_inliers:
            best = RotationResult(c, k, model)
    timing = {**best.correspondences.timing, "total": time.perf_counter() - t0}
    corr = dataclasses.replace(best.correspondences, query_size=tuple(size), ref_size=r.size, timing=timing)
    return RotationResult(corr, best.k, best.model, inliers_by_k)
