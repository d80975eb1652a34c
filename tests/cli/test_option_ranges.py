"""Command-line numbers and names checked where they enter: a usage error (exit 2) or one line (exit 1), before
any work."""

from __future__ import annotations

import re

import pytest


def _said(stderr: str) -> str:
    """Typer's usage-error box as one line of words."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", stderr).split())


@pytest.fixture
def two_images(tmp_path):
    import cv2
    import numpy as np

    path = tmp_path / "img.png"
    cv2.imwrite(str(path), np.full((32, 32, 3), 128, np.uint8))
    return path, path


@pytest.mark.parametrize(
    "extra, why",
    [
        (["--threshold", "inf"], "must be a finite number"),
        (["--threshold", "nan"], "--threshold"),
        (["--aligner", "sift+"], "has an empty name beside a '+' or '>'"),
        (["--aligner", ">sift"], "has an empty name"),
        (["--out", ""], "give the output folder a name"),
    ],
)
def test_align_refuses_bad_options_as_usage_errors(run_cli, two_images, extra, why):
    res = run_cli(["align", *two_images, *extra])
    assert res.exit_code == 2 and why in _said(res.stderr), res.stderr


@pytest.mark.parametrize(
    "extra, why",
    [
        (["--split", "nosuch"], "only the test split, not 'nosuch': give --data"),
        (["--threshold", "-1"], "--threshold"),
        (["--threshold", "inf"], "must be a finite number"),
        (["--n-default", "-3"], "--n-default"),
        (["--min-inliers", "2"], "--min-inliers"),
    ],
)
def test_bench_refuses_bad_options_before_generating_anything(run_cli, extra, why):
    res = run_cli(["bench", "--aligners", "sift", *extra])
    assert res.exit_code == 2 and why in _said(res.stderr), res.stderr


def test_device_cuda_without_a_gpu_is_one_line(run_cli, two_images):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    res = run_cli(["align", *two_images, "--device", "cuda"])
    assert res.exit_code == 1
    err = res.stderr.strip().splitlines()
    assert err == [
        f"error: --device cuda: this machine's torch sees no CUDA device (torch {torch.__version__})",
        "hint: use --device cpu or auto",
    ]


@pytest.mark.parametrize(
    "tiles, why",
    [
        ("javascript:alert(1)//{z}/{x}/{y}", "must be an http(s) URL, not javascript: URL"),
        ("https://tiles.example/{z}/{x}.png", "lacks {y}"),
    ],
)
def test_report_refuses_tiles_that_are_not_an_http_tile_template(run_cli, tmp_path, tiles, why):
    res = run_cli(["report", tmp_path, "--tiles", tiles])
    assert res.exit_code == 2 and why in _said(res.stderr), res.stderr
    assert not (tmp_path / "report.html").exists()


@pytest.mark.parametrize(
    "table, why",
    [
        (None, "No such file or directory"),
        ("{not json", "tile table is not valid JSON"),
        (
            '{"format": "geoloc-uav-tiles/1", "regions": {"R": {"tiles": [{"key": "t", "tl_lat": 200, "tl_lon": 1, '
            '"br_lat": 0, "br_lon": 2, "width": 10, "height": 10}]}}}',
            "latitude 200.0 is not in [-90, 90]",
        ),
        (
            '{"format": "geoloc-uav-tiles/1", "regions": {"R": {"tiles": [{"key": "t", "tl_lat": 1, "tl_lon": 1, '
            '"br_lat": 0, "br_lon": 2, "width": -5, "height": 10}]}}}',
            "width and height must be ≥ 0 px, got -5×10",
        ),
    ],
)
def test_a_bad_tile_table_is_an_error_not_a_skipped_region(run_cli, tmp_path, table, why):
    path = tmp_path / "tiles.json"
    if table is not None:
        path.write_text(table)
    res = run_cli(["uav", "--data", tmp_path, "--tile-table", path, "--out", tmp_path / "out"])
    assert res.exit_code == 1 and why in res.stderr and str(path) in res.stderr, res.stderr
    assert not (tmp_path / "out").exists()
