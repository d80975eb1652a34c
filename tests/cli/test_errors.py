"""Bad input through the CLI: one ``error:`` line naming the file and the cause, a hint, exit 1.

Usage errors exit 2; tracebacks only with GEOLOC_DEBUG=1; with ``--format json`` stdout holds
exactly one JSON document (``{"ok": false, "error": {...}}``) and the message goes to stderr.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from affine import Affine

from geoloc import errors as E
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image

T = Affine(10.0, 0.0, 435730.0, 0.0, -10.0, 4179460.0)


def assert_clean_failure(res, *words, code=1):
    """Exit ``code``, no traceback, stderr = ``error: …`` line (+ ``hint: …``), each word in the error line."""
    assert res.exit_code == code, (res.stdout, res.stderr)
    assert "Traceback" not in res.output
    lines = res.stderr.strip().splitlines()
    assert lines[0].startswith("error: "), res.stderr
    assert len(lines) == 2 and lines[1].startswith("hint: "), res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def assert_json_failure(res, error_type, *words):
    """Same as :func:`assert_clean_failure`, and stdout is exactly one JSON error document."""
    assert_clean_failure(res, *words)
    doc = json.loads(res.stdout)
    assert doc["ok"] is False and doc["error"]["type"] == error_type
    assert set(doc["error"]) == {"type", "message", "path", "hint"}
    return doc


@pytest.fixture
def ref_path(s2_pair):
    return s2_pair["reference"]


@pytest.fixture
def query_path(s2_pair):
    return s2_pair["query"]


def _truncate(src, dst, fraction=0.5):
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


# ---------------------------------------------------------------------- unreadable files
def test_missing_file(run_cli, ref_path, tmp_path):
    missing = tmp_path / "nope.png"
    assert_json_failure(
        run_cli(["align", missing, ref_path, "--format", "json"]), "RasterReadError", str(missing), "file not found"
    )
    with pytest.raises(OSError):  # RasterReadError is an OSError
        GeoRaster.open(missing)


def test_empty_file(run_cli, ref_path, tmp_path):
    empty = tmp_path / "empty.tif"
    empty.write_bytes(b"")
    assert_clean_failure(run_cli(["align", empty, ref_path]), str(empty), "empty")


def test_corrupt_bytes(run_cli, ref_path, tmp_path):
    bad = tmp_path / "noise.tif"
    bad.write_bytes(b"II*\x00" + np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert_json_failure(
        run_cli(["align", bad, ref_path, "--format", "json"]), "RasterReadError", str(bad), "not a readable raster"
    )


def test_not_an_image_at_all(run_cli, ref_path, tmp_path):
    bad = tmp_path / "notes.jpg"
    bad.write_text("these are not pixels\n" * 50)
    assert_clean_failure(run_cli(["align", bad, ref_path]), str(bad), "not a readable raster")


def test_truncated_geotiff(run_cli, query_path, ref_path, tmp_path):
    cut = _truncate(ref_path, tmp_path / "cut.tif")
    line = assert_clean_failure(run_cli(["align", query_path, cut]), str(cut), "pixels cannot be read")
    assert "TIFF" in line  # GDAL's own reason is passed on
    with pytest.raises(E.RasterReadError) as info:
        GeoRaster.open(cut).read()
    assert isinstance(info.value, OSError)


def test_truncated_jpeg(run_cli, query_path, ref_path, tmp_path):
    jpg = tmp_path / "q.jpg"
    cv2.imwrite(str(jpg), cv2.imread(str(query_path)))
    cut = _truncate(jpg, tmp_path / "cut.jpg", 0.6)
    assert_json_failure(
        run_cli(["align", cut, ref_path, "--format", "json"]), "RasterReadError", str(cut), "truncated JPEG file"
    )


@pytest.mark.parametrize("role", ["query", "reference"])
def test_a_truncated_png_is_named_truncated_as_query_and_as_reference(run_cli, query_path, tmp_path, role):
    cut = _truncate(query_path, tmp_path / "cut.png", 0.5)
    args = [cut, query_path] if role == "query" else [query_path, cut]
    assert_json_failure(
        run_cli(["align", *args, "--format", "json"]), "RasterReadError", str(cut), "truncated PNG file"
    )


def test_folder_instead_of_file(run_cli, ref_path, tmp_path):
    assert_clean_failure(run_cli(["align", tmp_path, ref_path]), str(tmp_path), "folder")


# ---------------------------------------------------------------------- unusable content
def test_footprint_needs_a_georeferenced_reference(run_cli, query_path, s2_pair, tmp_path):
    plain = tmp_path / "plain.png"
    cv2.imwrite(str(plain), prepare_image(s2_pair["reference_raster"]).image)
    out = tmp_path / "fp.geojson"
    doc = assert_json_failure(
        run_cli(["align", query_path, plain, "--geojson", out, "--format", "json"]),
        "GeoreferenceError",
        str(plain),
        "no georeferencing",
    )
    assert "world file" in doc["error"]["hint"]
    assert not out.exists()


def test_all_nodata_raster(run_cli, query_path, write_geotiff):
    blank = write_geotiff(np.zeros((1, 200, 200), np.uint16), T, "EPSG:32618", name="blank.tif", nodata=0)
    assert_clean_failure(run_cli(["align", query_path, blank]), str(blank), "no valid pixels")
    with pytest.raises(ValueError):  # InputError is a ValueError
        prepare_image(GeoRaster.open(blank))


def test_nan_float_raster(run_cli, query_path, write_geotiff):
    nan = write_geotiff(np.full((1, 200, 200), np.nan, np.float32), T, "EPSG:32618", name="nan.tif")
    assert_json_failure(
        run_cli(["align", nan, query_path, "--format", "json"]), "InputError", str(nan), "no valid pixels"
    )


def test_partly_nan_float_raster_still_aligns(run_cli, s2_pair, write_geotiff):
    arr = s2_pair["reference_raster"].array.astype(np.float32)
    arr[:, :, 650:] = np.nan  # a NaN strip outside the query's area
    ref = write_geotiff(arr, s2_pair["reference_raster"].transform, "EPSG:32618", name="partnan.tif")
    res = run_cli(["align", s2_pair["query"], ref, "--format", "json"])
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["inliers"] > 100


# ---------------------------------------------------------------------- no usable homography
def test_flat_query_has_no_homography(run_cli, ref_path, tmp_path):
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((300, 300), 128, np.uint8))
    plot = tmp_path / "plots" / "flat.png"
    doc = assert_json_failure(
        run_cli(["align", flat, ref_path, "--plot", "--out", tmp_path, "--format", "json"]),
        "DegenerateGeometryError",
        str(flat),
        "no homography",
    )
    assert "overlap" in doc["error"]["hint"]
    assert cv2.imread(str(plot)).shape == (700, 1000, 3)  # the failed match is still plotted


def test_unrelated_images_give_no_usable_homography(run_cli, ref_path, l8_path, tmp_path):
    # Landsat-8 over Alabama vs Sentinel-2 over Virginia: plain nearest-neighbour SIFT matches are random.
    other = tmp_path / "l8.png"
    cv2.imwrite(str(other), prepare_image(GeoRaster.open(l8_path).crop(300, 300, 400, 400)).image)
    res = run_cli(["align", other, ref_path, "--aligner", "sift-nn"])
    line = assert_clean_failure(res, str(other))
    assert "no homography" in line or "degenerate homography" in line


def test_degenerate_homography(run_cli, ref_path, l8_path, tmp_path):
    # Same pair with a permissive inlier minimum: a homography is found but it is geometrically meaningless.
    other = tmp_path / "l8.png"
    cv2.imwrite(str(other), prepare_image(GeoRaster.open(l8_path).crop(300, 300, 400, 400)).image)
    # (ORB: mutual Hamming matches, hundreds of random ones; sift-nn's ratio test leaves too few for a fit.)
    res = run_cli(["align", other, ref_path, "--aligner", "orb", "--min-inliers", "4", "--format", "json"])
    doc = assert_json_failure(res, "DegenerateGeometryError", str(other))
    assert doc["error"]["message"].startswith("degenerate homography")


# ---------------------------------------------------------------------- aligners
def test_unknown_aligner(run_cli, query_path, ref_path):
    doc = assert_json_failure(
        run_cli(["align", query_path, ref_path, "--aligner", "magic", "--format", "json"]),
        "UnknownNameError",
        "unknown aligner 'magic'",
    )
    assert "sift" in doc["error"]["hint"]


def test_unavailable_aligner(run_cli, query_path, ref_path):
    from geoloc.aligners import registry
    from geoloc.aligners.base import Aligner, Availability

    @registry.register("test-unavailable")
    class _Unavailable(Aligner):
        @classmethod
        def availability(cls, config=None):
            return Availability(False, "weights missing")

        def _align(self, *a):
            raise AssertionError("never called")

    try:
        res = run_cli(["align", query_path, ref_path, "-a", "test-unavailable"])
    finally:
        registry._REGISTERED.pop("test-unavailable", None)
    assert_clean_failure(res, "unavailable", "weights missing")
    assert "geoloc aligners" in res.stderr


# ---------------------------------------------------------------------- usage errors, debug, output paths
@pytest.mark.parametrize(
    "args",
    [
        ["align"],
        ["align", "only-one.png"],
        ["align", "a.png", "b.png", "--method", "lmeds-typo"],
        ["align", "a.png", "b.png", "--threshold", "abc"],
        ["align", "a.png", "b.png", "--threshold", "0"],
        ["align", "a.png", "b.png", "--format", "xml"],
        ["align", "a.png", "b.png", "--no-such-option"],
        ["no-such-command"],
    ],
)
def test_usage_errors_exit_2(run_cli, args):
    res = run_cli(args)
    assert res.exit_code == 2, res.output
    assert res.stdout == "" and "Traceback" not in res.output


@pytest.mark.parametrize(
    "args",
    [
        ["align", "--format", "json"],
        ["align", "only-one.png", "--format", "json"],
        ["align", "a.png", "b.png", "--method", "lmeds-typo", "--format", "json"],
        ["align", "a.png", "b.png", "--format=json", "--threshold", "abc"],
        ["align", "a.png", "b.png", "--format", "json", "--no-such-option"],
        ["uav", "--format", "json", "--region", "a", "--region", "b"],  # a usage error raised inside the command
        ["no-such-command", "--format", "json"],
    ],
)
def test_usage_errors_under_format_json_print_the_json_error_too(run_cli, args):
    res = run_cli(args)
    assert res.exit_code == 2, res.output
    doc = json.loads(res.stdout)  # exactly one JSON document
    assert doc["ok"] is False and set(doc["error"]) == {"type", "message", "path", "hint"}
    assert doc["error"]["message"] and doc["error"]["hint"].startswith("see geoloc")
    assert "Traceback" not in res.output and res.stderr  # click's usage message stays on stderr


def test_debug_shows_the_exception(run_cli, ref_path, tmp_path):
    missing = tmp_path / "nope.png"
    res = run_cli(["align", missing, ref_path], env={"GEOLOC_DEBUG": "1"})
    assert res.exit_code == 1
    assert isinstance(res.exception, E.RasterReadError)


def test_markup_like_file_names_are_printed_verbatim(run_cli, ref_path, tmp_path):
    odd = tmp_path / "[bold]photo[/bold].png"
    assert_clean_failure(run_cli(["align", odd, ref_path]), str(odd))


def test_unwritable_output_is_one_line(run_cli, query_path, ref_path, tmp_path):
    target = tmp_path / "taken.geojson"
    target.mkdir()  # a folder where the file should go
    res = run_cli(["align", query_path, ref_path, "--geojson", target, "--format", "json"])
    assert_clean_failure(res, str(target))
    assert json.loads(res.stdout)["ok"] is False


def test_json_success_and_failure_stdout_always_parses(run_cli, query_path, ref_path, tmp_path):
    ok = run_cli(["align", query_path, ref_path, "--format", "json"])
    bad = run_cli(["align", tmp_path / "missing.tif", ref_path, "--format", "json"])
    for res in (ok, bad):
        json.loads(res.stdout)  # exactly one JSON document, nothing else
    assert ok.stderr == ""
