"""The consensus affine's time per call, replayed on the calls that loretta makes on real pairs.

    .venv/bin/python bench/consensus.py --data DIR [--split test] [--pairs 6] [--hypotheses 2048,4096] [--reps 5]

The default loretta aligner runs on the first ``--pairs`` pairs of a LEVIR-GM folder, and every call of
``geoloc.models.loretta.affine.consensus_weights`` is recorded with its inputs. Those calls are then replayed at
each ``--hypotheses`` count, one thread. For each count the script prints the median over ``--reps`` replays of the
milliseconds per call, in one JSON document. The replay calls ``consensus_weights(p, q, m, inlier, hypotheses,
sample_weight=…)`` only, so the same script can time another checkout's consensus: run it with that checkout
first on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a LEVIR-GM folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--hypotheses", default="2048,4096", help="comma-separated draw counts")
    ap.add_argument("--reps", type=int, default=5)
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

    def per_call_ms(hypotheses: int) -> float:
        times = []
        for _ in range(args.reps):
            t = time.perf_counter()
            for p, q, m, inlier, weight in calls:
                consensus(p, q, m, inlier, hypotheses, sample_weight=weight)
            times.append(1000 * (time.perf_counter() - t) / len(calls))
        return round(statistics.median(times), 2)

    counts = [int(h) for h in args.hypotheses.split(",")]
    report = {
        "benchmark": "consensus",
        "data": str(args.data),
        "pairs": min(args.pairs, len(ds)),
        "calls": len(calls),
        "module": affine.__file__,
        "ms_per_call": {str(h): per_call_ms(h) for h in counts},
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
