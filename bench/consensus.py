"""The consensus affine's time per call, replayed on the calls that loretta makes on real pairs.

    .venv/bin/python bench/consensus.py --data DIR [--split test] [--pairs 6] [--hypotheses 2048,4096] [--reps 5]
                                        [--against PATH/affine.py]

The default loretta aligner runs on the first ``--pairs`` pairs of a LEVIR-GM folder, and every call of
``geoloc.models.loretta.affine.consensus_weights`` is recorded with its inputs. Those calls are then replayed at
each ``--hypotheses`` count, one thread. For each count the script prints the median over ``--reps`` replays of the
milliseconds per call, in one JSON document. The replay calls ``consensus_weights(p, q, m, inlier, hypotheses,
sample_weight=…)`` only, so the same script can time another checkout's consensus: run it with that checkout
first on ``PYTHONPATH``, or name that checkout's ``geoloc/models/loretta/affine.py`` with ``--against``: its
``consensus_weights`` is then replayed beside this one's, the two interleaved replay by replay (on a shared host
the speed of separate processes differs by more than a change to the consensus does), and ``against`` gives its
milliseconds per call and whether its weights and scores equal this one's on every call, to the bit.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a LEVIR-GM folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--hypotheses", default="2048,4096", help="comma-separated draw counts")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--against", type=Path, default=None, help="another checkout's affine.py, replayed interleaved")
    args = ap.parse_args(argv)

    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.models.loretta import affine

    torch.set_num_threads(1)
    calls = []
    consensus = affine.consensus_weights

    def record(p, q, m, inlier, *rest, sample_weight=None, **kw):
        calls.append((p, q, m, inlier, sample_weight))
        return consensus(p, q, m, inlier, *rest, sample_weight=sample_weight, **kw)

    affine.consensus_weights = record
    try:
        ds = LevirGMDataset(args.data, args.split)
        aligner = LorettaAligner()
        for i in range(min(args.pairs, len(ds))):
            aligner.align(ds[i].ref, ds[i].sen)
    finally:
        affine.consensus_weights = consensus

    other = None if args.against is None else _load(args.against).consensus_weights

    def replay(fn, hypotheses: int) -> float:
        t = time.perf_counter()
        for p, q, m, inlier, weight in calls:
            fn(p, q, m, inlier, hypotheses, sample_weight=weight)
        return 1000 * (time.perf_counter() - t) / len(calls)

    def per_call_ms(hypotheses: int) -> tuple[float, float | None]:
        times, times_other = [], []
        for _ in range(args.reps):
            times.append(replay(consensus, hypotheses))
            if other is not None:
                times_other.append(replay(other, hypotheses))
        mine = round(statistics.median(times), 2)
        return mine, round(statistics.median(times_other), 2) if other is not None else None

    def equal(hypotheses: int) -> bool:
        for p, q, m, inlier, weight in calls:
            mine = consensus(p, q, m, inlier, hypotheses, sample_weight=weight)
            theirs = other(p, q, m, inlier, hypotheses, sample_weight=weight)
            if not all(torch.equal(a, b) for a, b in zip(mine, theirs)):
                return False
        return True

    counts = [int(h) for h in args.hypotheses.split(",")]
    report = {
        "benchmark": "consensus",
        "data": str(args.data),
        "pairs": min(args.pairs, len(ds)),
        "calls": len(calls),
        "module": affine.__file__,
    }
    timed = {h: per_call_ms(h) for h in counts}
    report["ms_per_call"] = {str(h): mine for h, (mine, _) in timed.items()}
    if other is not None:
        report["against"] = {
            "module": str(args.against),
            "ms_per_call": {str(h): theirs for h, (_, theirs) in timed.items()},
            "same_outputs": all(equal(h) for h in counts),
        }
    print(json.dumps(report, indent=2))
    return 0


def _load(path: Path):
    """The module in ``path`` (another checkout's affine.py), under a name of its own."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("consensus_against", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    sys.exit(main())
