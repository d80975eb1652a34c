"""The UAV data types every reader produces: a :class:`Frame` and the :class:`Region` that holds frames and tiles."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from geoloc.georef.crs import position_problem
from geoloc.uav.tiles import TileSet


@dataclasses.dataclass(frozen=True)
class Frame:
    """One UAV frame. ``lon``/``lat`` are None when no GPS was found, ``problem`` then says why.

    ``truth_px`` is the annotated view centre in release pixels of the serving tile (``pxGT``);
    ``truth_lonlat`` an annotated centre given directly in WGS84 (``location_with_dem``, demo).
    Angles in degrees, ``yaw`` clockwise from north; ``alt`` metres.

    Every reader's positions are checked here: a GPS position outside the WGS84 ranges is no GPS (``lon``/``lat``
    None, ``problem`` says why), an annotated centre outside them is dropped (``truth_problem`` says why).
    """

    key: str
    id: int | None
    path: Path
    flight: str = ""
    lon: float | None = None
    lat: float | None = None
    alt: float | None = None
    roll: float | None = None
    pitch: float | None = None
    yaw: float | None = None
    gps_source: str | None = None
    truth_px: tuple[float, float] | None = None
    truth_lonlat: tuple[float, float] | None = None
    problem: str | None = None
    truth_problem: str | None = None
    time: str | None = None  # capture time from the flight log, ISO 8601 (UTC when the log gives no zone)

    def __post_init__(self):
        if self.has_gps and (why := position_problem(self.lon, self.lat)) is not None:
            source = self.gps_source or "reader"
            for name, value in (
                ("lon", None),
                ("lat", None),
                ("gps_source", None),
                ("problem", self.problem or f"no GPS: {why} (from the {source})"),
            ):
                object.__setattr__(self, name, value)
        if self.truth_lonlat is not None and (why := position_problem(*self.truth_lonlat)) is not None:
            object.__setattr__(self, "truth_lonlat", None)
            object.__setattr__(self, "truth_problem", f"annotated centre dropped: {why}")

    @property
    def has_gps(self) -> bool:
        return self.lon is not None and self.lat is not None


@dataclasses.dataclass
class Region:
    name: str
    root: Path
    layout: str
    frames: list[Frame]
    tiles: TileSet
    warnings: list[str] = dataclasses.field(default_factory=list)
