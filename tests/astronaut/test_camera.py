"""The station camera's physics: distances from the nadir point, footprint areas, and the priors they give."""

import datetime
import json
import math

import pytest

from geoloc.astronaut.camera import (
    DEFAULT_ALTITUDE_KM,
    EARTH_RADIUS_KM,
    LOW_ORBIT_ALTITUDE_KM,
    MAX_ALTITUDE_KM,
    PriorSettings,
    altitude_for,
    footprint_area_km2,
    ground_distance_km,
    horizon_distance_km,
    horizon_look_deg,
    look_angle_deg,
    photo_prior,
    recorded_tilt,
)
from geoloc.errors import ConfigError
from geoloc.georef.footprint import distance_km
from geoloc.sampledata import shared_data_dir


def test_ground_distance_is_zero_at_nadir_and_inverts():
    assert ground_distance_km(0.0) == 0.0
    for t in (5.0, 20.0, 43.0, 60.0):
        assert look_angle_deg(ground_distance_km(t)) == pytest.approx(t, abs=1e-9)
    # Small angles: the flat-Earth H·tan t.
    assert ground_distance_km(2.0) == pytest.approx(DEFAULT_ALTITUDE_KM * math.tan(math.radians(2.0)), rel=2e-3)


def test_horizon():
    h = horizon_look_deg(420.0)
    assert h == pytest.approx(math.degrees(math.asin(EARTH_RADIUS_KM / (EARTH_RADIUS_KM + 420.0))))
    assert 69.0 < h < 71.0
    assert math.isinf(ground_distance_km(h + 0.5))
    assert math.isfinite(ground_distance_km(h - 0.5))
    assert math.isinf(footprint_area_km2(h - 1.0, 50.0))  # a wide lens that far off nadir sees the horizon


def test_nadir_footprint_is_the_pinhole_rectangle():
    # A long lens at nadir: the footprint is (H·36/f) × (H·24/f) within the sphere's tiny curvature.
    f, H = 1150.0, 420.0
    assert footprint_area_km2(0.0, f, H) == pytest.approx((H * 36 / f) * (H * 24 / f), rel=1e-3)
    assert footprint_area_km2(0.0, f, H, long_side_across=False) == pytest.approx(footprint_area_km2(0.0, f, H))


def test_oblique_footprints_grow_as_one_over_cos_cubed_on_flat_ground_for_small_tilts():
    f, H = 800.0, 420.0
    nadir = footprint_area_km2(0.0, f, H)
    for t in (5.0, 10.0, 15.0):
        flat = nadir / math.cos(math.radians(t)) ** 3
        assert footprint_area_km2(t, f, H) == pytest.approx(flat, rel=0.02)
    # The sphere curves away: at 50° the area exceeds the flat-Earth figure.
    assert footprint_area_km2(50.0, f, H) > nadir / math.cos(math.radians(50.0)) ** 3


def test_altitude_from_date_or_expedition():
    assert altitude_for(date=datetime.date(2009, 3, 1)) == LOW_ORBIT_ALTITUDE_KM
    assert altitude_for(date=datetime.date(2020, 3, 1)) == DEFAULT_ALTITUDE_KM
    assert altitude_for("ISS020-E-1234") == LOW_ORBIT_ALTITUDE_KM
    assert altitude_for("ISS064-E-358") == DEFAULT_ALTITUDE_KM
    assert altitude_for("demo-03") == DEFAULT_ALTITUDE_KM
    # The date wins over the expedition.
    assert altitude_for("ISS020-E-1234", datetime.date(2020, 1, 1)) == DEFAULT_ALTITUDE_KM


def test_prior_plausibility_is_evidence_and_only_the_horizon_rejects():
    p = photo_prior(50.0, 10.0, (10.0, 20.0))
    nadir_area = footprint_area_km2(0.0, 50.0, p.altitude_km)
    assert p.area_min_km2 < nadir_area < p.area_max_km2
    # A footprint of almost half a million km² is not what a 50 mm lens sees near nadir: evidence, no verdict.
    ev = p.plausibility(473_780.0e6, None)  # m²
    assert ev["area_excess"] == pytest.approx(math.log(473_780.0 / p.area_max_km2))
    assert p.plausibility(nadir_area * 1e6, (10.0, 20.0))["area_excess"] == 0.0
    # The look angle that sees a point 1,650 km north is far from the recorded 10°.
    far = p.plausibility(nadir_area * 1e6, (10.0, 35.0))
    assert far["distance_km"] == pytest.approx(1668, abs=10)
    assert far["look_tilt_gap_deg"] == pytest.approx(look_angle_deg(far["distance_km"], p.altitude_km) - 10.0)
    assert p.beyond_horizon(far["distance_km"]) == ""
    # The horizon of the station's highest orbit, R·acos(R / (R + H)), is the one hard bound.
    assert p.horizon_km == pytest.approx(horizon_distance_km(MAX_ALTITUDE_KM) + 30.0)
    assert 2250 < horizon_distance_km(MAX_ALTITUDE_KM) < 2330
    assert "beyond the horizon" in p.beyond_horizon(p.horizon_km + 1.0)
    # The record's form speaks metres and m².
    rec = p.to_dict()
    assert rec["expected_area_m2"] == pytest.approx(p.expected_area_km2 * 1e6, abs=0.05)
    assert rec["area_min_m2"] < nadir_area * 1e6 < rec["area_max_m2"]
    assert rec["horizon_m"] == pytest.approx(p.horizon_km * 1000.0, abs=0.05)
    assert not any(k.endswith(("_km", "_km2")) for k in rec)


