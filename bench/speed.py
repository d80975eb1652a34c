"""Where a pair's time goes: per-stage milliseconds of loretta and sift on the same LEVIR-GM-protocol pairs.

    .venv/bin/python bench/speed.py [--data DIR] [--pairs N] [--split test] [--threads 1]
                                    [--repeats R] [--variant NAME=ALIGNER[:KEY=VALUE[,KEY=VALUE…]]] …

``--pairs``: the first N pairs of ``--data``'s split (default: all of them). Without ``--data``, ``--pairs``
(default 20) test pairs are generated with the project's own LEVIR-GM generator
(``geoloc.levirgm.make.make_dataset``, seed 0) into a temporary folder. The variants (default: ``loretta`` and
``sift`` with their default configs; ``--variant fast=loretta:search_turns=1`` adds one) run interleaved, pair by
pair, so every variant meets the same machine load. Per variant:

- ``ms_per_pair``: median (and mean) wall time of ``align`` (what ``geoloc bench`` times), after one warm-up;
- ``stages_ms``: medians of ``decode`` (reading the pair's two PNGs), the aligner's own stage timings
  (``Correspondences.timing``: loretta's ``prepare`` (resize), ``model``, ``fine``, ``sample``; sift's
  ``extract``, ``match``) and ``estimator`` (the benchmark's RANSAC homography + thin-plate spline);
- ``profile_ms`` (loretta): a second pass under ``torch.profiler``, the model's stage labels
  (``loretta.backbone``, ``loretta.transformer``, ``loretta.heads``, ``loretta.affine``,
  ``loretta.search.mutual_rate``) summed per pair (the profiler's own overhead included), and
  ``localizations`` the localization passes the quarter-turn and scale search ran per pair;
- ``fine_refined`` (loretta): the pairs whose warp the fine stage refined, ``fine_runner_up`` those of them where it
  refined a hypothesis other than the search's most confident one (``fine_candidates`` above 1);
- ``auc`` / ``pck1`` / ``failed``: the benchmark's scoring (``geoloc.evaluation.runner``) of the same calls, and
  ``auc_by_source`` the AUC over each source's pairs (the generator's sensor and band pairs: a change that holds
  the mean can still lose one modality, such as the NIR pairs).

``--consensus-seeds N``: every loretta variant also runs with its consensus affine's draws seeded 1 … N − 1 (as
variants ``NAME@seedS``; the correspondence sampling keeps its seed), and ``auc_seed_mean`` / ``pck1_seed_mean``
average the variant's scores over the N seeds: on 60 pairs one seed's AUC can lie 1 to 4 from another's
(docs/benchmarks.md, "The consensus affine's draws"), so settings are compared on these means.

``--repeats R``: every variant runs each pair R times, the order of the variants turning from round to round, and
a pair's time is the fastest of its R calls (the scores come from one of them): on a shared host a call's time
mostly errs upwards, by a third or more, and the fastest call of a few is the pair's own cost. loretta variants then
run with ``kept_queries = 0`` (a repeat would otherwise find the query's descriptors kept).

``--known-pose``: every loretta variant is told each pair's true orientation and scale (from the pair's dense
ground truth: the least-squares affine of the warp), ``LorettaAligner.at_known_pose``, so it runs one localization
at one turn and one search scale: the time a pair costs when nothing is searched.

``--per-pair``: every variant's entry also lists each pair's ``ms``, ``auc``, ``source``, ``localizations`` and
``fine_ok`` (loretta) in the split's order: the median of a set whose pairs fall in clusters (the pairs that end
the search early and those that run all of it) moves by a cluster, and the list shows which one it lies in.

Prints one JSON summary with the threads used (torch, OpenCV, ``OMP_NUM_THREADS``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

GENERATED_PAIRS = 20  # test pairs made without --data
MODEL_STAGES = (
    "loretta.backbone",
    "loretta.transformer",
    "loretta.heads",
    "loretta.affine",
    "loretta.search.mutual_rate",
)


def threads_used() -> dict:
    """The compute threads a benchmark ran with (torch, OpenCV, ``OMP_NUM_THREADS``, cores)."""
    import cv2
    import torch

    return {
        "torch": torch.get_num_threads(),
        "opencv": cv2.getNumThreads(),
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "cpu_count": os.cpu_count(),
    }


def parse_variant(spec: str) -> tuple[str, str, dict]:
    """``NAME=ALIGNER[:KEY=VALUE,…]`` (or a bare aligner name) → (name, aligner, config); values as JSON when
    they parse."""
    name, _, rest = spec.partition("=") if "=" in spec.split(":")[0] else (spec.split(":")[0], "", spec)
    aligner, _, opts = rest.partition(":")
    config = {}
    for item in filter(None, opts.split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--variant option {item!r} is not KEY=VALUE")
        try:
            config[key] = json.loads(value)
        except json.JSONDecodeError:
            config[key] = value
    return name, aligner, config


def dataset(args, tmp: str):
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.levirgm.make import SplitPlan, make_dataset

    root = args.data
    if root is None:
        root = Path(tmp) / "levirgm"
        make_dataset(root, SplitPlan(n_train=0, n_val=0, n_test=args.pairs or GENERATED_PAIRS))
    ds = LevirGMDataset(root, args.split)
    return ds, len(ds) if args.pairs is None else min(args.pairs, len(ds))


def decode(ds, i: int) -> float:
    """Seconds to read pair ``i``'s two images as the dataset does."""
    import cv2

    t = time.perf_counter()
    for key in ("ref", "sen"):
        cv2.imread(str(ds.folder / ds.records[i][key]), cv2.IMREAD_UNCHANGED)
    return time.perf_counter() - t


