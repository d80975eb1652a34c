"""End to end on a generated flight with known ground truth (real imagery, the real sift aligner)."""

import json
import math
import shutil

import numpy as np
import pytest
import shapely

from geoloc.config.protocol import resolve_protocol
from geoloc.errors import InputError
from geoloc.localization.acceptance import AcceptancePolicy
from geoloc.localization.record import Status
from geoloc.run.loop import RunOptions
from geoloc.uav.pipeline import GEOJSON_NAME, LOG_NAME, SUMMARY_NAME, run_uav
from geoloc.uav.protocol import UavProtocol
from geoloc.uav.release import write_xlsx


@pytest.fixture(scope="module")
def flight(uav_demo):
    return uav_demo


@pytest.fixture(scope="module")
def settings():
    return resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift"})


@pytest.fixture(scope="module")
def fast():
    """The protocol with a 640 px crop (the demo frame covers ~480 tile px): 2.5× less SIFT work; the frames as
    they are, without the yaw prior (the tests that use it say so)."""
    overrides = {"aligner": "sift", "localize.crop_size": 640, "localize.yaw_prior": False}
    return resolve_protocol(UavProtocol, "uavloc-m3", overrides)


def test_sift_centre_within_2pct_of_footprint_width(flight, settings, tmp_path):
    root, cfg = flight
    res = run_uav(
        root, tmp_path / "out", settings, options=RunOptions(device="cpu", plot_dir=tmp_path / "out" / "plots")
    )
    recs = res.records
    assert [r["status"] for r in recs if r["status"] not in ("localized", "weak")] == []
    for r in recs:
        # footprint width from the simulated camera, not from the pipeline
        alt = r["alt"] - 30.0  # GROUND_ELEVATION_M of the demo
        width_m = 2 * alt * math.tan(math.radians(cfg.fov_deg / 2))
        assert r["centre_error_m"] < 0.02 * width_m, r
        assert r["centre_error_m"] < r["gps_error_m"]  # matching refines GPS
        assert shapely.geometry.shape(r["footprint"]).covers(shapely.Point(r["truth"]))
        assert r["inlier_ratio"] >= 0.8 and r["matches"] >= settings.match.min_inliers
        assert r["valid"] == (r["matches"] >= 1000)
    summary = json.loads((tmp_path / "out" / SUMMARY_NAME).read_text())["regions"][cfg.region]
    assert summary["frames"] == cfg.n_frames and summary["accuracy_pct"]["100"] == 100.0
    fc = json.loads((tmp_path / "out" / GEOJSON_NAME).read_text())
    kinds = sorted(f["properties"]["kind"] for f in fc["features"])
    n = cfg.n_frames
    assert kinds == (
        ["centre"] * n + ["footprint"] * n + ["smoothed"] * n + ["trajectory"] + ["truth"] * n + ["uncertainty"] * n
    )
    (png,) = res.plots
    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100 and img.std() > 10


def _bad_copy(root, tmp_path, region):
    """The flight with one good frame kept, plus a corrupt frame, a frame without GPS and one outside the tile."""
    dst = tmp_path / "data"
    shutil.copytree(root, dst)
    folder = dst / region
    frames = sorted((folder / "drone").glob("*.jpg"))
    for p in frames[1:]:
        p.unlink()
    good = frames[0]
    shutil.copy(good, folder / "drone" / "DSC09001.jpg")
    (folder / "drone" / "DSC09001.jpg").write_bytes(good.read_bytes()[:300])  # truncated: corrupt
    from PIL import Image

    Image.open(good).save(folder / "drone" / "DSC09002.jpg")  # re-saved without EXIF, no table row
    shutil.copy(good, folder / "drone" / "DSC09003.jpg")
    import openpyxl

    ws = openpyxl.load_workbook(folder / f"{region}.xlsx").active
    rows = [list(r) for r in ws.iter_rows(values_only=True)]
    header, body = rows[0], rows[1:]
    first = body[0]
    body += [[9001, *first[1:]], [9003, first[1] + 1.0, *first[2:]]]  # 9003: one degree east, off the tile
    write_xlsx(folder / f"{region}.xlsx", list(header), body)
    return dst


def test_bad_input_is_counted_and_resume_skips_finished_frames(flight, fast, tmp_path):
    settings = fast
    root, cfg = flight
    data = _bad_copy(root, tmp_path, cfg.region)
    out = tmp_path / "out"
    res = run_uav(data, out, settings, options=RunOptions(device="cpu"))
    by_id = {r["id"]: r for r in res.records}
    outcome = {i: (by_id[i]["status"], by_id[i]["reason_code"]) for i in (9001, 9002, 9003)}
    assert outcome == {
        9001: ("error", "corrupt_frame"),
        9002: ("skipped", "no_gps"),
        9003: ("skipped", "outside_tiles"),
    }
    assert "truncated JPEG file" in by_id[9001]["reason"] and "no row for id 9002" in by_id[9002]["reason"]
    assert "outside every tile" in by_id[9003]["reason"]
    good = [r for r in res.records if r["id"] < 9000]
    assert len(good) == 1 and good[0]["status"] in ("localized", "weak")
    s = res.summary[cfg.region]
    assert s["status"]["error"] == 1 and s["status"]["skipped"] == 2
    assert s["frames"] == 4 and s["attempted"] == 1
    lines = (out / LOG_NAME).read_text().splitlines()
    assert len(lines) == 4
    # resume: nothing is redone, the log is not rewritten
    res2 = run_uav(data, out, settings, options=RunOptions(resume=True, device="cpu"))
    assert (out / LOG_NAME).read_text().splitlines() == lines
    assert res2.summary == res.summary


