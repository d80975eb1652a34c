"""Basemaps read by windows: GDAL rasters (with and without overviews) and XYZ tile folders."""

import math

import cv2
import numpy as np
import pytest
import rasterio

from geoloc.errors import InputError
from geoloc.georef.basemap import CHUNK_PX, metres_per_unit, open_basemap
from geoloc.georef.transform import xyz_tile_affine, xyz_tile_bounds
from geoloc.sampledata import sentinel2_band

Z, ROW, COL, N_ROWS, N_COLS = 12, 1580, 1204, 3, 4


def _s2_rgb(rows: int, cols: int) -> np.ndarray:
    """Real Sentinel-2 pixels (rows, cols, 3) uint8 ≥ 1 (0 is nodata)."""
    bands = []
    for b in ("B04", "B03", "B02"):
        with rasterio.open(sentinel2_band(b)) as ds:
            a = ds.read(1, window=((0, rows), (0, cols))).astype(np.float32)
        lo, hi = np.percentile(a, (1, 99))
        bands.append(np.clip((a - lo) / (hi - lo), 0, 1) * 254 + 1)
    return np.stack(bands, axis=-1).round().astype(np.uint8)


def _write_tif(path, rgb, transform, crs="EPSG:3857", overviews=()):
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=rgb.shape[1],
        height=rgb.shape[0],
        count=3,
        dtype="uint8",
        crs=crs,
        transform=transform,
        nodata=0,
        tiled=True,
    ) as ds:
        ds.write(rgb.transpose(2, 0, 1))
        if overviews:
            ds.build_overviews(list(overviews), rasterio.enums.Resampling.average)
    return path


