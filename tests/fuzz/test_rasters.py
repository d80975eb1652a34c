"""Fuzzed rasters: random bytes, truncated or corrupted real encodings (GeoTIFF, JPEG, PNG, JP2) and random world
files / .prj sidecars through ``GeoRaster.open``, windowed reads and ``prepare_image``: a RasterReadError (or
another GeolocError) or valid pixels, never another exception, a hang, or a written file."""

import math
from pathlib import Path

import numpy as np
import pytest
from fuzzing import FUZZ, clean_call, snapshot, written
from hypothesis import given
from hypothesis import strategies as st

from geoloc.errors import GeolocError
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image

SUFFIXES = [".tif", ".jpg", ".png", ".jp2", ".vrt", ".img", ".bin", ""]


@pytest.fixture(scope="module")
def encoded(tmp_path_factory, s2_path):
    """Real pixels (a Sentinel-2 window, as 1 and 3 bands) encoded in every format the readers meet."""
    import cv2
    import rasterio

    folder = tmp_path_factory.mktemp("enc")
    win = GeoRaster.open(s2_path).crop(700, 600, 96, 80)
    gray = prepare_image(win).image
    rgb = np.stack([gray, np.roll(gray, 3, 0), np.roll(gray, 5, 1)])
    out = {}
    for name, kw, arr in (
        ("deflate.tif", dict(compress="DEFLATE", tiled=True, blockxsize=32, blockysize=32), win.array),
        ("jpeg.tif", dict(compress="JPEG", photometric="YCBCR", tiled=True, blockxsize=32, blockysize=32), rgb),
        ("plain.jp2", dict(driver="JP2OpenJPEG"), rgb),
    ):
        p = folder / name
        profile = dict(
            driver="GTiff",
            width=arr.shape[2],
            height=arr.shape[1],
            count=arr.shape[0],
            dtype=arr.dtype,
            crs=win.crs,
            transform=win.transform,
        )
        profile.update(kw)
        with rasterio.open(p, "w", **profile) as ds:
            ds.write(arr)
        out[name] = p.read_bytes()
    for ext in (".png", ".jpg"):
        ok, buf = cv2.imencode(ext, np.moveaxis(rgb, 0, 2))
        assert ok
        out["image" + ext] = buf.tobytes()
    return out


def _check(path: Path) -> None:
    """Open, read everything and a window, stretch: clean errors or consistent pixels."""
    r = clean_call(GeoRaster.open, path)
    if isinstance(r, GeolocError):
        return
    assert r.width > 0 and r.height > 0 and r.count > 0
    arr = clean_call(r.read)
    if not isinstance(arr, GeolocError):
        assert arr.shape == (r.count, r.height, r.width)
        prep = clean_call(prepare_image, r.from_array(arr, r.transform, r.crs, r.nodata))
        if not isinstance(prep, GeolocError):
            assert prep.image.dtype == np.uint8 and prep.image.shape[:2] == (r.height, r.width)
    w = clean_call(r.read, (r.width // 2, r.height // 2, max(1, r.width // 3), max(1, r.height // 3)))
    if not isinstance(w, GeolocError):
        assert w.shape == (r.count, max(1, r.height // 3), max(1, r.width // 3))


@FUZZ
@given(data=st.binary(max_size=2048), suffix=st.sampled_from(SUFFIXES))
def test_random_bytes(tmp_path_factory, data, suffix):
    folder = tmp_path_factory.mktemp("rnd")
    p = folder / f"x{suffix}"
    p.write_bytes(data)
    before = snapshot(folder)
    _check(p)
    assert written(before, snapshot(folder)) == []


@FUZZ
@given(
    name=st.sampled_from(["deflate.tif", "jpeg.tif", "plain.jp2", "image.png", "image.jpg"]),
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=6),
)
def test_truncated_or_corrupted_real_files(tmp_path_factory, encoded, name, cut, flips):
    data = bytearray(encoded[name][: max(1, int(len(encoded[name]) * cut))])
    for where, value in flips:
        data[min(len(data) - 1, int(where * len(data)))] = value
    folder = tmp_path_factory.mktemp("cut")
    p = folder / name
    p.write_bytes(bytes(data))
    before = snapshot(folder)
    _check(p)
    assert written(before, snapshot(folder)) == []


WORLD_LINE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr), st.sampled_from(["0", "1", "-1", ""]), st.text(max_size=8)
)
PRJ = st.one_of(
    st.sampled_from(["EPSG:3857", "EPSG:4326", "EPSG:32618", "EPSG:999999", "", "GEOGCS[", "+proj=merc"]),
    st.text(max_size=40),
)


@FUZZ
@given(lines=st.lists(WORLD_LINE, min_size=0, max_size=7), prj=st.one_of(st.none(), PRJ))
def test_world_file_and_prj_sidecars(tmp_path_factory, encoded, lines, prj):
    """A JPEG with a random world file (.jgw) and .prj: georeferenced coordinates are finite, or a clean error."""
    folder = tmp_path_factory.mktemp("wld")
    p = folder / "tile.jpg"
    p.write_bytes(encoded["image.jpg"])
    (folder / "tile.jgw").write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    if prj is not None:
        (folder / "tile.prj").write_text(prj, encoding="utf-8", errors="surrogatepass")
    r = clean_call(GeoRaster.open, p)
    if isinstance(r, GeolocError) or not r.georeferenced:
        return
    # GDAL drops singular world files; what it keeps must convert both ways without an exception.
    lonlat = clean_call(r.pixel_to_lonlat, r.width / 2, r.height / 2)
    if not isinstance(lonlat, GeolocError) and all(math.isfinite(float(v)) for v in lonlat):
        px = clean_call(r.lonlat_to_pixel, *lonlat)
        assert isinstance(px, GeolocError) or len(px) == 2
