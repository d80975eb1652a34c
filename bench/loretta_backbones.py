"""Which frozen descriptor backbone localizes best: XFeat, the dense maps of ALIKED / DISK, or concatenations.

    .venv/bin/python bench/loretta_backbones.py --data DIR [--pairs 12] [--backbones xfeat,aliked-n16,...]
                                               [--model-auc xfeat,...] [--threads 1]

A cheap protocol that fits a CPU (the cost of a backbone is what rules most of them out at inference, so it is
measured too). On the first ``--pairs`` val pairs, per backbone:

- ``token_top1_1tok`` / ``token_top1_2tok``: the fraction of fully matchable reference tokens (1/16) whose nearest
  sensed token by descriptor cosine lies within 1 (2) tokens of the true W̄, with the sensed image at the
  cancelling quarter turn (how a ``quarter_turns`` model is trained), and ``..._raw`` without the turn (what a
  rotation-invariant descriptor could do without the turn search);
- ``ms_per_image``: backbone time per 512² image;
- with ``--model-auc``: the val AUC / PCK of the untrained loretta-s model on that backbone (heads at their
  initialization, descriptor prior on, full quarter-turn and scale search): the descriptor-prior AUC the trained
  heads start from.

Prints one JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def token_accuracy(f_r, f_s, warp, match) -> tuple[float, float, int]:
    """Top-1 cosine matches of the reference tokens within 1 and 2 sensed tokens of the truth (matchable only)."""
    import torch

    from geoloc.models.loretta.targets import scale_targets

    hs, ws = f_s.shape[-2:]
    w16, soft, _ = scale_targets(warp[None].double(), match[None].double(), 16)
    valid = (soft[0] >= 1 - 1e-6).flatten()
    if not valid.any():
        return 0.0, 0.0, 0
    sim = f_r.flatten(1).T @ f_s.flatten(1)  # (N_r, N_s)
    j = sim.argmax(1)
    pred = torch.stack([(j % ws).double(), (j // ws).double()], 1)
    xy = w16[0].reshape(-1, 2)
    true = torch.stack([(xy[:, 0] + 1) * ws / 2 - 0.5, (xy[:, 1] + 1) * hs / 2 - 0.5], 1)
    err = (pred - true).norm(dim=1)[valid]
    return float((err <= 1.0).double().mean()), float((err <= 2.0).double().mean()), int(valid.sum())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--backbones", default="xfeat,aliked-n16,aliked-n16rot,disk,xfeat+aliked-n16rot")
    ap.add_argument("--model-auc", default="xfeat", help="backbones to score with the untrained model (slow)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import numpy as np
    import torch

    from geoloc.levirgm.dataset import torch_dataset
    from geoloc.models.loretta import LorettaModel, preset
    from geoloc.models.loretta.quarter_turns import cancel_turns
    from geoloc.training.trainer import evaluate_dense

    torch.set_num_threads(args.threads)
    val = torch_dataset(args.data, "val")
    samples = [val[i] for i in range(min(args.pairs, len(val)))]
    out = {
        "data": os.path.abspath(args.data),
        "pairs": len(samples),
        "threads": torch.get_num_threads(),
        "load_avg_1m_start": round(os.getloadavg()[0], 2),
        "backbones": {},
    }
    for name in args.backbones.split(","):
        torch.manual_seed(0)
        model = LorettaModel(preset("loretta-s", backbone=name)).eval()
        rows = {"turned": [], "raw": []}
        times = []
        with torch.no_grad():
            for s in samples:
                t0 = time.perf_counter()
                f_r = model.backbone(s["ref"][None])[0]  # the reference is never turned
                times.append(time.perf_counter() - t0)
                turned = cancel_turns(s)
                for key, t in (("turned", turned), ("raw", s)):
                    if key == "raw" and turned is s:
                        rows["raw"].append(rows["turned"][-1])
                        continue
                    f_s = model.backbone(t["sensed"][None])[0]
                    rows[key].append(token_accuracy(f_r, f_s, t["warp"], t["matchability"]))
        res = {"channels": model.backbone.out_channels, "ms_per_image": round(1000 * float(np.median(times)), 1)}
        for key, suffix in (("turned", ""), ("raw", "_raw")):
            r = np.array(rows[key], dtype=float)
            w = r[:, 2] / max(r[:, 2].sum(), 1)
            res[f"token_top1_1tok{suffix}"] = round(float((r[:, 0] * w).sum()), 4)
            res[f"token_top1_2tok{suffix}"] = round(float((r[:, 1] * w).sum()), 4)
        if name in args.model_auc.split(","):
            t0 = time.perf_counter()
            res["untrained_model_val"] = {
                k: round(v, 4) if isinstance(v, float) else v for k, v in evaluate_dense(model, samples).items()
            }
            res["untrained_model_seconds"] = round(time.perf_counter() - t0, 1)
        out["backbones"][name] = res
        print(json.dumps({name: res}), flush=True)
    out["load_avg_1m_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
