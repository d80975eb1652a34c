import json
import math
from pathlib import Path

import numpy as np
import pytest
from pyproj import Transformer
from uav_builders import CM_TILES, build_release, save_jpg

from geoloc.errors import ConfigError, GeoreferenceError, InputError
from geoloc.uav.tiles import TileSet, TileSpec, load_table, open_tile, parse_id_ranges, shipped_table


def test_parse_id_ranges():
    assert parse_id_ranges("1517~1653,3310~3459") == [(1517, 1653), (3310, 3459)]
    assert parse_id_ranges("1497~1517,3459~3515,4986~5191") == [(1497, 1517), (3459, 3515), (4986, 5191)]
    assert parse_id_ranges("AnYangRiver") == []
    assert parse_id_ranges("12~x") == []


def test_shipped_table_is_web_mercator_native():
    """Independent check of the table: each tile's pixel size is a Bing zoom 17/18 Web-Mercator pixel
    (2·20037508.34 m / (256·2^z)), as the release says the tiles were exported. AnYang/CuiJiaQiao agree
    to 0.02 %, the Chongming tiles to 0.4 % (their corners were picked by hand)."""
    table = shipped_table()
    assert set(table) == {"AnYangRiver", "CuiJiaQiao", "Chongmingdao"}
    assert len(table["Chongmingdao"]) == 11
    zooms = {"AnYangRiver": 17, "CuiJiaQiao": 17, "Chongmingdao": 18}
    for region, specs in table.items():
        for s in specs:
            deg_per_px = (s.br_lon - s.tl_lon) / s.width
            assert deg_per_px == pytest.approx(360.0 / (256 * 2 ** zooms[region]), rel=5e-3), (region, s.key)
            # Latitude: the Mercator y span per pixel matches the same zoom (the tiles are Mercator-native).
            merc = Transformer.from_crs(4326, 3857, always_xy=True)
            _, y0 = merc.transform(s.tl_lon, s.tl_lat)
            _, y1 = merc.transform(s.br_lon, s.br_lat)
            assert (y0 - y1) / s.height == pytest.approx(
                2 * 20037508.342789244 / (256 * 2 ** zooms[region]), rel=5e-3
            ), (region, s.key)


def test_gps_to_pixel_matches_independent_pyproj_math(tmp_path, s2_rgb):
    folder = build_release(tmp_path, s2_rgb)
    specs = load_table(folder / "tiles.json")["MiniRegion"]
    tile = open_tile(folder / "satellite" / "MiniRegion.jpg", specs)
    spec = specs[0]
    merc = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    x0, y0 = merc.transform(spec.tl_lon, spec.tl_lat)
    x1, y1 = merc.transform(spec.br_lon, spec.br_lat)
    rng = np.random.default_rng(3)
    for _ in range(20):
        lon = rng.uniform(spec.tl_lon, spec.br_lon)
        lat = rng.uniform(spec.br_lat, spec.tl_lat)
        x, y = merc.transform(lon, lat)
        u_ref = (x - x0) / (x1 - x0) * spec.width - 0.5  # keypoint (pixel-centre) convention
        v_ref = (y0 - y) / (y0 - y1) * spec.height - 0.5
        u, v = tile.raster.lonlat_to_pixel(lon, lat)
        assert float(u) == pytest.approx(u_ref, abs=1e-6)
        assert float(v) == pytest.approx(v_ref, abs=1e-6)
    # The release's own linear-latitude mapping differs from the Mercator one by a fraction of a pixel here.
    lx, ly = spec.linear_pixel(lon, lat)
    assert abs(lx - 0.5 - float(u)) < 1e-6 and abs(ly - 0.5 - float(v)) < 1.0


def test_release_pixel_to_lonlat_inverts_the_release_convention(tmp_path, s2_rgb):
    folder = build_release(tmp_path, s2_rgb)
    spec = load_table(folder / "tiles.json")["MiniRegion"][0]
    tile = open_tile(folder / "satellite" / "MiniRegion.jpg", [spec])
    lon, lat = 113.8031, 36.1473
    x, y = spec.linear_pixel(lon, lat)
    back = tile.release_pixel_to_lonlat(int(x), int(y))
    # int() truncation: within one pixel (~2.3e-5° here) of the original point
    assert abs(back[0] - lon) <= (spec.br_lon - spec.tl_lon) / spec.width
    assert abs(back[1] - lat) <= (spec.tl_lat - spec.br_lat) / spec.height


def _cm_tileset(tmp_path, s2_rgb) -> TileSet:
    folder = build_release(tmp_path, s2_rgb, region="Chongmingdao", chongming=True)
    return TileSet.from_folder(folder / "satellite", load_table(folder / "tiles.json")["Chongmingdao"])


