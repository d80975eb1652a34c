"""The localization core: match → geometric verification (:func:`register`) → georeferencing, evidence and
acceptance (:func:`finish`), for one query and one reference, through an aligner or a cascade. ``geoloc align``
and the UAV frames call :func:`localize`; the astronaut coregistration runs the registration iteratively
(``geoloc.astronaut.coregister``) with the same views, evidence, rules and cascade, and ends, as the search
does, with the same :func:`finish`.

Frames: ``H`` maps *original* query pixels (pixel centres) to reference pixels, whatever rotation, scale or
photometric normalization the matching used; the reference's affine maps its pixel corners to ``crs``.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Mapping

import numpy as np

from geoloc.aligners.base import DetectorAligner, Features
from geoloc.config.match import MatchSettings
from geoloc.errors import GeolocError, InputError
from geoloc.geometry.verify import (
    MIN_MATCHES_H,
    check_homography,
    estimate_affine,
    local_turn_and_scale,
    project_points,
)
from geoloc.georef.footprint import Footprint, footprint_from_homography
from geoloc.georef.transform import Georeference
from geoloc.imaging import prepare_image
from geoloc.localization.acceptance import AcceptancePolicy, CalibratedRule, FixedRule
from geoloc.localization.cascade import AlignerChain, Attempt, SkipAttempt, run_chain, summarize_attempts
from geoloc.localization.evidence import measure
from geoloc.localization.record import REASON_CODES, Status, status_fields
from geoloc.localization.rotation import search_angles
from geoloc.localization.structure import structure_agreement
from geoloc.localization.views import Guide, QueryViews, Reference, ViewSearch, best_view, footprint_scale

#: A localization's status → its usual reason code (unless :attr:`Localization.code` says otherwise).
USUAL_CODES = {Status.LOCALIZED: None, Status.WEAK: "below_threshold", Status.NOT_LOCALIZED: "no_homography"}


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where the query lies on a raster it was matched in a window of (a UAV frame on its tile).

    ``raster`` names the raster; ``window`` (col_off, row_off, width, height) is the crop, in raster pixels, that the
    localization's reference is: raster pixels = reference pixels + (col_off, row_off). With a usable homography:
    ``centre_px`` (u, v) the query's centre and ``corners_px`` (4, 2) its outer corners TL, TR, BR, BL in raster
    pixels; ``centre_lonlat`` (lon, lat) in WGS84 (the footprint there is the localization's ``footprint``). None
    without one.
    """

    raster: str
    window: tuple[int, int, int, int]
    centre_px: tuple[float, float] | None = None
    corners_px: np.ndarray | None = None
    centre_lonlat: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class Iteration:
    """One step of an iterative refinement: its fit's ``inliers`` and ``matches``, and ``move_frac``, the largest
    movement of the query's projected corners over the footprint's width (None at the first step)."""

    inliers: int
    matches: int
    move_frac: float | None


@dataclasses.dataclass(frozen=True)
class Expectation:
    """What the caller expects of a placement before matching (None: unknown).

    ``rotation_deg``: the turn (degrees, counter-clockwise) that brings the query to the reference's orientation,
    the rotation search's hint; ``side_px``: the side of the query's footprint in reference pixels (:func:`localize`
    resamples the query to the reference's scale); ``area_px``: the footprint's area, in pixels² of the frame the
    result is expressed in, and ``tilt_deg``: the view's tilt off nadir, which the evidence weighs
    (``area_log_ratio``, ``anisotropy_excess``)."""

    rotation_deg: float = 0.0
    side_px: float | None = None
    area_px: float | None = None
    tilt_deg: float | None = None

    def __post_init__(self):
        if any(v is not None and v < 0 for v in (self.side_px, self.area_px)):
            raise InputError("an expected footprint side or area cannot be negative")


@dataclasses.dataclass(frozen=True)
class CropFrame:
    """The frame a registration's result is expressed in when its reference is a crop of a larger image (the
    coregistration's surround): ``W`` (3, 3) maps reference (crop) pixels → that image's pixels, and ``area``
    (its pixels²) is what the area gate bounds the footprint by (``[match] max_area_ratio`` times it)."""

    W: np.ndarray
    area: float


