"""The report at scale: a generated UAV run of 10,000 frames (records, GeoJSON, exported COGs) → report.html,
its size, the time to write it and the time it takes to open in headless Chromium. Goals: < 30 MB, < 3 s.

    python bench/report.py [--frames 10000] [--repeats 5] [--keep DIR]

Prints one JSON document; the open time is the median of ``--repeats`` opens, each in a fresh browser. Frames lie on a
lawn-mower flight over a 10 km square, each with a rotated 100 m
footprint, its centre, a 95 % ellipse and an annotated centre; statuses and aligners vary. Every frame is
exported; the exports cycle through 20 generated COGs (the report samples its quicklooks from them).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin

from geoloc.georef.crs import from_wgs84
from geoloc.report.browser import Browser, find_chromium
from geoloc.report.page import write_report
from geoloc.uav.outputs import write_run_geojson

LON0, LAT0, SIDE_DEG, N_COGS = 22.3, 60.4, 0.09, 20


def _cog(path: Path, lon: float, lat: float, rng) -> None:
    (x,), (y,) = from_wgs84("EPSG:3857", [lon], [lat])
    rgb = rng.integers(0, 255, (3, 64, 64), dtype=np.uint8).repeat(4, axis=1).repeat(4, axis=2)
    alpha = np.full((1, 256, 256), 255, np.uint8)
    with rasterio.open(
        path,
        "w",
        driver="COG",
        width=256,
        height=256,
        count=4,
        dtype="uint8",
        crs="EPSG:3857",
        transform=from_origin(x - 100, y + 100, 200 / 256, 200 / 256),
    ) as ds:
        ds.write(np.concatenate([rgb, alpha]))


def make_run(out: Path, n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    (out / "exports").mkdir(parents=True)
    side = math.ceil(math.sqrt(n))
    statuses, aligners = ["localized", "weak", "not_localized"], ["sift", "loretta", "orb"]
    records = []
    for i in range(n):
        row, col = divmod(i, side)
        col = col if row % 2 == 0 else side - 1 - col
        lon, lat = LON0 + SIDE_DEG * col / side, LAT0 + SIDE_DEG / 2 * row / side
        status = statuses[int(rng.integers(0, 3))]
        r = {
            "key": f"R/DSC{i:05d}",
            "region": "Bench",
            "flight": "",
            "id": i,
            "status": status,
            "reason_code": {"localized": None, "weak": "below_threshold", "not_localized": "no_homography"}[status],
            "reason": "",
            "aligner": "sift",
            "decided_by": aligners[i % 3],
            "gps": [lon + 1e-4, lat + 1e-4],
            "inliers": 500,
            "matches": 700,
            "inlier_ratio": 0.7,
            "pair_confidence": None,
            "seconds": 1.0,
        }
        if status != "not_localized":
            a = rng.uniform(0, math.pi)
            dx, dy = 0.0009, 0.00045
            corners = [
                [lon + dx * math.cos(a + t), lat + dy * math.sin(a + t)]
                for t in (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)
            ]
            r.update(
                centre=[lon, lat],
                footprint={"type": "Polygon", "coordinates": [corners + [corners[0]]]},
                truth=[lon + 2e-5, lat],
                centre_error_m=1.1,
                uncertainty_m=3.0,
                uncertainty_ellipse={"semi_major_m": 3.0, "semi_minor_m": 1.5, "azimuth_deg": 30.0},
                export={"geotiff": f"exports/c{i % N_COGS}.tif"},
            )
        records.append(r)
    for k in range(N_COGS):
        r = records[k]
        lon, lat = r.get("centre") or r["gps"]
        _cog(out / "exports" / f"c{k}.tif", lon, lat, rng)
    (out / "frames.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    write_run_geojson(out / "uav.geojson", records)
    (out / "run.json").write_text(json.dumps({"aligner": "sift", "data": None, "regions": ["Bench"]}))
    (out / "summary.json").write_text(json.dumps({"regions": {}}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5, help="Open the report this many times (median reported).")
    ap.add_argument("--keep", type=Path, help="Write the run here (kept) instead of a temporary folder.")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp) / "run"
        make_run(out, args.frames)
        t0 = time.perf_counter()
        path = write_report(out)
        write_s = time.perf_counter() - t0
        result = {
            "frames": args.frames,
            "geojson_features": len(json.loads((out / "uav.geojson").read_text())["features"]),
            "report_mb": round(path.stat().st_size / 1e6, 2),
            "write_s": round(write_s, 2),
            "goal_mb": 30,
            "goal_open_s": 3,
        }
        if find_chromium() is None:
            result["open_s"] = None
            result["note"] = "no Chromium found: open time not measured"
        else:
            opens, ready = [], []
            for _ in range(args.repeats):
                with Browser(1200, 900) as browser:
                    t0 = time.perf_counter()
                    browser.open(path)
                    browser.wait_for("window.geolocReport && geolocReport.ready")
                    opens.append(time.perf_counter() - t0)
                    ready.append(browser.evaluate("geolocReport.readyMs"))
                    result["drawn_geojson_features"] = browser.evaluate("geolocReport.geojsonDrawn")
                    result["on_map_at_open"] = browser.evaluate("geolocReport.onMap()")
                    result["console_errors"] = browser.console_errors
            result["open_s"] = round(statistics.median(opens), 2)
            result["open_s_each"] = [round(t, 2) for t in opens]
            result["ready_ms_in_page"] = round(statistics.median(ready))
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
