"""The defaults table: success, wrong acceptances and seconds per item for aligners and cascades on

- ``aims-real`` / ``aims-real-hard``: the shared real astronaut photos (``../shared/data/aims-real*``; protocol
  earthmatch-aims; 7 correct candidates, 2 wrong),
- ``astronaut-demo``: generated astronaut queries (correct, adjacent and distractor candidates),
- ``uav-demo``: the generated UAV demo region (protocol uavloc-m3; wrong = a valid frame > 100 m off),
- ``pairs``: LEVIR-GM-style pairs of real Sentinel-2 crops with known warps (geoloc.synthetic cases, rotation
  search on), plus each query against a Landsat-8 crop of another place (any acceptance there is wrong);
  accepted with ``--pair-min-inliers`` inliers (30, the astronaut preset's fixed rule).

Each row: ``set``, ``aligner`` (a cascade is ``a+b``), ``photometric``, ``items``, ``success`` (astronaut:
EarthMatch's 3× criterion, over all queries, beside ``localizable``; UAV: valid frames within 100 m; pairs:
corner error < 3 px; UAV also ``valid_beyond_5m`` and ``localized_within_100m``, valid or weak), ``wrong``
acceptances, ``s_per_item``, and for cascades ``decided_by`` and ``first_share_cost``: the cascade's seconds
on the items its first aligner decided over that aligner's own seconds on them (goal ≤ 1.2). Rows are appended
to ``--out`` (JSON lines) as they finish; the table is printed as one JSON document at the end.

    python bench/cascades.py --sets aims-real,pairs --aligners sift,xfeat,sift+xfeat --out runs/cascades.jsonl
    python bench/cascades.py --sets aims-real --aligners sift,xfeat --photometric none,clahe,standardize,gradient
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

import numpy as np

SETS = ("aims-real", "aims-real-hard", "astronaut-demo", "uav-demo", "pairs")


def _astronaut(root: Path, spec: str, photometric: str, rotation_search: str | None) -> dict:
    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.astronaut.protocol import Protocol
    from geoloc.config.protocol import resolve_protocol
    from geoloc.run.loop import RunOptions

    p = resolve_protocol(
        Protocol,
        "earthmatch-aims",
        {"aligner": spec, "match.photometric": photometric, "match.rotation_search": rotation_search},
    )
    with tempfile.TemporaryDirectory() as tmp:
        res = run_astronaut(root, p, out_dir=tmp, options=RunOptions(device="cpu"))
        recs = res.records
    return {
        "items": len(recs),
        "localizable": sum(bool(r.get("localizable")) for r in recs),
        "success": sum(bool(r.get("success")) for r in recs),
        "wrong": sum(r["status"] == "localized" and not r.get("success") for r in recs),
        "s_per_item": float(np.mean([r["seconds"] for r in recs])),
        "per_item": {r["query_id"]: (r["seconds"], r["aligner"], r["status"]) for r in recs},
    }


def _uav(spec: str, photometric: str, frames: int) -> dict:
    from geoloc.config.protocol import resolve_protocol
    from geoloc.demo.uav import ensure_demo
    from geoloc.run.loop import RunOptions
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    settings = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": spec, "match.photometric": photometric})
    with tempfile.TemporaryDirectory() as tmp:
        res = run_uav(ensure_demo(), tmp, settings, options=RunOptions(limit=frames, device="cpu"))
        recs = res.records
    valid = [r for r in recs if r.get("status") == "localized"]
    return {
        "items": len(recs),
        "frames": len(recs),
        "success": sum((r.get("centre_error_m") or 1e9) <= 100 for r in valid),
        "wrong": sum((r.get("centre_error_m") or 0.0) > 100 for r in valid),
        "valid_beyond_5m": sum((r.get("centre_error_m") or 0.0) > 5 for r in valid),
        "localized_within_100m": sum((r.get("centre_error_m") or 1e9) <= 100 for r in recs),
        "s_per_item": float(np.mean([r.get("seconds", 0.0) for r in recs])),
        "per_item": {
            r["key"]: (r.get("seconds", 0.0), r.get("decided_by") or r.get("aligner"), r["status"]) for r in recs
        },
    }


def _pairs(spec: str, photometric: str, size: int, min_inliers: int) -> dict:
    from geoloc.config.match import MatchSettings
    from geoloc.imaging import PreparedImage
    from geoloc.localization import AcceptancePolicy, FixedRule, localize
    from geoloc.localization.cascade import AlignerChain
    from geoloc.localization.record import Status
    from geoloc.synthetic import HARD_CASES, MODERATE_CASES, corner_error, load_real_crop, make_pair

    aligner = AlignerChain.from_spec(spec)
    settings = MatchSettings(rotation_search="auto", photometric=photometric)
    policy = AcceptancePolicy(FixedRule(min_inliers=min_inliers))
    cases = MODERATE_CASES + HARD_CASES
    per, ok, wrong = {}, 0, 0
    for case in cases:
        pair = make_pair(case, size)
        query = PreparedImage(pair.query, pair.query_mask)
        t0 = time.perf_counter()
        loc = localize(aligner, query, pair.reference, settings=settings, policy=policy)
        dt = time.perf_counter() - t0
        localized = loc.status == Status.LOCALIZED
        err = corner_error(loc.H, pair.H, pair.query_size).max() if localized else np.inf
        ok += int(err < 3.0)
        wrong += int(localized and err > 10.0)
        per[case.name] = (dt, loc.aligner, loc.status)
        # The same query against real imagery of another place and sensor: nothing to find.
        other = load_real_crop("l8-b4" if case.reference.startswith("s2") else "s2-b04", size)
        t0 = time.perf_counter()
        neg = localize(aligner, query, other, settings=settings, policy=policy)
        per[case.name + "/unrelated"] = (time.perf_counter() - t0, neg.aligner, neg.status)
        wrong += int(neg.status == Status.LOCALIZED)
    return {
        "items": 2 * len(cases),
        "matching_pairs": len(cases),
        "success": ok,
        "wrong": wrong,
        "s_per_item": float(np.mean([v[0] for v in per.values()])),
        "per_item": per,
    }


def _first_share_cost(row: dict, rows: list[dict]) -> float | None:
    first = re.split(r"[+>]", row["aligner"])[0]
    base = next(
        (
            r
            for r in rows
            if r["set"] == row["set"] and r["aligner"] == first and r["photometric"] == row["photometric"]
        ),
        None,
    )
    if base is None:
        return None
    keys = [k for k, v in row["per_item"].items() if v[1] == first and k in base["per_item"]]
    if not keys:
        return None
    return sum(row["per_item"][k][0] for k in keys) / max(1e-9, sum(base["per_item"][k][0] for k in keys))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--aligners", default="sift,sift-nn,orb,xfeat,aliked-lg,loretta,sift+xfeat,sift+loretta")
    ap.add_argument("--photometric", default="none")
    ap.add_argument("--rotation-search", default=None, help="astronaut sets: override the preset's rotation_search")
    ap.add_argument(
        "--aims", default=None, help="an aims-real folder: its parent holds aims-real* (default: the shared data's)"
    )
    ap.add_argument("--demo-queries", type=int, default=6)
    ap.add_argument("--uav-frames", type=int, default=12)
    ap.add_argument("--pair-size", type=int, default=384)
    ap.add_argument(
        "--pair-min-inliers",
        type=int,
        default=30,
        help="pairs: the fixed acceptance threshold (the astronaut preset's; geoloc align uses 10)",
    )
    ap.add_argument("--out", default=None, help="append each row to this JSON-lines file")
    args = ap.parse_args()

    from geoloc.sampledata import shared_data_dir

    rows: list[dict] = []
    sets = args.sets.split(",")
    demo_dir = None
    if "astronaut-demo" in sets:
        from geoloc.demo.astronaut import ensure_demo

        demo_dir = ensure_demo(
            Path(tempfile.gettempdir()) / "geoloc-bench-astronaut-demo",
            n_queries=args.demo_queries,
            query_size=384,
            surround_size=576,
            n_candidates=3,
        )
    shared = Path(args.aims).parent if args.aims else (shared_data_dir() or Path("/nonexistent"))
    for s in sets:
        for spec in args.aligners.split(","):
            for photometric in args.photometric.split(","):
                row = {"set": s, "aligner": spec, "photometric": photometric}
                try:
                    if s in ("aims-real", "aims-real-hard"):
                        row.update(_astronaut(shared / s, spec, photometric, args.rotation_search))
                    elif s == "astronaut-demo":
                        row.update(_astronaut(demo_dir, spec, photometric, args.rotation_search))
                    elif s == "uav-demo":
                        row.update(_uav(spec, photometric, args.uav_frames))
                    elif s == "pairs":
                        row.update(_pairs(spec, photometric, args.pair_size, args.pair_min_inliers))
                    else:
                        raise SystemExit(f"unknown set {s!r}: choose from {', '.join(SETS)}")
                except Exception as exc:  # an unavailable aligner is a row with its reason
                    row["error"] = f"{type(exc).__name__}: {exc}"
                if ("+" in spec or ">" in spec) and "per_item" in row:
                    row["decided_by"] = {}
                    for v in row["per_item"].values():
                        row["decided_by"][v[1] or "-"] = row["decided_by"].get(v[1] or "-", 0) + 1
                    row["first_share_cost"] = _first_share_cost(row, rows)
                rows.append(row)
                if args.out:
                    with open(args.out, "a", encoding="utf-8") as fh:
                        fh.write(json.dumps(row) + "\n")
    table = [{k: v for k, v in r.items() if k != "per_item"} for r in rows]
    print(json.dumps({"rows": table}, indent=1))


if __name__ == "__main__":
    main()
