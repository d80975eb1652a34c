"""GeoRaster: opening real and generated rasters, windowed reads, world files, coordinates."""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest
import rasterio
import rasterio.transform
from affine import Affine
from pyproj import CRS, Transformer
from rasterio.windows import Window

from geoloc.errors import GeoreferenceError, InputError
from geoloc.georef.raster import GeoRaster

UTM18 = CRS.from_epsg(32618)


@pytest.mark.parametrize("which", ["s2_path", "l8_path"])
def test_open_real_rasters_match_rasterio(request, which):
    path = request.getfixturevalue(which)
    r = GeoRaster.open(path)
    with rasterio.open(path) as ds:
        assert r.transform == ds.transform
        assert CRS.from_user_input(r.crs).equals(CRS.from_wkt(ds.crs.to_wkt()))
        assert (r.width, r.height, r.count, r.dtype, r.nodata) == (
            ds.width,
            ds.height,
            ds.count,
            ds.dtypes[0],
            ds.nodata,
        )
        assert r.bounds == pytest.approx(tuple(ds.bounds), abs=1e-9)
        window = (100, 200, 64, 48)
        np.testing.assert_array_equal(r.read(window), ds.read(window=Window(*window)))
    assert r.georeferenced


def test_pixel_to_lonlat_matches_pyproj(s2_path):
    r = GeoRaster.open(s2_path)
    u, v = np.array([0.0, 100.25, 1932.0]), np.array([0.0, 50.5, 1946.0])
    lon, lat = r.pixel_to_lonlat(u, v)
    xs, ys = rasterio.transform.xy(r.transform, v, u)  # pixel centres
    lon_e, lat_e = Transformer.from_crs(32618, 4326, always_xy=True).transform(np.array(xs), np.array(ys))
    np.testing.assert_allclose(lon, lon_e, atol=1e-9)
    np.testing.assert_allclose(lat, lat_e, atol=1e-9)
    u2, v2 = r.lonlat_to_pixel(lon, lat)
    np.testing.assert_allclose(u2, u, atol=1e-6)
    np.testing.assert_allclose(v2, v, atol=1e-6)


def test_crop_of_moderate_file_equals_slice_of_full_read(write_geotiff):
    rng = np.random.default_rng(0)
    arr = rng.integers(0, 60000, (2, 900, 1100), dtype=np.uint16)
    T = Affine(10.0, 0.0, 435730.0, 0.0, -10.0, 4179460.0)
    path = write_geotiff(arr, T, "EPSG:32618", tiled=True, blockxsize=256, blockysize=256)
    r = GeoRaster.open(path)
    full = r.read()
    np.testing.assert_array_equal(full, arr)
    crop = r.crop(333, 121, 300, 200)
    np.testing.assert_array_equal(crop.array, arr[:, 121:321, 333:633])
    assert crop.transform == T @ Affine.translation(333, 121)
    # The crop's keypoint (0, 0) is the full raster's keypoint (333, 121).
    np.testing.assert_allclose(crop.pixel_to_crs(0, 0), r.pixel_to_crs(333, 121), atol=1e-9)
    np.testing.assert_array_equal(r.read((333, 121, 300, 200), bands=[2]), arr[1:2, 121:321, 333:633])


def test_crop_of_huge_geotiff_reads_only_the_window(tmp_path):
    # 40000×40000 uint16 = 3.2 GB if read whole; sparse tiles keep the file tiny.
    size, T = 40000, Affine(0.5, 0.0, 600000.0, 0.0, -0.5, 4000000.0)
    patch = np.random.default_rng(3).integers(1, 60000, (1, 1024, 1024), dtype=np.uint16)
    path = tmp_path / "huge.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=size,
        height=size,
        count=1,
        dtype="uint16",
        crs="EPSG:32618",
        transform=T,
        tiled=True,
        blockxsize=512,
        blockysize=512,
        compress="deflate",
        sparse_ok=True,
        BIGTIFF="YES",
    ) as ds:
        ds.write(patch, window=Window(30000, 20480, 1024, 1024))
    assert path.stat().st_size < 20e6
    r = GeoRaster.open(path)
    tracemalloc.start()
    try:
        crop = r.crop(30000 - 100, 20480 + 50, 1024, 1024)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 50e6
    assert crop.array.shape == (1, 1024, 1024)
    np.testing.assert_array_equal(crop.array[:, :974, 100:], patch[:, 50:, :924])
    assert (crop.array[:, :, :100] == 0).all()
    assert crop.transform == T @ Affine.translation(29900, 20530)


