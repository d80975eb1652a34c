"""The benchmark end to end on a few generated pairs (real S2 texture), with an oracle and with SIFT."""

import json

import cv2
import numpy as np
import pytest

from geoloc.aligners.base import Aligner, Correspondences
from geoloc.config.frozen import FrozenConfig
from geoloc.evaluation.runner import BenchConfig, evaluate_pair, run_benchmark, summarize


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.levirgm.dataset import LevirGMDataset
    from geoloc.levirgm.make import SplitPlan, make_dataset
    from geoloc.levirgm.sources import AlignedSource
    from geoloc.sampledata import sentinel2_band

    img = prepare_image(GeoRaster.open(sentinel2_band("B04"))).image[:1000, :1000]
    src = AlignedSource("s2_red_self", "s2", img, img, np.ones(img.shape, bool), 10.0, (2, 2))
    root = tmp_path_factory.mktemp("lv")
    make_dataset(root, SplitPlan(0, 0, 3, seed=1), sources=[src], cache_dir=root / "cache")
    return root, list(LevirGMDataset(root, "test"))


class Oracle(Aligner):
    """Correspondences sampled from the true warp (what a perfect matcher returns)."""

    name = "oracle"
    Config = FrozenConfig

    def __init__(self, pairs):
        super().__init__()
        self.by_ref = {p.ref.tobytes()[:4096]: p for p in pairs}

    def _align(self, q, r, qm, rm):
        p = self.by_ref[q.tobytes()[:4096]]
        w = p.warp_pixels()
        ys, xs = np.nonzero(p.matchability)
        idx = np.random.default_rng(0).choice(len(xs), min(800, len(xs)), replace=False)
        return Correspondences(np.stack([xs[idx], ys[idx]], 1), w[ys[idx], xs[idx]], np.ones(len(idx)))


def test_oracle_correspondences_score_near_perfect(dataset):
    _, pairs = dataset
    oracle = Oracle(pairs)
    results = [evaluate_pair(oracle, p, "oracle", BenchConfig(threshold=30.0)) for p in pairs]
    assert all(not r.failed for r in results)
    s = summarize(results)["methods"]["oracle"]
    assert s["pck"]["3"] > 95 and s["auc"] > 90


def test_sift_benchmark_summary_and_cli(dataset, tmp_path):
    from typer.testing import CliRunner

    from geoloc.cli.main import app

    root, pairs = dataset
    results = run_benchmark(pairs[:2], ["sift"], BenchConfig())
    s = summarize(results)
    m = s["methods"]["sift"]
    assert m["pairs"] == 2 and 0 <= m["auc"] <= 100 and m["ms"] > 0
    assert all(len(r.curve) == len(s["curve_thresholds"]) for r in results)
    assert set(s["breakdown"]) == {"rotation_deg", "shear_deg", "scale", "positive_ratio"}

    out = tmp_path / "bench"
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "--data",
            str(root),
            "--aligners",
            "orb",
            "--limit",
            "2",
            "--format",
            "json",
            "--out",
            str(out),
            "--quiet",
            "--plot",
        ],
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["n_pairs"] == 2 and "orb" in data["methods"]
    assert data["compute_threads"]["opencv"] == cv2.getNumThreads()  # as they are
    assert (out / "plots" / "pck.png").stat().st_size > 1000 and (out / "table.md").is_file()
    assert len((out / "pairs.jsonl").read_text().splitlines()) == 2

    bad = CliRunner().invoke(app, ["bench", "--data", str(tmp_path / "missing"), "--aligners", "orb", "--quiet"])
    assert bad.exit_code == 1
    no_out = CliRunner().invoke(app, ["bench", "--data", str(root), "--aligners", "orb", "--plot", "--quiet"])
    assert no_out.exit_code == 2 and "--out" in no_out.output


def test_bench_runs_every_aligner_at_the_compute_threads_asked_and_restores_them(dataset, monkeypatch):
    from typer.testing import CliRunner

    import geoloc.evaluation.runner as runner
    from geoloc.cli.main import app

    root, _ = dataset
    seen, real = [], runner.evaluate_pair

    def spy(aligner, pair, name, cfg):
        seen.append((name, cv2.getNumThreads()))
        return real(aligner, pair, name, cfg)

    monkeypatch.setattr(runner, "evaluate_pair", spy)
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        args = ["bench", "--data", str(root), "--aligners", "orb,sift", "--limit", "1", "--format", "json"]
        res = CliRunner().invoke(app, [*args, "--compute-threads", "1", "--quiet", "--no-report"])
        assert res.exit_code == 0, res.output
        assert seen == [("orb", 1), ("sift", 1)]
        assert json.loads(res.stdout)["compute_threads"] == {"opencv": 1, "torch": 1}
        assert cv2.getNumThreads() == 2  # restored
    finally:
        cv2.setNumThreads(before)


def test_bench_cli_passes_aligner_options(dataset, tmp_path):
    from typer.testing import CliRunner

    from geoloc.cli.main import app

    root, _ = dataset
    runs = {}
    for n in (60, 3000):
        res = CliRunner().invoke(
            app,
            [
                "bench",
                "--data",
                str(root),
                "--aligners",
                "orb",
                "--limit",
                "1",
                "--aligner-option",
                f"orb:max_keypoints={n}",
                "--format",
                "json",
                "--out",
                str(tmp_path / str(n)),
                "--quiet",
            ],
        )
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["aligner_options"] == {"orb": {"max_keypoints": n}}
        runs[n] = json.loads((tmp_path / str(n) / "pairs.jsonl").read_text().splitlines()[0])["n_inliers"]
    assert runs[60] < runs[3000]
    bad = CliRunner().invoke(
        app, ["bench", "--data", str(root), "--aligners", "orb", "--aligner-option", "orb-max", "--quiet"]
    )
    assert bad.exit_code == 1 and "NAME:KEY=VALUE" in bad.output


def test_no_timed_call_reuses_what_the_warm_up_left(dataset, monkeypatch):
    """The warm-up runs on pair 0's query upside down, so loretta's timed call on pair 0 finds nothing kept of its
    query: the pair is timed as one seen once."""
    from geoloc.aligners import loretta

    found, real = [], loretta._KeptDescriptors.get

    def spy(self, image):
        kept = real(self, image)
        found.append(len(kept))
        return kept

    monkeypatch.setattr(loretta._KeptDescriptors, "get", spy)
    _, pairs = dataset
    run_benchmark(pairs[:1], ["loretta"])
    assert found == [0, 0]
