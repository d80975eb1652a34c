"""LoRetta training speed with and without the frozen-backbone feature cache, on a LEVIR-GM dataset.

    .venv/bin/python bench/loretta_train.py --data DIR [--preset loretta-s-cpu] [--stage 1] [--steps 20]
                                            [--pairs 64] [--split train] [--threads 1]

Both runs train the same preset from the same seed for ``--steps`` optimizer steps on the first ``--pairs`` train
pairs (batches loaded as in training, the next one prefetched is not: each step is timed with its batch); the
cached run first builds the cache of those pairs (timed apart, per pair). Prints one JSON summary with steps/s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time


def _time_steps(trainer, stage: int, steps: int) -> list[float]:
    trainer.stage = stage
    trainer.optimizer = trainer._make_optimizer()
    trainer.train_step({k: v for k, v in trainer.batch_for(stage, 0).items()})  # warm-up
    out = []
    for step in range(1, steps + 1):
        t = time.perf_counter()
        trainer.train_step(trainer.batch_for(stage, step))
        out.append(time.perf_counter() - t)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--preset", default="loretta-s-cpu")
    ap.add_argument("--stage", type=int, default=1, choices=(1, 2))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--split", default="train", help="split whose pairs are trained on")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import torch

    from geoloc.levirgm.dataset import torch_dataset
    from geoloc.training.config import train_preset
    from geoloc.training.trainer import Trainer

    cfg = train_preset(args.preset, threads=args.threads)
    full = torch_dataset(args.data, args.split)
    n = min(args.pairs, len(full))

    class Subset:
        records = full.records[:n]

        def __len__(self):
            return n

        def __getitem__(self, i):
            return full[i]

    train = Subset()
    val = torch_dataset(args.data, "val")
    result = {
        "data": os.path.abspath(args.data),
        "split": args.split,
        "preset": args.preset,
        "stage": args.stage,
        "pairs": n,
        "steps": args.steps,
        "batch": cfg.batch(args.stage),
        "threads": torch.get_num_threads(),
        "load_avg_1m_start": round(os.getloadavg()[0], 2),
    }
    with tempfile.TemporaryDirectory() as tmp:
        plain = Trainer(cfg, train, val, os.path.join(tmp, "plain"))
        s_plain = _time_steps(plain, args.stage, args.steps)
        t0 = time.perf_counter()
        cached = Trainer(cfg, train, val, os.path.join(tmp, "cached"), feature_cache=os.path.join(tmp, "cache"))
        build = time.perf_counter() - t0
        s_cached = _time_steps(cached, args.stage, args.steps)
    result.update(
        seconds_per_step_plain=round(statistics.median(s_plain), 3),
        seconds_per_step_cached=round(statistics.median(s_cached), 3),
        steps_per_s_plain=round(1 / statistics.median(s_plain), 3),
        steps_per_s_cached=round(1 / statistics.median(s_cached), 3),
        speedup=round(statistics.median(s_plain) / statistics.median(s_cached), 2),
        cache_build_s_per_pair=round(build / n, 3),
        load_avg_1m_end=round(os.getloadavg()[0], 2),
    )
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
