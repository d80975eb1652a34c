import pytest
from uav_builders import save_jpg

from geoloc.errors import InputError
from geoloc.run.loop import RunOptions
from geoloc.uav.region import find_regions, load_region


def _visloc(root, rgb):
    (root / "satellite_ coordinates_range.csv").write_text(  # the spelling with a space, as some copies have
        "mapname,LT_lat_map,LT_lon_map,RB_lat_map,RB_lon_map,region\n"
        "satellite01.tif,30.01,120.00,30.00,120.01,Taizhou\n"
    )
    flight = root / "01"
    save_jpg(flight / "satellite01.tif", rgb[:300, :300])  # a plain image named .tif: corners from the CSV
    save_jpg(flight / "drone" / "01_0001.JPG", rgb[:320, :320])
    save_jpg(flight / "drone" / "01_0002.JPG", rgb[10:330, :320])
    (flight / "01.csv").write_text(
        "num,filename,date,lat,lon,height,Omega,Kappa,Phi1,Phi2\n"
        "1,01_0001.JPG,2022-01-01,30.005,120.004,400,1.5,-0.5,90.0,89.0\n"
        "2,01_0002.JPG,2022-01-01,,120.004,400,1.5,-0.5,0.0,1.0\n"
    )


def test_visloc_reader(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    assert find_regions(tmp_path) == {"01": (tmp_path / "01", "visloc")}
    region = load_region(tmp_path, "01")
    assert region.layout == "visloc"
    f1, f2 = region.frames
    assert (f1.id, f1.lon, f1.lat, f1.alt, f1.pitch, f1.roll) == (1, 120.004, 30.005, 400.0, 1.5, -0.5)
    assert f1.yaw == pytest.approx(0.0)  # Phi1 = 90° from east counter-clockwise = north
    assert f2.yaw == pytest.approx(90.0) and not f2.has_gps and "no GPS" in f2.problem
    assert f1.path.is_file()
    (tile,) = region.tiles.tiles
    assert tile.contains_lonlat(120.004, 30.005)
    u, v = tile.raster.lonlat_to_pixel(120.005, 30.005)  # linear in lat/lon: the centre
    assert float(u) == pytest.approx(149.5) and float(v) == pytest.approx(149.5)


def test_flight_csv_without_attitude_is_read_and_frames_have_no_yaw(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    (tmp_path / "01" / "01.csv").write_text(  # the README's "filename latitude longitude height"
        "num,filename,date,lat,lon,height\n"
        "1,01_0001.JPG,2022-01-01,30.005,120.004,400\n"
        "2,01_0002.JPG,2022-01-01,30.005,120.005,\n"
    )
    f1, f2 = load_region(tmp_path, "01").frames
    assert (f1.lon, f1.lat, f1.alt, f1.yaw, f1.pitch, f1.roll) == (120.004, 30.005, 400.0, None, None, None)
    assert f2.has_gps and f2.alt is None and f2.problem is None


def test_flight_csv_without_gps_columns_is_refused_naming_them(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    csv = tmp_path / "01" / "01.csv"
    csv.write_text("num,filename,lat\n1,01_0001.JPG,30.005\n")
    with pytest.raises(InputError) as info:
        load_region(tmp_path, "01")
    assert "missing column(s) lon" in info.value.message and info.value.path == str(csv)


def test_positions_outside_wgs84_are_no_gps_and_no_output_holds_them(tmp_path, s2_rgb):
    import json

    from geoloc.config.protocol import resolve_protocol
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    _visloc(tmp_path, s2_rgb)
    save_jpg(tmp_path / "01" / "drone" / "01_0003.JPG", s2_rgb[20:340, :320])
    (tmp_path / "01" / "01.csv").write_text(
        "num,filename,lat,lon\n1,01_0001.JPG,30.005,120.004\n2,01_0002.JPG,200,120.004\n3,01_0003.JPG,30.005,400\n"
    )
    f1, f2, f3 = load_region(tmp_path, "01").frames
    assert f1.has_gps and not f2.has_gps and not f3.has_gps
    assert "latitude 200.0 is not in [-90, 90]" in f2.problem and "longitude 400.0 is not in [-180, 180]" in f3.problem
    protocol = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift", "localize.crop_size": 256})
    result = run_uav(tmp_path, tmp_path / "out", protocol, options=RunOptions(device="cpu"))
    by_key = {r["key"]: r for r in result.records}
    assert [by_key[k]["status"] for k in ("01/01_0002.JPG", "01/01_0003.JPG")] == ["skipped", "skipped"]
    assert "latitude 200.0" in by_key["01/01_0002.JPG"]["reason"] and by_key["01/01_0002.JPG"]["gps"] is None

    def coords(obj):
        if isinstance(obj, (list, tuple)) and len(obj) == 2 and all(isinstance(v, (int, float)) for v in obj):
            yield obj
        elif isinstance(obj, (list, tuple)):
            for o in obj:
                yield from coords(o)

    fc = json.loads((tmp_path / "out" / "uav.geojson").read_text())
    points = [c for f in fc["features"] for c in coords(f["geometry"]["coordinates"])]
    assert points and all(-180 <= lon <= 180 and -90 <= lat <= 90 for lon, lat in points)


def test_a_flight_csv_without_rows_warns_no_frames(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    (tmp_path / "01" / "01.csv").write_text("num,filename,lat,lon\n")
    region = load_region(tmp_path, "01")
    assert region.frames == [] and region.warnings == ["no frames: 01.csv has no rows"]


def test_tile_corners_outside_wgs84_are_refused_naming_the_table(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    table = tmp_path / "satellite_ coordinates_range.csv"
    table.write_text("mapname,LT_lat_map,LT_lon_map,RB_lat_map,RB_lon_map\nsatellite01.tif,95.0,120.00,30.00,120.01\n")
    with pytest.raises(InputError) as info:
        load_region(tmp_path, "01")
    assert info.value.path == str(table) and "latitude 95.0 is not in [-90, 90]" in info.value.message


def test_the_cli_warns_no_frames_and_lists_only_the_files_it_wrote(tmp_path, s2_rgb, run_cli):
    _visloc(tmp_path, s2_rgb)
    (tmp_path / "01" / "01.csv").write_text("num,filename,lat,lon\n")
    out = tmp_path / "out"
    res = run_cli(["uav", "--aligner", "sift", "--data", tmp_path, "--out", out, "--device", "cpu"])
    assert res.exit_code == 0, res.output
    stderr = "".join(res.stderr.splitlines())  # rich wraps long lines at the terminal's width
    assert "warning: 01: no frames: 01.csv has no rows" in stderr
    results = stderr[stderr.index("results:") :]
    assert "uav.geojson" in results and "uav.gpkg" not in results and not (out / "uav.gpkg").exists()


def test_flight_log_dates_become_capture_times(tmp_path, s2_rgb):
    from geoloc.uav.visloc import logged_time

    _visloc(tmp_path, s2_rgb)
    f1, _ = load_region(tmp_path, "01").frames
    assert f1.time == "2022-01-01T00:00:00+00:00"
    assert logged_time("2021:10:20 10:11:09") == "2021-10-20T10:11:09+00:00"
    assert logged_time("2021/10/20 10:11:09") == "2021-10-20T10:11:09+00:00"
    assert logged_time("2021-10-20T10:11:09+02:00") == "2021-10-20T10:11:09+02:00"
    assert logged_time("") is None and logged_time("yesterday") is None
    from geoloc.config.protocol import resolve_protocol
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    protocol = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift", "localize.crop_size": 256})
    result = run_uav(tmp_path, tmp_path / "out", protocol, options=RunOptions(device="cpu"))
    assert {r["key"]: r.get("time") for r in result.records} == {
        "01/01_0001.JPG": "2022-01-01T00:00:00+00:00",
        "01/01_0002.JPG": "2022-01-01T00:00:00+00:00",
    }


def test_frames_in_sub_folders_or_with_another_extension_keep_their_own_keys(tmp_path, s2_rgb):
    _visloc(tmp_path, s2_rgb)
    for rel in ("a/x.jpg", "b/x.jpg", "x.png"):
        (tmp_path / "01" / "drone" / rel).parent.mkdir(parents=True, exist_ok=True)
        save_jpg(tmp_path / "01" / "drone" / rel, s2_rgb[:320, :320])
    (tmp_path / "01" / "01.csv").write_text(
        "num,filename,lat,lon\n1,a/x.jpg,30.005,120.004\n2,b/x.jpg,30.005,120.004\n3,x.png,30.005,120.004\n"
        "4,drone/x.png,30.005,120.004\n"
    )
    region = load_region(tmp_path, "01")
    assert [f.key for f in region.frames] == ["01/a/x.jpg", "01/b/x.jpg", "01/x.png", "01/x.png"]
    assert len({f.path for f in region.frames[:3]}) == 3
