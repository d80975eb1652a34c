"""Milliseconds per pass of loretta's exported backbone on ONNX Runtime, at the sizes the quarter-turn search runs
it (one 512² image; the orientation guess's batch of five 256² images), one thread.

    .venv/bin/python bench/backbone.py [--graph 512=PATH --graph 256=PATH …] [--reps 40]

The default model's backbone is exported as the aligner exports it (into the user cache, once per size) and timed
on random images. ``--graph SIZE=PATH`` times another ONNX file of that size beside it (an export kept in the cache
from an earlier version of the export code, say), the two interleaved, and says whether its descriptors equal the
current export's. Prints one JSON document: per size, the median milliseconds of each graph.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

BATCHES = {512: 1, 256: 5}  # the search's passes: a full-resolution turn, the orientation guess's batch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graph", action="append", default=[], help="SIZE=PATH: another export to time (repeatable)")
    ap.add_argument("--reps", type=int, default=40)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    torch.set_num_threads(1)
    current = OrtBackbone(LorettaAligner({"runtime": "torch"}).model.backbone, threads=1)
    others = {}
    for spec in args.graph:
        size, _, path = spec.partition("=")
        others.setdefault(int(size), []).append(path)
    report = {"benchmark": "backbone", "threads": 1, "reps": args.reps, "sizes": {}}
    rng = np.random.default_rng(0)
    for size, batch in BATCHES.items():
        sessions = {"current": current.session((size, size))}
        sessions.update({path: current._open(path) for path in others.get(size, [])})
        x = rng.random((batch, 1, size, size), dtype=np.float32)
        outputs = {name: current._run(s, x) for name, s in sessions.items()}
        times = {name: [] for name in sessions}
        for _ in range(args.reps):
            for name, s in sessions.items():
                t = time.perf_counter()
                current._run(s, x)
                times[name].append(1000 * (time.perf_counter() - t))
        same = {name: bool(np.array_equal(out, outputs["current"])) for name, out in outputs.items()}
        report["sizes"][f"{batch}x{size}"] = {
            name: {"ms": round(statistics.median(ts), 2), "equal": same[name]} for name, ts in times.items()
        }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