def test_tilt_zero_means_not_recorded():
    """NASA files photos whose tilt was not recorded at 0°: no tilt evidence then, and the centre may lie
    anywhere the camera can look."""
    assert recorded_tilt(0.0) is None and recorded_tilt(None) is None and recorded_tilt(12.0) == 12.0
    unknown = photo_prior(1150.0, 0.0, (-89.7, 45.9))
    assert unknown.tilt_deg is None
    # ISS055-E-115078, filed at 0°, is centred 352 km from its nadir point (a look angle near 39°).
    d = float(distance_km(-87.9, 43.0, -89.7, 45.9))
    assert unknown.distance_min_km == 0.0 and d < unknown.distance_max_km
    assert unknown.plausibility(None, (-87.9, 43.0))["look_tilt_gap_deg"] is None
    assert photo_prior(None, 10.0, (10.0, 20.0)) is None
    assert photo_prior(50.0, 0.0, None, PriorSettings(enabled=False)) is None
    with pytest.raises(ConfigError):
        PriorSettings(max_tilt_deg=95.0)
    with pytest.raises(ConfigError):
        PriorSettings(area_factor=0.5)


def test_priors_hold_for_the_shared_real_photos():
    """NASA's centre point of every shared real photo lies within the plausible reach of its nadir point, lens and
    tilt (0: not recorded), and every correct candidate footprint has an area the lens can see."""
    root = shared_data_dir()
    if root is None or not (root / "aims-real").is_dir():
        pytest.skip("shared data (../shared/data/aims-real*) not available")
    metas = [json.loads(m.read_text()) for m in sorted(root.glob("aims-*/*/meta.json"))]
    assert len(metas) >= 5
    for m in metas:
        p = photo_prior(m["focal_mm"], m["tilt_deg"], (m["nadir_lon"], m["nadir_lat"]), mrf=m["mrf"])
        d = float(distance_km(m["center_lon"], m["center_lat"], m["nadir_lon"], m["nadir_lat"]))
        assert p.distance_min_km <= d <= p.distance_max_km, (m["mrf"], d, p)
        if m.get("pred0_contains_center"):
            area = float(m["surround_image"].split("@")[-3])  # the candidate footprint's km² in its name
            assert p.area_min_km2 <= area <= p.area_max_km2, (m["mrf"], area, p)


def test_photo_like_generator_obeys_the_station_physics(tmp_path):
    """``generate_demo(station=True)``: every photo's true footprint has the area and the distance from its named
    nadir point that the priors predict for its lens and tilt, and the set is judged by the priors (no camera file)."""
    from shapely.geometry import shape

    from geoloc.astronaut.dataset import CAMERA_FILE, load_dataset
    from geoloc.demo.astronaut import generate_demo
    from geoloc.georef.footprint import area_m2

    root = generate_demo(
        tmp_path / "photo-like",
        n_queries=4,
        query_size=128,
        surround_size=192,
        n_candidates=2,
        seed=3,
        prefix="pl",
        station=True,
    )
    assert not (root / CAMERA_FILE).exists()
    for q in load_dataset(root).queries:
        meta = q.metadata
        assert q.physical_priors and meta.nadir is not None
        truth = shape(json.loads((q.image.parent / "footprint.geojson").read_text())["features"][0]["geometry"])
        p = photo_prior(meta.focal_mm, meta.tilt_deg, meta.nadir, mrf=q.mrf)
        assert p.plausibility(area_m2(truth), q.center)["area_excess"] == 0.0
        assert area_m2(truth) / 1e6 == pytest.approx(p.expected_area_km2, rel=0.25)
        d = float(distance_km(*q.center, *meta.nadir))
        assert d == pytest.approx(ground_distance_km(meta.tilt_deg, p.altitude_km), abs=2.0)