def test_resume_after_an_interrupted_run(flight, fast, tmp_path):
    settings = fast
    root, cfg = flight
    out = tmp_path / "out"
    run_uav(root, out, settings, options=RunOptions(limit=1, device="cpu"))
    first = (out / LOG_NAME).read_text().splitlines()
    with open(out / LOG_NAME, "a") as fh:
        fh.write('{"key": "torn')  # a crash mid-write
    res = run_uav(root, out, settings, options=RunOptions(resume=True, limit=2, device="cpu"))
    lines = (out / LOG_NAME).read_text().splitlines()
    single = [{k: v for k, v in json.loads(line).items() if k != "smoothed"} for line in (first[0], lines[0])]
    assert single[0] == single[1] and len(lines) == 2  # not redone (its smoothed position has a neighbour now)
    assert [r["key"] for r in res.records] == [f"{cfg.region}/DSC01001", f"{cfg.region}/DSC01002"]
    assert np.isfinite(res.records[1]["centre_error_m"])


def test_yaw_prior_matches_a_north_up_frame(flight, fast):
    """With the yaw prior the aligner sees a north-up frame: the homography from the rotated frame to the
    crop has (almost) no rotation left, and the localization is as good as without it."""
    from geoloc.imaging.warp import rotate_image
    from geoloc.uav.frames import Pose
    from geoloc.uav.localize import localize_frame, read_frame
    from geoloc.uav.region import load_region

    root, cfg = flight
    region = load_region(root, cfg.region)
    f = region.frames[1]
    tile = region.tiles.select(f.id, f.lon, f.lat)
    image = read_frame(f.path)
    rotated, mask, R = rotate_image(image, -f.yaw)  # north-up: clockwise by the yaw
    assert mask.mean() > 0.45 and not mask.all()
    centre = R @ np.array([(image.shape[1] - 1) / 2, (image.shape[0] - 1) / 2, 1.0])  # stays the canvas centre
    assert centre[0] == pytest.approx((rotated.shape[1] - 1) / 2, abs=0.51)
    assert centre[1] == pytest.approx((rotated.shape[0] - 1) / 2, abs=0.51)
    aligner = _aligner(fast)
    policy = AcceptancePolicy.from_settings(fast.acceptance)
    yawed = Pose(f.lon, f.lat, yaw=f.yaw)
    loc = localize_frame(image, tile, yawed, aligner, fast.localize.replace(yaw_prior=True), fast.match, policy)
    assert loc.placement.centre_lonlat is not None
    H_north = loc.H @ np.linalg.inv(R)
    assert abs(math.degrees(math.atan2(H_north[1, 0], H_north[0, 0]))) < 8.0
    plain = localize_frame(image, tile, Pose(f.lon, f.lat), aligner, fast.localize, fast.match, policy)
    assert abs(math.degrees(math.atan2(plain.H[1, 0], plain.H[0, 0]))) > 20.0  # the flight turns
    from geoloc.georef.footprint import distance_km

    d = float(distance_km(*loc.placement.centre_lonlat, *plain.placement.centre_lonlat)) * 1000
    assert d < 1.0


def _aligner(settings):
    from geoloc.localization.cascade import AlignerChain

    return AlignerChain.from_spec(settings.aligner, settings.aligners).aligner


class _DenseLike:
    """The real aligner's correspondences with a dense aligner's own pair confidence attached."""

    kind = "dense"
    rotation_period_deg = 0.0  # the inner SIFT's

    def __init__(self, inner, confidence):
        self.inner, self.confidence, self.name = inner, confidence, inner.name

    def align(self, *a, **k):
        import dataclasses

        return dataclasses.replace(self.inner.align(*a, **k), pair_confidence=self.confidence)


def test_a_low_pair_confidence_makes_a_localization_weak(flight, fast):
    """Inlier counts prove nothing for dense aligners: their own pair confidence gates a valid result."""
    from geoloc.uav.frames import Pose
    from geoloc.uav.localize import localize_frame, read_frame
    from geoloc.uav.region import load_region

    root, cfg = flight
    region = load_region(root, cfg.region)
    f = region.frames[0]
    tile = region.tiles.select(f.id, f.lon, f.lat)
    image = read_frame(f.path)
    lenient = AcceptancePolicy.from_settings(
        fast.acceptance, min_matches=10, min_inlier_ratio=0.0, min_pair_confidence=0.2
    )
    inner = _aligner(fast)
    args = (fast.localize, fast.match, lenient)
    gps = Pose(f.lon, f.lat)  # no yaw, no altitude
    sure = localize_frame(image, tile, gps, _DenseLike(inner, 0.5), *args)
    assert sure.status == Status.LOCALIZED and sure.pair_confidence == 0.5
    unsure = localize_frame(image, tile, gps, _DenseLike(inner, 0.05), *args)
    assert unsure.status == Status.WEAK and unsure.reason == "pair confidence 0.050 < 0.2"
    assert unsure.placement.centre_lonlat == sure.placement.centre_lonlat  # one homography, two verdicts
    sparse = localize_frame(image, tile, gps, inner, *args)  # no pair confidence: the rule does not apply
    assert sparse.status == Status.LOCALIZED and sparse.pair_confidence is None