@dataclasses.dataclass
class Localization:
    """Outcome of :func:`localize`.

    ``status``: :attr:`Status.LOCALIZED` (the deciding aligner's rule accepts), :attr:`Status.WEAK` (a usable
    homography the rule does not accept, ``reason`` says why; or, with ``judged`` False, not judged yet:
    :func:`register` without a policy) or :attr:`Status.NOT_LOCALIZED` (no usable homography; ``H``, when set,
    is the fit that was ruled out). ``aligner`` names the deciding aligner ("" when every one failed);
    ``attempts`` has one entry per aligner tried. ``H`` (3, 3) maps original query pixels → reference pixels;
    ``inliers_query`` / ``inliers_ref`` (N, 2) are its inlier correspondences in those frames;
    ``georef`` is the reference's :class:`~geoloc.georef.transform.Georeference` (None when it has none) and
    ``footprint`` is then the query footprint; ``placement``: where the query lies on the raster the reference
    was cropped from (:func:`geoloc.uav.localize.localize_frame`), None otherwise.

    An iterative refinement (:func:`geoloc.astronaut.coregister.coregister`) adds its facts, empty for a one-shot
    localization: ``iterations`` (one :class:`Iteration` per step kept), ``converged`` (the footprint stopped
    moving), ``note`` (e.g. a later step failed and the previous one was kept); ``timing["align"]`` is then the
    aligner's seconds over every step. ``guided``: matched only around another aligner's placement.
    """

    status: Status
    reason: str
    judged: bool = True
    aligner: str = ""
    H: np.ndarray | None = None
    query_size: tuple[int, int] = (0, 0)
    reference_size: tuple[int, int] = (0, 0)
    n_matches: int = 0
    n_inliers: int = 0
    inlier_ratio: float = 0.0
    inliers_query: np.ndarray | None = None
    inliers_ref: np.ndarray | None = None
    pair_confidence: float | None = None
    evidence: dict = dataclasses.field(default_factory=dict)
    score: float | None = None
    rotation_deg: float = 0.0
    scale: float = 1.0
    inliers_by_rotation: dict = dataclasses.field(default_factory=dict)
    georef: Georeference | None = None
    footprint: object = None
    attempts: list[Attempt] = dataclasses.field(default_factory=list)
    timing: dict = dataclasses.field(default_factory=dict)
    placement: Placement | None = None
    iterations: list[Iteration] = dataclasses.field(default_factory=list)
    converged: bool = False
    note: str = ""
    guided: bool = False
    p_correct: float | None = None  # a calibrated rule's probability that the placement is correct
    code: str | None = None  # the reason code when not the status's usual one (USUAL_CODES)

    @property
    def reason_code(self) -> str | None:
        return None if self.status == Status.LOCALIZED else self.code or USUAL_CODES[self.status]

    @property
    def usable(self) -> bool:
        return self.H is not None and self.status != Status.NOT_LOCALIZED

    def to_record(self, codes: Mapping[str, Status] = REASON_CODES) -> dict:
        """The fields every record of a localization shares (data_specs/records.md): ``status``, ``reason_code``
        (:attr:`reason_code`) and ``reason``; ``aligner`` (the deciding one), ``matches``, ``inliers``,
        ``inlier_ratio``, ``pair_confidence``, ``rotation_deg`` and, for a cascade, ``attempts`` (one per aligner
        tried). ``codes``: the reason codes of the record's kind (an item's by default; an astronaut candidate's are
        its pipeline's). A pipeline adds its own fields."""
        rec = {
            **status_fields(self.status, self.reason_code, self.reason, codes),
            "aligner": self.aligner,
            "matches": self.n_matches,
            "inliers": self.n_inliers,
            "inlier_ratio": self.inlier_ratio,
            "pair_confidence": self.pair_confidence,
            "rotation_deg": self.rotation_deg,
        }
        if len(self.attempts) > 1:
            rec["attempts"] = [a.to_dict() for a in self.attempts]
        return rec


