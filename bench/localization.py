"""One localization pass of the default loretta model, timed with its CPU products on oneDNN and on torch's BLAS.

    .venv/bin/python bench/localization.py [--reps 40] [--threads 1]
    .venv/bin/python bench/localization.py --data DIR [--split test]

The model localizes the backbone descriptors of two random 512² images (the sensed image also at 256², as the
search's half scale has it) the way the search does (``keep_logits=False``), ``--reps`` times per setting,
the two settings interleaved so that both meet the same machine load; the search holds each pass's outputs,
and so does this loop (the last four). Prints one JSON document: the median milliseconds per pass for each
sensed size, with oneDNN (``onednn``) and with its products left to torch (``blas``), and whether this torch
build has oneDNN's inner product at all.

With ``--data`` (a LEVIR-GM folder) the default aligner aligns every pair of ``--split`` with both settings
instead, one after the other, and the report says whether the search decided alike: ``same_search``, the pairs
that ran as many localizations and kept a hypothesis of the same confidence to four places; the benchmark's AUC
of each setting (``geoloc.evaluation.runner``'s scoring), and the pairs whose AUC moved by more than 0.005 (of
1) with the largest such move.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

MOVED = 0.005  # a pair's AUC (of 1) that moved by more than this counts as moved


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data", type=Path, default=None, help="a LEVIR-GM folder: align its pairs both ways")
    ap.add_argument("--split", default="test")
    args = ap.parse_args(argv)

    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.models.loretta import onednn

    torch.set_num_threads(args.threads)
    onednn_linear = onednn._onednn_linear
    settings = {"onednn": onednn_linear, "blas": lambda: None}
    if args.data is not None:
        try:
            print(json.dumps(pairs_both_ways(args.data, args.split, settings), indent=2))
        finally:
            onednn._onednn_linear = onednn_linear
        return 0
    model = LorettaAligner().model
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


def pairs_both_ways(data: Path, split: str, settings: dict) -> dict:
    """Every pair of ``data``'s ``split`` aligned under each of ``settings`` (name → what ``_onednn_linear``
    becomes): whether the searches agreed, and the AUC of each."""
    from geoloc.aligners.loretta import LorettaAligner, LorettaAlignerConfig
    from geoloc.evaluation.runner import dense_warp, score_warp
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.models.loretta import onednn

    ds = LevirGMDataset(data, split)
    aligner = LorettaAligner(LorettaAlignerConfig(kept_queries=0))
    searches, aucs = {name: [] for name in settings}, {name: [] for name in settings}
    for i in range(len(ds)):
        pair = ds[i]
        truth, mask = pair.warp_pixels(), pair.matchability.astype(bool)
        for name, op in settings.items():
            onednn._onednn_linear = op
            c = aligner.align(pair.ref, pair.sen)
            warp, *_ = dense_warp(c.kpts_query, c.kpts_ref, pair.ref.shape[1::-1])
            aucs[name].append(score_warp(warp, truth, mask)[1])
            searches[name].append((c.timing.get("localizations"), round(float(c.pair_confidence), 4)))
        print(f"pair {i + 1}/{len(ds)}", file=sys.stderr)
    first, second = settings
    moves = [a - b for a, b in zip(aucs[first], aucs[second])]
    return {
        "benchmark": "localization-pairs",
        "data": str(data),
        "split": split,
        "pairs": len(ds),
        "same_search": sum(a == b for a, b in zip(searches[first], searches[second])),
        "auc": {name: round(100 * statistics.mean(v), 2) for name, v in aucs.items()},
        f"moved_over_{MOVED}": sum(abs(m) > MOVED for m in moves),
        f"moved_up_{first}": sum(m > MOVED for m in moves),
        "largest_move": round(max(moves, key=abs), 4),
    }


if __name__ == "__main__":
    sys.exit(main())