class _SelfConsistent:
    """A dense aligner that always agrees with itself: thousands of correspondences of one fixed homography
    (the frame shrunk into the crop's centre) and a high pair confidence, whatever the pixels show."""

    kind = "dense"
    name = "self-consistent"
    rotation_period_deg = 0.0

    def align(self, query, reference, *, query_mask=None, reference_mask=None):
        from geoloc.aligners.base import Correspondences

        (hq, wq), (hr, wr) = query.shape[:2], reference.shape[:2]
        rng = np.random.default_rng(0)
        kq = rng.uniform([0, 0], [wq - 1, hq - 1], (3000, 2)).astype(np.float32)
        kr = (kq * 0.5 + [wr / 4, hr / 4]).astype(np.float32)
        conf = np.ones(len(kq), np.float32)
        return Correspondences(kq, kr, conf, (wq, hq), (wr, hr), pair_confidence=0.5)


def test_a_dense_placement_whose_edges_do_not_agree_is_weak(flight, fast):
    """The structure agreement asks the pixels: a self-consistent dense aligner cannot make a wrong placement
    valid, while the same rule keeps a true placement."""
    from geoloc.uav.frames import Pose
    from geoloc.uav.localize import localize_frame, read_frame
    from geoloc.uav.region import load_region

    root, cfg = flight
    region = load_region(root, cfg.region)
    f = region.frames[0]
    tile = region.tiles.select(f.id, f.lon, f.lat)
    image = read_frame(f.path)
    rule = AcceptancePolicy.from_settings(
        fast.acceptance, min_matches=10, min_inlier_ratio=0.0, min_pair_confidence=0.2, min_structure=0.5
    )
    args = (fast.localize, fast.match, rule)
    gps = Pose(f.lon, f.lat)
    wrong = localize_frame(image, tile, gps, _SelfConsistent(), *args)
    assert wrong.n_matches == 3000 and wrong.inlier_ratio == 1.0 and wrong.pair_confidence == 0.5
    assert wrong.status == Status.WEAK and wrong.evidence["structure"] < 0.2
    assert wrong.reason.startswith("structure agreement") and wrong.reason.endswith("< 0.5")
    true = localize_frame(image, tile, gps, _DenseLike(_aligner(fast), 0.5), *args)
    assert true.status == Status.LOCALIZED and true.evidence["structure"] > 0.8


def test_resume_with_other_settings_is_refused(flight, fast, tmp_path):
    root, _ = flight
    out = tmp_path / "out"
    run_uav(root, out, fast, options=RunOptions(limit=0, device="cpu"))
    orb = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "orb", "localize.crop_size": 640})
    with pytest.raises(InputError) as info:
        run_uav(root, out, orb, options=RunOptions(resume=True, limit=0, device="cpu"))
    assert "aligner" in info.value.message
    with pytest.raises(InputError) as info:
        run_uav(
            root,
            out,
            resolve_protocol(UavProtocol, fast, {"localize.crop_size": 512}),
            options=RunOptions(resume=True, limit=0, device="cpu"),
        )
    assert "localize" in info.value.message
    with pytest.raises(InputError) as info:
        run_uav(
            root,
            out,
            resolve_protocol(UavProtocol, fast, {"match.threshold": 2.0}),
            options=RunOptions(resume=True, limit=0, device="cpu"),
        )
    assert "match" in info.value.message
    run_uav(root, out, fast, options=RunOptions(resume=True, limit=0, device="cpu"))  # same settings: accepted


def test_frames_without_yaw_get_a_rotation_search_under_the_yaw_prior(flight, fast, tmp_path):
    import openpyxl

    root, cfg = flight
    data = tmp_path / "data"
    shutil.copytree(root, data)
    table = data / cfg.region / f"{cfg.region}.xlsx"
    rows = [list(r) for r in openpyxl.load_workbook(table).active.iter_rows(values_only=True)]
    col = [str(h).lower() for h in rows[0]].index("yaw")
    for r in rows[1:2]:
        r[col] = None  # the first frame has no attitude
    write_xlsx(table, list(rows[0]), rows[1:])
    settings = resolve_protocol(UavProtocol, fast, {"localize.yaw_prior": True})
    res = run_uav(data, tmp_path / "out", settings, options=RunOptions(limit=2, device="cpu"))
    first, second = res.records
    assert first["yaw"] is None and first["rotation_search"] == "auto" and first["status"] in ("localized", "weak")
    assert second["yaw"] is not None and "rotation_search" not in second and second["status"] in ("localized", "weak")
