"""UAV pipeline benchmarks; prints one JSON summary on stdout.

1. Frames per second per aligner on the demo region (``--aligners``, ``--frames`` per aligner), with each
   ``--yaw-prior`` setting of the preset in turn (``off,on``: both, one after the other for each aligner): the
   valid frames, and how many frames a cascade's loretta placed at the yaw's orientation and how many it
   searched after (from the records' attempts, which a single aligner's records do not list), and on how many
   the cascade's loretta at the pose of sift's placement (``loretta@sift``) was accepted; ``--placement-pose
   off,on``: the preset's ``[match] placement_pose`` each way in turn. ``--seeds``: generated flights of those
   seeds instead of the demo; ``--yaw-error``: every recorded yaw moved by that much.
2. Peak memory of crop extraction (1024×1024 windows at random GPS pixels) from a generated
   20000×20000 RGB GeoTIFF vs a 2000×2000 one, each in a fresh subprocess: the process peak RSS
   (imports included) and its rise during the crops (peak mark reset through /proc/self/clear_refs
   once the raster is open). Goal: ratio ≤ 2 (windowed reads, never the whole tile).
3. Optionally (``--jpeg 16128x8192``) the same for a baseline JPEG tile like the release's, through
   the pipeline's path: a one-time tiled GeoTIFF copy read in strips (``geoloc.uav.tiles.tiled_copy``;
   a direct 1024² window of such a JPEG takes ≈ 15 s), then windowed crops from the copy.

    python bench/uav.py [--aligners sift,orb] [--frames 6] [--yaw-prior off,on] [--placement-pose off,on]
                        [--seeds 100,101] [--yaw-error DEG] [--big 20000] [--small 2000] [--skip-fps]
                        [--skip-memory] [--jpeg WxH]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Peak-RSS probes for the child processes of the memory benchmarks (this file and bench/big_tiles.py).
RSS_HELPERS = r"""
def status_kb(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
def reset_peak_rss():  # the peak-RSS mark (VmHWM) back to the current RSS
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
"""

CROP_CHILD = (
    r"""
import json, sys, time
import numpy as np
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image
from geoloc.uav.localize import crop_window
"""
    + RSS_HELPERS
    + r"""
r = GeoRaster.open(sys.argv[1])
before = status_kb("VmRSS")
reset_peak_rss()
convert_s = None
if len(sys.argv) > 3:  # an untiled JPEG: the pipeline's one-time tiled copy, then crops from it
    from geoloc.uav.tiles import tiled_copy
    t0 = time.perf_counter()
    r = tiled_copy(r, cache_dir=sys.argv[3])
    convert_s = time.perf_counter() - t0
rng = np.random.default_rng(0)
n = int(sys.argv[2])
t0 = time.perf_counter()
for _ in range(n):
    u, v = rng.uniform(0, r.width), rng.uniform(0, r.height)
    c = r.crop(*crop_window(r.width, r.height, u, v, 1024), clamp=False)
    prepare_image(c)
crop_s = (time.perf_counter() - t0) / n
peak = status_kb("VmHWM")
print(json.dumps({"crop_s": crop_s, "tiled_copy_s": convert_s, "rss_before_crops_mb": before / 1024,
                  "peak_mb": peak / 1024, "rise_mb": (peak - before) / 1024}))
"""
)


def tile_profile(size: int) -> dict:
    """The rasterio profile of a big UAV tile: ``size``² px RGB, EPSG:3857 at 0.5 m, tiled, JPEG-compressed."""
    from rasterio.transform import from_origin

    return dict(
        driver="GTiff",
        width=size,
        height=size,
        count=3,
        dtype="uint8",
        crs="EPSG:3857",
        transform=from_origin(1.2e7, 4.0e6, 0.5, 0.5),
        tiled=True,
        blockxsize=256,
        blockysize=256,
        compress="JPEG",
        photometric="YCBCR",
        BIGTIFF="IF_SAFER",
    )


def make_geotiff(path: Path, size: int) -> Path:
    """A tiled, JPEG-compressed RGB GeoTIFF of ``size``² px (EPSG:3857), written strip by strip."""
    import numpy as np
    import rasterio
    from rasterio.windows import Window

    rng = np.random.default_rng(size)
    texture = rng.integers(0, 255, (512, 512, 3), dtype=np.uint8)
    profile = tile_profile(size)
    with rasterio.open(path, "w", **profile) as ds:
        for row in range(0, size, 512):
            h = min(512, size - row)
            strip = np.tile(texture[:h], (1, size // 512 + 1, 1))[:, :size]
            ds.write(np.moveaxis(strip, 2, 0), window=Window(0, row, size, h))
    return path


def make_jpeg(path: Path, width: int, height: int) -> Path:
    """A baseline RGB JPEG of width×height (the UAVLoc-M3 tile format: no tiling, no overviews)."""
    import numpy as np
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None
    texture = np.random.default_rng(width).integers(0, 255, (512, 512, 3), dtype=np.uint8)
    img = np.tile(texture, (height // 512 + 1, width // 512 + 1, 1))[:height, :width]
    Image.fromarray(img).save(path, quality=90)
    return path


def crop_memory(big: int, small: int, n_crops: int, jpeg: tuple[int, int] | None = None) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = [
            (str(small), lambda: make_geotiff(Path(tmp) / f"tile_{small}.tif", small)),
            (str(big), lambda: make_geotiff(Path(tmp) / f"tile_{big}.tif", big)),
        ]
        if jpeg:
            cases.append((f"jpeg_{jpeg[0]}x{jpeg[1]}", lambda: make_jpeg(Path(tmp) / "tile.jpg", *jpeg)))
        for size, make in cases:
            t0 = time.perf_counter()
            p = make()
            made = time.perf_counter() - t0
            extra = [str(Path(tmp) / "cache")] if p.suffix == ".jpg" else []
            res = subprocess.run(
                [sys.executable, "-c", CROP_CHILD, str(p), str(n_crops), *extra],
                capture_output=True,
                text=True,
                check=True,
            )
            stats = json.loads(res.stdout)
            stats.update(size=size, file_mb=p.stat().st_size / 1e6, write_s=made)
            out[str(size)] = stats
    out["peak_ratio_big_vs_small"] = out[str(big)]["peak_mb"] / out[str(small)]["peak_mb"]
    out["rise_ratio_big_vs_small"] = out[str(big)]["rise_mb"] / max(out[str(small)]["rise_mb"], 1e-3)
    out["goal_ratio_le_2"] = out["peak_ratio_big_vs_small"] <= 2.0
    if jpeg:
        out["peak_ratio_jpeg_vs_small"] = out[f"jpeg_{jpeg[0]}x{jpeg[1]}"]["peak_mb"] / out[str(small)]["peak_mb"]
    return out


def flight(seed: int | None, yaw_error: float, tmp: Path) -> Path:
    """The demo's data root (``seed`` None) or a generated flight of another seed over the same map and camera
    (bench/calibrate_uav.py's: 100, 101), with every recorded yaw moved by ``yaw_error`` degrees (a copy in
    ``tmp``; a yaw convention other than the pipeline's)."""
    from geoloc.demo.uav import demo_config, demo_source, ensure_demo
    from geoloc.uav.release import POSE_COLUMNS, read_xlsx, write_xlsx

    cfg = demo_config(demo_source())
    data = ensure_demo(cfg if seed is None else cfg.replace(seed=seed))
    if not yaw_error:
        return data
    moved = tmp / data.name
    shutil.copytree(data, moved)
    pose = moved / cfg.region / f"{cfg.region}.xlsx"
    rows = [
        [(float(r[c]) + yaw_error) % 360.0 if c == "yaw" and r[c] is not None else r[c] for c in POSE_COLUMNS]
        for r in read_xlsx(pose, POSE_COLUMNS)
    ]
    write_xlsx(pose, list(POSE_COLUMNS), rows)
    return moved


def fps(
    aligners: list[str],
    frames: int,
    yaw_priors: list[bool] | None = None,
    seeds: list[int] | None = None,
    yaw_error: float = 0.0,
    placement_poses: list[bool] | None = None,
) -> dict:
    from geoloc.aligners.registry import available
    from geoloc.config.protocol import resolve_protocol
    from geoloc.localization.cascade import parse_aligner_spec
    from geoloc.run.loop import RunOptions
    from geoloc.uav.localize import KNOWN_POSE_SUFFIX
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    out = {}
    for seed in seeds or [None]:
        with tempfile.TemporaryDirectory() as moved:
            data = flight(seed, yaw_error, Path(moved))
            for name in aligners:
                missing = [f"{n}: {ok.reason}" for n in parse_aligner_spec(name) if not (ok := available(n))]
                if missing:  # any aligner of a cascade
                    out[name] = {"available": False, "reason": "; ".join(missing)}
                    continue
                for yaw, posed in itertools.product(yaw_priors or [None], placement_poses or [None]):
                    overrides = {"aligner": name} | ({} if yaw is None else {"localize.yaw_prior": yaw})
                    overrides |= {} if posed is None else {"match.placement_pose": posed}
                    settings = resolve_protocol(UavProtocol, "uavloc-m3", overrides)
                    with tempfile.TemporaryDirectory() as tmp:
                        t0 = time.perf_counter()
                        res = run_uav(data, tmp, settings, options=RunOptions(limit=frames, device="cpu"))
                        wall = time.perf_counter() - t0
                        records = list(res.records)  # read from the run's log, before the folder goes
                    (region,) = [v for k, v in res.summary.items() if k != "all"]
                    tried = [[a["aligner"] for a in r.get("attempts", [])] for r in records]
                    at_placement = sum(
                        any(
                            "@" in a["aligner"]
                            and not a["aligner"].endswith(KNOWN_POSE_SUFFIX)
                            and a["status"] == "localized"
                            for a in r.get("attempts", [])
                        )
                        for r in records
                    )
                    valid = [r for r in records if r.get("valid")]
                    key = " ".join(
                        [name]
                        + ([] if seed is None else [f"seed={seed}"])
                        + ([] if yaw is None else [f"yaw_prior={'on' if yaw else 'off'}"])
                        + ([] if posed is None else [f"placement_pose={'on' if posed else 'off'}"])
                    )
                    out[key] = {
                        "frames": region["frames"],
                        "valid": len(valid),
                        "fps_frames": region["fps"],
                        "wall_s": wall,
                        "valid_rate": region["valid_rate"],
                        "median_correspondences": region["median_correspondences"],
                        "median_centre_error_m": region["centre_error"]["median_m"],
                        "max_valid_centre_error_m": max((r["centre_error_m"] for r in valid), default=None),
                        "at_yaw": sum(any(a.endswith(KNOWN_POSE_SUFFIX) for a in t) for t in tried),
                        "searched_after_yaw": sum(
                            any(a.endswith(KNOWN_POSE_SUFFIX) for a in t) and "loretta" in t for t in tried
                        ),
                        "at_placement": at_placement,
                    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aligners", default="sift,orb,akaze")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--big", type=int, default=20000)
    ap.add_argument("--small", type=int, default=2000)
    ap.add_argument("--crops", type=int, default=8)
    ap.add_argument("--yaw-prior", default="", help="off, on or off,on (default: the preset's)")
    ap.add_argument("--placement-pose", default="", help="off, on or off,on (default: the preset's)")
    ap.add_argument("--seeds", default="", help="generated flights of these seeds instead of the demo, e.g. 100,101")
    ap.add_argument("--yaw-error", type=float, default=0.0, help="degrees added to every recorded yaw")
    ap.add_argument("--skip-fps", action="store_true")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--jpeg", default="", help="also a baseline JPEG tile of WxH, e.g. 16128x8192 (CuiJiaQiao)")
    a = ap.parse_args()
    result = {"cpu_count": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    if not a.skip_fps:
        yaw = [{"on": True, "off": False}[v] for v in a.yaw_prior.split(",") if v]
        seeds = [int(v) for v in a.seeds.split(",") if v]
        posed = [{"on": True, "off": False}[v] for v in a.placement_pose.split(",") if v]
        result["fps"] = fps([s for s in a.aligners.split(",") if s], a.frames, yaw, seeds, a.yaw_error, posed)
    if not a.skip_memory:
        jpeg = tuple(int(x) for x in a.jpeg.lower().split("x")) if a.jpeg else None
        result["crop_memory"] = crop_memory(a.big, a.small, a.crops, jpeg)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