def register(
    aligner,
    views: QueryViews,
    ref: Reference,
    settings: MatchSettings,
    search: ViewSearch,
    *,
    expected: Expectation = Expectation(),
    frame: CropFrame | None = None,
    structure: bool = True,
    affine_fallback: bool = False,
) -> Localization:
    """One registration of ``views`` on ``ref`` with one aligner: the best view of ``search``
    (:func:`~geoloc.localization.views.best_view`, ranked by the aligner's own evidence: pair confidence for
    dense aligners, inliers for sparse ones), the robust fit, the geometric gates and the evidence, which weighs
    ``expected``'s footprint area and tilt (its rotation and side are the caller's, in ``search``); a usable fit
    is :attr:`Status.WEAK` with ``judged`` False until :func:`finish` judges it.

    With a ``frame`` (``ref`` a crop of a larger image) the result speaks of that image: ``H``, ``inliers_ref``,
    the area gate and the expected area are all in its pixels (else in the reference's). ``structure=False``
    leaves the evidence's structure agreement (one warp of the query) unmeasured, for a caller that measures it
    only on the result it keeps. ``affine_fallback``: when the homography is unusable (too few inliers, folded,
    mirrored, too large), an affine fitted on the same matches is used if it is usable (a first, coarse
    placement).
    """
    t0 = time.perf_counter()
    m, tried = best_view(aligner, views, ref, search, settings=settings)
    model = m.model
    F = np.eye(3) if frame is None else np.asarray(frame.W, float)
    (wq, hq), (wr, hr) = views.size, ref.size
    area = float(wr * hr) if frame is None else float(frame.area)

    def why_unusable(fit) -> str:
        if not fit.ok:
            return fit.reason
        if fit.n_inliers < settings.min_inliers:
            return f"only {fit.n_inliers} inliers (< {settings.min_inliers})"
        return check_homography(F @ fit.matrix, wq, hq, reference_area=area, max_area_ratio=settings.max_area_ratio)

    bad = why_unusable(model)
    if bad and affine_fallback and len(m.kpts_query) >= 3:
        # A handful of inliers cannot pin a homography's perspective terms (such fits fold or mirror); an affine
        # cannot fold, and is enough to place the next, closer crop.
        alt = estimate_affine(
            m.kpts_query,
            m.kpts_ref,
            method=settings.method,
            threshold=settings.threshold,
            max_iters=settings.max_iters,
            confidence=settings.confidence,
        )
        if alt.ok and alt.n_inliers >= MIN_MATCHES_H and not why_unusable(alt):  # no weaker than a homography
            model, bad = alt, ""
    base = dict(
        aligner=aligner.name,
        query_size=views.size,
        reference_size=ref.size,
        n_matches=model.n_matches,
        n_inliers=model.n_inliers,
        inlier_ratio=model.inlier_ratio,
        pair_confidence=m.pair_confidence,
        rotation_deg=m.angle_deg,
        scale=m.scale,
        inliers_by_rotation={f"{a:g}": n for a, n in tried.items()},
        timing={"align": m.seconds, "total": time.perf_counter() - t0},
        guided=search.guide is not None,
    )
    if not model.ok:
        return Localization(Status.NOT_LOCALIZED, model.reason, **{**base, "pair_confidence": None})
    H = F @ model.matrix
    H = H / H[2, 2]
    base.update(
        H=H, inliers_query=m.kpts_query[model.inliers], inliers_ref=project_points(F, m.kpts_ref[model.inliers])
    )
    if bad:
        return Localization(Status.NOT_LOCALIZED, bad, **base)
    ev = measure(
        model,
        m.kpts_query,
        views.size,
        pair_confidence=m.pair_confidence,
        expected_area=expected.area_px,
        tilt_deg=expected.tilt_deg,
        H=H,
        structure=structure_agreement(views.image, views.mask, ref.image, ref.mask, model.matrix)
        if structure
        else None,
    )
    return Localization(Status.WEAK, "", judged=False, evidence=ev, **base)


