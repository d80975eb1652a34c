"""UAV dense acceptance calibrated on generated flights, not on the evaluated demo.

A dense aligner's correspondences agree with one homography even where the crop shows another place, so its
valid-alignment rule rests on two other pieces of evidence: its pair confidence, and the structure agreement of
the frame warped into the crop (:mod:`geoloc.localization.structure`). This script:

1. generates ``--flights`` calibration flights over the demo map with other seeds than the demo's (the same
   simulated camera: attitude noise, GPS noise, altitude);
2. localizes every frame with ``--aligner`` and every threshold off: at its GPS (correct when the centre lands
   within ``--max-error-m`` of the truth, wrong otherwise) and with its GPS moved ``--shift-m`` east, west,
   north and south (the crop shows other ground: any placement there is wrong; frames moved off the map are
   left out);
3. picks the operating point: ``min_structure`` in the middle of the gap between the wrong pairs' highest
   structure agreement and the correct pairs' lowest (rounded down to 0.05), ``min_pair_confidence`` the
   correct pairs' lowest pair confidence (rounded down to 0.01: a floor that keeps every correct calibration
   pair), and counts what that rule accepts among correct and wrong pairs;
4. with ``--evaluate``, runs the UAV demo with that rule and reports the valid frames and the largest centre
   error among them.

``--shipped`` instead checks the preset as shipped (its cascade, ``[match]`` and acceptance rule), with the yaw
prior on and off, on the same correct and wrong pairs: how many of each it accepts (valid frames);
``--placement-pose off`` the same with ``[match] placement_pose = false``.

    python bench/calibrate_uav.py --aligner loretta --evaluate
    python bench/calibrate_uav.py --shipped [--placement-pose off]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path

#: Unit directions (east, north) the GPS is moved in for the wrong pairs.
DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _shift_gps(region_dir: Path, east_m: float, north_m: float) -> None:
    """Move every frame's GPS by (``east_m``, ``north_m``) metres in the region's pose table (every column kept:
    a table missing one is unusable, and the frames would fall back to their unshifted EXIF GPS)."""
    from geoloc.uav.release import POSE_COLUMNS, read_region, read_xlsx, write_xlsx

    pose = region_dir / f"{region_dir.name}.xlsx"
    out = []
    for r in read_xlsx(pose, POSE_COLUMNS):
        lat = float(r["lat"])
        r = {
            **r,
            "lon": float(r["lon"]) + east_m / (111_320.0 * math.cos(math.radians(lat))),
            "lat": lat + north_m / 110_574.0,
        }
        out.append([r[h] for h in POSE_COLUMNS])
    write_xlsx(pose, list(POSE_COLUMNS), out)
    if any(f.gps_source != "table" for f in read_region(region_dir).frames):
        raise SystemExit(f"the shifted pose table of {region_dir} is not read back: the wrong pairs would be correct")


def _records(data: Path, aligner: str | None, acceptance: dict | None = None, **match_localize) -> list:
    """The preset's records on ``data`` with ``aligner`` (None: the preset's), the ``acceptance`` thresholds
    (None: every one off; {}: the preset's) and overrides such as ``{"localize.yaw_prior": False}``."""
    from geoloc.config.protocol import resolve_protocol
    from geoloc.run.loop import RunOptions
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    off = {"min_pair_confidence": 0.0, "min_structure": 0.0, "min_matches": 0, "min_inlier_ratio": 0.0}
    overrides = {f"acceptance.{k}": v for k, v in (off if acceptance is None else acceptance).items()}
    overrides |= {} if aligner is None else {"aligner": aligner}
    overrides |= match_localize
    settings = resolve_protocol(UavProtocol, "uavloc-m3", overrides)
    with tempfile.TemporaryDirectory() as tmp:
        return run_uav(data, tmp, settings, options=RunOptions(device="cpu")).records


def _flights(n: int, shift_m: float):
    """(kind, dataset folder) of each calibration flight: ``correct`` (the frames at their GPS), then ``wrong``
    for each direction its GPS is moved ``shift_m`` in (a temporary copy, valid until the next item)."""
    from geoloc.demo.uav import DemoConfig, demo_config, demo_source, ensure_demo

    base = demo_config(demo_source())
    for k in range(n):
        cfg = DemoConfig(**{**base.to_dict(), "seed": 100 + k})
        data = ensure_demo(cfg)
        yield "correct", data
        for east, north in DIRECTIONS:
            with tempfile.TemporaryDirectory() as tmp:
                moved = Path(tmp) / data.name
                shutil.copytree(data, moved)
                _shift_gps(moved / cfg.region, east * shift_m, north * shift_m)
                yield "wrong", moved


def shipped(flights: int, shift_m: float, max_error_m: float, placement_pose: bool = True) -> dict:
    """The shipped preset's valid frames among the correct pairs (placed within ``max_error_m``) and the wrong
    ones, with the yaw prior on and off (and ``placement_pose``)."""
    out = {}
    for yaw in (True, False):
        counts = {"correct_pairs": 0, "correct_valid": 0, "wrong_pairs": 0, "wrong_valid": 0}
        settings = {"localize.yaw_prior": yaw, "match.placement_pose": placement_pose}
        for kind, data in _flights(flights, shift_m):
            for r in _records(data, None, {}, **settings):
                if kind == "wrong" and r.get("status") == "skipped":  # moved off the map: no pair
                    continue
                counts[f"{kind}_pairs"] += 1
                right = kind == "correct" and (r.get("centre_error_m") or math.inf) <= max_error_m
                counts[f"{kind}_valid"] += bool(r.get("valid")) and (kind == "wrong" or right)
        out[f"yaw_prior={'on' if yaw else 'off'}"] = counts
    return out


def _evidence(r: dict) -> tuple[float, float] | None:
    if r.get("pair_confidence") is None or r.get("structure") is None:
        return None
    return float(r["pair_confidence"]), float(r["structure"])


def operating_point(correct: list[tuple[float, float]], wrong: list[tuple[float, float]]) -> dict:
    """The rule (see the module's step 3) from (pair confidence, structure) of correct and wrong pairs."""
    hi_wrong = max(s for _, s in wrong)
    lo_correct = min(s for _, s in correct)
    if lo_correct <= hi_wrong:
        raise SystemExit(
            f"structure agreement does not separate: correct down to {lo_correct:.3f}, wrong up to {hi_wrong:.3f}"
        )
    min_structure = math.floor((hi_wrong + lo_correct) / 2 / 0.05) * 0.05
    min_pc = math.floor(min(c for c, _ in correct) / 0.01) * 0.01

    def accepted(pairs):
        return sum(c >= min_pc and s >= min_structure for c, s in pairs)

    return {
        "min_pair_confidence": round(min_pc, 2),
        "min_structure": round(min_structure, 2),
        "correct_kept": accepted(correct),
        "wrong_accepted": accepted(wrong),
        "structure_wrong_max": round(hi_wrong, 4),
        "structure_correct_min": round(lo_correct, 4),
        "pair_confidence_wrong_max": round(max(c for c, _ in wrong), 4),
        "pair_confidence_correct_min": round(min(c for c, _ in correct), 4),
    }


def main() -> None:
    from geoloc.demo.uav import ensure_demo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligner", default="loretta")
    ap.add_argument("--flights", type=int, default=2)
    ap.add_argument("--shift-m", type=float, default=400.0)
    ap.add_argument("--max-error-m", type=float, default=5.0)
    ap.add_argument("--evaluate", action="store_true", help="run the demo with the fitted rule")
    ap.add_argument("--shipped", action="store_true", help="check the preset as shipped instead of fitting")
    ap.add_argument("--placement-pose", choices=("on", "off"), default="on", help="with --shipped")
    args = ap.parse_args()
    if args.shipped:
        posed = args.placement_pose == "on"
        print(json.dumps(shipped(args.flights, args.shift_m, args.max_error_m, posed), indent=1))
        return

    correct, wrong = [], []
    for kind, data in _flights(args.flights, args.shift_m):
        for r in _records(data, args.aligner):
            if (ev := _evidence(r)) is None:
                continue
            if kind == "wrong":
                wrong.append(ev)
            elif r.get("centre_error_m") is not None:
                (correct if r["centre_error_m"] <= args.max_error_m else wrong).append(ev)
    if not correct or not wrong:
        raise SystemExit(f"calibration needs correct and wrong pairs (got {len(correct)} and {len(wrong)})")
    report = {
        "aligner": args.aligner,
        "flights": args.flights,
        "correct_pairs": len(correct),
        "wrong_pairs": len(wrong),
        **operating_point(correct, wrong),
    }
    if args.evaluate:
        rule = {"min_pair_confidence": report["min_pair_confidence"], "min_structure": report["min_structure"]}
        recs = _records(ensure_demo(), args.aligner, rule)
        valid = [r for r in recs if r.get("valid")]
        report["demo"] = {
            "frames": len(recs),
            "valid": len(valid),
            "valid_max_error_m": max((r.get("centre_error_m") or 0.0) for r in valid) if valid else None,
            "within_5m": sum((r.get("centre_error_m") or 1e9) <= 5 for r in recs),
            "within_100m": sum((r.get("centre_error_m") or 1e9) <= 100 for r in recs),
        }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
