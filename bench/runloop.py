"""Cost of the run loop itself: peak RSS and overhead per item of a no-op task, serially and on Dask.

Each case runs in a fresh Python process (its peak RSS is its own): ``N`` items through
:func:`geoloc.run.loop.run_job` — the fsynced log, the resume check, the in-order index, progress and the
periodic rewrite of the outputs included — with a task that returns a 3-field record and a ``finish`` that
streams the records back (a counter, as a pipeline summary would). Goal: the 100,000-item run's peak RSS
within 1.5× the 1,000-item run's (the loop holds no records).

    python bench/runloop.py [--items 1000,100000] [--executors serial,dask] [--workers 2] [--out DIR]

The log lives under ``--out`` (default: a temporary folder on the same disk as this repository's ``out/``):
the fsync per record makes the overhead per item depend on the disk.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _noop(aligner, item: int):
    from geoloc.run.loop import Output

    return Output({"key": str(item), "status": "ok", "value": item})


def _failed(item: int, error: str):
    from geoloc.run.loop import Output

    return Output({"key": str(item), "status": "error", "reason": error})


def _finish(records) -> dict:
    n = ok = 0
    for rec in records.records():
        n += 1
        ok += rec["status"] == "ok"
    return {"records": n, "ok": ok}


def run_case(n: int, executor: str, workers: int, out: Path) -> dict:
    """One case, in this process: the run loop over ``n`` no-op items."""
    from geoloc.localization.cascade import AlignerSpec
    from geoloc.run.loop import Job, RunOptions, run_job
    from geoloc.run.parallel import open_executor

    shutil.rmtree(out, ignore_errors=True)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    job = Job(items=range(n), key=str, task=_noop, failed=_failed, finish=_finish, aligner=AlignerSpec.of("orb"))
    with open_executor(workers if executor == "dask" else None) as ex:
        started = time.perf_counter()
        summary, _ = run_job(
            job,
            out_dir=out,
            logs=("items.jsonl",),
            key_field="key",
            settings={"bench": n},
            options=RunOptions(executor=ex),
        )
        wall = time.perf_counter() - started
    assert summary == {"records": n, "ok": n}, summary
    return {
        "items": n,
        "executor": executor,
        "workers": workers if executor == "dask" else 0,
        "run_s": round(wall, 3),
        "overhead_ms_per_item": round(1000 * wall / n, 4),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "rss_before_run_mb": round(rss0 / 1024, 1),
        "log_mb": round((out / "items.jsonl").stat().st_size / 2**20, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--items", default="1000,100000")
    ap.add_argument("--executors", default="serial,dask")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)  # "<items>:<executor>", run in a child
    args = ap.parse_args()
    out = args.out or Path(
        tempfile.mkdtemp(prefix="bench-runloop-", dir=Path("out").resolve() if Path("out").is_dir() else None)
    )
    if args.case:
        n, executor = args.case.split(":")
        print(json.dumps(run_case(int(n), executor, args.workers, out / f"{executor}-{n}")))
        return
    cases = []
    for executor in args.executors.split(","):
        for n in (int(x) for x in args.items.split(",")):
            proc = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    "--case",
                    f"{n}:{executor}",
                    "--workers",
                    str(args.workers),
                    "--out",
                    str(out),
                ],
                capture_output=True,
                text=True,
                check=True,
                env={**os.environ, "OMP_NUM_THREADS": "1"},
            )
            cases.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    ratios = {}
    for executor in args.executors.split(","):
        rss = {c["items"]: c["peak_rss_mb"] for c in cases if c["executor"] == executor}
        if len(rss) > 1:
            lo, hi = min(rss), max(rss)
            ratios[executor] = round(rss[hi] / rss[lo], 3)
    print(
        json.dumps(
            {
                "cases": cases,
                "peak_rss_ratio_largest_vs_smallest": ratios,
                "goal_ratio": 1.5,
                "goal_met": all(r <= 1.5 for r in ratios.values()),
                "load_avg_1min": os.getloadavg()[0],
                "out": str(out),
            },
            indent=2,
        )
    )
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
