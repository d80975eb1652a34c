"""Per-query candidate verification: coregister every candidate, score, accept, pick the best.

One :func:`verify_query` call gives the query's record and one record per candidate and aligner (JSON-ready
dicts, the lines of the run logs). Nothing here raises for bad input: the record carries ``status`` and
``reason``. With a cascade (``sift+loretta``) each aligner verifies all candidates in turn, through
:func:`geoloc.localization.cascade.run_chain`; the query record names the aligner that decided and lists the
attempts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import time
from pathlib import Path

import numpy as np
from shapely.geometry import mapping

from geoloc.astronaut.camera import PhotoPrior, PriorSettings, photo_prior, recorded_tilt
from geoloc.astronaut.coregister import MAX_FIRST_SCALE, PreparedQuery, Surround, coregister, load_query, load_surround
from geoloc.astronaut.dataset import QuerySpec, footprint_contains, nominal_footprint, open_candidate
from geoloc.astronaut.evaluate import subset_tags
from geoloc.astronaut.protocol import Protocol
from geoloc.errors import GeolocError
from geoloc.geometry.rotation import quarter_turns
from geoloc.georef.footprint import Footprint, area_m2, distance_km, iou
from geoloc.localization.acceptance import FIXED, AcceptancePolicy
from geoloc.localization.cascade import AlignerChain, run_chain
from geoloc.localization.core import Expectation, Localization, finish, judge
from geoloc.localization.record import Status, distance_m, status_fields
from geoloc.localization.rotation import search_angles


@dataclasses.dataclass
class BestMatch:
    """What a plot needs about the winning (or best-scoring) candidate."""

    rank: int
    surround: Surround
    result: Localization
    p_correct: float | None = None

    @property
    def footprint(self) -> Footprint | None:
        """The placement's footprint (None without a usable one)."""
        return self.result.footprint if self.result.usable else None


@dataclasses.dataclass
class QueryOutcome:
    record: dict
    candidates: list[dict]
    query: PreparedQuery | None = None
    best: BestMatch | None = None


@dataclasses.dataclass
class _Run:
    """One aligner over all candidates: their records, the best one's sort key and match, and every physically
    possible placement (rank → H query → surround) a guided aligner can start from."""

    candidates: list[dict]
    label: str = ""
    key: tuple | None = None
    best: BestMatch | None = None
    placements: dict = dataclasses.field(default_factory=dict)


def _round(ev: dict) -> dict:
    return {k: (None if v is None else round(float(v), 4)) for k, v in ev.items()}


def reach_check(prior: PhotoPrior | None, nominal) -> str:
    """Why a candidate cannot hold the photo whatever its pixels show ("" when it can): even the surround's
    nearest part lies beyond the horizon of the station's highest orbit (the surround reaches one footprint
    width beyond the footprint)."""
    if prior is None or prior.nadir is None or nominal is None:
        return ""
    c = nominal.centroid
    minx, miny, maxx, maxy = nominal.bounds
    reach = 1.5 * float(distance_km(minx, miny, maxx, maxy))  # centre to the surround's far corner
    why = prior.beyond_horizon(max(0.0, float(distance_km(c.x, c.y, *prior.nadir)) - reach))
    return f"out of the camera's reach: {why}" if why else ""


def candidate_ground(cand) -> tuple | None:
    """The ground a candidate shows: its EarthMatch tile id, else its raster file and footprint (None: no file)."""
    if cand.name is not None:
        return ("tile", *cand.name.surround_tile)
    if cand.path is None:
        return None
    return ("file", str(cand.path), None if cand.footprint is None else cand.footprint.wkt)


def same_ground_key(cand, repeated: set) -> tuple | None:
    """What makes two candidates one, known before their pixels are read (None: no other candidate can be the
    same): the same ground, among the ``repeated`` grounds of the photo's candidates, and for an EarthMatch tile
    the same file content (a digest of its bytes: a file named after a tile may hold other pixels)."""
    ground = candidate_ground(cand)
    if cand.error or ground is None or ground not in repeated:
        return None
    if cand.name is None:
        return ground
    try:
        return (*ground, hashlib.blake2b(Path(cand.path).read_bytes(), digest_size=16).hexdigest())
    except OSError:
        return None


