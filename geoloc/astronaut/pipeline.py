"""``geoloc astronaut``: verify retrieved candidates, localize each photo's footprint, evaluate.

The run goes through :func:`geoloc.run.loop.run_job`: ``queries.jsonl`` and ``candidates.jsonl`` get
each query as it finishes, ``footprints.geojson`` and ``summary.json`` are rewritten from them in
dataset order; ``resume=True`` skips the queries already in ``queries.jsonl`` and is refused when
the protocol, aligner, threshold or dataset differ from the earlier run's (``run.json``). The
calibration split (``--calibrate-on``) is a run of its own in ``out/calibration``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np

from geoloc.astronaut.calibrate import calibrate_candidates, check_disjoint
from geoloc.astronaut.dataset import Dataset, QuerySpec, load_dataset
from geoloc.astronaut.outputs import write_outputs
from geoloc.astronaut.pipeline_spec import PIPELINE
from geoloc.astronaut.plot import plot_query
from geoloc.astronaut.protocol import Protocol
from geoloc.astronaut.verify import QueryOutcome, verify_query
from geoloc.errors import GeolocError
from geoloc.export.item import Exporter, export_failed
from geoloc.export.matches import write_inliers
from geoloc.geometry.rotation import scale_homography
from geoloc.geometry.verify import project_points
from geoloc.georef.raster import GeoRaster
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule, never_accept
from geoloc.localization.cascade import AlignerChain, AlignerSpec
from geoloc.localization.record import SCHEMA_VERSION, PlacedFit, Status, placed_fields
from geoloc.run.atomicio import atomic_write_text
from geoloc.run.loop import Job, Output, Records, RunOptions, RunResult, run_job
from geoloc.run.parallel import Recipe
from geoloc.run.safepath import safe_stem

#: run.json keys that must match for ``--resume``.
RESUME_KEYS = ("protocol", "aligner", "threshold", "dataset", "acceptance")


def placed_photo(
    spec: QuerySpec, outcome: QueryOutcome, exporter: Exporter | None, matches: Path | None = None
) -> dict:
    """Record fields of a localized query in its original photo's pixels (the match ran on the photo squashed
    to ``image_size²``): the footprint's uncertainty and, with ``exporter``, its GIS files; ``matches``: the run
    folder that keeps its inlier sample (:mod:`geoloc.export.matches`)."""
    try:
        placed = _in_photo_pixels(spec, outcome)
    except GeolocError as exc:
        return {"uncertainty_m": None, "uncertainty_reason": exc.message}
    if placed is None:
        return {}
    H, inliers, size = placed
    best, res = outcome.best, outcome.best.result
    sur = best.surround
    if matches is not None:
        write_inliers(matches, spec.query_id, H, size, inliers, res.inliers_ref, sur.transform, sur.crs)
    return placed_fields(
        PlacedFit(H, inliers, res.inliers_ref, size, sur.georef),
        centre=outcome.record["centre"],
        truth=spec.center,
        exporter=exporter,
        key=spec.query_id,
        photo=spec.image,
        tags={"candidate_rank": best.rank},
    )


def _in_photo_pixels(spec: QuerySpec, outcome: QueryOutcome):
    """The best placement's homography and inliers in the original photo's pixels (the match ran on the photo
    squashed to ``image_size²``) and the photo's size; None without a placement. Raises the GeolocError of a
    photo file that cannot be opened."""
    best = outcome.best
    res = best.result if best is not None else None
    if res is None or res.H is None or res.inliers_query is None or outcome.query is None:
        return None
    photo = GeoRaster.open(spec.image)
    size = (photo.width, photo.height)
    squash = scale_homography(outcome.query.size[0] / size[0], outcome.query.size[1] / size[1])
    return res.H @ squash, project_points(np.linalg.inv(squash), res.inliers_query), size


def keep_best_attempt(spec: QuerySpec, outcome: QueryOutcome, matches: Path) -> None:
    """A photo that was not localized keeps its best rejected attempt's inliers (``accepted: false``), so the
    report can show what the closest candidate matched."""
    try:
        placed = _in_photo_pixels(spec, outcome)
    except GeolocError:  # a photo that cannot be reopened keeps no evidence
        return
    if placed is None:
        return
    H, inliers, size = placed
    best = outcome.best
    facts = {"accepted": False, "candidate_rank": best.rank}
    sur = best.surround
    write_inliers(matches, spec.query_id, H, size, inliers, best.result.inliers_ref, sur.transform, sur.crs, **facts)


def _query_task(
    aligner,
    spec: QuerySpec,
    protocol: Protocol,
    policy: AcceptancePolicy,
    plot_dir: Path | None,
    exporter: Exporter | None = None,
    matches: Path | None = None,
) -> Output:
    """:func:`verify_query` (its uncertainty, exports, inlier sample and plot) as a run-loop task."""
    outcome = verify_query(spec, aligner, protocol, policy)
    if outcome.record.get("status") == Status.LOCALIZED:
        outcome.record.update(placed_photo(spec, outcome, exporter, matches))
    elif matches is not None:
        keep_best_attempt(spec, outcome, matches)
    if plot_dir is not None:
        plot_query(plot_dir / f"{safe_stem(outcome.record['query_id'], 'query')}.png", outcome)
    return Output(outcome.record, (outcome.candidates,))


def _failed(spec: QuerySpec, error: str, aligner_name: str, protocol: Protocol, policy: AcceptancePolicy) -> Output:
    """The query whose task crashed (an aligner bug, a dead worker) gets an error record."""
    failed = verify_query(dataclasses.replace(spec, error=error), _Named(aligner_name), protocol, policy)
    failed.record["reason_code"] = "task_failed"
    return Output(failed.record, (failed.candidates,))


@dataclasses.dataclass(frozen=True)
class _Named:
    """An error record needs only the aligner's name."""

    name: str