def judge(loc: Localization, rule, impossible: str = "") -> Localization:
    """The acceptance: ``loc``'s evidence judged by ``rule`` (a :class:`FixedRule` or :class:`CalibratedRule`),
    in place: :attr:`Status.LOCALIZED`, or :attr:`Status.WEAK` with the reason; ``score`` and, for a calibrated
    rule, ``p_correct`` set. ``impossible`` (why no camera could have taken this placement, "" when one could)
    makes it WEAK (``beyond_horizon``, ``p_correct`` 0) whatever the evidence."""
    ok, why, score = rule.judge(loc.evidence)
    loc.score, loc.judged, loc.code = float(score), True, None
    loc.p_correct = float(score) if isinstance(rule, CalibratedRule) else None
    if impossible:
        ok, why, loc.code = False, f"physically impossible: {impossible}", "beyond_horizon"
        loc.p_correct = 0.0 if loc.p_correct is not None else None
    loc.status, loc.reason = (Status.LOCALIZED, "") if ok else (Status.WEAK, why)
    return loc


def finish(
    loc: Localization,
    rule,
    *,
    georef: Georeference | None = None,
    points_per_edge: int = 16,
    evidence: Callable[[Footprint, dict], dict] | None = None,
    impossible: Callable[[Footprint], str] | None = None,
) -> Localization:
    """The one end of every localization (:func:`localize`, the astronaut coregistration and search), in place:

    1. georeferencing: with the reference's ``georef``, the footprint of a usable fit
       (:func:`~geoloc.georef.footprint.footprint_from_homography`; one that cannot be made leaves the result
       :attr:`Status.NOT_LOCALIZED`, ``no_footprint``);
    2. the evidence: ``evidence(footprint, fit evidence)`` → the evidence to judge (a pipeline's priors on the
       footprint join the fit's);
    3. the acceptance, :func:`judge` by ``rule``, with ``impossible(footprint)`` (why no camera could have
       taken it, "" when one could).

    A result without a usable fit is returned as it is; without a georeference the steps on the footprint are
    skipped and the fit's evidence is judged."""
    if not loc.usable:
        return loc
    loc.georef = georef
    if georef is not None:
        try:
            loc.footprint = footprint_from_homography(
                loc.H, loc.query_size, georef.transform, georef.crs, points_per_edge=points_per_edge
            )
        except GeolocError as exc:
            loc.status, loc.reason, loc.code = Status.NOT_LOCALIZED, f"footprint: {exc.message}", "no_footprint"
            return loc
    fp = loc.footprint
    if fp is not None and evidence is not None:
        loc.evidence = evidence(fp, loc.evidence)
    return judge(loc, rule, impossible(fp) if fp is not None and impossible is not None else "")


def screen(loc: Localization, min_inliers: float = 0.0, min_pair_confidence: float = 0.0) -> str:
    """Why a first, cheap registration already rules the pair out ("" when it does not), on the aligner's own
    evidence: pair confidence below ``min_pair_confidence`` for an aligner that reports one (a dense aligner
    always has thousands of consistent matches), else fewer inliers than ``min_inliers``."""
    if loc.pair_confidence is not None:
        if loc.pair_confidence < min_pair_confidence:
            return f"pair confidence {loc.pair_confidence:.3f} < {min_pair_confidence:g}"
        return ""
    if loc.n_inliers < min_inliers:
        return f"{loc.n_inliers} inliers < {min_inliers:g}"
    return ""


def placement_pose(H: np.ndarray, query_size, reference_size) -> tuple[float, float]:
    """A placement's pose as ``at_known_pose`` takes it: (how far the query shows the reference's ground turned
    counter-clockwise, in degrees; the ground the reference spans over the ground the query spans, per side),
    from ``H`` (original query pixels → reference pixels) at the query's centre."""
    (wq, hq), (wr, hr) = query_size, reference_size
    turn, scale = local_turn_and_scale(H, (wq - 1) / 2.0, (hq - 1) / 2.0)
    return turn, float(np.sqrt(wr * hr / (wq * hq))) / max(scale, 1e-12)


