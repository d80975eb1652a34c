"""Calibration of the dense aligners' acceptance rule: loretta's pair confidence on true LEVIR-GM pairs and on
mismatched ones (reference i against sensed i + offset of the same split), with the aligner's default search.

Usage: python bench/pair_confidence.py --data DIR [--split val] [--offset 7] [--weights PATH]
→ one JSON line: sorted scores of both kinds and their quantiles (the presets' ``min_pair_confidence`` is the
95th percentile of the mismatched ones on the val split).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("--offset", type=int, default=7)
    ap.add_argument("--weights", default=None, help="LoRetta checkpoint (default: the shipped loretta-s)")
    args = ap.parse_args()

    import torch

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.levirgm.dataset import torch_dataset

    aligner = LorettaAligner({"weights": args.weights} if args.weights else None)
    ds = torch_dataset(args.data, args.split)
    n = len(ds)

    def score(a, b) -> float:  # the search the pipelines run: the aligner's turns and precision
        with torch.no_grad():
            out = aligner.model.predict(
                a["ref"][None],
                b["sensed"][None],
                localization_only=True,
                search_turns=aligner.config.search_turns,
                bfloat16=aligner.bfloat16,
            )
        return float(out["consensus"][0])

    true, wrong = [], []
    for i in range(n):
        a = ds[i]
        true.append(score(a, a))
        wrong.append(score(a, ds[(i + args.offset) % n]))
    q = lambda v, p: round(float(np.quantile(v, p)), 4)  # noqa: E731
    print(
        json.dumps(
            {
                "split": args.split,
                "pairs": n,
                "offset": args.offset,
                "true": {"median": q(true, 0.5), "p05": q(true, 0.05), "sorted": sorted(np.round(true, 3).tolist())},
                "mismatched": {
                    "median": q(wrong, 0.5),
                    "p95": q(wrong, 0.95),
                    "max": q(wrong, 1.0),
                    "sorted": sorted(np.round(wrong, 3).tolist()),
                },
            }
        )
    )


if __name__ == "__main__":
    main()
