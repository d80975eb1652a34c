"""GeoJSON of a UAV run, built from the per-frame records.

Per frame: a footprint Polygon, a predicted-centre Point and the centre's 95 % uncertainty ellipse; per
frame with an annotated centre: a Point; per flight: one trajectory LineString through the GPS positions (in
id order). Every feature carries ``kind`` (footprint, centre, uncertainty, annotated, trajectory) and ``region``.
"""

from __future__ import annotations

from pathlib import Path

import shapely

from geoloc.georef.geojson import feature, write_geojson
from geoloc.georef.uncertainty import ellipse_polygon

FRAME_PROPERTIES = ("key", "id", "region", "flight", "tile", "aligner", "decided_by", "status", "reason",
                    "correspondences", "inliers", "inlier_ratio", "valid", "centre_error_m", "gps_error_m",
                    "uncertainty_m", "uncertainty_corners_m")


def frame_properties(r: dict) -> dict:
    return {k: r.get(k) for k in FRAME_PROPERTIES}


def features(records: list[dict]) -> list[dict]:
    out = []
    flights: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        props = frame_properties(r)
        if r.get("footprint"):
            out.append(feature(shapely.Polygon(r["footprint"]), {"kind": "footprint", **props}))
        if r.get("centre"):
            out.append(feature(shapely.Point(r["centre"]), {"kind": "centre", **props}))
        if r.get("centre") and r.get("uncertainty_m"):
            e = r["uncertainty_ellipse"]
            out.append(feature(ellipse_polygon(r["centre"], (e["semi_major_m"], e["semi_minor_m"], e["azimuth_deg"])),
                               {"kind": "uncertainty", **props, **e}))
        if r.get("truth"):
            out.append(feature(shapely.Point(r["truth"]),
                               {"kind": "annotated", "key": r.get("key"), "id": r.get("id"),
                                "region": r.get("region")}))
        if r.get("gps"):
            flights.setdefault((r.get("region", ""), r.get("flight", "")), []).append(r)
    for (region, flight), rs in sorted(flights.items()):
        rs = sorted(rs, key=lambda r: (r.get("id") is None, r.get("id") or 0, r.get("key", "")))
        if len(rs) >= 2:
            out.append(feature(shapely.LineString([r["gps"] for r in rs]),
                               {"kind": "trajectory", "region": region, "flight": flight, "frames": len(rs)}))
    return out


def write_run_geojson(path: str | Path, records: list[dict]) -> Path:
    return write_geojson(path, features(records))
