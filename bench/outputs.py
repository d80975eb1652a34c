"""Peak RSS and time of each pipeline's ``finish`` (summary, GeoJSON, GeoPackage) over N synthetic records.

Each case runs in fresh Python processes: the first writes N generated records (astronaut: a query record
with a 48-vertex footprint, its uncertainty ellipse and ground-truth centre, plus 10 candidate rows; UAV: a
frame record with footprint, centre, ellipse, annotated centre and GPS, 4 flights in 2 regions) through
:func:`geoloc.run.loop.run_job`; the second resumes that run, so the loop reads the logs back and calls the
pipeline's real ``finish`` once: its peak RSS is what is reported. Goal: the 100,000-record finish's peak
RSS within 1.5× the 1,000-record one's (the outputs are streamed from the logs, no record is held).

    python bench/outputs.py [--items 1000,100000] [--pipelines astronaut,uav] [--out DIR]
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

LOGS = {"astronaut": ("queries.jsonl", "candidates.jsonl"), "uav": ("frames.jsonl",)}
KEYS = {"astronaut": "query_id", "uav": "key"}


def _ring(lon: float, lat: float, half: float, vertices: int) -> list[list[float]]:
    """A closed square ring with ``vertices`` points per side (pipeline footprints are densified quads)."""
    import numpy as np

    t = np.linspace(-half, half, vertices, endpoint=False)
    sides = [(lon + x, lat - half) for x in t] + [(lon + half, lat + y) for y in t]
    sides += [(lon - x, lat + half) for x in t] + [(lon - half, lat - y) for y in t]
    return [[float(x), float(y)] for x, y in sides + sides[:1]]


def _query_key(i: int) -> str:
    return f"q{i:07d}"


def _frame_key(i: int) -> str:
    return f"{('R1', 'R2')[i % 2]}/{('f1', 'f2')[(i // 2) % 2]}/DSC{i:07d}"


def _query(aligner, i: int):
    from geoloc.localization.record import Status
    from geoloc.run.loop import Output

    lon, lat = -170.0 + (i * 0.37) % 340, -60.0 + (i * 0.11) % 120
    localized = i % 5 != 0
    r = {
        "query_id": _query_key(i),
        "mrf": f"ISS0{i:07d}",
        "image": f"@{lat}@{lon}@{i}.jpg",
        "aligner": "sift",
        "status": Status.LOCALIZED if localized else Status.NOT_LOCALIZED,
        "reason_code": None if localized else "no_candidate_accepted",
        "reason": "",
        "rank": i % 10,
        "inliers": 20 + i % 400,
        "inlier_ratio": 0.9,
        "iterations": 2,
        "success": localized and i % 7 != 0,
        "localizable": i % 11 != 0,
        "tags": ["all", ("focal<=200", "focal200-400", "focal400-800", "focal>800")[i % 4], "tilt<40", "cloud<40"],
        "focal_mm": 150.0,
        "tilt_deg": 10.0,
        "cloud_pct": 10.0,
        "truth": [lon + 1e-3, lat + 1e-3],
        "seconds": 5.0 + (i % 13) / 10,
        "aligner_s": 4.0 + (i % 17) / 10,
    }
    if localized:
        r.update(
            centre=[lon, lat],
            area_m2=37.7e6,
            footprint={"type": "Polygon", "coordinates": [_ring(lon, lat, 0.03, 12)]},
            iou=0.9 + (i % 10) / 100,
            centre_error_m=(i % 100) * 20.0,
            uncertainty_m=40.0 + i % 30,
            uncertainty_corners_m=[50.0, 51.0, 52.0, 53.0],
            uncertainty_ellipse={"semi_major_m": 40.0 + i % 30, "semi_minor_m": 20.0, "azimuth_deg": float(i % 180)},
        )
    cands = [
        {
            "query_id": r["query_id"],
            "rank": k,
            "status": Status.LOCALIZED if k == r["rank"] and localized else Status.NOT_LOCALIZED,
            "reason_code": None if k == r["rank"] and localized else "no_homography",
            "reason": "" if k == r["rank"] and localized else "iteration 0: too few inliers (4 < 5)",
            "inliers": 4,
            "matches": 18,
            "iterations": 1 + k % 4,
            "aligner": "sift",
            "seconds": 0.6,
        }
        for k in range(10)
    ]
    return Output(r, (cands,))


def _frame(aligner, i: int):
    from geoloc.run.loop import Output

    region, flight = ("R1", "R2")[i % 2], ("f1", "f2")[(i // 2) % 2]
    lon, lat = 22.0 + (i % 5000) * 1e-4, 60.0 + (i // 5000) * 1e-3
    status, code = (
        ("localized", None),
        ("localized", None),
        ("weak", "below_threshold"),
        ("not_localized", "no_homography"),
    )[i % 4]
    r = {
        "key": _frame_key(i),
        "region": region,
        "id": i,
        "flight": flight,
        "image": f"/data/{region}/drone/DSC{i:07d}.jpg",
        "aligner": "sift",
        "gps_source": "table",
        "gps": [lon + 1e-4, lat + 1e-4],
        "alt": 144.5,
        "roll": 1.9,
        "pitch": -0.4,
        "yaw": 0.6,
        "valid": status == "localized",
        "matches": 500 + i % 700,
        "tile": f"{region}.jpg",
        "truth": [lon, lat],
        "gps_error_m": 7.4 + i % 9,
        "inliers": 450 + i % 300,
        "inlier_ratio": 0.9 + (i % 10) / 100,
        "decided_by": "sift",
        "status": status,
        "reason_code": code,
        "reason": "",
        "seconds": 5.0 + (i % 13) / 10,
    }
    if status != "not_localized":
        r.update(
            centre=[lon, lat],
            centre_error_m=float(i % 250),
            uncertainty_m=12.0,
            uncertainty_corners_m=[13.0] * 4,
            uncertainty_ellipse={"semi_major_m": 15.0, "semi_minor_m": 9.0, "azimuth_deg": float(i % 180)},
            footprint={"type": "Polygon", "coordinates": [_ring(lon, lat, 1e-3, 1)]},
        )
    return Output(r)


def _failed(item, error: str):
    raise RuntimeError(error)


def _noop_finish(records) -> dict:
    return {}


def _finish(pipeline: str, out: Path):
    from geoloc.run.atomicio import atomic_write_text, jsonable

    if pipeline == "astronaut":
        from geoloc.astronaut.outputs import write_outputs

        return lambda records: write_outputs(out, records, {"bench": True})
    from geoloc.uav.metrics import summarize
    from geoloc.uav.outputs import write_outputs

    def finish(records) -> dict:  # as geoloc.uav.pipeline's
        summary = summarize(records.records())
        write_outputs(out / "uav.geojson", out / "uav.gpkg", records, {"bench": True})
        atomic_write_text(out / "summary.json", json.dumps(jsonable({"regions": summary}), indent=2))
        return summary

    return finish


def run_case(pipeline: str, n: int, out: Path, phase: str) -> dict:
    """``make``: write ``n`` records through the run loop; ``finish``: resume it, so only the outputs are built."""
    from geoloc.run.loop import Job, RunOptions, run_job

    task = _query if pipeline == "astronaut" else _frame
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    finish = _noop_finish if phase == "make" else _finish(pipeline, out)
    job = Job(
        items=range(n),
        key=_query_key if pipeline == "astronaut" else _frame_key,
        task=task,
        failed=_failed,
        finish=finish,
    )
    started = time.perf_counter()
    summary, records = run_job(
        job,
        out_dir=out,
        logs=LOGS[pipeline],
        key_field=KEYS[pipeline],
        settings={"bench": n, "pipeline": pipeline},
        options=RunOptions(resume=phase == "finish"),
    )
    wall = time.perf_counter() - started
    assert len(records) == n
    sizes = {p.name: round(p.stat().st_size / 2**20, 2) for p in sorted(out.iterdir()) if p.is_file()}
    return {
        "pipeline": pipeline,
        "items": n,
        "phase": phase,
        "seconds": round(wall, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "rss_before_mb": round(rss0 / 1024, 1),
        "files_mb": sizes,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--items", default="1000,100000")
    ap.add_argument("--pipelines", default="astronaut,uav")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--case", default=None, help=argparse.SUPPRESS)  # "<pipeline>:<items>:<phase>", in a child
    args = ap.parse_args()
    out = args.out or Path(
        tempfile.mkdtemp(prefix="bench-outputs-", dir=Path("out").resolve() if Path("out").is_dir() else None)
    )
    if args.case:
        pipeline, n, phase = args.case.split(":")
        print(json.dumps(run_case(pipeline, int(n), out / f"{pipeline}-{n}", phase)))
        return
    cases = []
    for pipeline in args.pipelines.split(","):
        for n in (int(x) for x in args.items.split(",")):
            for phase in ("make", "finish"):
                proc = subprocess.run(
                    [sys.executable, __file__, "--case", f"{pipeline}:{n}:{phase}", "--out", str(out)],
                    capture_output=True,
                    text=True,
                    check=True,
                    env={**os.environ, "OMP_NUM_THREADS": "1"},
                )
                result = json.loads(proc.stdout.strip().splitlines()[-1])
                if phase == "finish":
                    cases.append(result)
            shutil.rmtree(out / f"{pipeline}-{n}", ignore_errors=True)
    ratios = {}
    for pipeline in args.pipelines.split(","):
        rss = {c["items"]: c["peak_rss_mb"] for c in cases if c["pipeline"] == pipeline}
        if len(rss) > 1:
            ratios[pipeline] = round(rss[max(rss)] / rss[min(rss)], 3)
    print(
        json.dumps(
            {
                "finish": cases,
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
