"""Builders of miniature UAV datasets (imported by the tests of tests/uav): the UAVLoc-M3 release layout (xlsx included)
on real imagery."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from geoloc.uav.release import write_xlsx
from geoloc.uav.tiles import TABLE_FORMAT


def save_jpg(path: Path, rgb: np.ndarray, gps=None) -> Path:
    from PIL import Image

    from geoloc.uav.exif import exif_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    kw = {"exif": exif_bytes(*gps)} if gps else {}
    Image.fromarray(rgb).save(path, quality=92, **kw)
    return path


#: Two adjacent Chongmingdao-style tiles (id-range names overlapping at 1517) and their corners.
CM_TILES = {
    "1497~1517,3459~3515.jpg": (31.6200, 121.4700, 31.6100, 121.4800),
    "1517~1653,3310~3459.jpg": (31.6200, 121.4800, 31.6100, 121.4900),
}


def build_release(
    root: Path, rgb: np.ndarray, region: str = "MiniRegion", n_frames: int = 3, chongming: bool = False
) -> Path:
    """A miniature region in the UAVLoc-M3 layout: satellite/, drone/, <Region>.xlsx, location_with_dem.xlsx,
    pxGT_dem.xlsx and a local tiles.json with the tiles' corners. Returns the region folder."""
    folder = root / region
    tiles = {}
    if chongming:
        for i, (name, corners) in enumerate(CM_TILES.items()):
            tiles[name] = corners
            save_jpg(folder / "satellite" / name, rgb[:400, 300 * i : 300 * i + 400])
        ids = [1500, 1517, 1600]
        sub = "1497~1516,3459~3508"
    else:
        tiles[f"{region}.jpg"] = (36.15, 113.80, 36.14, 113.81)
        save_jpg(folder / "satellite" / f"{region}.jpg", rgb[:400, :400])
        ids = list(range(7012, 7012 + n_frames))
        sub = ""
    entries = []
    for name, (tl_lat, tl_lon, br_lat, br_lon) in tiles.items():
        ranges = Path(name).stem.split(",")[0].split("~")
        entries.append(
            {
                "key": ranges[0] if chongming else Path(name).stem,
                "match": "first-id" if chongming else "stem",
                "tl_lat": tl_lat,
                "tl_lon": tl_lon,
                "br_lat": br_lat,
                "br_lon": br_lon,
                "width": 400,
                "height": 400,
            }
        )
    (folder / "tiles.json").write_text(
        json.dumps({"format": TABLE_FORMAT, "mode": "mercator", "regions": {region: {"tiles": entries}}})
    )
    pose, target, pxgt = [], [], []
    first = next(iter(tiles.values()))
    for k, fid in enumerate(ids):
        lat = first[0] - 0.003 - 0.001 * k
        lon = first[1] + 0.003 + 0.002 * k
        save_jpg(folder / "drone" / sub / f"DSC{fid:05d}.jpg", rgb[100:420, 100:420])
        pose.append([fid, lon, lat, 500.0, 1.0, -2.0, 30.0])
        target.append([fid, lon + 1e-4, lat - 1e-4, 450.0])
        pxgt.append([fid, 120, 130])
    write_xlsx(folder / f"{region}.xlsx", ["id", "lon", "lat", "GPS_Alt", "roll", "pitch", "yaw"], pose)
    write_xlsx(folder / "location_with_dem.xlsx", ["id", "target_lon", "target_lat", "relative_altitude"], target)
    write_xlsx(folder / "pxGT_dem.xlsx", ["id", "pixel_x", "pixel_y"], pxgt)
    return folder
