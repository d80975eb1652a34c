"""The level at which loretta's quarter-turn search settles a pair's turn (``SETTLE_CONFIDENCE`` in
geoloc/models/loretta/model.py), from the model's own hypotheses on LEVIR-GM val pairs.

Every pair runs the exhaustive search (every turn at every search scale, no stop). A hypothesis is *wrong* when
its affine lies, at the median over the pair's matchable pixels (a 32-px grid), more than ``--capture-px`` (the
fine stage's first-level capture, ±16 px) from the true warp: the fine stage cannot bring it back. The level is
the highest pair confidence of a wrong hypothesis, rounded up to 0.01: no wrong hypothesis of the split reaches
it. Also printed: how many pairs' orientation guess (the search's first hypothesis) reaches it.

Then the level below which a search scale tries more than one new turn (``MORE_BELOW``): the default search runs
on every pair once without that rule and once at each level of ``--more-below``; printed per level are the pairs
whose kept hypothesis (turn and scale) the rule changes, and ``lowest_more_below``: the lowest level from which up
no pair changes.

    python bench/turn_stop.py --data DIR [--split val] [--capture-px 16] [--more-below 0.04,0.05,...]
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
    ap.add_argument("--more-below", default="0.04,0.05,0.06,0.07,0.08,0.09,0.1,0.12,0.14")
    args = ap.parse_args()

    import numpy as np
    import torch

    from geoloc.aligners.loretta import LorettaAligner, _to_tensor
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.models.loretta import model as model_module
    from geoloc.models.loretta.quarter_turns import confidence, turn_affine

    ds = LevirGMDataset(args.data, args.split)
    al = LorettaAligner()
    model, size = al.model, al.config.input_size
    levels = [float(v) for v in args.more_below.split(",")]
    wrong, right, guesses = [], [], []
    changed = dict.fromkeys(levels, 0)
    for i in range(len(ds)):
        p = ds[i]
        q, r = _to_tensor(p.ref, size), _to_tensor(p.sen, size)
        with torch.inference_mode():
            kept = {}
            for level in [1.0, *levels]:  # 1: every ranked turn runs
                out = model.predict(
                    q, r, True, search_turns=al.config.search_turns, steerer=al.steerer, more_below=level
                )
                kept[level] = (int(out["quarter_turns"][0]), float(out["search_scale"][0]))
            for level in levels:
                changed[level] += kept[level] != kept[1.0]
            stop, model_module.SEARCH_STOP_CONFIDENCE = model_module.SEARCH_STOP_CONFIDENCE, 2.0
            try:  # the exhaustive search: every hypothesis, nothing stops or settles
                _, runs, _ = model._search_full(q, model._features(q, al.bfloat16), r, 4, al.bfloat16, settle=2.0)
            finally:
                model_module.SEARCH_STOP_CONFIDENCE = stop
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
                "more_below_changed_pairs": {str(v): n for v, n in changed.items()},
                "lowest_more_below": min(v for v in levels if all(changed[u] == 0 for u in levels if u >= v)),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
