"""Milliseconds per pair of the loretta fine stage alone (``geoloc.aligners.loretta._fine_stage``: the correlation
refinement of geoloc.models.loretta.fine on the 512 × 512 model grid), from each LEVIR-GM pair's ground-truth global
affine as the coarse warp, so no model runs and no weights are needed.

    .venv/bin/python bench/fine_stage.py [--data DIR] [--pairs 8] [--split test] [--repeats 5] [--threads 1]

Without ``--data``, ``--pairs`` test pairs are generated with the project's own LEVIR-GM generator
(``geoloc.levirgm.make.make_dataset``, seed 0) into a temporary folder. Every pair runs once to warm up, then
``--repeats`` times, the pairs interleaved. Prints one JSON summary: ``ms_per_pair`` (the mean over the pairs of
each pair's median wall time), each pair's median and magnification (a sensed image finer than the reference adds a
level on the upsampled grid: the costly pairs), how many pairs the stage refined, and the threads used.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

SIZE = (512, 512)  # the loretta aligner's default model grid


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, help="a LEVIR-GM dataset folder (default: generate --pairs test pairs)")
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--split", default="test")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    args = ap.parse_args(argv)

    import cv2
    import numpy as np
    import torch
    from speed import threads_used  # this folder's bench/speed.py

    from geoloc.aligners.loretta import _affine_warp, _fine_stage, _to_tensor
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.levirgm.make import SplitPlan, make_dataset
    from geoloc.models.loretta.fine import LEVELS, _scale
    from geoloc.models.loretta.warp import normalized_to_pixels

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.data
        if root is None:
            root = Path(tmp) / "levirgm"
            make_dataset(root, SplitPlan(n_train=0, n_val=0, n_test=args.pairs))
        ds = LevirGMDataset(root, args.split)
        pairs = []
        for i in range(min(args.pairs, len(ds))):
            p = ds[i]
            warp_n = _affine_warp(p.affine.astype(np.float64), SIZE)
            pairs.append((p.id, _to_tensor(p.ref, SIZE), _to_tensor(p.sen, SIZE), warp_n))
    valid, ones = np.ones(SIZE[::-1], bool), np.ones(SIZE[::-1], np.float32)
    times = {pid: [] for pid, *_ in pairs}
    refined = {}
    for rep in range(args.repeats + 1):
        for pid, q, r, warp_n in pairs:
            t = time.perf_counter()
            _, _, ok = _fine_stage(q, r, valid, valid, LEVELS)(warp_n, ones)
            if rep:
                times[pid].append((time.perf_counter() - t) * 1e3)
            refined[pid] = ok
    medians = {pid: statistics.median(ts) for pid, ts in times.items()}
    report = {
        "benchmark": "fine_stage",
        "pairs": len(pairs),
        "data": str(args.data) if args.data else f"generated: {len(pairs)} LEVIR-GM {args.split} pairs, seed 0",
        "repeats": args.repeats,
        "ms_per_pair": round(statistics.fmean(medians.values()), 1),
        "refined": sum(refined.values()),
        "per_pair": [
            {
                "id": pid,
                "ms": round(medians[pid], 1),
                "magnification": round(_scale(normalized_to_pixels(warp_n, r.shape[-1], r.shape[-2])), 2),
                "refined": refined[pid],
            }
            for pid, q, r, warp_n in pairs
        ],
        "threads": threads_used(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
