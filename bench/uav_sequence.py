"""The UAV sequence step measured on generated flights; prints one JSON summary on stdout.

Two flights of the UAV demo generator (``geoloc.demo.uav``), seeds other than the demo's: the demo's own
setting (18 frames), and a harder 40-frame loop where 8 frames (seeded choice) are degraded past aligning alone
(heavy blur, a cloud over most of the frame, strong noise). Each is run by ``geoloc uav`` with SIFT; per flight:
frames within 5 m of the annotated centre, single-frame (a frame without a centre counts as missed) and smoothed,
and how many smoothed 95 % radii hold the truth.

    python bench/uav_sequence.py [--aligner sift] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WITHIN_M = 5.0
FLIGHTS = {  # name: (frames, seed, degraded frames)
    "demo-18": (18, 21, 0),
    "hard-40": (40, 31, 8),
}


def degrade(path: Path, rng: np.random.Generator) -> None:
    """Blur, cloud and noise a frame past aligning (its EXIF kept)."""
    import cv2
    from PIL import Image

    with Image.open(path) as im:
        exif, img = im.info.get("exif", b""), np.asarray(im.convert("RGB")).astype(np.float32)
    h, w = img.shape[:2]
    img = cv2.GaussianBlur(img, (0, 0), 9.0)
    cloud = cv2.GaussianBlur(rng.random((h // 8, w // 8)).astype(np.float32), (0, 0), 2.0)
    cloud = cv2.resize((cloud - cloud.min()) / np.ptp(cloud), (w, h))
    alpha = np.clip((cloud - 0.25) * 3.0, 0, 0.95)[..., None]
    img = img * (1 - alpha) + 235.0 * alpha + rng.normal(0, 40, img.shape)
    Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(path, quality=70, exif=exif)


def flight(root: Path, name: str, frames: int, seed: int, degraded: int, mp) -> tuple[Path, list[int]]:
    from geoloc.demo.uav import demo_config, ensure_demo

    cfg = demo_config(mp.source, region=name.replace("-", "")).replace(n_frames=frames, seed=seed)
    data = ensure_demo(cfg, root=root / "cache", mp=mp)
    copy = root / name
    shutil.copytree(data, copy)
    rng = np.random.default_rng(seed)
    bad = sorted(rng.choice(frames, degraded, replace=False).tolist()) if degraded else []
    for i in bad:
        degrade(copy / cfg.region / "drone" / f"DSC{cfg.first_id + i:05d}.jpg", rng)
    return copy, [cfg.first_id + i for i in bad]


def measure(records: list[dict], degraded: list[int]) -> dict:
    from geoloc.localization.record import distance_m

    raw = [distance_m(r.get("centre"), r["truth"]) for r in records]
    smooth = [distance_m((r.get("smoothed") or {}).get("centre"), r["truth"]) for r in records]
    radius = [(r.get("smoothed") or {}).get("radius_95_m") for r in records]
    bad = [i for i, r in enumerate(records) if r["id"] in degraded]
    return {
        "frames": len(records),
        "degraded": degraded,
        "statuses": {s: sum(r["status"] == s for r in records) for s in sorted({r["status"] for r in records})},
        "with_smoothed": sum(e is not None for e in smooth),
        "placed_by_sequence": sum((r.get("smoothed") or {}).get("placed_by") == "sequence" for r in records),
        "raw_within_5m": sum(e is not None and e <= WITHIN_M for e in raw),
        "smoothed_within_5m": sum(e is not None and e <= WITHIN_M for e in smooth),
        "radius_covers_truth": sum(e is not None and e <= r for e, r in zip(smooth, radius)),
        "median_smoothed_error_m": float(np.median([e for e in smooth if e is not None])),
        "degraded_smoothed_error_m": [round(smooth[i], 2) if smooth[i] is not None else None for i in bad],
        "degraded_radius_95_m": [round(radius[i], 2) if radius[i] is not None else None for i in bad],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligner", default="sift")
    ap.add_argument("--keep", type=Path, help="keep the flights and runs in this folder")
    args = ap.parse_args()

    from geoloc.config.protocol import resolve_protocol
    from geoloc.demo.uav import demo_source, load_map
    from geoloc.run.log import iter_records
    from geoloc.run.loop import RunOptions
    from geoloc.uav.pipeline import LOG_NAME, run_uav
    from geoloc.uav.protocol import UavProtocol
    from geoloc.uav.sequence import smoothed_fields

    root = args.keep or Path(tempfile.mkdtemp(prefix="geoloc-seq-"))
    mp = load_map(demo_source())
    protocol = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": args.aligner})
    result = {"map": mp.source, "aligner": args.aligner, "settings": protocol.sequence.to_dict(), "flights": {}}
    for name, (frames, seed, degraded) in FLIGHTS.items():
        data, bad = flight(root, name, frames, seed, degraded, mp)
        out = root / f"{name}-run"
        t0 = time.perf_counter()
        run_uav(data, out, protocol, options=RunOptions(device="cpu"))
        run_s = time.perf_counter() - t0
        records = list(iter_records(out / LOG_NAME))
        t0 = time.perf_counter()
        smoothed_fields(records, protocol.sequence)
        row = measure(records, bad)
        row.update(run_s=round(run_s, 1), sequence_s=round(time.perf_counter() - t0, 3), seed=seed)
        result["flights"][name] = row
        print(f"{name}: {row['smoothed_within_5m']}/{frames} within 5 m", file=sys.stderr)
    if args.keep is None:
        shutil.rmtree(root, ignore_errors=True)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
