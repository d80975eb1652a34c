"""Milliseconds per pass of loretta's exported backbone on ONNX Runtime and on OpenVINO, at the sizes the
quarter-turn search runs it (one 512² image; the orientation guess's batch of five 256² images), one thread.

    .venv/bin/python bench/backbone.py [--graph 512=PATH --graph 256=PATH …] [--reps 40]

The default model's backbone is exported as the aligner exports it (into the user cache, once per size) and timed
on random images, interleaved: on ONNX Runtime (``onnx``), and where OpenVINO is installed on its CPU plugin in
float32 with every axis of the input fixed, as the aligner compiles it (``openvino``), and with the batch axis
free (``openvino-batch-free``). ``--graph SIZE=PATH`` times another ONNX file of that size on ONNX Runtime beside
them (an export kept in the cache from an earlier version of the export code, say). Prints one JSON document: per
size, the median milliseconds of each and its descriptors' largest difference from ONNX Runtime's on the current
export (0: equal), the pass's ``gflop`` (torch's count of its multiply-adds, two operations each) and each
runtime's ``gflop_per_s``, the rate at which it computes them.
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
    from torch.utils.flop_counter import FlopCounterMode

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.models.loretta.onnx_runtime import OrtBackbone
    from geoloc.models.loretta.openvino_runtime import OvBackbone, openvino_installed

    torch.set_num_threads(1)
    backbone = LorettaAligner({"runtime": "torch"}).model.backbone
    ort = OrtBackbone(backbone, threads=1)
    ov = OvBackbone(backbone, threads=1) if openvino_installed() else None
    others = {}
    for spec in args.graph:
        size, _, path = spec.partition("=")
        others.setdefault(int(size), []).append(path)
    report = {"benchmark": "backbone", "threads": 1, "reps": args.reps, "sizes": {}}
    rng = np.random.default_rng(0)
    for size, batch in BATCHES.items():
        shape = (batch, 1, size, size)
        runs = {"onnx": (ort, ort.session((size, size)))}
        runs.update({path: (ort, ort._open(path, shape)) for path in others.get(size, [])})
        if ov is not None:
            runs["openvino"] = (ov, ov.session((size, size), batch))
            runs["openvino-batch-free"] = (ov, ov._open(ov._graph((size, size)), (-1, 1, size, size)))
        x = rng.random(shape, dtype=np.float32)
        with torch.inference_mode(), FlopCounterMode(display=False) as counter:
            backbone(torch.from_numpy(x))
        gflop = counter.get_total_flops() / 1e9
        outputs = {name: runtime._run(s, x) for name, (runtime, s) in runs.items()}
        times = {name: [] for name in runs}
        for _ in range(args.reps):
            for name, (runtime, s) in runs.items():
                t = time.perf_counter()
                runtime._run(s, x)
                times[name].append(1000 * (time.perf_counter() - t))
        report["sizes"][f"{batch}x{size}"] = {
            "gflop": round(gflop, 3),
            **{
                name: {
                    "ms": round(statistics.median(ts), 2),
                    "gflop_per_s": round(gflop / statistics.median(ts) * 1000, 1),
                    "max_difference": float(np.abs(outputs[name] - outputs["onnx"]).max()),
                }
                for name, ts in times.items()
            },
        }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