def _shared_search(aligner, match, a_deg: float, b_deg: float, sign: int) -> bool:
    """Whether the coregistration of one tile under rotation hint ``a_deg`` and under ``b_deg`` tries the same
    turns (a rotation-invariant aligner, or a search over the aligner's whole period): then one result serves
    both."""
    a = search_angles(aligner, match.rotation_search, sign * a_deg, match.rotation_step_deg)
    b = search_angles(aligner, match.rotation_search, sign * b_deg, match.rotation_step_deg)
    if {round(x, 6) for x in a} == {round(x, 6) for x in b}:
        return True
    return len(a) == len(b) == 1 and float(aligner.rotation_period_deg) <= 0


@dataclasses.dataclass(frozen=True)
class _Photo:
    """The photo every aligner of a cascade verifies: its ``spec``, its prepared ``query``, its candidates'
    ``nominal`` footprints (WGS84 or None, in the spec's order), its physical ``prior`` (None: the priors do not
    apply) and the ``surrounds`` read so far (rank → :class:`Surround`, or why it could not be read; each read
    once for every aligner)."""

    spec: QuerySpec
    query: PreparedQuery
    nominal: list
    prior: PhotoPrior | None
    surrounds: dict = dataclasses.field(default_factory=dict)


def _verify_with(
    aligner,
    photo: _Photo,
    protocol: Protocol,
    policy: AcceptancePolicy,
    placements: dict | None = None,
    label: str | None = None,
) -> _Run:
    """Every candidate of ``photo`` with one aligner; with ``placements`` (rank → H query → surround, another
    aligner's), only the placed candidates, registered from their placement with guided matching. ``label``
    (default the aligner's name; ``loretta>sift`` when guided) names the records and picks the rule."""
    spec, prior, surrounds = photo.spec, photo.prior, photo.surrounds
    cfg = protocol.coregistration
    label = label or aligner.name
    rule = policy.rule(label)
    run = _Run([], label)
    done: dict = {}  # same ground and pixels → (rank, rotation hint, Localization) already registered
    grounds = [candidate_ground(c) for c in spec.candidates]
    repeated = {g for g in grounds if g is not None and grounds.count(g) > 1}
    ranked: list[_Ranked] = []  # every candidate that competes for the run's best, in order
    t_start = time.perf_counter()
    for cand, nom in zip(spec.candidates, photo.nominal):
        if placements is not None and cand.rank not in placements:
            continue
        c0 = time.perf_counter()
        far = reach_check(prior, nom)
        if far:
            run.candidates.append(_candidate_record(spec, cand.rank, Status.NOT_LOCALIZED, far, label, "out_of_reach"))
            continue
        why, code = _skip_reason(run, cfg, c0 - t_start)
        if why:
            run.candidates.append(_candidate_record(spec, cand.rank, Status.SKIPPED, why, label, code))
            continue
        tile = same_ground_key(cand, repeated) if placements is None else None
        twin = done.get(tile) if tile is not None else None
        if twin is not None and not _shared_search(
            aligner, protocol.match, twin[1], cand.rotation_deg, cfg.rotation_hint_sign
        ):
            twin = None
        if twin is not None:  # the twin's pixels, read once
            surrounds.setdefault(cand.rank, surrounds[twin[0]])
        if cand.rank not in surrounds:
            try:
                opened = open_candidate(cand)
                surrounds[cand.rank] = load_surround(
                    opened.raster, opened.footprint_bounds, cfg.image_size, cfg.max_surround_factor
                )
            except GeolocError as exc:
                surrounds[cand.rank] = exc.one_line()
        surround = surrounds[cand.rank]
        if isinstance(surround, str):
            run.candidates.append(_candidate_record(spec, cand.rank, Status.ERROR, surround, label, "bad_input"))
            continue
        if twin is not None:
            res = dataclasses.replace(twin[2], timing={"align": 0.0}, note=f"the same tile as candidate {twin[0]}")
        else:
            expected_px, first_scale = _expected(prior, nom, surround, protocol.priors)
            try:
                res = coregister(
                    aligner,
                    photo.query,
                    surround,
                    protocol.match,
                    cfg,
                    expected=Expectation(
                        rotation_deg=cand.rotation_deg,
                        area_px=expected_px,
                        tilt_deg=recorded_tilt(spec.metadata.tilt_deg),
                    ),
                    first_scale=first_scale,
                    placement=None if placements is None else placements[cand.rank],
                )
            except GeolocError as exc:  # e.g. an aligner refusing these pixels; anything else is a bug → fatal
                why = f"aligner: {exc.one_line()}"
                run.candidates.append(_candidate_record(spec, cand.rank, Status.ERROR, why, label, "aligner_error"))
                continue
            if tile is not None:
                done[tile] = (cand.rank, cand.rotation_deg, res)
        per_iteration = [i.inliers for i in res.iterations]
        on = _OnFootprint(prior, res)
        finish(res, rule, georef=surround.georef, evidence=on.evidence, impossible=on.impossible)
        rec = {
            "query_id": spec.query_id,
            "rank": cand.rank,
            **res.to_record(CANDIDATE_REASON_CODES),
            "aligner": label,
            "inlier_ratio": round(res.inlier_ratio, 4),
            "pair_confidence": None if res.pair_confidence is None else round(res.pair_confidence, 4),
            "rotation_deg": round(res.rotation_deg, 3),
            "rotation_k": quarter_turns(res.rotation_deg),
            "iterations": len(res.iterations),
            "converged": res.converged,
            "inliers_per_iteration": per_iteration,
            "note": res.note,
            "aligner_s": round(res.timing["align"], 4),
            "nominal_contains_centre": footprint_contains(nom, spec.center) if spec.center else None,
            "p_correct": None,
        }
        fp = res.footprint if res.usable else None
        impossible = on.impossible(fp) if fp is not None else ""
        score = None
        if fp is not None:
            rec.update(centre=list(fp.center), area_m2=round(fp.area_m2, 1), evidence=res.evidence)
            if spec.center:
                rec["correct"] = fp.contains(*spec.center, scale=protocol.evaluation.success_scale)
            score = _record_judgement(rec, res)
        rec["seconds"] = round(time.perf_counter() - c0, 4)
        run.candidates.append(rec)
        if fp is not None and not impossible:
            run.placements[cand.rank] = res.H
        ranked.append(_Ranked(rec, BestMatch(cand.rank, surround, res), score, impossible, candidate_ground(cand)))
        _keep_best(run, ranked[-1])
    placed = [r for r in ranked if r.match.footprint is not None]
    if len({r.ground for r in placed}) > 1:
        # Placements on other ground (another tile) that land inside this one's footprint: independent retrievals
        # agreeing, which wrong placements (scattered at random) rarely do. Judged again with it, once all are in.
        for r in placed:
            r.match.result.evidence["agreement"] = sum(
                1
                for o in placed
                if o.ground != r.ground and not o.impossible and r.match.footprint.contains(*o.match.footprint.center)
            )
            r.score = _record_judgement(r.rec, judge(r.match.result, rule, r.impossible))
        run.key = run.best = None
        for r in ranked:
            _keep_best(run, r)
    return run


