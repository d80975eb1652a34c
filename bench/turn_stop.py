"""The level at which loretta's quarter-turn search settles a pair's turn (``SETTLE_CONFIDENCE`` in
geoloc/models/loretta/model.py), from the model's own hypotheses on LEVIR-GM val pairs.

Every pair runs the exhaustive search (every turn at every search scale, no stop). A hypothesis is *wrong* when
its affine lies, at the median over the pair's matchable pixels (a 32-px grid), more than ``--capture-px`` (the
fine stage's first-level capture, ±16 px) from the true warp: the fine stage cannot bring it back. The level is
the highest pair confidence of a wrong hypothesis, rounded up to 0.01: no wrong hypothesis of the split reaches
it. Also printed: how many pairs' orientation guess (the search's first hypothesis) reaches it.

    python bench/turn_stop.py --data DIR [--split val] [--capture-px 16]
"""

from __future__ import annotations

import argparse
import json
import math


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a LEVIR-GM folder (geoloc levirgm make --n-val 48)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--capture-px", type=float, default=16.0)
    args = ap.parse_args()

    import numpy as np
    import torch

    from geoloc.aligners.loretta import LorettaAligner, _to_tensor
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.quarter_turns import confidence, turn_affine

    model_module.SEARCH_STOP_CONFIDENCE = 2.0  # the exhaustive search: no confidence stops it
    ds = LevirGMDataset(args.data, args.split)
    al = LorettaAligner()
    model, size = al.model, al.config.input_size
    wrong, right, guesses = [], [], []
    for i in range(len(ds)):
        p = ds[i]
        q, r = _to_tensor(p.ref, size), _to_tensor(p.sen, size)
        with torch.inference_mode():  # every hypothesis: nothing settles
            _, runs, _ = model._search_full(q, model._features(q, al.bfloat16), r, 4, al.bfloat16, settle=2.0)
        h, w = p.ref.shape[:2]
        hs, ws = p.sen.shape[:2]
        ys, xs = np.mgrid[16:h:32, 16:w:32]
        ok = p.matchability[ys, xs] > 0
        if not ok.any():
            continue
        pts = np.stack([(2 * xs[ok] + 1) / w - 1, (2 * ys[ok] + 1) / h - 1], -1)
        truth = p.warp[ys[ok], xs[ok]]
        for n, (hyp, out) in enumerate(runs.items()):
            A = turn_affine(out["affine"][0].double(), -(hyp % 4)).numpy()  # in the unturned sensed frame
            err = float(np.median(np.linalg.norm((pts @ A[:, :2].T + A[:, 2] - truth) * [ws / 2, hs / 2], axis=1)))
            c = float(confidence(out)[0])
            (wrong if err > args.capture_px else right).append(c)
            if n == 0:
                guesses.append(c)
    level = math.ceil(max(wrong) * 100 - 1e-9) / 100
    print(
        json.dumps(
            {
                "split": args.split,
                "pairs": len(guesses),
                "capture_px": args.capture_px,
                "hypotheses": len(wrong) + len(right),
                "wrong": len(wrong),
                "wrong_max_confidence": round(max(wrong), 4),
                "wrong_top5": sorted(np.round(wrong, 4).tolist())[-5:],
                "right_at_or_above_level": sum(c >= level for c in right),
                "guesses_at_or_above_level": sum(c >= level for c in guesses),
                "settle_confidence": level,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
