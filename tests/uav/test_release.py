import pytest
from uav_builders import build_release, save_jpg, write_xlsx

from geoloc.errors import InputError, UnknownNameError
from geoloc.uav import exif
from geoloc.uav.region import find_regions, load_region, resolve_region_names
from geoloc.uav.release import frame_id, read_xlsx


def test_frame_id():
    assert frame_id("DSC01497") == 1497
    assert frame_id("DSC01497.jpg") == 1497
    assert frame_id(1497) == 1497 and frame_id(1497.0) == 1497
    assert frame_id(1497.5) is None and frame_id("cover") is None and frame_id(None) is None


def test_reader_on_a_miniature_release(tmp_path, s2_rgb):
    build_release(tmp_path, s2_rgb, region="MiniRegion", n_frames=3)
    build_release(tmp_path, s2_rgb, region="Chongmingdao", chongming=True)
    assert list(find_regions(tmp_path)) == ["Chongmingdao", "MiniRegion"]
    region = load_region(tmp_path, "miniregion")  # case-insensitive
    assert region.name == "MiniRegion" and region.layout == "uavloc-m3"
    assert [f.id for f in region.frames] == [7012, 7013, 7014]
    f = region.frames[1]
    assert f.gps_source == "table"
    assert f.lat == pytest.approx(36.15 - 0.003 - 0.001) and f.lon == pytest.approx(113.80 + 0.003 + 0.002)
    assert (f.alt, f.roll, f.pitch, f.yaw) == (500.0, 1.0, -2.0, 30.0)
    assert f.truth_px == (120, 130)
    assert f.truth_lonlat == pytest.approx((f.lon + 1e-4, f.lat - 1e-4))
    assert [t.name for t in region.tiles.tiles] == ["MiniRegion.jpg"]
    assert region.warnings == []
    cm = load_region(tmp_path, "Chongmingdao")
    assert [f.id for f in cm.frames] == [1500, 1517, 1600]
    assert all(f.flight == "1497~1516,3459~3508" for f in cm.frames)
    assert cm.frames[0].key == "Chongmingdao/1497~1516,3459~3508/DSC01500"
    assert len(cm.tiles.tiles) == 2
    # one region folder given directly
    assert list(find_regions(tmp_path / "MiniRegion")) == ["MiniRegion"]


def test_unknown_region_lists_the_regions_found(tmp_path, s2_rgb):
    build_release(tmp_path, s2_rgb, region="AnYangRiver")
    build_release(tmp_path, s2_rgb, region="CuiJiaQiao")
    with pytest.raises(UnknownNameError) as exc:
        resolve_region_names(tmp_path, ["Chongmingdao"])
    assert "AnYangRiver, CuiJiaQiao" in exc.value.hint
    with pytest.raises(InputError, match="no UAV region"):
        resolve_region_names(tmp_path / "AnYangRiver" / "drone", None)


def test_missing_columns_are_named(tmp_path):
    p = write_xlsx(tmp_path / "R.xlsx", ["id", "lon", "GPS_Alt"], [[1, 2.0, 3.0]])
    with pytest.raises(InputError) as exc:
        read_xlsx(p, ("id", "lon", "lat", "GPS_Alt", "roll", "pitch", "yaw"))
    assert "lat, roll, pitch, yaw" in exc.value.message and "found id lon GPS_Alt" in exc.value.hint
    (tmp_path / "bad.xlsx").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable xlsx"):
        read_xlsx(tmp_path / "bad.xlsx", ("id",))