def _run_queries(
    dataset: Dataset,
    aligner,
    protocol: Protocol,
    policy: AcceptancePolicy,
    out_dir: Path,
    run_info: dict,
    options: RunOptions,
    exporter: Exporter | None = None,
    warn: Callable[[str], None] | None = None,
) -> tuple[dict, Records]:
    def finish(records: Records) -> dict:
        return write_outputs(out_dir, records, run_info)

    job = Job(
        items=dataset.queries,
        key=lambda q: q.query_id,
        task=_query_task,
        failed=lambda q, err: _failed(q, err, aligner.name, protocol, policy),
        finish=finish,
        shared=(protocol, policy, options.plot_dir, exporter, out_dir),
        unfinished=export_failed,
        aligner=aligner,
    )
    return run_job(
        job,
        out_dir=out_dir,
        logs=PIPELINE.logs,
        key_field=PIPELINE.key,
        settings=run_info,
        compare=RESUME_KEYS,
        options=options,
        warn=warn,
        pipeline=PIPELINE.name,
    )


def run_calibration(
    dataset: Dataset,
    aligner,
    protocol: Protocol,
    out_dir: Path,
    options: RunOptions = RunOptions(),
    warn: Callable[[str], None] | None = None,
) -> AcceptancePolicy:
    """Run the verification on a calibration split (every aligner of a cascade on every candidate: nothing is
    accepted there) as ``options`` say, and fit each aligner's acceptance rule on its candidates
    (``calibration.json``)."""
    info = {
        "schema_version": SCHEMA_VERSION,
        "protocol": protocol.to_dict(),
        "aligner": aligner.name,
        "threshold": None,
        "dataset": str(dataset.root.resolve()),
        "split": "calibration",
    }
    _, records = _run_queries(dataset, aligner, protocol, never_accept(), out_dir, info, options, warn=warn)
    fallback = FixedRule.from_settings(protocol.acceptance)
    policy = calibrate_candidates([c for o in records for c in o.related[0]], fallback, f"calibrated on {dataset.root}")
    atomic_write_text(out_dir / "calibration.json", json.dumps(policy.to_dict(), indent=2))
    return policy


