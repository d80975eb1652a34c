"""Quarter-turn steerers: fitted on real imagery they predict XFeat's descriptors of turned images; the shipped
one; files and their errors; ``geoloc fit-steerer``."""

import json

import numpy as np
import pytest
import torch

from geoloc.errors import AlignerUnavailableError, InputError


def _s2_crops(s2_path, n: int, side: int = 256):
    """``n`` disjoint real Sentinel-2 B04 crops (1, 3, side, side) in [0, 1], row by row from the scene's corner."""
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image

    raster = GeoRaster.open(s2_path)
    per_row = 1900 // side
    out = []
    for i in range(n):
        img = prepare_image(raster.crop((i % per_row) * side, (i // per_row) * side, side, side)).image
        out.append(torch.from_numpy(np.repeat(img[None], 3, 0)).float()[None] / 255)
    return out


@pytest.fixture(scope="module")
def xfeat():
    pytest.importorskip("kornia")
    from geoloc.models.loretta.backbones import XFeatBackbone

    return XFeatBackbone().eval()


def test_a_steerer_fitted_on_real_crops_predicts_the_turned_descriptors(s2_path, xfeat):
    """Fitted on 10 real S2 crops and scored on 4 others: for each quarter turn, the steered descriptors are far
    closer to the backbone's descriptors of the turned crop than the unturned descriptors moved to their turned
    places."""
    from geoloc.models.loretta.steerer import fit_steerer, steering_cosines

    crops = _s2_crops(s2_path, 14)
    steerer = fit_steerer(xfeat, crops[:10])
    cos = steering_cosines(xfeat, steerer, crops[10:])
    assert sorted(cos) == [1, 2, 3]
    for k in (1, 2, 3):
        assert cos[k]["steered"] > 0.85 and cos[k]["steered"] > cos[k]["moved"] + 0.15, (k, cos[k])
    f = xfeat(crops[10])
    assert steerer(f, 0) is f and steerer(f, 4) is f
    assert torch.allclose(steerer(f, 1).norm(dim=1), torch.ones(1, 16, 16), atol=1e-5)


def test_the_shipped_xfeat_steerer_generalizes_to_imagery_it_never_saw(s2_path, xfeat):
    """geoloc/data/xfeat-steerer.pt, written by `geoloc fit-steerer` on LEVIR-GM train pairs (its meta says how),
    on real S2 crops: the same gain as a steerer fitted on them."""
    from geoloc.aligners.loretta import STEERERS
    from geoloc.models.loretta.steerer import load_steerer, steering_cosines

    meta = torch.load(STEERERS["xfeat"], weights_only=True)["meta"]
    assert meta["backbone"] == "xfeat" and meta["pairs"] >= 100 and meta["sides"] == [512, 256]
    cos = steering_cosines(xfeat, load_steerer(STEERERS["xfeat"]), _s2_crops(s2_path, 4, side=512))
    for k in (1, 2, 3):
        assert cos[k]["steered"] > 0.85 and cos[k]["steered"] > cos[k]["moved"] + 0.15, (k, cos[k])
        assert abs(meta["held_out_cosine"][str(k)]["steered"] - cos[k]["steered"]) < 0.05


def test_steerer_files_missing_or_foreign_fail_clearly(tmp_path):
    from geoloc.models.loretta.steerer import QuarterTurnSteerer, load_steerer
    from geoloc.training.steerer import save_steerer

    with pytest.raises(AlignerUnavailableError, match="steerer not found"):
        load_steerer(tmp_path / "none.pt")
    (tmp_path / "text.pt").write_text("not a steerer")
    with pytest.raises(InputError, match="not a steerer file"):
        load_steerer(tmp_path / "text.pt")
    torch.save({"matrices": torch.zeros(2, 4, 4)}, tmp_path / "shape.pt")
    with pytest.raises(InputError, match=r"not \(3, C, C\)"):
        load_steerer(tmp_path / "shape.pt")
    s = QuarterTurnSteerer(4)
    s.matrices[1] = torch.randn(4, 4)
    save_steerer(s, tmp_path / "s.pt", {"fitted": "here"})
    assert torch.equal(load_steerer(tmp_path / "s.pt").matrices, s.matrices)


def test_fit_steerer_command_writes_a_steerer_and_reports_held_out_cosines(tmp_path, run_cli):
    """`geoloc fit-steerer` on a generated LEVIR-GM train split (textured stand-in imagery): the file loads and
    the JSON on stdout scores each turn on the held-out pairs; too few pairs is a one-line error."""
    pytest.importorskip("kornia")
    from geoloc.levirgm.make import SplitPlan, make_dataset
    from geoloc.levirgm.sources import AlignedSource
    from geoloc.models.loretta.steerer import load_steerer
    from tests.levirgm.conftest import textured

    a = textured(1000, 1000, seed=3, sigma=2.5)
    src = AlignedSource("t", "t", a, a, np.ones(a.shape, bool), 10.0, (2, 2))
    make_dataset(tmp_path / "d", SplitPlan(5, 0, 0, seed=1), sources=[src], cache_dir=tmp_path / "c")
    out = tmp_path / "fit"
    res = run_cli(["fit-steerer", "--data", str(tmp_path / "d"), "--out", str(out), "--pairs", "4", "--held-out", "1"])
    assert res.exit_code == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["pairs"] == 4 and report["held_out"] == 1 and sorted(report["held_out_cosine"]) == ["1", "2", "3"]
    for v in report["held_out_cosine"].values():
        assert v["steered"] > v["moved"]
    assert report["out"] == str(out / "xfeat-steerer.pt") and load_steerer(out / "xfeat-steerer.pt").channels == 64
    res = run_cli(["fit-steerer", "--data", str(tmp_path / "d"), "--out", str(out), "--pairs", "5"])
    assert res.exit_code == 1 and "need more" in res.stderr and "hint: lower --pairs" in res.stderr
    assert "Traceback" not in res.stderr
    res = run_cli(["fit-steerer", "--data", str(tmp_path / "d"), "--out", str(out), "--backbone", "dinov3-vitl16"])
    assert res.exit_code == 1 and "frozen CNN backbones" in res.stderr and "hint: one of: xfeat" in res.stderr