@pytest.fixture(scope="module")
def xyz(tmp_path_factory):
    """The same pixels as a GeoTIFF and as an XYZ folder (zoom 12 PNG tiles, one missing; zoom 11 from them)."""
    root = tmp_path_factory.mktemp("xyz")
    rgb = _s2_rgb(N_ROWS * 256, N_COLS * 256)
    tif = _write_tif(root / "mosaic.tif", rgb, xyz_tile_affine(Z, ROW, COL, N_ROWS, N_COLS, N_COLS * 256, N_ROWS * 256))
    tiles = root / "tiles"
    for i in range(N_ROWS):
        for j in range(N_COLS):
            if (i, j) == (2, 3):
                continue  # a missing tile reads as nodata
            (tiles / str(Z) / str(COL + j)).mkdir(parents=True, exist_ok=True)
            tile = rgb[i * 256 : (i + 1) * 256, j * 256 : (j + 1) * 256]
            cv2.imwrite(str(tiles / str(Z) / str(COL + j) / f"{ROW + i}.png"), cv2.cvtColor(tile, cv2.COLOR_RGB2BGR))
    half = cv2.resize(rgb, (N_COLS * 128, N_ROWS * 128), interpolation=cv2.INTER_AREA)
    for j in range(N_COLS // 2):  # zoom 11 (ROW, COL even): tile (ROW/2, COL/2 + j) = zoom-12 rows 0–1, cols 2j, 2j+1
        (tiles / str(Z - 1) / str(COL // 2 + j)).mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(tiles / str(Z - 1) / str(COL // 2 + j) / f"{ROW // 2}.png"),
            cv2.cvtColor(half[:256, j * 256 : (j + 1) * 256], cv2.COLOR_RGB2BGR),
        )
    return root, rgb, tif, tiles


def test_an_xyz_folder_reads_as_the_raster_its_tiles_were_cut_from(xyz, tmp_path):
    _, rgb, tif, tiles = xyz
    folder = open_basemap(tiles, tmp_path)
    raster = open_basemap(tif)
    assert [round(math.log2(lv.transform.a / folder.levels[0].transform.a)) for lv in folder.levels] == [0, 1]
    assert (tmp_path / f"basemap-z{Z}.vrt").is_file() and (tmp_path / f"basemap-z{Z - 1}.vrt").is_file()
    fine = folder.levels[0]
    assert fine.crs.to_epsg() == 3857
    np.testing.assert_allclose(fine.bounds, xyz_tile_bounds(Z, ROW, COL, N_ROWS, N_COLS))
    # A region straddling tile borders, read at native resolution and at a quarter of it.
    w, s, e, n = xyz_tile_bounds(Z, ROW, COL, 2, 3)
    for shape in ((512, 768), (128, 192)):
        g_folder, ok_folder = folder.read_region(fine, (w, s, e, n), shape)
        g_tif, ok_tif = raster.read_region(raster.levels[0], (w, s, e, n), shape)
        assert ok_folder.all() and ok_tif.all()
        np.testing.assert_allclose(g_folder, g_tif, atol=1e-3)
    expected = 0.299 * rgb[:512, :768, 0] + 0.587 * rgb[:512, :768, 1] + 0.114 * rgb[:512, :768, 2]
    np.testing.assert_allclose(folder.read_region(fine, (w, s, e, n), (512, 768))[0], expected, atol=1e-3)
    # The missing tile (last row, last column) is nodata; so is what lies beyond the mosaic.
    _, ok = folder.read_region(fine, fine.bounds, (N_ROWS * 64, N_COLS * 64))
    assert not ok[128:, 192:].any() and ok[:128].all() and ok[128:, :192].all()
    wide = (fine.bounds[0] - (e - w), fine.bounds[1], fine.bounds[2], fine.bounds[3])
    _, ok = folder.read_region(fine, wide, (N_ROWS * 64, (N_COLS + 3) * 64))
    assert not ok[:, : 3 * 64 - 1].any() and ok[:128, 3 * 64 + 1 :].all()


def test_the_level_read_is_the_coarsest_fine_enough(xyz, tmp_path):
    _, _, _, tiles = xyz
    bm = open_basemap(tiles, tmp_path)
    x, y = (bm.bounds[0] + bm.bounds[2]) / 2, (bm.bounds[1] + bm.bounds[3]) / 2
    fine_m = bm.pixel_m(bm.levels[0], x, y)
    lat = math.degrees(math.atan(math.sinh(y / 6378137.0)))
    assert fine_m == pytest.approx(2 * math.pi * 6378137.0 / 2**Z / 256 * math.cos(math.radians(lat)), rel=2e-3)
    assert bm.level_for(fine_m * 1.5, x, y) is bm.levels[0]
    assert bm.level_for(fine_m * 2.5, x, y) is bm.levels[1]
    assert bm.level_for(fine_m / 3, x, y) is bm.levels[0]  # nothing finer: the finest


def test_overviews_serve_coarse_reads(xyz, tmp_path):
    _, rgb, _, _ = xyz
    T = xyz_tile_affine(Z, ROW, COL, N_ROWS, N_COLS, N_COLS * 256, N_ROWS * 256)
    plain = open_basemap(_write_tif(tmp_path / "plain.tif", rgb, T))
    ovr = open_basemap(_write_tif(tmp_path / "ovr.tif", rgb, T, overviews=(2, 4)))
    region = plain.levels[0].bounds
    a, _ = plain.read_region(plain.levels[0], region, (96, 128))
    b, _ = ovr.read_region(ovr.levels[0], region, (96, 128))
    assert 0 < np.abs(a - b).max() and np.abs(a - b).mean() < 1.0  # another source, the same averages
    from geoloc.georef.basemap import _Reader

    with _Reader(ovr.levels[0], 8.0) as reader:
        assert reader.factor == 4
    with _Reader(plain.levels[0], 8.0) as reader:
        assert reader.factor == 1


def test_reads_go_in_chunks_that_do_not_grow_with_the_region(xyz, tmp_path, monkeypatch):
    _, rgb, tif, _ = xyz
    bm = open_basemap(tif)
    from geoloc.georef import basemap as mod

    seen = []
    real = mod._Reader.read

    def spy(self, win, shape):
        seen.append((win[2] - win[0], win[3] - win[1]))
        return real(self, win, shape)

    monkeypatch.setattr(mod, "CHUNK_PX", 300)
    monkeypatch.setattr(mod._Reader, "read", spy)
    whole, ok = bm.read_region(bm.levels[0], bm.levels[0].bounds, (N_ROWS * 128, N_COLS * 128))
    assert len(seen) > 4 and max(max(s) for s in seen) <= 300 + 1e-6 and ok.all()
    monkeypatch.setattr(mod, "CHUNK_PX", CHUNK_PX)
    once, _ = bm.read_region(bm.levels[0], bm.levels[0].bounds, (N_ROWS * 128, N_COLS * 128))
    np.testing.assert_allclose(whole, once, atol=0.51)


def test_ground_metres_per_crs_unit():
    kx, ky = metres_per_unit("EPSG:32618", 445000.0, 4170000.0)
    assert kx == pytest.approx(1.0, abs=2e-3) and ky == pytest.approx(1.0, abs=2e-3)
    y60 = 6378137.0 * math.asinh(math.tan(math.radians(60.0)))
    kx, ky = metres_per_unit("EPSG:3857", 0.0, y60)
    assert kx == pytest.approx(0.5, rel=5e-3) and ky == pytest.approx(0.5, rel=5e-3)


def test_a_basemap_that_is_not_there_or_holds_no_tiles(tmp_path):
    with pytest.raises(InputError, match="basemap not found"):
        open_basemap(tmp_path / "nope.tif")
    (tmp_path / "empty" / "12").mkdir(parents=True)
    with pytest.raises(InputError, match="no XYZ tiles"):
        open_basemap(tmp_path / "empty")
