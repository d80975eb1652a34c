"""Astronaut pipeline speed: our protocol vs the exact EarthMatch protocol on the demo set.

    .venv/bin/python bench/astronaut.py [--aligner sift] [--queries N] [--out out/bench-astronaut]

Prints a JSON summary: seconds per query, aligner-seconds per query (time inside the aligner:
feature extraction + matching), success over all queries, and the ratio of aligner-seconds
(goal: ours ≤ 0.5 × exact at equal or better success).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--aligner", default="sift")
    ap.add_argument("--queries", type=int, default=10)
    ap.add_argument("--out", default="out/bench-astronaut")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()

    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.demo.astronaut import ensure_demo
    from geoloc.localization.cascade import AlignerChain

    out = Path(args.out)
    data = ensure_demo(out / "demo-data", n_queries=args.queries)
    report = {
        "aligner": args.aligner,
        "queries": args.queries,
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "protocols": {},
    }
    for name in ("earthmatch-aims", "earthmatch-exact"):
        protocol = load_protocol(name)
        aligner = AlignerChain.from_spec(args.aligner, protocol.aligners, args.device, protocol.cascade)
        run_dir = out / name
        shutil.rmtree(run_dir, ignore_errors=True)
        t0 = time.perf_counter()
        res = run_astronaut(data, out_dir=run_dir, protocol=protocol, aligner=aligner)
        wall = time.perf_counter() - t0
        s = res.summary
        report["protocols"][name] = {
            "seconds_per_query": s["seconds_per_query"],
            "aligner_seconds_per_query": s["aligner_seconds_per_query"],
            "wall_seconds": wall,
            "success_all": s["subsets"][0]["all"],
            "success_localizable": s["subsets"][0]["localizable"],
            "iterations_per_matched_candidate": s["iterations_per_matched_candidate"],
            "candidate_status": s["candidate_status"],
        }
    ours, exact = report["protocols"]["earthmatch-aims"], report["protocols"]["earthmatch-exact"]
    report["aligner_seconds_ratio"] = ours["aligner_seconds_per_query"] / exact["aligner_seconds_per_query"]
    report["goal_met"] = bool(
        report["aligner_seconds_ratio"] <= 0.5 and ours["success_all"]["success"] >= exact["success_all"]["success"]
    )
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