def localize(
    aligner,
    query,
    reference,
    *,
    settings: MatchSettings | None = None,
    policy: AcceptancePolicy | None = None,
    expected: Expectation = Expectation(),
    georef: Georeference | None = None,
    points_per_edge: int = 16,
    reference_features: Callable[[DetectorAligner], Features | None] | None = None,
) -> Localization:
    """Localize ``query`` in ``reference`` with ``aligner`` (an :class:`Aligner` or an :class:`AlignerChain`).

    Images: anything :func:`geoloc.imaging.prepare_image` takes; a :class:`~geoloc.imaging.PreparedImage`
    brings its own valid ``mask``. ``expected`` (:class:`Expectation`): its rotation orders the rotation search,
    its footprint side resamples the query to the reference's scale, its footprint area and tilt feed the
    evidence. With the reference's ``georef`` the result's ``footprint`` is the query's (a ring of
    ``points_per_edge`` points per edge). Never raises for a bad pair: an aligner that raises a GeolocError is
    an attempt with status ERROR and its reason. In a cascade, with ``settings.placement_pose``, an aligner that
    searches its pose itself first runs at the pose of the placement of the last aligner before it that does not
    (:meth:`AlignerChain.posed`, :func:`placement_pose`). ``reference_features``: a detector aligner's features of
    ``reference`` where the caller has them (:class:`~geoloc.localization.views.Reference`'s ``provider``).
    """
    settings = settings or MatchSettings()
    policy = policy or AcceptancePolicy(FixedRule(min_inliers=settings.min_inliers))
    chain = AlignerChain.of(aligner)
    if settings.placement_pose:
        chain = chain.posed()
    t0 = time.perf_counter()
    q, r = prepare_image(query), prepare_image(reference)
    views = QueryViews(q.image, q.mask, settings.photometric)
    ref = Reference(r.image, r.mask, settings.photometric, reference_features)
    scale = footprint_scale(q.size, expected.side_px)

    tried: list[Localization] = []
    placed_by: dict[str, Localization] = {}

    def attempt(entry):
        al = entry.aligner
        guide = None
        if entry.pose_from:
            placed = placed_by.get(entry.pose_from)
            if placed is None or not placed.usable:
                raise SkipAttempt(f"{entry.pose_from} placed nothing to start from")
            al = al.at_known_pose(*placement_pose(placed.H, q.size, r.size))
        if entry.guided:
            placed = next((t for t in reversed(tried) if t.usable), None)
            if placed is None:
                raise GeolocError("no placement to start from")
            guide = Guide(placed.H, settings.guided_radius)
        angles = (
            [0.0]
            if guide is not None or entry.pose_from
            else search_angles(al, settings.rotation_search, expected.rotation_deg, settings.rotation_step_deg)
        )
        loc = register(al, views, ref, settings, ViewSearch(angles, scale, guide=guide), expected=expected)
        tried.append(finish(loc, policy.rule(al.name), georef=georef, points_per_edge=points_per_edge))
        placed_by[entry.name] = tried[-1]
        return tried[-1]

    result, _, attempts = run_chain(chain, attempt, lambda loc: (loc.status, loc.reason, loc.score))
    if result is None:  # every aligner failed or was unavailable: report the last failure
        result = (
            tried[-1] if tried else Localization(Status.NOT_LOCALIZED, "", query_size=q.size, reference_size=r.size)
        )
        if len(attempts) > 1 or not tried:
            result.reason = summarize_attempts(attempts)
    elif len(attempts) > 1 and result.status != Status.LOCALIZED:
        result.reason = summarize_attempts(attempts)
    result.attempts = attempts
    result.georef = georef
    result.timing = {**result.timing, "total": time.perf_counter() - t0}
    return result