def test_read_out_shape_matches_rasterio_resampling(s2_path):
    r = GeoRaster.open(s2_path)
    out = r.read((0, 0, 400, 400), out_shape=(100, 100))
    with rasterio.open(s2_path) as ds:
        exp = ds.read(
            window=Window(0, 0, 400, 400), out_shape=(1, 100, 100), resampling=rasterio.enums.Resampling.bilinear
        )
    np.testing.assert_array_equal(out, exp)


def test_read_rejects_bad_windows_and_bands(s2_path):
    r = GeoRaster.open(s2_path)
    for window in [(-1, 0, 10, 10), (0, 0, 0, 10), (1930, 0, 10, 10)]:
        with pytest.raises(InputError):
            r.read(window)
    with pytest.raises(InputError):
        r.read((0, 0, 10, 10), bands=[2])


def test_crop_clamps_by_shifting_inside():
    arr = np.arange(50 * 40, dtype=np.int32).reshape(40, 50)
    r = GeoRaster.from_array(arr, Affine(2, 0, 0, 0, -2, 100), "EPSG:32618")
    c = r.crop(45, -3, 10, 10)
    assert (c.width, c.height) == (10, 10)
    np.testing.assert_array_equal(c.array[0], arr[0:10, 40:50])
    assert c.transform == r.transform @ Affine.translation(40, 0)
    big = r.crop(0, 0, 80, 80)
    assert (big.width, big.height) == (50, 40)
    with pytest.raises(InputError):
        r.crop(45, 0, 10, 10, clamp=False)


@pytest.mark.parametrize("size", [10, 11])
def test_crop_centered_centre_pixel(size):
    arr = np.arange(100 * 100, dtype=np.int32).reshape(100, 100)
    r = GeoRaster.from_array(arr)
    c = r.crop_centered(40, 60, size)
    col_off, row_off = int(c.transform.c), int(c.transform.f)  # identity transform: offsets in pixels
    # The crop's centre keypoint ((size-1)/2, (size-1)/2) lies within half a pixel of (40, 60).
    assert abs(col_off + (size - 1) / 2 - 40) <= 0.5 and abs(row_off + (size - 1) / 2 - 60) <= 0.5
    np.testing.assert_array_equal(c.array[0], arr[row_off : row_off + size, col_off : col_off + size])


def test_from_array_shapes():
    assert GeoRaster.from_array(np.zeros((5, 7), np.uint8)).count == 1
    r = GeoRaster.from_array(np.zeros((3, 5, 7), np.uint8))
    assert (r.count, r.height, r.width) == (3, 5, 7)
    assert not r.georeferenced
    with pytest.raises(InputError):
        GeoRaster.from_array(np.zeros((2, 0, 3)))
    with pytest.raises(GeoreferenceError):
        r.pixel_to_crs(0, 0)


def test_valid_mask_nodata_and_nan():
    arr = np.array([[[1.0, np.nan], [0.0, 5.0]], [[1.0, 2.0], [0.0, np.inf]]])
    r = GeoRaster.from_array(arr, nodata=0.0)
    np.testing.assert_array_equal(r.valid_mask(arr), [[True, False], [False, False]])


# ---------------------------------------------------------------------- world files and sidecars
WORLD_T = Affine(0.6, 0.0, 250000.0, 0.0, -0.6, 4400000.0)


def _write_world(path, T):
    # World file lines A, D, B, E, C, F; C/F are the centre of the top-left pixel.
    cx, cy = T @ (0.5, 0.5)
    path.write_text("\n".join(f"{v:.10f}" for v in (T.a, T.d, T.b, T.e, cx, cy)) + "\n")


def _write_image(path, shape=(60, 80)):
    img = np.random.default_rng(4).integers(0, 255, shape, dtype=np.uint8)
    assert cv2.imwrite(str(path), img)
    return img


@pytest.mark.parametrize(
    "image_ext,world_ext", [(".jpg", ".jgw"), (".png", ".pgw"), (".png", ".wld"), (".jpg", ".wld")]
)
def test_world_file_with_prj(tmp_path, image_ext, world_ext):
    img = tmp_path / f"tile{image_ext}"
    _write_image(img)
    _write_world(tmp_path / f"tile{world_ext}", WORLD_T)
    (tmp_path / "tile.prj").write_text(UTM18.to_wkt("WKT1_ESRI"))
    r = GeoRaster.open(img)
    assert r.transform.almost_equals(WORLD_T, precision=1e-9)
    assert r.crs.to_epsg() == 32618
    assert r.georeferenced
    assert r.read().shape == (1, 60, 80)


def test_world_file_without_prj_takes_crs_argument(tmp_path):
    img = tmp_path / "tile.png"
    _write_image(img)
    _write_world(tmp_path / "tile.pgw", WORLD_T)
    r = GeoRaster.open(img)
    assert r.crs is None and not r.georeferenced
    with pytest.raises(GeoreferenceError):
        r.require_georeference()
    assert GeoRaster.open(img, crs=32618).crs.to_epsg() == 32618


