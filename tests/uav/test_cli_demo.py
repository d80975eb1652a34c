import hashlib
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner
from uav_builders import build_release

from geoloc.cli.main import app
from geoloc.demo.uav import DemoConfig, MapImage, camera_rotation, demo_config, ensure_demo, view_centre
from geoloc.uav.region import load_region


@pytest.fixture(scope="module")
def small_map(s2_rgb):
    """A real-image map in Web Mercator (Sentinel-2 pixels placed at 1 m, as a high-resolution stand-in)."""
    left, top = 12_000_000.0, 4_000_000.0
    return MapImage(s2_rgb, (left, top - 900.0, left + 900.0, top), "test-s2")


def _digest(folder):
    h = hashlib.sha1()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix != ".xlsx":  # xlsx embeds a creation time
            h.update(p.relative_to(folder).as_posix().encode() + p.read_bytes())
    return h.hexdigest()


def test_demo_is_deterministic_and_read_by_the_release_reader(tmp_path, small_map):
    cfg = DemoConfig(region="Mini", n_frames=3, frame_size=160, frame_gsd_factor=1.0, tile_downsample=1)
    a = ensure_demo(cfg, root=tmp_path / "a", mp=small_map)
    b = ensure_demo(cfg, root=tmp_path / "b", mp=small_map)
    assert a.name == b.name and _digest(a) == _digest(b)
    assert ensure_demo(cfg, root=tmp_path / "a", mp=small_map) == a  # cached
    region = load_region(a, "Mini")
    assert region.warnings == [] and len(region.frames) == 3
    f = region.frames[0]
    assert f.gps_source == "table" and f.truth_px is not None and f.truth_lonlat is not None
    from geoloc.uav.exif import read_gps

    lon, lat, alt = read_gps(f.path)
    assert lon == pytest.approx(f.lon, abs=1e-7) and lat == pytest.approx(f.lat, abs=1e-7)
    # pxGT (release convention) and location_with_dem agree through the tile table
    tile = region.tiles.select(f.id, f.lon, f.lat)
    back = tile.release_pixel_to_lonlat(*f.truth_px)
    assert abs(back[0] - f.truth_lonlat[0]) < 2e-5 and abs(back[1] - f.truth_lonlat[1]) < 2e-5


def test_view_centre_follows_the_release_formula():
    """The simulated camera obeys the release's view-centre model: forward h·tan(pitch), lateral h·tan(roll)."""
    h = 400.0
    C = np.array([0.0, 0.0, h])
    for yaw, pitch, roll in ((0, 5, 0), (90, 5, 0), (30, 0, 4), (200, -3, 0)):
        e, n = view_centre(camera_rotation(yaw, pitch, roll), C)
        y = math.radians(yaw)
        dx, dy = h * math.tan(math.radians(pitch)), h * math.tan(math.radians(roll))
        assert e == pytest.approx(dx * math.sin(y) - dy * math.cos(y), abs=1e-6)
        assert n == pytest.approx(dx * math.cos(y) + dy * math.sin(y), abs=1e-6)


def test_cli_json_and_unknown_region(tmp_path, s2_rgb):
    build_release(tmp_path / "data", s2_rgb, region="MiniRegion", n_frames=1)
    broken = build_release(tmp_path / "data", s2_rgb, region="Broken", n_frames=1)
    (broken / "tiles.json").write_text("{not json")
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "uav",
            "--aligner",
            "sift",
            "--data",
            str(tmp_path / "data"),
            "--format",
            "json",
            "--out",
            str(tmp_path / "out"),
            "--crop-size",
            "256",
            "--device",
            "cpu",
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    s = out["regions"]["MiniRegion"]
    assert s["frames"] == 1 and out["aligner"] == "sift" and "Broken" not in out["regions"]
    assert any(w.startswith("Broken: region skipped") and "not valid JSON" in w for w in out["warnings"])
    rec = json.loads((tmp_path / "out" / "frames.jsonl").read_text().splitlines()[0])
    assert rec["crop"][2:] == [256, 256] and rec["status"] in ("localized", "weak", "not_localized")
    res = runner.invoke(app, ["uav", "--data", str(tmp_path / "data"), "--region", "CuiJiaQiao"])
    assert res.exit_code == 1 and "unknown region 'CuiJiaQiao'" in res.output and "Broken, MiniRegion" in res.output


@pytest.mark.parametrize("name", ["CuiJiaQiao", "anyangriver"])
def test_a_real_region_without_data_is_an_error_naming_data_and_the_demo(run_cli, name, tmp_path):
    res = run_cli(["uav", "--region", name, "--out", tmp_path / "out"])
    assert res.exit_code == 1
    demo = demo_config().region
    assert "UAVLoc-M3 region" in res.stderr and "--data" in res.stderr and demo in res.stderr
    assert not (tmp_path / "out").exists()
