"""The LoRetta backbone on ONNX Runtime: the same descriptors and matches as torch, the export cached by weights
hash and size, and a one-line error where onnxruntime is missing."""

import importlib.util
import sys

import numpy as np
import pytest
import torch

from geoloc.errors import AlignerUnavailableError, ConfigError
from geoloc.models.loretta.onnx_runtime import GRAPH_REVISION

HAVE_ORT = all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxruntime"))
needs_ort = pytest.mark.skipif(not HAVE_ORT, reason="onnx and onnxruntime not installed (the geoloc[onnx] extra)")


def test_missing_onnxruntime_is_one_line_error(monkeypatch):
    from geoloc.aligners.registry import available
    from geoloc.models.loretta.onnx_runtime import onnxruntime_installed, require_onnxruntime

    for name in ("onnx", "onnxruntime"):
        monkeypatch.setitem(sys.modules, name, None)  # import fails as if not installed
    assert not onnxruntime_installed()  # runtime = "auto" then takes torch
    with pytest.raises(AlignerUnavailableError) as err:
        require_onnxruntime()
    assert "needs onnxruntime and onnx" in err.value.one_line() and "is missing" in err.value.one_line()
    assert "geoloc[onnx]" in err.value.hint
    assert "\n" not in err.value.one_line()
    status = available("loretta", {"runtime": "onnx"})
    assert not status and "geoloc[onnx]" in status.reason
    assert available("loretta", {"runtime": "auto"}) == available("loretta", {"runtime": "torch"})


def test_auto_runtime_takes_onnx_only_where_installed_and_float32_on_the_cpu(monkeypatch):
    from geoloc.aligners import loretta as module
    from geoloc.aligners.registry import available
    from geoloc.models.loretta import onnx_runtime, openvino_runtime

    if not available("loretta"):
        pytest.skip(available("loretta").reason)
    assert module.LorettaAlignerConfig().runtime == "auto"
    al = module.LorettaAligner({"runtime": "torch"})
    monkeypatch.setattr(openvino_runtime, "openvino_installed", lambda: False)
    for installed, precision, device, expect in (
        (True, "float32", "cpu", "onnx"),
        (False, "float32", "cpu", "torch"),
        (True, "bfloat16", "cpu", "torch"),  # ONNX Runtime would run it in float32
        (True, "float32", "cuda", "torch"),
    ):
        monkeypatch.setattr(onnx_runtime, "onnxruntime_installed", lambda installed=installed: installed)
        al.device = device
        al.config = module.LorettaAlignerConfig(runtime="torch", precision=precision)
        assert al._runtime() == "torch"  # an explicit runtime is kept
        al.config = module.LorettaAlignerConfig(runtime="auto", precision=precision)
        assert al._runtime() == expect


def test_unknown_runtime_is_config_error():
    from geoloc.aligners.loretta import LorettaAlignerConfig

    with pytest.raises(ConfigError, match="runtime"):
        LorettaAlignerConfig(runtime="tensorrt")


@needs_ort
def test_backbone_matches_torch_and_export_is_cached(random_xfeat, tmp_path, monkeypatch):
    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    net = random_xfeat
    img = torch.rand(2, 3, 64, 96)
    with torch.inference_mode():
        expect = net(img)
        got = OrtBackbone(net, threads=1, cache_dir=tmp_path)(img)
    assert got.shape == expect.shape == (2, 64, 4, 6)
    assert torch.allclose(got, expect, atol=1e-4)
    key = OrtBackbone(net, cache_dir=tmp_path).key
    assert [p.name for p in tmp_path.iterdir()] == [f"loretta-backbone-{key}-r{GRAPH_REVISION}-1x64x96.onnx"]
    import onnx

    graph = onnx.load(next(tmp_path.iterdir())).graph
    ops = {node.op_type for node in graph.node}
    assert "Conv" in ops and "ReduceMean" not in ops  # the one channel it gets is its own mean: none is taken
    assert graph.node[-1].op_type == "Transpose" and list(graph.node[-1].attribute[0].ints) == [0, 2, 3, 1]
    assert got.is_contiguous()  # the graph's channels-last descriptors, handed to torch channels first

    def no_export(*a, **k):
        raise AssertionError("exported again")

    monkeypatch.setattr(torch.onnx, "export", no_export)
    with torch.inference_mode():
        again = OrtBackbone(net, threads=1, cache_dir=tmp_path)(img[:1])  # another batch size, the same file
    assert torch.allclose(again, expect[:1], atol=1e-4)
    with torch.no_grad():
        next(net.parameters()).add_(0.01)
    assert OrtBackbone(net, cache_dir=tmp_path).key != key  # changed weights: another file, never the old export


