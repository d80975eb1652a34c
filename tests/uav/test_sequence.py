"""The flight smoother on synthetic tracks with known answers: noise averaged down, an outlier rejected, a gap
filled with growing uncertainty, the 95 % radius covering the truth 95 % of the time, the camera height and
attitude used, and records in and out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Geod

from geoloc.uav.sequence import CHI2_2_95, Flight, SequenceConfig, smooth_flight, smoothed_fields, view_offset

CFG = SequenceConfig()


def _flight(truth: np.ndarray, sigma: float, rng, gps_sigma: float = 10.0, missing=(), offset=None, h=0.0) -> Flight:
    n = len(truth)
    offset = np.zeros((n, 2)) if offset is None else offset
    centre = truth + h * offset + rng.normal(0, sigma, (n, 2))
    centre[list(missing)] = np.nan
    return Flight(
        t=np.arange(n, dtype=float),
        centre=centre,
        centre_cov=np.tile(sigma**2 * np.eye(2), (n, 1, 1)),
        gps=truth + rng.normal(0, gps_sigma, (n, 2)),
        gps_var=gps_sigma**2,
        offset=offset,
        offset_var=np.zeros(n),
        height=(h, max(h * h, 1.0)),
    )


def _cv_track(n: int, rng, accel: float = 1.0) -> np.ndarray:
    """A constant-velocity track with white-noise acceleration (m, per unit step)."""
    v = rng.normal(0, 20, 2) + np.cumsum(rng.normal(0, accel, (n, 2)), axis=0)
    return np.cumsum(v, axis=0)


def test_a_straight_line_with_noise_is_averaged_down():
    rng = np.random.default_rng(0)
    truth = np.column_stack([np.arange(40) * 15.0, np.arange(40) * -4.0])
    track = smooth_flight(_flight(truth, 2.0, rng), CFG)
    err = np.linalg.norm(track.centre - truth, axis=1)
    assert track.kept.all()
    assert np.sqrt((err**2).mean()) < 0.6 * 2.0 * math.sqrt(2)  # well below one frame's error
    assert (track.radius_95 < 2.0 * math.sqrt(CHI2_2_95)).all()  # tighter than one frame's radius


def test_an_outlier_frame_is_rejected_and_placed_by_its_neighbours():
    rng = np.random.default_rng(1)
    truth = _cv_track(30, rng)
    f = _flight(truth, 0.1, rng)
    f.centre[12] += (25.0, -15.0)
    track = smooth_flight(f, CFG)
    assert not track.kept[12] and track.kept.sum() == 29
    assert np.linalg.norm(track.centre[12] - truth[12]) < track.radius_95[12] < 15.0


def test_a_gap_is_filled_with_uncertainty_growing_to_its_middle():
    rng = np.random.default_rng(2)
    truth = _cv_track(40, rng, accel=0.5)
    gap = range(15, 25)
    track = smooth_flight(_flight(truth, 0.1, rng, missing=gap), CFG)
    r = track.radius_95
    assert not track.kept[list(gap)].any()
    assert (np.diff(r[15:20]) > 0).all() and (np.diff(r[20:25]) < 0).all()  # grows to the middle, then shrinks
    assert r[19] > 5 * r[14] and r[20] > 5 * r[25]
    err = np.linalg.norm(track.centre - truth, axis=1)
    assert (err[list(gap)] < r[list(gap)]).all()


def test_the_95_radius_covers_the_truth_95_percent_of_the_time():
    rng = np.random.default_rng(3)
    covered = total = 0
    for _ in range(120):
        truth = _cv_track(25, rng, accel=rng.uniform(0.2, 3.0))
        f = _flight(truth, rng.uniform(0.2, 3.0), rng, missing=rng.choice(25, 4, replace=False))
        track = smooth_flight(f, CFG)
        covered += int((np.linalg.norm(track.centre - truth, axis=1) <= track.radius_95).sum())
        total += 25
    assert 0.91 <= covered / total <= 0.98, covered / total  # the process noise is estimated: a little under


def test_view_offset_follows_the_frames_convention():
    assert view_offset(0, 45, 90) == pytest.approx([1, 0])  # pitched forward, heading east: the view is east
    assert view_offset(45, 0, 0) == pytest.approx([-1, 0])  # rolled left, heading north: west
    assert view_offset(0, 0, 123) == pytest.approx([0, 0])


def test_height_and_attitude_place_a_missing_frame_where_it_looked():
    """The view centre jumps with the attitude (~8 m at 150 m and 3°): the smoother estimates the height from
    the frames it sees and puts a missing frame's centre where its own attitude pointed."""
    rng = np.random.default_rng(4)
    n, h = 30, 150.0
    truth = np.column_stack([np.arange(n) * 30.0, np.zeros(n)])
    offset = np.array([view_offset(*rng.normal(0, 3, 2), 90.0) for _ in range(n)])
    f = _flight(truth, 0.1, rng, missing=[10, 20], offset=offset, h=h)
    f.height = (h * 1.3, (h * 1.3) ** 2)  # a recorded altitude 30 % off (above sea level, say)
    track = smooth_flight(f, CFG)
    assert track.height == pytest.approx(h, rel=0.05)
    for k in (10, 20):
        assert np.linalg.norm(track.centre[k] - (truth[k] + h * offset[k])) < 1.0


