"""Throughput of the pipelines serially and on 1 vs 2 Dask workers (local cluster); prints one JSON summary.

Each case runs the same items in a fresh output folder; a Dask case times the run itself, its cluster start
apart (workers build their aligner inside the run: that is part of the cost). The machine's load average is
recorded before and after each case: on shared cores the speed-up says as much about the neighbours as about
the code, so each case also reports the CPU seconds its worker processes used and ``cores_obtained`` (CPU
seconds per wall second): a 2-worker run that obtains 1 core cannot be faster than a 1-worker run. Goal: ≥ 1.7×
items/s with 2 workers vs 1 for a CPU-bound aligner on 2 free cores.

    python bench/parallel.py [--pipelines uav,astronaut,probe] [--workers 0,1,2] [--frames 8] [--queries 6]
                             [--out out/bench-parallel]

``--workers 0`` is the serial executor (no Dask). UAV: the ``geoloc uav`` demo region; astronaut: the
``geoloc astronaut`` demo set (both generated once, cached); probe: 8 synthetic tasks of fixed size through the
same executor, compute-bound and memory-bound, to tell the executor's scaling from the machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import time
from pathlib import Path


def _cpu_seconds() -> float:
    """CPU time (user + system) of this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _cpu(ex) -> float:
    """CPU seconds of the processes doing the work: the workers (Dask) or this process (serial)."""
    return sum(ex.client.run(_cpu_seconds).values()) if ex.distributed else _cpu_seconds()


def _case(run, n_workers: int) -> dict:
    from geoloc.run.parallel import open_executor

    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    with open_executor(workers=n_workers or None) as ex:
        started = time.perf_counter() - t0
        cpu0, t1 = _cpu(ex), time.perf_counter()
        items = run(ex)
        wall = time.perf_counter() - t1
        cpu = _cpu(ex) - cpu0
    # cores_obtained: CPU the work got per second of wall time; on shared cores it caps any speed-up.
    return {
        "workers": n_workers,
        "executor": "serial" if not n_workers else "dask",
        "items": items,
        "run_s": round(wall, 2),
        "cluster_start_s": round(started, 2),
        "items_per_s": round(items / wall, 4),
        "cpu_s": round(cpu, 2),
        "cores_obtained": round(cpu / wall, 2),
        "items_per_cpu_s": round(items / cpu, 4),
        "load_avg_1min_before": round(load_before, 2),
        "load_avg_1min_after": round(os.getloadavg()[0], 2),
    }


def bench_uav(workers: list[int], frames: int, out: Path) -> dict:
    from geoloc.config.protocol import resolve_protocol
    from geoloc.demo.uav import ensure_demo
    from geoloc.run.loop import RunOptions
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    data = ensure_demo()
    settings = resolve_protocol(UavProtocol, "uavloc-m3")
    cases = []
    for n in workers:
        folder = out / f"uav-{n}"
        shutil.rmtree(folder, ignore_errors=True)
        cases.append(
            _case(
                lambda ex, folder=folder: len(
                    run_uav(data, folder, settings, options=RunOptions(limit=frames, device="cpu", executor=ex)).records
                ),
                n,
            )
        )
    return {"data": str(data), "aligner": settings.aligner, "cases": cases}


def bench_astronaut(workers: list[int], queries: int, out: Path) -> dict:
    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.demo.astronaut import ensure_demo
    from geoloc.run.loop import RunOptions

    data = ensure_demo(out / "astronaut-demo")
    protocol = load_protocol("earthmatch-aims")
    cases = []
    for n in workers:
        folder = out / f"astronaut-{n}"
        shutil.rmtree(folder, ignore_errors=True)
        cases.append(
            _case(
                lambda ex, folder=folder: len(
                    run_astronaut(
                        data, protocol, out_dir=folder, options=RunOptions(limit=queries, device="cpu", executor=ex)
                    ).records
                ),
                n,
            )
        )
    return {"data": str(data), "cases": cases}


def _probe_task(aligner, kind: str) -> str:
    """Synthetic work of a fixed size: ``cpu`` = a pure Python loop (compute only), ``memory`` = passes over a
    36 MB float32 array (memory-bandwidth bound, like image pyramids)."""
    if kind == "cpu":
        s = 0
        for i in range(15_000_000):
            s += i
    else:
        import numpy as np

        a = np.random.default_rng(0).random((3000, 3000), dtype=np.float32)
        for _ in range(30):
            a = np.sqrt(a * 1.0001 + 0.1)
    return kind


def bench_probe(workers: list[int], n: int = 8) -> dict:
    """The executor alone (streaming, per-worker aligner, transfers) on synthetic tasks: how it scales when the
    work is compute-bound vs memory-bound."""
    from geoloc.localization.cascade import AlignerSpec

    out = {}
    for kind in ("cpu", "memory"):
        cases = [
            _case(lambda ex, kind=kind: sum(1 for _ in ex.map(_probe_task, [kind] * n, AlignerSpec.of("orb"))), w)
            for w in workers
        ]
        by = {c["workers"]: c["items_per_s"] for c in cases}
        out[kind] = {
            "cases": cases,
            **({"speedup_2_vs_1_workers": round(by[2] / by[1], 3)} if 1 in by and 2 in by else {}),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipelines", default="uav,astronaut,probe")
    ap.add_argument("--workers", default="0,1,2")
    ap.add_argument("--frames", type=int, default=8, help="UAV frames (of the demo's 18)")
    ap.add_argument("--queries", type=int, default=6, help="astronaut queries (of the demo's 10)")
    ap.add_argument("--out", default="out/bench-parallel")
    a = ap.parse_args()
    workers = [int(w) for w in a.workers.split(",")]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"cpu_count": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    for name in a.pipelines.split(","):
        if name == "probe":
            result[name] = bench_probe(workers)
            continue
        res = {
            "uav": lambda: bench_uav(workers, a.frames, out),
            "astronaut": lambda: bench_astronaut(workers, a.queries, out),
        }[name]()
        by = {c["workers"]: c["items_per_s"] for c in res["cases"]}
        if 1 in by and 2 in by:
            res["speedup_2_vs_1_workers"] = round(by[2] / by[1], 3)
        if 0 in by and 2 in by:
            res["speedup_2_workers_vs_serial"] = round(by[2] / by[0], 3)
        result[name] = res
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