@dataclasses.dataclass
class _OnFootprint:
    """The photo's priors on a placement's footprint, for :func:`~geoloc.localization.core.finish`: the evidence
    to judge (the fit's, the refinement's, the priors'; rounded as recorded) and why no camera on the station
    could have taken it."""

    prior: PhotoPrior | None
    loc: Localization
    plausible: dict = dataclasses.field(default_factory=dict)

    def evidence(self, fp: Footprint, fit_evidence: dict) -> dict:
        its = self.loc.iterations
        self.plausible = self.prior.plausibility(fp.area_m2, fp.center) if self.prior is not None else {}
        extra = {
            "stability": its[-1].move_frac if its else None,
            "inlier_growth": _growth([i.inliers for i in its]),
            "area_excess": self.plausible.get("area_excess"),
            "look_tilt_gap_deg": self.plausible.get("look_tilt_gap_deg"),
        }
        return _round({**fit_evidence, **extra}) | {"agreement": 0}

    def impossible(self, fp: Footprint) -> str:
        d = self.plausible.get("distance_km")
        return self.prior.beyond_horizon(d) if d is not None else ""


@dataclasses.dataclass
class _Ranked:
    """A candidate that competes for the run's best: its record, match, the rule's score (None: not judged), why
    its placement is impossible ("" if it is not) and its ground."""

    rec: dict
    match: BestMatch
    score: float | None
    impossible: str
    ground: tuple | None