def test_records_in_and_out():
    """Frames as records: every frame gets a smoothed centre, a failed one placed by the sequence near its truth."""
    geod = Geod(ellps="WGS84")
    lon, lat, _ = geod.fwd(np.full(12, 24.0), np.full(12, 60.0), np.full(12, 90.0), np.arange(12) * 40.0)
    e = {"semi_major_m": 0.3, "semi_minor_m": 0.3, "azimuth_deg": 0.0}
    records = [
        {
            "key": f"R/{i}",
            "region": "R",
            "id": 100 + i,
            "gps": [float(lon[i]), float(lat[i]) + 3e-5],
            **({"centre": [float(lon[i]), float(lat[i])], "uncertainty_ellipse": e} if i != 6 else {}),
        }
        for i in range(12)
    ]
    out = smoothed_fields(records[::-1], CFG)  # order by id, whatever the input order
    assert set(out) == {r["key"] for r in records}
    assert [out[f"R/{i}"]["placed_by"] for i in range(12)] == ["frame"] * 6 + ["sequence"] + ["frame"] * 5
    _, _, dist = geod.inv(lon[6], lat[6], *out["R/6"]["centre"])
    assert dist < 0.5 and out["R/6"]["radius_95_m"] > out["R/5"]["radius_95_m"]
    assert smoothed_fields([{"key": "x", "region": "R"}], CFG) == {}  # no position at all: none


def test_a_lone_frame_and_mixed_capture_times():
    """A flight of one frame keeps its own centre; capture times that cannot be compared order by id."""
    e = {"semi_major_m": 0.5, "semi_minor_m": 0.5, "azimuth_deg": 0.0}
    lone = {"key": "R/1", "region": "R", "id": 1, "centre": [24.0, 60.0], "uncertainty_ellipse": e}
    (s,) = smoothed_fields([lone], CFG).values()
    assert s["placed_by"] == "frame" and s["centre"] == pytest.approx([24.0, 60.0], abs=1e-9)
    assert s["radius_95_m"] == pytest.approx(0.5, rel=1e-3)
    times = ["2024-05-01T10:00:02", "2024-05-01T10:00:00+00:00", "2024-05-01T10:00:01"]
    records = [
        {"key": f"R/{i}", "region": "R", "id": i, "time": t, "gps": [24.0 + 1e-4 * i, 60.0]}
        for i, t in enumerate(times)
    ]
    out = smoothed_fields(records, CFG)
    assert [out[f"R/{i}"]["placed_by"] for i in range(3)] == ["sequence"] * 3