def job_aligner(protocol: Protocol, aligner=None, device: str = "auto", executor=None):
    """``aligner`` as given, else the protocol's: built here, or, for an ``executor`` whose workers or threads
    build their own, only described (:class:`AlignerSpec`; a given aligner too, from its name, config and
    device)."""
    per_worker = executor is not None and executor.needs_recipe
    if aligner is not None:
        return AlignerSpec.from_aligner(aligner) if per_worker and not isinstance(aligner, Recipe) else aligner
    if per_worker:
        return AlignerSpec.of(protocol.aligner, protocol.aligners, device, protocol.cascade)
    return AlignerChain.from_spec(protocol.aligner, protocol.aligners, device, protocol.cascade)


def run_astronaut(
    queries: str | Path | Dataset,
    protocol: Protocol,
    *,
    out_dir: str | Path,
    aligner=None,
    calibrate_on: str | Path | Dataset | None = None,
    run_extra: dict | None = None,
    options: RunOptions = RunOptions(),
) -> RunResult:
    """Localize every query of a dataset with ``protocol`` (its aligner and every setting:
    :func:`geoloc.config.protocol.resolve_protocol` merges a preset and the command line), as ``options`` say
    (:class:`geoloc.run.loop.RunOptions`: resume, the first ``limit`` queries, ``progress(query_id, status)`` as
    each query finishes, one PNG per query in ``plot_dir``, the device, the executor); see the module docstring
    for the files written to ``out_dir``. ``aligner``: an aligner already built (default: the protocol's, built
    here on ``options.device``); on Dask the workers build it (an ``aligner`` given here is rebuilt there from its
    name, config, device).

    With ``calibrate_on`` the result's ``extra["calibration"]`` is the fitted :class:`AcceptancePolicy` (its run
    resumes with this one, on its executor); the run's ``acceptance`` (run.json, summary) holds every aligner's rule
    and its operating point on that split. The protocol's ``[export]``: GIS files per localized photo in
    ``out_dir``/exports. ``run_extra``: further run facts for run.json and the summary (the search mode's ``search``).
    """
    dataset = queries if isinstance(queries, Dataset) else load_dataset(queries)
    aligner = job_aligner(protocol, aligner, options.device, options.executor)
    out_dir = Path(out_dir)
    extra, warnings = {}, []
    policy, source = AcceptancePolicy.from_settings(protocol.acceptance), "protocol"
    if calibrate_on is not None:
        cal_ds = calibrate_on if isinstance(calibrate_on, Dataset) else load_dataset(calibrate_on)
        check_disjoint(cal_ds.root, cal_ds.ids(), dataset.root, dataset.ids())
        cal_options = RunOptions(resume=options.resume, executor=options.executor)
        policy = extra["calibration"] = run_calibration(
            cal_ds, aligner, protocol, out_dir / "calibration", cal_options, warn=warnings.append
        )
        source = policy.source
    run_info = {
        "schema_version": SCHEMA_VERSION,
        "protocol": protocol.to_dict(),
        "aligner": aligner.name,
        "threshold": float(protocol.acceptance.min_inliers),
        "threshold_source": source,
        "dataset": str(dataset.root.resolve()),
        "split": "evaluation",
        "acceptance": policy.to_dict(),
        **(run_extra or {}),
    }
    run_info["export"] = protocol.export.to_dict()
    exporter = Exporter.for_run(out_dir, protocol.export, options.resume)
    if exporter is not None:
        exporter.prepare()
    summary, records = _run_queries(
        dataset, aligner, protocol, policy, out_dir, run_info, options, exporter, warnings.append
    )
    return RunResult(summary, out_dir, records, warnings, extra=extra)