def true_pose(pair) -> tuple[float, float]:
    """(rotation_deg, reference_over_query) of a pair from its ground truth, as ``at_known_pose`` takes them: the
    turn (counter-clockwise) that brings the reference (``sen``) to the query's (``ref``) orientation, and the
    ground the reference spans per side over the query's (both images have the same size)."""
    import numpy as np

    gt, mask = pair.warp_pixels(), pair.matchability.astype(bool)
    v, u = np.nonzero(mask)
    X = np.stack([u, v, np.ones_like(u)], axis=1).astype(float)
    A = np.linalg.lstsq(X, gt[v, u].astype(float), rcond=None)[0].T[:, :2]  # query px → reference px
    return float(np.degrees(np.arctan2(A[1, 0], A[0, 0]))), float(1.0 / np.sqrt(abs(np.linalg.det(A))))


def posed(aligner, pair, known: bool):
    """``aligner`` as it runs on ``pair``: at the pair's true pose with ``known`` (loretta only)."""
    return aligner.at_known_pose(*true_pose(pair)) if known and aligner.name == "loretta" else aligner


def profile(aligner, pairs, known: bool = False) -> dict:
    """ms per pair of each model stage label over one pass of ``aligner`` on ``pairs`` under torch.profiler."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
        for p in pairs:
            posed(aligner, p, known).align(p.ref, p.sen)
    totals = {e.key: e.cpu_time_total for e in prof.key_averages() if e.key in MODEL_STAGES}
    return {k: round(totals.get(k, 0.0) / 1000 / len(pairs), 1) for k in MODEL_STAGES}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="a LEVIR-GM folder (default: generate --pairs pairs)")
    ap.add_argument("--split", default="test")
    ap.add_argument(
        "--pairs",
        type=int,
        default=None,
        help=f"the first N pairs (default: all of --data's split; {GENERATED_PAIRS} generated without it)",
    )
    ap.add_argument("--threads", type=int, default=0, help="torch and OpenCV threads (0: their defaults)")
    ap.add_argument("--variant", action="append", default=[], help="NAME=ALIGNER[:KEY=VALUE,...] (repeatable)")
    ap.add_argument("--no-profile", action="store_true", help="skip the torch.profiler pass")
    ap.add_argument("--known-pose", action="store_true", help="loretta told each pair's true turn and scale")
    ap.add_argument("--consensus-seeds", type=int, default=1, help="loretta's consensus seeded 0 … N − 1 (default 1)")
    ap.add_argument("--repeats", type=int, default=1, help="time each call R times, keep the fastest (default 1)")
    ap.add_argument("--per-pair", action="store_true", help="list each pair's time, AUC, localizations, fine outcome")
    args = ap.parse_args(argv)

    import cv2
    import numpy as np
    import torch

    from geoloc.evaluation.runner import PairResult, dense_warp, score_warp, summarize, warm_up
    from geoloc.localization.cascade import AlignerChain

    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    if args.repeats < 1:
        ap.error("--repeats must be 1 or more")
    variants = [parse_variant(v) for v in args.variant or ["loretta", "sift"]]
    if args.repeats > 1:  # a repeat must not find the query's descriptors kept from the call before
        variants = [(n, al, {"kept_queries": 0, **cfg} if al == "loretta" else cfg) for n, al, cfg in variants]
    with tempfile.TemporaryDirectory() as tmp:
        ds, n = dataset(args, tmp)
        pairs = [ds[i] for i in range(n)]
        decode_ms = [1000 * decode(ds, i) for i in range(n)]
    seeded = {}  # variant name → (its base variant, consensus seed)
    for name, al, cfg in list(variants):
        if al == "loretta":
            seeded[name] = (name, 0)
            for seed in range(1, args.consensus_seeds):
                variants.append((f"{name}@seed{seed}", al, cfg))
                seeded[f"{name}@seed{seed}"] = (name, seed)
    aligners = {name: AlignerChain.from_spec(al, {al: cfg}).aligner for name, al, cfg in variants}
    for name, (_, seed) in seeded.items():
        aligners[name].model.consensus_seed = seed
    for a in aligners.values():
        warm_up(a, pairs[0])
    rows = {name: [] for name in aligners}
    for i, p in enumerate(pairs):
        gt, mask = p.warp_pixels(), p.matchability.astype(bool)
        meta = {k: p.meta.get(k) for k in ("source", "rotation_deg", "shear_deg", "scale", "positive_ratio")}
        fastest, calls = {}, {}
        for left in reversed(range(args.repeats)):  # the order turns each round, the last in the variants' order
            for name in list(aligners)[:: -1 if left % 2 else 1]:
                run = posed(aligners[name], p, args.known_pose)
                t = time.perf_counter()
                calls[name] = run.align(p.ref, p.sen)
                fastest[name] = min(fastest.get(name, math.inf), time.perf_counter() - t)
        for name, c in calls.items():
            total = fastest[name]
            t = time.perf_counter()
            warp, n_in, reason = dense_warp(c.kpts_query, c.kpts_ref, p.ref.shape[1::-1])
            estimator = time.perf_counter() - t
            scores = score_warp(warp, gt, mask)
            result = PairResult(p.id, name, *scores[:3], 1000 * total, len(c), n_in, scores[3], reason, meta)
            stages = {k: 1000 * v for k, v in c.timing.items() if isinstance(v, float) and k != "total"}
            fine = (c.timing.get("fine_ok"), c.timing.get("fine_candidate", 0))
            rows[name].append((result, stages, 1000 * estimator, fine, c.timing.get("localizations")))
        print(f"pair {i + 1}/{n}", file=sys.stderr)
    scored = summarize([r for name in rows for r, *_ in rows[name]])
    summary = scored["methods"]
    out = {}
    for (name, al, cfg), a in zip(variants, aligners.values()):
        res = rows[name]
        ms = [r.ms for r, *_ in res]
        keys = dict.fromkeys(k for _, s, *_ in res for k in s)
        stages = {"decode": round(statistics.median(decode_ms), 1)}
        stages.update({k: round(statistics.median(s.get(k, 0.0) for _, s, *_ in res), 1) for k in keys})
        stages["estimator"] = round(statistics.median(e for _, _, e, *_ in res), 1)
        entry = {
            "aligner": al,
            "config": cfg,
            "ms_per_pair": round(statistics.median(ms), 1),
            "ms_per_pair_mean": round(statistics.mean(ms), 1),
            "stages_ms": stages,
            "auc": round(summary[name]["auc"], 2),
            "auc_by_source": {src: round(per[name]["auc"], 2) for src, per in scored["by_source"].items()},
            "pck1": round(summary[name]["pck"]["1"], 2),
            "failed": summary[name]["failed"],
            "matches_median": int(statistics.median(r.n_matches for r, *_ in res)),
        }
        locs = [x for *_, x in res if x is not None]
        if locs:
            entry["localizations"] = round(float(np.mean(locs)), 2)
        fine = [f for *_, f, _ in res if f[0] is not None]
        if fine:
            entry["fine_refined"] = sum(1 for ok, _ in fine if ok)
            entry["fine_runner_up"] = sum(1 for ok, i in fine if ok and i > 0)
        if args.per_pair:
            entry["per_pair"] = [
                {
                    "pair": r.pair_id,
                    "source": r.meta.get("source"),
                    "ms": round(r.ms, 1),
                    "auc": round(r.auc, 2),
                    **({} if locs is None else {"localizations": locs, "fine_ok": ok}),
                }
                for r, _, _, (ok, _), locs in res
            ]
        if al == "loretta" and not args.no_profile and seeded[name][1] == 0:
            entry["profile_ms"] = profile(a, pairs, args.known_pose)
        out[name] = entry
    report = {
        "benchmark": "speed",
        "pairs": n,
        "data": str(args.data) if args.data else f"generated: {n} LEVIR-GM test pairs, seed 0",
        "threads": threads_used(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "known_pose": args.known_pose,
        "repeats": args.repeats,
        "variants": out,
    }
    if args.consensus_seeds > 1:
        for name, (base, _) in seeded.items():
            if name == base:
                runs = [out[n] for n, (b, _) in seeded.items() if b == base]
                out[base]["auc_seed_mean"] = round(statistics.mean(r["auc"] for r in runs), 2)
                out[base]["pck1_seed_mean"] = round(statistics.mean(r["pck1"] for r in runs), 2)
    if "loretta" in out and "sift" in out:
        report["loretta_over_sift"] = round(out["loretta"]["ms_per_pair"] / out["sift"]["ms_per_pair"], 2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
