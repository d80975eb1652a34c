"""One localization pass of the default loretta model, timed with its CPU products on oneDNN and on torch's BLAS.

    .venv/bin/python bench/localization.py [--reps 40] [--threads 1]

The model localizes the backbone descriptors of two random 512² images (the sensed image also at 256², as the
search's half scale has it) the way the search does (``keep_logits=False``), ``--reps`` times per setting,
the two settings interleaved so that both meet the same machine load; the search holds each pass's outputs,
and so does this loop (the last four). Prints one JSON document: the median milliseconds per pass for each
sensed size, with oneDNN (``onednn``) and with its products left to torch (``blas``), and whether this torch
build has oneDNN's inner product at all.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.models.loretta import onednn

    torch.set_num_threads(args.threads)
    model = LorettaAligner().model
    onednn_linear = onednn._onednn_linear
    settings = {"onednn": onednn_linear, "blas": lambda: None}
    g = torch.Generator().manual_seed(0)
    report = {"benchmark": "localization", "threads": args.threads, "onednn_available": onednn_linear() is not None}
    with torch.no_grad():
        f_r = model._features(torch.rand(1, 3, 512, 512, generator=g))
        sensed = {side: model._features(torch.rand(1, 3, side, side, generator=g)) for side in (512, 256)}
        try:
            for side, f_s in sensed.items():
                times, held = {name: [] for name in settings}, []
                for rep in range(args.reps + 2):  # the first two warm up
                    for name in sorted(settings, reverse=rep % 2 == 1):
                        onednn._onednn_linear = settings[name]
                        t = time.perf_counter()
                        held = [*held[-3:], model._localize(f_r, f_s, keep_logits=False)]
                        if rep >= 2:
                            times[name].append(1000 * (time.perf_counter() - t))
                report[f"ms_per_pass_sensed_{side}"] = {k: round(statistics.median(v), 2) for k, v in times.items()}
        finally:
            onednn._onednn_linear = onednn_linear
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
