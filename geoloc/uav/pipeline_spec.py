"""The UAV run folder (:data:`PIPELINE`): its log, outputs and record fields, and how the report reads a run: each
flight's localized and smoothed tracks, the run's tiles as the basemap (and the reference of each frame), the
per-region metrics table."""

from __future__ import annotations

import datetime as dt
from collections import defaultdict
from pathlib import Path
from typing import Callable

import numpy as np
import shapely

from geoloc.errors import GeolocError
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.raster import GeoRaster
from geoloc.run.pipelines import PipelineSpec, register
from geoloc.tables import number_cell
from geoloc.uav.region import Regions, open_regions


class _ReportView:
    """A UAV run for the report: the frames name their photos; the run's settings name its tiles, opened once when
    first needed."""

    def __init__(self, out_dir: Path, settings: dict, records: list[dict], note: Callable[[str], None]):
        self.settings, self.records, self.note = settings, records, note
        self.photos = {i: Path(r["image"]) for i, r in enumerate(records) if r.get("image")}
        self._opened: Regions | None = None
        self._tiles: dict[str, GeoRaster] | None = None

    def _regions(self) -> Regions:
        if self._opened is None:
            s = self.settings
            self._opened = open_regions(s["data"], s.get("regions"), s.get("tile_table"))
        return self._opened

    def features(self, simplify: bool):
        """Per flight, the localized centres in the GPS track's order (id, then key), and the smoothed ones."""
        records = self.records
        for kind, point in (
            ("localized_track", lambda r: r.get("centre")),
            ("smoothed_track", lambda r: (r.get("smoothed") or {}).get("centre")),
        ):
            flights = defaultdict(list)
            for i, r in enumerate(records):
                if point(r):
                    flights[(r.get("region", ""), r.get("flight", ""))].append(i)
            for (region, flight), members in sorted(flights.items()):
                members.sort(
                    key=lambda i: (records[i].get("id") is None, records[i].get("id") or 0, records[i][PIPELINE.key])
                )
                if len(members) >= 2:
                    line = shapely.LineString([point(records[i]) for i in members])
                    yield kind, -1, line, False, {"region": region, "flight": flight, "frames": len(members)}

    def references(self) -> list[GeoRaster]:
        if not self.settings.get("data"):
            self.note("reference quicklooks left out: the run's settings name no dataset")
            return []
        try:
            return [t.raster for region in self._regions().regions for t in region.tiles.tiles]
        except (GeolocError, OSError) as exc:
            self.note(f"reference quicklooks left out: the tiles cannot be read ({exc})")
            return []

    def reference(self, record: dict, rank: int | None = None) -> GeoRaster | None:
        """The frame's tile."""
        if self._tiles is None:
            opened = self._regions() if self.settings.get("data") else None
            self._tiles = {t.name: t.raster for region in opened.regions for t in region.tiles.tiles} if opened else {}
        return self._tiles.get(record.get("tile"))

    def corners(self, record: dict) -> list | None:
        """From the record's homography on its tile's crop."""
        tile = self.reference(record) if record.get("H_crop") and record.get("frame_size") else None
        if tile is None:
            return None
        H = np.reshape(record["H_crop"], (3, 3))
        px = project_points(H, image_corners(*record["frame_size"])) + record["crop"][:2]
        return np.column_stack(tile.pixel_to_lonlat(px[:, 0], px[:, 1])).tolist()


def summary_tables(summary: dict) -> list[dict]:
    regions = summary.get("regions") or {}
    if not regions:
        return []
    rows = [
        ("frames", lambda s: str(s["frames"])),
        ("valid alignments", lambda s: f"{s['valid']} ({number_cell(s['valid_rate'])} % of attempted)"),
        ("median centre error (m)", lambda s: number_cell(s["centre_error"]["median_m"], ".2f")),
        ("median GPS error (m)", lambda s: number_cell(s["gps_error"]["median_m"], ".2f")),
        ("median correspondences", lambda s: number_cell(s["median_correspondences"], ".0f")),
        ("by status", lambda s: ", ".join(f"{k} {v}" for k, v in s["status"].items())),
    ]
    thresholds = sorted({k for s in regions.values() for k in s.get("accuracy_pct", {})}, key=float)
    rows[3:3] = [(f"centre within {t} m (%)", lambda s, t=t: number_cell(s["accuracy_pct"].get(t))) for t in thresholds]
    return [
        {
            "title": "Valid-alignment rate and centre error",
            "columns": ["metric", *regions],
            "rows": [[label, *[fn(s) for s in regions.values()]] for label, fn in rows],
        }
    ]


PIPELINE = register(
    PipelineSpec(
        name="uav",
        log="frames.jsonl",
        key="key",
        geojson="uav.geojson",
        gpkg="uav.gpkg",
        earliest=dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc),
        aligner=("decided_by", "aligner"),
        pair_confidence="pair_confidence",
        feature_properties={"trajectory": ("region", "flight", "frames")},
        report_view=_ReportView,
        summary_tables=summary_tables,
    )
)
