"""The UAV data types every reader produces: a :class:`Frame` and the :class:`Region` that holds frames and tiles."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from geoloc.config.frozen import Range
from geoloc.georef.crs import position_problem
from geoloc.uav.tiles import TileSet


@dataclasses.dataclass(frozen=True)
class Pose:
    """Where a frame was taken, as its telemetry says: the GPS ``lon``, ``lat`` (WGS84 degrees), the ``yaw``
    (heading of the image top, degrees clockwise from north) and the ``alt`` (metres); None: not recorded."""

    lon: float
    lat: float
    yaw: float | None = None
    alt: float | None = None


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
    alt_problem: str | None = None  # why the reader's altitude was dropped (out of ALT_RANGE_M)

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
        if self.alt is not None and (why := _alt_problem(self.alt)) is not None:
            object.__setattr__(self, "alt", None)
            object.__setattr__(self, "alt_problem", f"altitude dropped (unknown): {why}")
        if self.truth_lonlat is not None and (why := position_problem(*self.truth_lonlat)) is not None:
            object.__setattr__(self, "truth_lonlat", None)
            object.__setattr__(self, "truth_problem", f"annotated centre dropped: {why}")

    @property
    def has_gps(self) -> bool:
        return self.lon is not None and self.lat is not None

    @property
    def pose(self) -> Pose:
        """The frame's GPS position, yaw and altitude (a frame with GPS, :attr:`has_gps`)."""
        return Pose(self.lon, self.lat, self.yaw, self.alt)


#: Altitudes a frame may have, metres (the lowest shore to far above any UAV).
ALT_RANGE_M = Range(ge=-500, le=20_000)


def _alt_problem(alt: float) -> str | None:
    if isinstance(alt, bool) or not isinstance(alt, (int, float)) or not math.isfinite(alt):
        return f"altitude {alt!r} is not a finite number"
    why = ALT_RANGE_M.problem(alt)
    return None if why is None else f"altitude {why} m"


def frame_warnings(frames) -> list[str]:
    """One line per frame whose reader gave a value that was dropped (an altitude out of range)."""
    return [f"{f.key}: {f.alt_problem}" for f in frames if f.alt_problem]


@dataclasses.dataclass
class Region:
    name: str
    root: Path
    layout: str
    frames: list[Frame]
    tiles: TileSet
    warnings: list[str] = dataclasses.field(default_factory=list)
