"""Iterative coregistration of an astronaut photo with one satellite candidate (EarthMatch-style).

Frames and shapes:
- query: the photo squashed to ``image_size × image_size`` (EarthMatch does not keep the aspect
  ratio); homographies map *query pixels* (pixel-centre convention) to *surround pixels*;
- surround: the candidate raster around its footprint, ``(Hs, Ws)`` or ``(Hs, Ws, 3)`` uint8 with
  its own affine/CRS; the footprint region is a quadrilateral ``(4, 2)`` in surround pixels;
- crop: ``image_size²`` pixels warped from the surround so that a quadrilateral becomes the square.

Iteration 0 matches the query (turned by the rotation hint) against the footprint region; every
later iteration warps the surround so that the query's projected quadrilateral becomes the crop,
matches again and composes ``H = W_crop→surround @ H_query→crop``. It stops after ``iterations``
or, with ``early_stop``, when no corner of the projected quad moves by more than ``converge_frac``
of the footprint width.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from geoloc.aligners.base import Aligner
from geoloc.config.frozen import FrozenConfig, setting
from geoloc.config.match import MatchSettings
from geoloc.errors import ConfigError, InputError
from geoloc.geometry.polygon import polygon_area
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.raster import GeoRaster
from geoloc.georef.transform import Georeference, crs_to_pixel
from geoloc.imaging.stretch import prepare_image
from geoloc.localization.core import CropFrame, Expectation, Iteration, Localization, register, screen
from geoloc.localization.record import Status
from geoloc.localization.rotation import search_angles
from geoloc.localization.structure import structure_agreement
from geoloc.localization.views import Guide, QueryViews, Reference, ViewSearch


@dataclasses.dataclass(frozen=True)
class CoregConfig(FrozenConfig):
    """``[coregistration]`` of the astronaut presets: the iterations around the ``[match]`` step
    (:class:`~geoloc.config.match.MatchSettings`, whose pixels are those of an ``image_size`` crop)."""

    image_size: int = 512  # query and crop side in pixels (EarthMatch default 1024)
    iterations: int = 4  # EarthMatch: 4
    early_stop: bool = True  # stop when the footprint no longer moves
    converge_frac: float = 0.004  # … by less than this fraction of its width
    rotation_hint_sign: int = 1  # +1: the hint turns the query counter-clockwise; -1: clockwise
    rotation_stop_inliers: int = 0  # end the angle search at a sparse fit with this many inliers (0: try all)
    reuse_query_features: bool = True
    early_reject_below: int = 0  # reject after iteration 0 below this many inliers (0: never; sparse aligners)
    recheck_below: int = setting(0, ge=0)  # a best coarse angle weaker than this at full size: the next ones tried
    early_reject_pair_confidence: float = 0.0  # … below this pair confidence (aligners that report one)
    keep_previous_on_failure: bool = True  # a later iteration that fails keeps the previous one instead of rejecting
    max_surround_factor: float = 2.0  # surrounds are downsampled so the footprint is ≤ this × image_size
    first_crop_size: int = 0  # iteration 0 (screening) crop side, ≤ image_size; 0: image_size
    photo_budget_s: float = setting(0.0, ge=0)  # per photo and aligner: later candidates are skipped (0: no limit)
    stop_p_correct: float = setting(0.0, ge=0, le=1)  # a placement this probable ends the photo's candidates (0: never)

    def __post_init__(self):
        if self.rotation_hint_sign not in (1, -1):
            raise ConfigError("rotation_hint_sign must be 1 or -1")
        if self.iterations < 1 or self.image_size < 32:
            raise ConfigError("iterations must be ≥ 1 and image_size ≥ 32")


#: The first crop grows to at most this many footprint widths (the surround holds three).
MAX_FIRST_SCALE = 3.0


# ------------------------------------------------------------------------------------------ inputs
#: The query photo squashed to ``image_size²``, with its views' features cached for every candidate.
PreparedQuery = QueryViews


def load_query(path, image_size: int, photometric: str = "none") -> PreparedQuery:
    """Read a photo (any format GDAL reads), 8-bit it and squash it to ``image_size²``."""
    prep = prepare_image(GeoRaster.open(path))
    return prepare_query(prep.image, prep.mask, image_size, photometric)


def prepare_query(
    image: np.ndarray, mask: np.ndarray | None, image_size: int, photometric: str = "none"
) -> PreparedQuery:
    import cv2

    n = image_size
    img = cv2.resize(image, (n, n), interpolation=cv2.INTER_AREA)
    m = (
        np.ones(img.shape[:2], bool)
        if mask is None
        else cv2.resize(mask.astype(np.uint8), (n, n), interpolation=cv2.INTER_NEAREST) > 0
    )
    return PreparedQuery(img, m, photometric)


@dataclasses.dataclass(frozen=True)
class Surround:
    """Candidate pixels around the footprint: ``image`` (Hs, Ws[, 3]) uint8, ``mask`` (Hs, Ws) bool,
    ``transform``/``crs`` of these pixels, ``footprint_quad`` (4, 2) TL, TR, BR, BL in surround pixels."""

    image: np.ndarray
    mask: np.ndarray
    transform: object
    crs: object
    footprint_quad: np.ndarray

    @property
    def footprint_area_px(self) -> float:
        return polygon_area(self.footprint_quad)

    @property
    def georef(self) -> Georeference:
        return Georeference(self.transform, self.crs)


def load_surround(raster, footprint_bounds, image_size: int, max_factor: float = 2.0) -> Surround:
    """Read the footprint and up to one footprint width around it (what the raster has) from ``raster``.

    The read is downsampled when the footprint is wider than ``max_factor × image_size`` pixels.
    """
    from affine import Affine

    left, bottom, right, top = footprint_bounds
    u, v = crs_to_pixel(raster.transform, [left, right], [top, bottom], offset="corner")
    u0, u1 = sorted(float(a) for a in u)
    v0, v1 = sorted(float(a) for a in v)
    fw, fh = u1 - u0, v1 - v0
    if fw < 4 or fh < 4:
        raise InputError(f"candidate footprint is only {fw:.1f}×{fh:.1f} pixels", path=raster.path)
    c0 = int(max(0, math.floor(u0 - fw)))
    r0 = int(max(0, math.floor(v0 - fh)))
    c1 = int(min(raster.width, math.ceil(u1 + fw)))
    r1 = int(min(raster.height, math.ceil(v1 + fh)))
    if c1 - c0 < 2 or r1 - r0 < 2:
        raise InputError("candidate footprint lies outside its raster", path=raster.path)
    scale = min(1.0, max_factor * image_size / max(fw, fh))
    out_w, out_h = max(2, int(round((c1 - c0) * scale))), max(2, int(round((r1 - r0) * scale)))
    pixels = raster.read((c0, r0, c1 - c0, r1 - r0), out_shape=None if scale == 1.0 else (out_h, out_w))
    prep = prepare_image(pixels, nodata=raster.nodata, name=raster.path)
    sx, sy = (c1 - c0) / prep.size[0], (r1 - r0) / prep.size[1]
    T = raster.transform @ Affine.translation(c0, r0) @ Affine.scale(sx, sy)
    # Footprint corners in surround pixel-centre coordinates (outer edges at −0.5).
    qx = (np.array([u0, u1, u1, u0]) - c0) / sx - 0.5
    qy = (np.array([v0, v0, v1, v1]) - r0) / sy - 0.5
    return Surround(prep.image, prep.mask, T, raster.crs, np.column_stack([qx, qy]))


def warp_crop(surround: Surround, quad: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Warp the surround so that ``quad`` (4, 2) becomes a ``size²`` square.

    Returns (crop, crop_mask, W) with ``W`` the 3×3 map crop pixels → surround pixels.
    """
    import cv2

    W = cv2.getPerspectiveTransform(image_corners(size, size).astype(np.float32), quad.astype(np.float32))
    W = W.astype(np.float64)
    flags = cv2.WARP_INVERSE_MAP
    crop = cv2.warpPerspective(
        surround.image, W, (size, size), flags=cv2.INTER_LINEAR | flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    mask = (
        cv2.warpPerspective(
            surround.mask.astype(np.uint8),
            W,
            (size, size),
            flags=cv2.INTER_NEAREST | flags,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        > 0
    )
    return crop, mask, W


def initial_quad(surround: Surround, scale: float = 1.0) -> np.ndarray:
    """The first crop: the candidate footprint, scaled by ``scale`` about its centre (the photo's predicted
    footprint side over the candidate's, from the physical priors)."""
    q = surround.footprint_quad.astype(np.float64)
    c = q.mean(axis=0)
    return c + (q - c) * float(scale)


def coregister(
    aligner: Aligner,
    query: PreparedQuery,
    surround: Surround,
    match: MatchSettings,
    cfg: CoregConfig,
    *,
    expected: Expectation = Expectation(),
    first_scale: float = 1.0,
    placement: np.ndarray | None = None,
) -> Localization:
    """Iteratively register ``query`` onto ``surround``; never raises for a bad candidate (status + reason).

    Returns a :class:`~geoloc.localization.core.Localization` of the query in the surround: ``H`` (3, 3) maps
    query pixels → surround pixels; ``inliers_query`` / ``inliers_ref`` (N, 2) are the last iteration's inliers
    in query and surround pixels. Its status is :attr:`Status.WEAK` with ``judged`` False when it matched (the
    caller judges it once its footprint is known), else :attr:`Status.NOT_LOCALIZED` (``reason`` says why; an
    early rejection keeps its ``H``). ``iterations``, ``converged``, ``note`` and ``timing["align"]`` (the
    aligner's seconds) describe the iterations.

    Each iteration is one call of the localization core (:func:`geoloc.localization.core.register`) with the
    ``match`` settings on the crop, its result mapped into surround pixels. ``expected``: the candidate's
    rotation hint (times ``cfg.rotation_hint_sign``) orders the rotation search, the footprint area (surround
    pixels²) and tilt feed the evidence. ``first_scale`` enlarges the first crop about the footprint's centre
    (scale normalization). ``placement`` (3×3, query → surround pixels, from another aligner) skips the search: the
    first crop is the placed photo and ``aligner`` matches inside windows of ``match.guided_radius`` around
    the placement (localize, then register).
    """
    n = cfg.image_size
    qw, qh = query.size
    q_corners = image_corners(qw, qh)
    ref_area = surround.footprint_area_px
    width = math.sqrt(ref_area)
    settings = match
    guided = placement is not None
    angles = (
        [0.0]
        if guided
        else search_angles(
            aligner, match.rotation_search, cfg.rotation_hint_sign * expected.rotation_deg, match.rotation_step_deg
        )
    )
    result = Localization(
        Status.NOT_LOCALIZED,
        "",
        aligner=aligner.name,
        query_size=query.size,
        reference_size=(surround.image.shape[1], surround.image.shape[0]),
        timing={"align": 0.0},
        guided=guided,
    )
    quad = project_points(placement, q_corners) if guided else initial_quad(surround, first_scale)
    H_prev = placement
    upright = _upright(aligner)
    kept = None  # (crop, W) of the last iteration that matched
    for it in range(cfg.iterations):
        side = min(n, cfg.first_crop_size) if it == 0 and cfg.first_crop_size > 0 and not guided else n
        crop, crop_mask, W = warp_crop(surround, quad, side)
        if crop_mask.mean() < 0.05:
            return _with_structure(_fail(result, it, "the crop has almost no valid candidate pixels", cfg), query, kept)
        crop_ref = Reference(crop, crop_mask, query.photometric)
        # Iteration 0 searches the angles ("auto": on a query downsampled to the crop's side); later crops are
        # warped into the unturned query's frame, so they match the query as it is, in full.
        search = it == 0 and not guided
        scale = side / n if search and match.rotation_search == "auto" and len(angles) > 1 else 1.0
        guide = Guide(np.linalg.inv(W) @ H_prev, match.guided_radius * side / n) if guided else None
        view_search = ViewSearch(
            angles if search else [0.0],
            scale,
            reuse=cfg.reuse_query_features,
            guide=guide,
            stop_inliers=cfg.rotation_stop_inliers,
            # A best coarse angle that would be screened out at full resolution gets the next ones checked.
            recheck_below=cfg.recheck_below if search else 0,
        )
        loc = register(
            aligner if search else upright,
            query,
            crop_ref,
            settings.replace(threshold=match.threshold * side / n),
            view_search,
            expected=expected,
            frame=CropFrame(W, ref_area),
            structure=False,  # measured once, on the iteration kept (below)
            affine_fallback=search,
        )
        result.timing["align"] += loc.timing.get("align", 0.0)
        if loc.status == Status.NOT_LOCALIZED:
            if result.status != Status.WEAK:  # a kept earlier iteration keeps its own counts
                result.n_inliers, result.n_matches = loc.n_inliers, loc.n_matches
            return _with_structure(_fail(result, it, loc.reason, cfg), query, kept)
        kept = (crop_ref, W)
        new_quad = project_points(loc.H, q_corners)
        move = None if it == 0 else float(np.max(np.linalg.norm(new_quad - quad, axis=1)) / width)
        result = dataclasses.replace(
            result,
            status=Status.WEAK,
            reason="",
            judged=False,
            H=loc.H,
            n_inliers=loc.n_inliers,
            n_matches=loc.n_matches,
            inlier_ratio=loc.inlier_ratio,
            rotation_deg=loc.rotation_deg if search else result.rotation_deg,
            pair_confidence=loc.pair_confidence,
            evidence=loc.evidence,
            iterations=result.iterations + [Iteration(loc.n_inliers, loc.n_matches, move)],
            inliers_query=loc.inliers_query,
            inliers_ref=loc.inliers_ref,
        )
        if search:
            why = screen(loc, cfg.early_reject_below, cfg.early_reject_pair_confidence)
            if why:
                result.status, result.reason = Status.NOT_LOCALIZED, f"iteration 0: {why} (early rejection)"
                break
        quad, H_prev = new_quad, loc.H
        if cfg.early_stop and move is not None and move < cfg.converge_frac:
            result.converged = True
            break
    return _with_structure(result, query, kept)


def _upright(aligner: Aligner) -> Aligner:
    """The aligner for a crop warped into the query's own frame (every iteration after the search, and a guided
    one): the ground shows upright at the query's scale, so an aligner that searches turns and scales itself
    (``at_known_pose``: loretta) localizes once, at that pose."""
    return aligner.at_known_pose(0.0, 1.0) if hasattr(aligner, "at_known_pose") else aligner


def _with_structure(result: Localization, query: PreparedQuery, kept) -> Localization:
    """``result`` with the structure agreement of the query on the crop of the iteration it keeps (``kept`` =
    (crop, W), ``W`` its pixels → surround pixels) in its evidence; as it is without a homography."""
    if result.H is None or kept is None:
        return result
    crop, W = kept
    s = structure_agreement(query.image, query.mask, crop.image, crop.mask, np.linalg.inv(W) @ result.H)
    return dataclasses.replace(result, evidence={**result.evidence, "structure": s})


def _fail(result: Localization, it: int, why: str, cfg: CoregConfig) -> Localization:
    """Iteration ``it`` failed: reject, or keep the previous iteration when allowed."""
    if it > 0 and cfg.keep_previous_on_failure and result.status == Status.WEAK:
        result.note = f"iteration {it} failed ({why}); kept iteration {it - 1}"
        return result
    result.status = Status.NOT_LOCALIZED
    result.H = None
    result.reason = f"iteration {it}: {why}"
    return result
