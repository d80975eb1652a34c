import cv2
import numpy as np
import pytest

from geoloc.imagefile import truncated, truncation


def _encoded(ext: str) -> bytes:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(ext, rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


def test_complete_files_pass_and_cut_ones_are_named_truncated(tmp_path):
    for ext, kind in ((".jpg", "JPEG"), (".png", "PNG")):
        data = _encoded(ext)
        whole, cut = tmp_path / f"whole{ext}", tmp_path / f"cut{ext}"
        whole.write_bytes(data)
        cut.write_bytes(data[: len(data) * 2 // 3])
        assert truncation(whole) is None
        marker = "end-of-image marker" if kind == "JPEG" else "IEND chunk"
        assert truncation(cut) == f"truncated {kind} file (no {marker}; {cut.stat().st_size} bytes)"
        assert truncated(cut, "query photo").startswith(f"query photo: {cut}: truncated {kind}")


def test_padding_after_the_jpeg_end_other_formats_and_missing_files_pass(tmp_path):
    padded = tmp_path / "padded.jpg"
    padded.write_bytes(_encoded(".jpg") + b"\x00" * 100)
    assert truncation(padded) is None
    other = tmp_path / "x.tif"
    other.write_bytes(b"II*\x00" + b"\x01" * 50)
    assert truncation(other) is None
    assert truncation(tmp_path / "missing.jpg") is None


def test_an_image_over_the_pixel_limit_is_refused_from_its_header(tmp_path, monkeypatch):
    from geoloc.errors import ConfigError, RasterReadError
    from geoloc.georef.raster import GeoRaster
    from geoloc.imagefile import MAX_IMAGE_PIXELS, PIXELS_ENV, image_size, max_image_pixels

    path = tmp_path / "big.png"
    path.write_bytes(_encoded(".png"))  # 80×64 = 5120 px
    assert image_size(path) == (80, 64) and max_image_pixels() == MAX_IMAGE_PIXELS >= 6000 * 4000
    raster = GeoRaster.open(path)
    monkeypatch.setenv(PIXELS_ENV, "5119")
    with pytest.raises(RasterReadError, match="image of 80×64 px is over the limit of 5,119 pixels") as info:
        raster.read()
    assert info.value.path == str(path) and PIXELS_ENV in info.value.hint
    assert raster.read((0, 0, 40, 64)).shape == (3, 64, 40)  # a window under the limit is read
    monkeypatch.setenv(PIXELS_ENV, "5120")
    assert raster.read().shape == (3, 64, 80)
    monkeypatch.setenv(PIXELS_ENV, "lots")
    with pytest.raises(ConfigError, match=PIXELS_ENV):
        max_image_pixels()


def test_align_refuses_an_image_over_the_limit_in_one_line(run_cli, tmp_path):
    path = tmp_path / "big.png"
    path.write_bytes(_encoded(".png"))
    res = run_cli(["align", path, path, "--aligner", "sift"], env={"GEOLOC_MAX_IMAGE_PIXELS": "1000"})
    assert res.exit_code == 1
    err = res.stderr.strip().splitlines()
    assert err[0].startswith(f"error: {path}: image of 80×64 px is over the limit of 1,000 pixels"), err


def test_plain_photos_read_on_threads_raise_no_georeference_warning(tmp_path):
    """Items may run on threads, where ``warnings.catch_warnings`` in one thread undoes another's: reading a plain
    photo (no georeference, on purpose) must stay silent whatever the threads do."""
    import concurrent.futures
    import warnings

    from rasterio.errors import NotGeoreferencedWarning

    from geoloc.georef.raster import GeoRaster

    photo = tmp_path / "photo.png"
    photo.write_bytes(_encoded(".png"))

    def read(_):
        r = GeoRaster.open(photo)
        return r.read((0, 0, 16, 16)).shape

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            shapes = list(pool.map(read, range(40)))
    assert shapes == [(3, 16, 16)] * 40
    assert not [w for w in seen if issubclass(w.category, NotGeoreferencedWarning)]