def _pam(srs: CRS, T: Affine | None = None) -> str:
    gt = f"<GeoTransform>{T.c}, {T.a}, {T.b}, {T.f}, {T.d}, {T.e}</GeoTransform>" if T is not None else ""
    wkt = srs.to_wkt().replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return f'<PAMDataset><SRS dataAxisToSRSAxisMapping="1,2">{wkt}</SRS>{gt}</PAMDataset>'


def test_crs_from_aux_xml_with_world_file(tmp_path):
    img = tmp_path / "tile.jpg"
    _write_image(img)
    _write_world(tmp_path / "tile.jgw", WORLD_T)
    (tmp_path / "tile.jpg.aux.xml").write_text(_pam(UTM18))
    r = GeoRaster.open(img)
    assert r.transform.almost_equals(WORLD_T, precision=1e-9)
    assert r.crs.equals(UTM18)


def test_geotransform_and_crs_from_aux_xml_alone(tmp_path):
    img = tmp_path / "tile.png"
    _write_image(img)
    (tmp_path / "tile.png.aux.xml").write_text(_pam(CRS.from_epsg(3857), WORLD_T))
    r = GeoRaster.open(img)
    assert r.transform.almost_equals(WORLD_T, precision=1e-9)
    assert r.crs.to_epsg() == 3857


def test_unreadable_prj_is_a_georeference_error(tmp_path):
    img = tmp_path / "tile.png"
    _write_image(img)
    _write_world(tmp_path / "tile.pgw", WORLD_T)
    (tmp_path / "tile.prj").write_text("this is not a projection")
    with pytest.raises(GeoreferenceError) as info:
        GeoRaster.open(img)
    assert info.value.path.endswith("tile.prj")


def test_multiband_png_reads_bands_first(tmp_path):
    img = tmp_path / "rgb.png"
    bgr = np.random.default_rng(5).integers(0, 255, (30, 40, 3), dtype=np.uint8)
    cv2.imwrite(str(img), bgr)
    r = GeoRaster.open(img)
    assert (r.count, r.height, r.width, r.dtype) == (3, 30, 40, "uint8")
    np.testing.assert_array_equal(np.moveaxis(r.read(), 0, 2), bgr[..., ::-1])


# ---------------------------------------------------------------------- corner lat/lon and XYZ tiles
def test_from_corner_latlon_mercator_and_linear_differ_in_the_middle():
    img = np.zeros((1000, 1000), np.uint8)
    tl, br = (60.5, 24.0), (59.5, 25.0)
    merc = GeoRaster.from_corner_latlon(img, *tl, *br, mode="mercator")
    lin = GeoRaster.from_corner_latlon(img, *tl, *br, mode="linear")
    for r in (merc, lin):  # outer corners exact in both modes
        lon, lat = r.pixel_to_lonlat([-0.5, 999.5], [-0.5, 999.5])
        np.testing.assert_allclose(lon, [24.0, 25.0], atol=1e-9)
        np.testing.assert_allclose(lat, [60.5, 59.5], atol=1e-9)
    _, lat_lin = lin.pixel_to_lonlat(499.5, 499.5)
    assert float(lat_lin) == pytest.approx(60.0, abs=1e-9)
    _, lat_merc = merc.pixel_to_lonlat(499.5, 499.5)
    to_m = Transformer.from_crs(4326, 3857, always_xy=True)
    y_mid = (to_m.transform(24.0, 60.5)[1] + to_m.transform(24.0, 59.5)[1]) / 2
    assert float(lat_merc) == pytest.approx(
        Transformer.from_crs(3857, 4326, always_xy=True).transform(0, y_mid)[1], abs=1e-9
    )
    assert float(lat_merc) > 60.0 + 1e-3  # Mercator stretches north: the middle row is north of the mean


def test_from_xyz_tiles_matches_tile_math(tmp_path):
    import math

    z, row, col, nr, nc = 14, 4700, 9200, 3, 4
    r = GeoRaster.from_xyz_tiles(np.zeros((nr * 300, nc * 300), np.uint8), z, row, col, nr, nc)
    n = 2**z
    lon, lat = r.pixel_to_lonlat([-0.5, nc * 300 - 0.5], [-0.5, nr * 300 - 0.5])
    np.testing.assert_allclose(lon, [col / n * 360 - 180, (col + nc) / n * 360 - 180], atol=1e-9)
    lat_e = [math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * rr / n)))) for rr in (row, row + nr)]
    np.testing.assert_allclose(lat, lat_e, atol=1e-9)
    assert r.crs.to_epsg() == 3857
