"""Physical priors of a photo taken from the ISS: where on the ground its centre can lie and how much ground it
can cover, from the nadir point, the lens, the sensor and the station's altitude.

Geometry (a spherical Earth of radius ``EARTH_RADIUS_KM``; the formulas are written out in
``data_specs/astronaut-priors.md``):

- a ray leaving the station at look angle ``t`` from nadir meets the ground at the central angle
  ``γ(t) = asin((R + H) / R · sin t) − t``, so at ``R · γ(t)`` km from the nadir point;
- the camera's footprint is the quadrilateral where its four corner rays (sensor corners ``(±w/2, ±h/2)`` at
  focal length ``f``) meet the sphere; its area is computed from those four ground points;
- the footprint is largest with the sensor's long side across the look direction or along it, depending on
  the tilt: both are evaluated, since the camera's roll is unknown.

Angles are degrees, distances kilometres, areas km² (a prior's record form, :meth:`PhotoPrior.to_dict`, speaks
metres and m²).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import re

import numpy as np

from geoloc.config.frozen import FrozenConfig
from geoloc.errors import ConfigError

EARTH_RADIUS_KM = 6371.0
#: The station's mean altitude since the 2011 reboost; before it the station flew near 350 km.
DEFAULT_ALTITUDE_KM = 420.0
LOW_ORBIT_ALTITUDE_KM = 350.0
#: Crew Earth-observation cameras are full-frame DSLRs (Nikon D4/D5/D850: about 35.9 × 23.9 mm).
FULL_FRAME_MM = (36.0, 24.0)
#: The highest the station has flown (FACTS: 400–430 km since the reboost): the horizon seen from there bounds
#: where any of its cameras can look.
MAX_ALTITUDE_KM = 430.0
#: First expedition flown after the 2011 reboost (NASA photo ids ``ISS<expedition>-E-<frame>``).
FIRST_HIGH_ORBIT_EXPEDITION = 28
_MRF = re.compile(r"^ISS0*(\d+)-", re.IGNORECASE)


def horizon_look_deg(altitude_km: float = DEFAULT_ALTITUDE_KM) -> float:
    """Look angle from nadir at which the ray grazes the horizon: asin(R / (R + H))."""
    return math.degrees(math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + altitude_km)))


def recorded_tilt(tilt_deg: float | None) -> float | None:
    """NASA's tilt as evidence: 0 means "not recorded" (photos filed at 0° look up to ~60° off nadir), so it is
    None like a missing one."""
    return None if tilt_deg is None or tilt_deg == 0 else float(tilt_deg)


def horizon_distance_km(altitude_km: float = MAX_ALTITUDE_KM) -> float:
    """Great-circle distance from the nadir point to the horizon: R · acos(R / (R + H))."""
    return EARTH_RADIUS_KM * math.acos(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + altitude_km))


def ground_distance_km(look_deg: float, altitude_km: float = DEFAULT_ALTITUDE_KM) -> float:
    """Great-circle distance from the nadir point to where a ray at ``look_deg`` from nadir meets the ground
    (inf beyond the horizon)."""
    t = math.radians(abs(look_deg))
    s = (EARTH_RADIUS_KM + altitude_km) / EARTH_RADIUS_KM * math.sin(t)
    if s >= 1.0:
        return math.inf
    return EARTH_RADIUS_KM * (math.asin(s) - t)


def look_angle_deg(distance_km: float, altitude_km: float = DEFAULT_ALTITUDE_KM) -> float:
    """Inverse of :func:`ground_distance_km`: the look angle that sees the ground ``distance_km`` from nadir."""
    g = abs(distance_km) / EARTH_RADIUS_KM
    rh = EARTH_RADIUS_KM + altitude_km
    return math.degrees(math.atan2(EARTH_RADIUS_KM * math.sin(g), rh - EARTH_RADIUS_KM * math.cos(g)))


def footprint_quad_km(
    look_deg: float,
    focal_mm: float,
    altitude_km: float = DEFAULT_ALTITUDE_KM,
    sensor_mm=FULL_FRAME_MM,
    long_side_across: bool = True,
) -> np.ndarray | None:
    """The four ground corners (4, 3) in km (Earth-centred, nadir on +z) of a frame camera looking ``look_deg``
    off nadir, or None when a corner ray misses the Earth (the view holds the horizon)."""
    t = math.radians(look_deg)
    P = np.array([0.0, 0.0, EARTH_RADIUS_KM + altitude_km])
    forward = np.array([math.sin(t), 0.0, -math.cos(t)])
    along = np.array([math.cos(t), 0.0, math.sin(t)])  # image "up": away from nadir, in the look plane
    across = np.array([0.0, 1.0, 0.0])
    w, h = sensor_mm if long_side_across else sensor_mm[::-1]
    corners = []
    for a, b in ((h / 2, -w / 2), (h / 2, w / 2), (-h / 2, w / 2), (-h / 2, -w / 2)):
        v = forward * focal_mm + along * a + across * b
        v = v / np.linalg.norm(v)
        pv = float(P @ v)
        disc = pv * pv - (float(P @ P) - EARTH_RADIUS_KM**2)
        if disc < 0 or pv > 0:
            return None
        corners.append(P + (-pv - math.sqrt(disc)) * v)
    return np.array(corners)


def footprint_area_km2(
    look_deg: float,
    focal_mm: float,
    altitude_km: float = DEFAULT_ALTITUDE_KM,
    sensor_mm=FULL_FRAME_MM,
    long_side_across: bool = True,
) -> float:
    """Ground area of the footprint of :func:`footprint_quad_km` (inf when it holds the horizon)."""
    q = footprint_quad_km(look_deg, focal_mm, altitude_km, sensor_mm, long_side_across)
    if q is None:
        return math.inf
    # Two triangles of the (nearly flat) quadrilateral; curvature adds < 0.1 % at 1,000 km.
    return float(
        0.5 * (np.linalg.norm(np.cross(q[1] - q[0], q[2] - q[0])) + np.linalg.norm(np.cross(q[2] - q[0], q[3] - q[0])))
    )


def altitude_for(mrf: str | None = None, date: _dt.date | None = None) -> float:
    """The station's altitude for a photo: from its date, else from the expedition in its NASA id
    (``ISS050-E-70536``), else :data:`DEFAULT_ALTITUDE_KM`."""
    if date is not None:
        return LOW_ORBIT_ALTITUDE_KM if date < _dt.date(2011, 6, 1) else DEFAULT_ALTITUDE_KM
    m = _MRF.match(mrf or "")
    if m:
        return LOW_ORBIT_ALTITUDE_KM if int(m.group(1)) < FIRST_HIGH_ORBIT_EXPEDITION else DEFAULT_ALTITUDE_KM
    return DEFAULT_ALTITUDE_KM


@dataclasses.dataclass(frozen=True)
class PriorSettings(FrozenConfig):
    """``[priors]``: the camera and orbit the priors assume, and how much slack they allow.

    ``altitude_km`` 0 takes it from the photo (:func:`altitude_for`); ``tilt_tolerance_deg`` widens a known
    tilt (NASA's estimates are coarse), an unknown one spans 0 … ``max_tilt_deg``; ``area_factor`` is the
    ratio between a measured and a predicted area beyond the geometric range (lens and sensor variants, zoom
    lenses) within which the area is called plausible; ``distance_slack_km`` covers the 0.1° rounding of the nadir
    point. Only the horizon rejects (:attr:`PhotoPrior.horizon_km`); the rest is evidence for ``p_correct``.
    """

    enabled: bool = True
    altitude_km: float = 0.0
    sensor_width_mm: float = FULL_FRAME_MM[0]
    sensor_height_mm: float = FULL_FRAME_MM[1]
    max_tilt_deg: float = 60.0
    tilt_tolerance_deg: float = 25.0
    area_factor: float = 2.5
    distance_slack_km: float = 30.0
    normalize_scale: bool = True

    def __post_init__(self):
        if not (self.altitude_km == 0 or 150 <= self.altitude_km <= 2000):
            raise ConfigError("priors.altitude_km must be 0 (from the photo) or 150–2000 km")
        if self.sensor_width_mm <= 0 or self.sensor_height_mm <= 0:
            raise ConfigError("priors.sensor_width_mm and sensor_height_mm must be > 0")
        if not (0 < self.max_tilt_deg < 90) or self.tilt_tolerance_deg < 0:
            raise ConfigError("priors.max_tilt_deg must be in (0, 90) and tilt_tolerance_deg ≥ 0")
        if self.area_factor < 1 or self.distance_slack_km < 0:
            raise ConfigError("priors.area_factor must be ≥ 1 and distance_slack_km ≥ 0")


@dataclasses.dataclass(frozen=True)
class PhotoPrior:
    """What the physics make plausible for one photo: its footprint area in ``[area_min_km2, area_max_km2]`` and
    its centre ``[distance_min_km, distance_max_km]`` from ``nadir`` (lon, lat; None when unknown), for its
    recorded ``tilt_deg`` (None: not recorded). Only ``horizon_km`` is a hard bound: no camera on the station,
    at any of its altitudes, sees ground farther from the nadir point."""

    area_min_km2: float
    area_max_km2: float
    expected_area_km2: float
    nadir: tuple[float, float] | None
    distance_min_km: float
    distance_max_km: float
    altitude_km: float
    horizon_km: float = math.inf
    tilt_deg: float | None = None

    @property
    def expected_side_km(self) -> float:
        return math.sqrt(self.expected_area_km2)

    def beyond_horizon(self, distance_km: float) -> str:
        """Why ground ``distance_km`` from the nadir point cannot be in the photo ("" when it can)."""
        if distance_km > self.horizon_km:
            return f"beyond the horizon: {distance_km:,.0f} km from the nadir point > {self.horizon_km:,.0f} km"
        return ""

    def plausibility(self, area_m2: float | None, center: tuple[float, float] | None) -> dict:
        """Evidence of a footprint of ``area_m2`` (m²) centred on ``center`` (lon, lat), None where not measurable:

        - ``area_excess``: log of how far the area lies outside ``[area_min_km2, area_max_km2]`` (0 inside);
        - ``look_tilt_gap_deg``: |look angle that sees ``center`` − the recorded tilt| (None without a recorded
          tilt or a nadir point);
        - ``distance_km``: the centre's distance from the nadir point.
        """
        from geoloc.georef.footprint import distance_km

        out = {"area_excess": None, "look_tilt_gap_deg": None, "distance_km": None}
        if area_m2 is not None and area_m2 > 0:
            lo, hi = math.log(self.area_min_km2), math.log(self.area_max_km2)
            a = math.log(area_m2 / 1e6)
            out["area_excess"] = max(0.0, a - hi, lo - a)
        if center is not None and self.nadir is not None:
            d = float(distance_km(*center, *self.nadir))
            out["distance_km"] = d
            if self.tilt_deg is not None:
                out["look_tilt_gap_deg"] = abs(look_angle_deg(d, self.altitude_km) - self.tilt_deg)
        return out

    def to_dict(self) -> dict:
        """The record's form: lengths in metres (``distance_min_m``, ``distance_max_m``, ``altitude_m``,
        ``horizon_m``; null for an unbounded horizon), areas in m² (``area_min_m2``, ``area_max_m2``,
        ``expected_area_m2``), the nadir point (lon, lat) and the tilt."""
        out = {}
        for k, v in dataclasses.asdict(self).items():
            if k.endswith("_km"):
                k, v = k.removesuffix("_km") + "_m", round(v * 1000.0, 1) if math.isfinite(v) else None
            elif k.endswith("_km2"):
                k, v = k.removesuffix("_km2") + "_m2", round(v * 1e6, 1) if math.isfinite(v) else None
            out[k] = round(v, 3) if isinstance(v, float) else v
        return out


def photo_prior(
    focal_mm: float | None,
    tilt_deg: float | None,
    nadir: tuple[float, float] | None,
    settings: PriorSettings = PriorSettings(),
    mrf: str | None = None,
    date: _dt.date | None = None,
) -> PhotoPrior | None:
    """The priors of one photo, or None without a focal length (nothing bounds its footprint then)."""
    if not settings.enabled or not focal_mm or focal_mm <= 0:
        return None
    H = settings.altitude_km or altitude_for(mrf, date)
    horizon = horizon_look_deg(H) - 1.0
    t_max = min(settings.max_tilt_deg, horizon)
    tilt_deg = recorded_tilt(tilt_deg)
    if tilt_deg is None:
        lo, hi, t_mid = 0.0, t_max, 0.0
    else:
        t = min(abs(tilt_deg), t_max)
        lo, hi, t_mid = max(0.0, t - settings.tilt_tolerance_deg), min(t_max, t + settings.tilt_tolerance_deg), t
    sensor = (settings.sensor_width_mm, settings.sensor_height_mm)
    areas = [footprint_area_km2(t, focal_mm, H, sensor, across) for t in (lo, hi) for across in (True, False)]
    expected = math.sqrt(
        footprint_area_km2(t_mid, focal_mm, H, sensor, True) * footprint_area_km2(t_mid, focal_mm, H, sensor, False)
    )
    f = settings.area_factor
    slack = settings.distance_slack_km
    return PhotoPrior(
        area_min_km2=min(areas) / f,
        area_max_km2=max(areas) * f,
        expected_area_km2=expected,
        nadir=nadir,
        distance_min_km=max(0.0, ground_distance_km(lo, H) - slack),
        distance_max_km=ground_distance_km(hi, H) + slack,
        altitude_km=H,
        horizon_km=horizon_distance_km(max(H, MAX_ALTITUDE_KM)) + slack,
        tilt_deg=tilt_deg,
    )