@needs_ort
def test_the_grid16_graph_is_its_own_export(random_xfeat, tmp_path):
    """``xfeat-grid16`` has XFeat's parameters but another graph: its export has its own file and ONNX Runtime
    gives its descriptors, not those of a cached ``xfeat`` export."""
    from geoloc.models.loretta.backbones import XFeatBackbone
    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    grid = XFeatBackbone(allow_random=True, grid16=True).eval()
    grid.load_state_dict(random_xfeat.state_dict())
    img = torch.rand(1, 3, 64, 96)
    with torch.inference_mode():
        plain = OrtBackbone(random_xfeat, threads=1, cache_dir=tmp_path)(img)
        got = OrtBackbone(grid, threads=1, cache_dir=tmp_path)(img)
        expect = grid(img)
    keys = OrtBackbone(random_xfeat, cache_dir=tmp_path).key, OrtBackbone(grid, cache_dir=tmp_path).key
    assert keys[1] == f"{keys[0]}-grid16" and len(list(tmp_path.iterdir())) == 2
    assert torch.allclose(got, expect, atol=1e-4) and not torch.allclose(got, plain, atol=1e-2)


@needs_ort
def test_backbones_on_several_threads_export_one_at_a_time(random_xfeat, tmp_path):
    """Items on threads each build their own aligner: on an empty cache their first passes all export, and
    torch's exporter refuses an export while another one runs."""
    from concurrent.futures import ThreadPoolExecutor

    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    net = random_xfeat
    img = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        expect = net(img)

    def first_pass(_):
        with torch.inference_mode():
            return OrtBackbone(net, threads=1, cache_dir=tmp_path)(img)

    with ThreadPoolExecutor(4) as pool:
        outs = list(pool.map(first_pass, range(4)))
    assert all(torch.allclose(o, expect, atol=1e-4) for o in outs)
    assert len(list(tmp_path.iterdir())) == 1  # one export, the others read it


@pytest.mark.parametrize("runtime", ["onnx", "openvino"])
def test_an_unwritable_cache_runs_the_graph_from_memory(runtime, random_xfeat, tmp_path, caplog):
    """Either runtime opens the export from memory where the cache cannot be written, and says so."""
    from geoloc.models.loretta.onnx_runtime import OrtBackbone
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    needs = ("onnx", "onnxruntime") if runtime == "onnx" else ("onnx", "openvino")
    if not all(importlib.util.find_spec(m) for m in needs):
        pytest.skip(f"{' and '.join(needs)} not installed (the geoloc[{runtime}] extra)")
    net = random_xfeat
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    img = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        got = (OrtBackbone if runtime == "onnx" else OvBackbone)(net, threads=1, cache_dir=blocker / "onnx")(img)
        expect = net(img)
    assert torch.allclose(got, expect, atol=1e-4)
    assert "not cached" in caplog.text and "GEOLOC_CACHE" in caplog.text


@needs_ort
def test_the_threads_do_not_spin_between_runs(random_xfeat, tmp_path):
    """Spinning workers would hold the cores that the model's torch operations need between two backbone runs."""
    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    backbone = OrtBackbone(random_xfeat, threads=2, cache_dir=tmp_path)
    opts = backbone.session((64, 64)).get_session_options()
    assert opts.intra_op_num_threads == 2
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"


@needs_ort
def test_aligner_onnx_gives_the_torch_matches_on_a_real_pair(align_s2_pair, tmp_path):
    """The shipped model with runtime = "onnx" on the real Sentinel-2 pair: the same quarter turn and an affine prior
    within 0.05 px of torch's at the query corners."""
    res, at = align_s2_pair({"torch": {"runtime": "torch"}, "onnx": {"runtime": "onnx"}})
    assert res["onnx"].timing["quarter_turns"] == res["torch"].timing["quarter_turns"]
    assert np.abs(at["onnx"] - at["torch"]).max() < 0.05
    assert abs(res["onnx"].pair_confidence - res["torch"].pair_confidence) < 0.01
    assert list((tmp_path / "onnx").glob("loretta-backbone-*-1x256x256.onnx"))