def test_tile_selection_by_id_range_then_bounds(tmp_path, s2_rgb):
    ts = _cm_tileset(tmp_path, s2_rgb)
    a, b = list(CM_TILES)
    assert [t.name for t in ts.tiles] == sorted(CM_TILES)
    in_a = (121.475, 31.615)
    in_b = (121.485, 31.615)
    assert ts.select(1500, *in_a).name == a
    assert ts.select(3400, *in_b).name == b
    # 1517 ends one name and starts the other: the GPS decides
    assert ts.select(1517, *in_a).name == a
    assert ts.select(1517, *in_b).name == b
    # an id served by tile a whose GPS lies in tile b: by bounds
    assert ts.select(1500, *in_b).name == b
    # no id at all: bounds only
    assert ts.select(None, *in_b).name == b
    with pytest.raises(InputError, match="outside every tile"):
        ts.select(1500, 121.60, 31.615)


def test_ungeoreferenced_tile_without_table_entry_fails_clearly(tmp_path, s2_rgb):
    p = save_jpg(tmp_path / "satellite" / "9999~10000.jpg", s2_rgb[:64, :64])
    with pytest.raises(GeoreferenceError, match="no entry in the tile table"):
        open_tile(p, shipped_table()["Chongmingdao"])
    ts = TileSet.from_folder(tmp_path / "satellite", shipped_table()["Chongmingdao"])
    assert ts.tiles == [] and "9999~10000.jpg" in ts.problems
    with pytest.raises(InputError, match="no usable satellite tile"):
        ts.select(9999, 121.5, 31.6)


def test_world_file_overrides_the_table(tmp_path, s2_rgb):
    """A tile georeferenced by its own world file + .prj is used as is, whatever the table says."""
    p = save_jpg(tmp_path / "AnYangRiver.jpg", s2_rgb[:100, :200])
    p.with_suffix(".jgw").write_text("10\n0\n0\n-10\n500005\n4000005\n")
    p.with_suffix(".prj").write_text("EPSG:32650")
    tile = open_tile(p, shipped_table()["AnYangRiver"])
    assert tile.spec is None
    assert tile.raster.transform.c == pytest.approx(500000.0)
    assert tile.raster.crs.to_epsg() == 32650


def test_bad_tables(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"format": "other", "regions": {}}))
    with pytest.raises(ConfigError):
        load_table(p)
    p.write_text(json.dumps({"format": "geoloc-uav-tiles/1", "regions": {"R": {"tiles": [{"key": "R"}]}}}))
    with pytest.raises(ConfigError, match="incomplete"):
        load_table(p)
    with pytest.raises(ConfigError, match="match rule"):
        TileSpec("k", "glob", 1, 1, 0, 2, 10, 10).matches(tmp_path / "k.jpg")
    assert math.isclose(TileSpec("k", "stem", 1, 1, 0, 2, 10, 10).linear_pixel(1.5, 0.5)[0], 5.0)


def test_large_untiled_tiles_are_read_from_a_tiled_copy(tmp_path, s2_rgb, monkeypatch):
    """A baseline JPEG (one-row blocks) is copied once to a tiled GeoTIFF with the same georeferencing."""
    import rasterio

    from geoloc.uav import tiles as tiles_mod

    monkeypatch.setenv("GEOLOC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(tiles_mod, "TILED_COPY_MIN_PIXELS", 100 * 100)
    monkeypatch.setattr(tiles_mod, "_STRIP_ROWS", 96)  # several strips for a 400-row tile
    folder = build_release(tmp_path, s2_rgb)
    specs = load_table(folder / "tiles.json")["MiniRegion"]
    tile = open_tile(folder / "satellite" / "MiniRegion.jpg", specs)
    r = tile.reader()
    assert r.path != tile.raster.path and r.path.endswith(".tif")
    assert r.transform == tile.raster.transform and r.crs == tile.raster.crs
    with rasterio.open(r.path) as ds:
        assert ds.block_shapes[0] == (512, 512) and ds.crs is not None
    a = tile.raster.read((37, 150, 200, 211)).astype(int)
    b = r.read((37, 150, 200, 211)).astype(int)
    assert np.abs(a - b).mean() < 2.0  # JPEG q95 re-encoding
    assert tile.reader() is r
    mtime = Path(r.path).stat().st_mtime_ns
    again = open_tile(folder / "satellite" / "MiniRegion.jpg", specs).reader()
    assert again.path == r.path and Path(r.path).stat().st_mtime_ns == mtime  # cached, not rewritten
    monkeypatch.setattr(tiles_mod, "TILED_COPY_MIN_PIXELS", 10**9)
    small = open_tile(folder / "satellite" / "MiniRegion.jpg", specs)
    assert small.reader() is small.raster