def test_bad_pose_table_falls_back_to_exif_and_says_why(tmp_path, s2_rgb):
    folder = build_release(tmp_path, s2_rgb, region="MiniRegion", n_frames=2)
    write_xlsx(folder / "MiniRegion.xlsx", ["id", "lon"], [[7012, 113.803]])  # 'lat' etc. missing
    save_jpg(folder / "drone" / "DSC07012.jpg", s2_rgb[:320, :320], gps=(113.8041, 36.1462, 480.0))
    region = load_region(tmp_path, "MiniRegion")
    assert any("pose table unusable" in w and "lat" in w for w in region.warnings)
    f0, f1 = region.frames
    assert f0.gps_source == "exif" and f0.lon == pytest.approx(113.8041, abs=1e-7)
    assert f0.lat == pytest.approx(36.1462, abs=1e-7) and f0.alt == pytest.approx(480.0)
    assert not f1.has_gps and "missing column(s) lat" in f1.problem and "no EXIF GPS" in f1.problem


def test_frame_without_table_row(tmp_path, s2_rgb):
    folder = build_release(tmp_path, s2_rgb, region="MiniRegion", n_frames=1)
    save_jpg(folder / "drone" / "DSC09999.jpg", s2_rgb[:320, :320])
    f = [f for f in load_region(tmp_path, "MiniRegion").frames if f.id == 9999][0]
    assert not f.has_gps and "no row for id 9999 in MiniRegion.xlsx" in f.problem


def test_exif_round_trip(tmp_path, s2_rgb):
    for lon, lat, alt in ((113.80312345, 36.1473456, 512.5), (-70.25, -33.5, None)):
        p = save_jpg(tmp_path / "f.jpg", s2_rgb[:64, :64], gps=(lon, lat, alt))
        got = exif.read_gps(p)
        assert got[0] == pytest.approx(lon, abs=1e-8) and got[1] == pytest.approx(lat, abs=1e-8)
        assert got[2] == (pytest.approx(alt, abs=1e-3) if alt is not None else None)
    assert exif.read_gps(save_jpg(tmp_path / "g.jpg", s2_rgb[:64, :64])) is None
    (tmp_path / "junk.jpg").write_bytes(b"\xff\xd8garbage")
    assert exif.read_gps(tmp_path / "junk.jpg") is None
    with pytest.raises(InputError):
        exif.gps_ifd(200.0, 10.0)


def test_a_gps_cell_that_is_not_a_number_is_named_for_its_frame(tmp_path, s2_rgb):
    folder = build_release(tmp_path, s2_rgb, region="MiniRegion", n_frames=2)
    header = ["id", "lon", "lat", "GPS_Alt", "roll", "pitch", "yaw"]
    write_xlsx(
        folder / "MiniRegion.xlsx", header, [[7012, "sixty", 36.146, 480, 0, 0, 0], [7013, 113.8, "x", 480, 0, 0, 0]]
    )
    save_jpg(folder / "drone" / "DSC07012.jpg", s2_rgb[:320, :320], gps=(113.8041, 36.1462, 480.0))
    region = load_region(tmp_path, "MiniRegion")
    f0, f1 = region.frames
    assert f0.gps_source == "exif"
    assert region.warnings == [
        "MiniRegion/DSC07012: lon 'sixty' for id 7012 in MiniRegion.xlsx is not a number: its EXIF GPS is used"
    ]
    assert not f1.has_gps and "lat 'x' for id 7013 in MiniRegion.xlsx is not a number; no EXIF GPS" in f1.problem


@pytest.mark.parametrize("alt", [1e300, -1e9])
def test_an_altitude_out_of_range_is_dropped_with_one_line(tmp_path, s2_rgb, alt):
    folder = build_release(tmp_path, s2_rgb, region="MiniRegion", n_frames=1)
    write_xlsx(
        folder / "MiniRegion.xlsx",
        ["id", "lon", "lat", "GPS_Alt", "roll", "pitch", "yaw"],
        [[7012, 113.803, 36.146, alt, 0, 0, 0]],
    )
    region = load_region(tmp_path, "MiniRegion")
    (f,) = region.frames
    assert f.alt is None and f.has_gps
    assert [w.split(": altitude")[0] for w in region.warnings] == ["MiniRegion/DSC07012"]
    assert "altitude dropped (unknown)" in region.warnings[0]
