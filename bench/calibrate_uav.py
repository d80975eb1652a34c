"""UAV dense acceptance calibrated on generated flights, not on the evaluated demo.

A dense aligner's correspondences agree with one homography even where the crop shows another place, so its
valid-alignment rule is its pair confidence. This script:

1. generates ``--flights`` calibration flights over the demo map with other seeds than the demo's (the same
   simulated camera: attitude noise, GPS noise, altitude);
2. localizes every frame twice with ``--aligner`` and every threshold off: at its GPS (labelled correct when
   the centre lands within ``--max-error-m`` of the truth) and with its GPS moved ``--shift-m`` away (the
   crop shows other ground: any placement there is wrong);
3. picks the operating point: the lowest pair confidence above every wrong pair's (and above every
   correct-labelled pair that lies farther than ``--max-error-m``), and reports how many correct pairs it keeps;
4. with ``--evaluate``, runs the UAV demo with that threshold and reports the valid frames and the largest
   centre error among them.

    python bench/calibrate_uav.py --aligner loretta --evaluate
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path


def _shift_gps(region_dir: Path, shift_m: float) -> None:
    """Move every frame's GPS ``shift_m`` metres east in the region's pose table."""
    from geoloc.uav.release import read_xlsx, write_xlsx

    pose = next(p for p in region_dir.glob("*.xlsx") if p.name not in ("location_with_dem.xlsx", "pxGT_dem.xlsx"))
    rows = read_xlsx(pose, ("id", "lon", "lat"))
    header = list(rows[0].keys())
    out = []
    for r in rows:
        r = dict(r)
        r["lon"] = float(r["lon"]) + shift_m / (111_320.0 * math.cos(math.radians(float(r["lat"]))))
        out.append([r[h] for h in header])
    write_xlsx(pose, header, out)


def _records(data: Path, aligner: str) -> list[dict]:
    from geoloc.protocol import resolve_protocol
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    settings = resolve_protocol(
        UavProtocol,
        "uavloc-m3",
        {
            "aligner": aligner,
            "acceptance.min_pair_confidence": 0.0,
            "acceptance.min_matches": 0,
            "acceptance.min_inlier_ratio": 0.0,
        },
    )
    with tempfile.TemporaryDirectory() as tmp:
        return run_uav(data, tmp, settings, device="cpu").records


def main() -> None:
    from geoloc.demo.uav import DemoConfig, demo_config, demo_source, ensure_demo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligner", default="loretta")
    ap.add_argument("--flights", type=int, default=2)
    ap.add_argument("--shift-m", type=float, default=400.0)
    ap.add_argument("--max-error-m", type=float, default=5.0)
    ap.add_argument("--evaluate", action="store_true", help="run the demo with the fitted threshold")
    args = ap.parse_args()

    base = demo_config(demo_source())
    correct, wrong = [], []
    for k in range(args.flights):
        cfg = DemoConfig(**{**base.to_dict(), "seed": 100 + k})
        data = ensure_demo(cfg)
        for r in _records(data, args.aligner):
            if r.get("pair_confidence") is None or r.get("centre_error_m") is None:
                continue
            (correct if r["centre_error_m"] <= args.max_error_m else wrong).append(r["pair_confidence"])
        with tempfile.TemporaryDirectory() as tmp:
            moved = Path(tmp) / data.name
            shutil.copytree(data, moved)
            _shift_gps(moved / cfg.region, args.shift_m)
            for r in _records(moved, args.aligner):
                if r.get("pair_confidence") is not None and r.get("reason_code") != "no_gps":
                    wrong.append(r["pair_confidence"])
    if not correct or not wrong:
        raise SystemExit(f"calibration needs correct and wrong pairs (got {len(correct)} and {len(wrong)})")
    threshold = math.nextafter(max(wrong), 1.0)
    report = {
        "aligner": args.aligner,
        "flights": args.flights,
        "correct_pairs": len(correct),
        "wrong_pairs": len(wrong),
        "wrong_max": round(max(wrong), 4),
        "correct_min": round(min(correct), 4),
        "correct_median": round(sorted(correct)[len(correct) // 2], 4),
        "min_pair_confidence": round(threshold + 5e-5, 4),
        "correct_kept": sum(c >= threshold for c in correct),
    }
    if args.evaluate:
        from geoloc.protocol import resolve_protocol
        from geoloc.uav.pipeline import run_uav
        from geoloc.uav.protocol import UavProtocol

        settings = resolve_protocol(
            UavProtocol,
            "uavloc-m3",
            {"aligner": args.aligner, "acceptance.min_pair_confidence": report["min_pair_confidence"]},
        )
        with tempfile.TemporaryDirectory() as tmp:
            recs = run_uav(ensure_demo(), tmp, settings, device="cpu").records
        valid = [r for r in recs if r.get("valid")]
        report["demo"] = {
            "frames": len(recs),
            "valid": len(valid),
            "valid_max_error_m": max((r.get("centre_error_m") or 0.0) for r in valid) if valid else None,
            "within_100m": sum((r.get("centre_error_m") or 1e9) <= 100 for r in recs),
        }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
