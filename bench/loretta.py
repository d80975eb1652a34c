"""Speed and memory of the LoRetta model and aligner per 512×512 pair, beside the ``sift`` aligner.

    .venv/bin/python bench/loretta.py [--size 512] [--repeats 5] [--threads N] [--full] [--weights PATH]
                                      [--device cpu|cuda]

Each measurement runs in its own subprocess (so its peak RSS is its own): the ``sift`` aligner, the ``loretta``
aligner (loretta-s, the given checkpoint or random weights; ``sift`` is timed again in alternation with it in that
process, so both see the same load: ``over_sift_interleaved``), the bare loretta-s forward pass, and with ``--full``
the full model (DINOv3 ViT-L/16 backbone, random weights) to size it. Pairs are two overlapping 512² crops of the
Sentinel-2 B04 sample scene (the second shifted by 40 px and rotated by 5°). Prints one JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def _pair(size: int):
    import cv2
    import numpy as np

    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.sampledata import sentinel2_band

    img = prepare_image(GeoRaster.open(sentinel2_band("B04"))).image
    y0, x0 = 300, 300
    q = np.ascontiguousarray(img[y0 : y0 + size, x0 : x0 + size])
    big = img[y0 + 40 - size // 4 : y0 + 40 + size + size // 4, x0 + 40 - size // 4 : x0 + 40 + size + size // 4]
    c = big.shape[1] / 2 - 0.5, big.shape[0] / 2 - 0.5
    rot = cv2.warpAffine(big, cv2.getRotationMatrix2D(c, 5.0, 1.0), big.shape[::-1])
    r = np.ascontiguousarray(rot[size // 4 : size // 4 + size, size // 4 : size // 4 + size])
    return q, r


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _time(fn, repeats: int, sync=None) -> list[float]:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        if sync:
            sync()
        t = time.perf_counter()
        fn()
        if sync:
            sync()
        out.append((time.perf_counter() - t) * 1000)
    return out


def worker(args) -> dict:
    import cv2
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    q, r = _pair(args.size)
    base = _rss_mb()
    device = args.device
    sync = torch.cuda.synchronize if device.startswith("cuda") else None
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    info: dict = {
        "what": args.worker,
        "device": device,
        "threads": torch.get_num_threads(),
        "cv2_threads": cv2.getNumThreads(),
    }
    if args.worker == "sift":
        from geoloc.aligners.classical import SiftAligner

        al = SiftAligner()
        res = al.align(q, r)
        info["matches"] = len(res)
        ms = _time(lambda: al.align(q, r), args.repeats)
    elif args.worker == "loretta-aligner":
        from geoloc.aligners.classical import SiftAligner
        from geoloc.aligners.loretta import LorettaAligner

        # the same pair again and again: nothing kept, so that each call costs what a pair seen once costs
        al = LorettaAligner({"weights": args.weights, "input_size": args.size, "kept_queries": 0}, device=device)
        sift = SiftAligner()
        res = al.align(q, r)
        info["matches"] = len(res)
        info["checkpoint_mb"] = round(os.path.getsize(args.weights) / 1e6, 2)
        info["stages_ms"] = {k: round(v * 1000, 1) for k, v in res.timing.items() if k != "affine_status"}
        # sift timed in alternation in this same process: both see the same machine load
        ms, sift_ms = [], []
        for _ in range(args.repeats):
            ms += _time(lambda: al.align(q, r), 1, sync)
            sift_ms += _time(lambda: sift.align(q, r), 1)
        info["sift_interleaved_ms_median"] = round(statistics.median(sift_ms), 1)
        info["over_sift_interleaved"] = round(statistics.median(ms) / statistics.median(sift_ms), 2)
    else:
        from geoloc.models.loretta import LorettaModel, preset

        name = "loretta-s" if args.worker == "loretta-s-model" else "loretta-l"
        model = LorettaModel(preset(name), allow_random_backbone=True).to(device).eval()
        info["parameters_m"] = round(sum(p.numel() for p in model.parameters()) / 1e6, 2)
        x = torch.rand(1, 3, args.size, args.size, device=device)
        y = torch.rand(1, 3, args.size, args.size, device=device)

        def run():
            with torch.inference_mode():
                model(x, y)

        ms = _time(run, args.repeats, sync)
        with torch.inference_mode():
            t = time.perf_counter()
            model(x, y, localization_only=True)
            info["localization_only_ms"] = round((time.perf_counter() - t) * 1000, 1)
    info["ms_median"] = round(statistics.median(ms), 1)
    info["ms_min"] = round(min(ms), 1)
    info["peak_rss_mb"] = round(_rss_mb(), 1)
    info["peak_rss_over_inputs_mb"] = round(_rss_mb() - base, 1)
    if device.startswith("cuda"):
        info["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return info


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--weights", default=None, help="loretta checkpoint (default: random loretta-s weights)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch and OpenCV threads (0: their defaults)")
    ap.add_argument("--full", action="store_true", help="also the DINOv3 ViT-L/16 model with random weights")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(args)))
        return
    with tempfile.TemporaryDirectory() as tmp:
        weights = args.weights
        if weights is None:
            import torch

            from geoloc.models.loretta import LorettaModel, preset
            from geoloc.models.loretta.checkpoint import save_checkpoint

            torch.manual_seed(0)
            weights = os.path.join(tmp, "loretta-s-random.pt")
            save_checkpoint(LorettaModel(preset("loretta-s")), weights)
        jobs = ["sift", "loretta-aligner", "loretta-s-model"] + (["loretta-l-model"] if args.full else [])
        results = []
        for job in jobs:
            device = "cpu" if job == "sift" else args.device
            cmd = [
                sys.executable,
                __file__,
                "--worker",
                job,
                "--size",
                str(args.size),
                "--repeats",
                str(args.repeats if job != "loretta-l-model" else 1),
                "--weights",
                weights,
                "--device",
                device,
                "--threads",
                str(args.threads),
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode:
                results.append({"what": job, "error": proc.stderr.strip().splitlines()[-1:]})
            else:
                results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    by = {r["what"]: r for r in results}
    summary = {
        "size": args.size,
        "cpu_count": os.cpu_count(),
        "weights": args.weights or "random loretta-s",
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "results": results,
    }
    if "ms_median" in by.get("sift", {}) and "ms_median" in by.get("loretta-aligner", {}):
        summary["loretta_over_sift"] = round(by["loretta-aligner"]["ms_median"] / by["sift"]["ms_median"], 2)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