def _record_judgement(rec: dict, loc: Localization) -> float:
    """A judged candidate's record: its status, reason, score and ``p_correct`` from ``loc``; its score."""
    rec.update(
        status_fields(loc.status, loc.reason_code, loc.reason, CANDIDATE_REASON_CODES),
        score=round(loc.score, 4),
        p_correct=None if loc.p_correct is None else round(loc.p_correct, 4),
    )
    return loc.score


def _keep_best(run: _Run, r: _Ranked) -> None:
    """Best = accepted first, then the rule's score (calibrated probability, or the margin over the fixed
    threshold: pair confidence for dense aligners, inliers for sparse ones), then most inliers, lower rank."""
    rec = r.rec
    score = -1.0 if r.score is None or r.impossible else r.score
    key = (rec["status"] == Status.LOCALIZED, score, rec["inliers"], -rec["rank"])
    if run.key is None or key > run.key:
        run.key, run.best = key, dataclasses.replace(r.match, p_correct=rec["p_correct"])


def _skip_reason(run: _Run, cfg, elapsed_s: float) -> tuple[str, str | None]:
    """Why the photo's next candidate is not verified, and its reason code (("", None) when it is): its time
    budget is spent, or an accepted placement is already near-certain (the rest cannot make the photo's answer
    more right)."""
    if cfg.photo_budget_s > 0 and elapsed_s > cfg.photo_budget_s:
        return f"the photo's budget of {cfg.photo_budget_s:g} s is spent", "budget_spent"
    best = run.best
    if (
        cfg.stop_p_correct > 0
        and run.key is not None
        and run.key[0]
        and best.p_correct is not None
        and best.p_correct >= cfg.stop_p_correct
    ):
        why = f"candidate {best.rank} was accepted with p_correct {best.p_correct:.4f} ≥ {cfg.stop_p_correct:g}"
        return why, "placement_found"
    return "", None


def _growth(per_iteration: list[int]) -> float | None:
    """log((last + 1) / (first + 1)) of the inliers per iteration: a true candidate gains inliers as the crop
    closes in on the photo (None after one iteration)."""
    if len(per_iteration) < 2:
        return None
    return math.log((per_iteration[-1] + 1) / (per_iteration[0] + 1))


def _expected(
    prior: PhotoPrior | None, nominal, surround: Surround, settings: PriorSettings
) -> tuple[float | None, float]:
    """The photo's predicted footprint area in surround pixels², and the first crop's scale (≥ 1: the crop
    grows to the predicted footprint, never shrinks below the candidate's)."""
    if prior is None or nominal is None:
        return None, 1.0
    nominal_km2 = area_m2(nominal) / 1e6
    if nominal_km2 <= 0:
        return None, 1.0
    ratio = prior.expected_area_km2 / nominal_km2
    first = float(np.clip(math.sqrt(ratio), 1.0, MAX_FIRST_SCALE)) if settings.normalize_scale else 1.0
    return ratio * surround.footprint_area_px, first


