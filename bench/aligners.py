"""Benchmark every available aligner on 512×512 real pairs; prints one JSON summary to stdout.

    .venv/bin/python bench/aligners.py [--aligners sift,orb] [--repeats 3] [--pairs 3] [--device auto]

Per aligner (each measured in its own subprocess so memory numbers do not mix):

- ``ms_per_pair``: median wall time of ``align(query, reference)`` (both extractions + matching)
  over ``--pairs`` real pairs (Sentinel-2 windows of decreasing texture, each warped by a
  moderate case) × ``--repeats`` runs, after one warm-up; ``cpu_ms_per_pair``: the median CPU time
  of the same calls (all threads of the process: less sensitive to other load on the machine than
  wall time, and it counts OpenCV's worker threads, which ignore ``OMP_NUM_THREADS``);
- ``peak_python_mb``: tracemalloc peak over one extra run of every pair (allocations made through
  Python's allocators, NumPy arrays included; not OpenCV's or torch's native buffers);
- ``maxrss_delta_mb``: growth of the process's peak resident set (``resource.ru_maxrss``) from
  after loading the pairs to the end: native memory included, but only what exceeds the
  earlier peak;
- ``moderate``: homography inliers (MAGSAC++, 3 px) and max corner error (px) on every
  ``MODERATE_CASES`` pair, and how many meet the 2-px bar.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc

TIMING_CASES = ("rot30", "scale0.5", "perspective")  # one per pair rank


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _worker(name: str, repeats: int, n_pairs: int, device: str, size: int) -> dict:
    from geoloc.aligners.registry import resolve_device
    from geoloc.geometry import estimate_homography
    from geoloc.localization.cascade import AlignerChain
    from geoloc.synthetic import MODERATE_CASES, corner_error, make_pair

    cases = {c.name: c for c in MODERATE_CASES}
    timing_pairs = [make_pair(cases[TIMING_CASES[i % len(TIMING_CASES)]], size=size, rank=i) for i in range(n_pairs)]
    moderate_pairs = [make_pair(c, size=size) for c in MODERATE_CASES]
    # the same pairs in every repeat: loretta keeps no query's descriptors, so each call costs a first sight's time
    aligner = AlignerChain.from_spec(name, {"loretta": {"kept_queries": 0}}, device=resolve_device(device)).aligner
    rss0 = _maxrss_mb()
    load = round(os.getloadavg()[0], 2)  # each aligner runs at its own time: the load it met

    def run(p):
        return aligner.align(p.query, p.reference, query_mask=p.query_mask)

    run(timing_pairs[0])  # warm-up: lazy imports, weights, kernels
    totals, cpu, extract, match, matches = [], [], [], [], []
    for _ in range(repeats):
        for p in timing_pairs:
            t0, c0 = time.perf_counter(), time.process_time()
            c = run(p)
            totals.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            extract.append(c.timing.get("extract", float("nan")))
            match.append(c.timing.get("match", float("nan")))
            matches.append(len(c))

    tracemalloc.start()
    for p in timing_pairs:
        run(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()

    moderate = {}
    for p in moderate_pairs:
        c = run(p)
        m = estimate_homography(c.kpts_query, c.kpts_ref, method="magsac", threshold=3.0)
        err = float(corner_error(m.matrix, p.H, p.query_size).max())
        moderate[p.case.name] = {
            "matches": len(c),
            "inliers": m.n_inliers,
            "corner_error_px": round(err, 3) if err != float("inf") else None,
        }
    passed = sum(1 for v in moderate.values() if v["corner_error_px"] is not None and v["corner_error_px"] < 2.0)
    ms = lambda xs: round(1000 * statistics.median(xs), 1)  # noqa: E731
    return {
        "available": True,
        "kind": aligner.kind,
        "device": aligner.device,
        "ms_per_pair": ms(totals),
        "ms_per_pair_min": round(1000 * min(totals), 1),
        "cpu_ms_per_pair": ms(cpu),
        "extract_ms": ms(extract),
        "match_ms": ms(match),
        "matches_median": int(statistics.median(matches)),
        "runs": len(totals),
        "load_average_1min_at_start": load,
        "peak_python_mb": round(peak / 2**20, 1),
        "maxrss_delta_mb": round(_maxrss_mb() - rss0, 1),
        "moderate_passed": f"{passed}/{len(moderate)}",
        "moderate_median_corner_error_px": statistics.median(
            v["corner_error_px"] if v["corner_error_px"] is not None else float("inf") for v in moderate.values()
        ),
        "moderate": moderate,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligners", default="", help="comma-separated names (default: every registered aligner)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=3, help="real pairs timed per repeat")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker:
        print(json.dumps(_worker(args.worker, args.repeats, args.pairs, args.device, args.size)))
        return 0

    from geoloc.aligners import available, list_aligners

    names = [n.strip() for n in args.aligners.split(",") if n.strip()] or list_aligners()
    results = {}
    for name in names:
        status = available(name)
        if not status:
            results[name] = {"available": False, "reason": status.reason}
            continue
        cmd = [
            sys.executable,
            os.path.abspath(__file__),
            "--worker",
            name,
            "--repeats",
            str(args.repeats),
            "--pairs",
            str(args.pairs),
            "--device",
            args.device,
            "--size",
            str(args.size),
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            results[name] = {"available": True, "error": tail[:300]}
        else:
            results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"{name}: done", file=sys.stderr)

    import cv2
    import numpy

    summary = {
        "benchmark": "aligners",
        "size": args.size,
        "repeats": args.repeats,
        "pairs": args.pairs,
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()],
            "opencv": cv2.__version__,
            "numpy": numpy.__version__,
        },
        "memory_note": "peak_python_mb = tracemalloc peak (Python/NumPy allocations only); maxrss_delta_mb = "
        "growth of ru_maxrss after the pairs were loaded (native memory too)",
        "aligners": results,
    }
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