def _judged(run: _Run) -> tuple[Status, str, float | None]:
    if run.key is None:
        return Status.NOT_LOCALIZED, f"{run.label}: no candidate placed ({_why_none(run.candidates)})", None
    accepted = run.key[0]
    return (Status.LOCALIZED if accepted else Status.WEAK), "" if accepted else "no candidate accepted", run.key[1]


def verify_query(spec: QuerySpec, aligner, protocol: Protocol, policy: AcceptancePolicy | None = None) -> QueryOutcome:
    """Verify every candidate of ``spec`` with ``aligner`` (an aligner or an :class:`AlignerChain`), each judged
    by ``policy`` (default: the protocol's ``[acceptance]``, its shipped rules included)."""
    t0 = time.perf_counter()
    cfg, meta = protocol.coregistration, spec.metadata
    chain = AlignerChain.of(aligner)
    cascade = len(chain.entries) > 1
    policy = policy or AcceptancePolicy.from_settings(protocol.acceptance)
    nominal = [nominal_footprint(c) for c in spec.candidates]
    localizable = any(footprint_contains(p, spec.center) for p in nominal) if spec.center else None
    record = {
        "query_id": spec.query_id,
        "mrf": spec.mrf,
        "image": spec.image.name if spec.image else None,
        "aligner": chain.name,
        **status_fields(Status.ERROR, "bad_input"),
        "rank": None,
        "inliers": 0,
        "inlier_ratio": 0.0,
        "iterations": 0,
        "success": False if spec.center else None,
        "localizable": localizable,
        "tags": subset_tags(meta.focal_mm, meta.tilt_deg, meta.cloud_pct),
        "focal_mm": meta.focal_mm,
        "tilt_deg": meta.tilt_deg,
        "cloud_pct": meta.cloud_pct,
        "truth": list(spec.center) if spec.center else None,
        "centre": None,
        "area_m2": None,
        "footprint": None,
        "iou": None,
        "centre_error_m": None,
        "n_candidates": len(spec.candidates),
        "p_correct": None,
        "threshold": policy.default.min_inliers if policy.source == FIXED else policy.source,
    }
    if cascade:
        record.update(cascade=chain.name, cascade_mode=chain.mode)
    outcome = QueryOutcome(record, [])
    if spec.error:
        record["reason"] = spec.error
    else:
        try:
            outcome.query = load_query(spec.image, cfg.image_size, protocol.match.photometric)
        except GeolocError as exc:
            record["reason"] = f"query photo: {exc.one_line()}"
    if outcome.query is None:
        outcome.candidates = [
            _candidate_record(spec, c.rank, Status.ERROR, "query not processed: " + record["reason"], code="bad_input")
            for c in spec.candidates
        ]
        return _finish(outcome, t0)

    runs: list[_Run] = []

    prior = (
        photo_prior(meta.focal_mm, meta.tilt_deg, meta.nadir, protocol.priors, spec.mrf, spec.date)
        if spec.physical_priors
        else None
    )
    if prior is not None:
        record["prior"] = prior.to_dict()
    photo = _Photo(spec, outcome.query, nominal, prior)

    def attempt(entry) -> _Run:
        placements, label = None, entry.name
        if entry.guided:
            placements = runs[-1].placements if runs else {}
            if not placements:
                raise GeolocError("no placement to start from")
            label = f"{runs[-1].label}>{entry.name}"
        runs.append(_verify_with(entry.aligner, photo, protocol, policy, placements, label))
        return runs[-1]

    decided, name, attempts = run_chain(chain, attempt, _judged)
    for run in runs:
        outcome.candidates.extend(run.candidates)
    if cascade:
        record["attempts"] = [a.to_dict() for a in attempts]
    outcome.best = decided.best if decided is not None else None
    if decided is not None and decided.key[0]:
        best, fp = decided.best, decided.best.footprint
        record.update(
            status_fields(Status.LOCALIZED),
            aligner=decided.label,
            rank=best.rank,
            inliers=best.result.n_inliers,
            inlier_ratio=round(best.result.inlier_ratio, 4),
            iterations=len(best.result.iterations),
            p_correct=best.p_correct,
            centre=list(fp.center),
            area_m2=round(fp.area_m2, 1),
            footprint=mapping(fp.geometry),
        )
        if spec.center:
            record["success"] = fp.contains(*spec.center, scale=protocol.evaluation.success_scale)
            record["centre_error_m"] = distance_m(fp.center, spec.center)
        if spec.footprint is not None:
            record["iou"] = round(iou(fp.geometry, spec.footprint), 4)
    else:
        record.update(status_fields(Status.NOT_LOCALIZED, "no_candidate_accepted"))
        record["p_correct"] = outcome.best.p_correct if outcome.best is not None else None
        counts: dict[str, int] = {}
        for c in outcome.candidates:
            counts[c["status"]] = counts.get(c["status"], 0) + 1
        failed = list(dict.fromkeys(a.reason for a in attempts if a.status not in (Status.LOCALIZED, Status.WEAK)))
        record["reason"] = (
            "no candidate accepted ("
            + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
            + ")"
            + "".join(f"; {r}" for r in failed)
        )
    return _finish(outcome, t0)


def _why_none(candidates: list[dict]) -> str:
    """The candidates' reasons, counted by their first clause ("out of the camera's reach", "iteration 0: too few
    matches"…), most common first."""
    kinds: dict[str, int] = {}
    for c in candidates:
        kind = re.sub(r"\s*\(.*$", "", ": ".join(str(c.get("reason", "")).split(": ")[:2])) or c["status"]
        kinds[kind] = kinds.get(kind, 0) + 1
    return ", ".join(f"{n}× {k}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1])) or "no candidates"


#: A candidate record's ``reason_code`` (null exactly when it is localized) → the status it goes with.
CANDIDATE_REASON_CODES = {
    "below_threshold": Status.WEAK,  # placed; its p_correct (or the fixed rule) does not accept it
    "beyond_horizon": Status.WEAK,  # placed where no camera on the station can see
    "out_of_reach": Status.NOT_LOCALIZED,  # not tried: its ground lies beyond the horizon
    "no_homography": Status.NOT_LOCALIZED,  # no usable homography (too few matches or inliers, folded, too large)
    "no_footprint": Status.NOT_LOCALIZED,  # a homography whose footprint cannot be georeferenced
    "budget_spent": Status.SKIPPED,  # the photo's time budget was spent
    "placement_found": Status.SKIPPED,  # a near-certain placement ended the photo's candidates
    "bad_input": Status.ERROR,  # an unreadable candidate or photo
    "aligner_error": Status.ERROR,  # the aligner refused these pixels
}


def _candidate_record(
    spec: QuerySpec, rank: int, status: Status, reason: str, aligner: str | None = None, code: str | None = None
) -> dict:
    """A candidate's record with its status, ``reason_code`` (from :data:`CANDIDATE_REASON_CODES`) and reason."""
    rec = {
        "query_id": spec.query_id,
        "rank": rank,
        **status_fields(status, code, reason, CANDIDATE_REASON_CODES),
        "inliers": 0,
        "matches": 0,
        "inlier_ratio": 0.0,
        "iterations": 0,
        "aligner_s": 0.0,
    }
    if aligner is not None:
        rec["aligner"] = aligner
    return rec


def _finish(outcome: QueryOutcome, t0: float) -> QueryOutcome:
    outcome.record["seconds"] = round(time.perf_counter() - t0, 4)
    outcome.record["aligner_s"] = round(float(np.sum([c.get("aligner_s", 0.0) for c in outcome.candidates])), 4)
    return outcome
