"""The LoRetta backbone on OpenVINO: torch's descriptors in float32, close to them in bfloat16, the ONNX export
shared with ONNX Runtime's cache, one compiled graph per batch size, a one-line error where openvino is missing,
``runtime = "auto"`` taking it where it is installed, and threads that first run it at once."""

import importlib.util
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from geoloc.errors import AlignerUnavailableError
from geoloc.models.loretta.onnx_runtime import GRAPH_REVISION

HAVE_OV = all(importlib.util.find_spec(m) is not None for m in ("onnx", "openvino"))
needs_ov = pytest.mark.skipif(not HAVE_OV, reason="onnx and openvino not installed (the geoloc[openvino] extra)")


def test_missing_openvino_is_one_line_error(monkeypatch):
    from geoloc.aligners.registry import available
    from geoloc.models.loretta.openvino_runtime import openvino_installed, require_openvino

    monkeypatch.setitem(sys.modules, "openvino", None)  # import fails as if not installed
    assert not openvino_installed()
    with pytest.raises(AlignerUnavailableError) as err:
        require_openvino()
    line = err.value.one_line()
    assert "needs openvino and onnx (openvino is missing)" in line and "\n" not in line
    assert "geoloc[openvino]" in err.value.hint
    status = available("loretta", {"runtime": "openvino"})
    assert not status and "geoloc[openvino]" in status.reason


def test_auto_runtime_takes_openvino_where_installed(monkeypatch):
    from geoloc.aligners import loretta as module
    from geoloc.aligners.registry import available
    from geoloc.models.loretta import onnx_runtime, openvino_runtime

    if not available("loretta"):
        pytest.skip(available("loretta").reason)
    al = module.LorettaAligner({"runtime": "torch"})
    monkeypatch.setattr(onnx_runtime, "onnxruntime_installed", lambda: True)
    for ov, precision, device, expect in (
        (True, "bfloat16", "cpu", "openvino"),
        (False, "bfloat16", "cpu", "torch"),
        (True, "float32", "cpu", "openvino"),
        (False, "float32", "cpu", "onnx"),
        (True, "bfloat16", "cuda", "torch"),
        (True, "float32", "cuda", "torch"),
    ):
        monkeypatch.setattr(openvino_runtime, "openvino_installed", lambda ov=ov: ov)
        al.config = module.LorettaAlignerConfig(runtime="auto", precision=precision)
        al.device = device
        assert al._runtime() == expect


@needs_ov
def test_float32_matches_torch_and_shares_the_onnx_export(random_xfeat, tmp_path):
    from geoloc.models.loretta.onnx_runtime import OrtBackbone
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    img = torch.rand(2, 3, 64, 96)
    with torch.inference_mode():
        expect = random_xfeat(img)
        got = OvBackbone(random_xfeat, threads=1, cache_dir=tmp_path)(img)
    assert got.shape == expect.shape == (2, 64, 4, 6) and got.dtype == torch.float32
    assert torch.allclose(got, expect, atol=1e-4)
    key = OrtBackbone(random_xfeat, cache_dir=tmp_path).key
    assert [p.name for p in tmp_path.iterdir()] == [f"loretta-backbone-{key}-r{GRAPH_REVISION}-1x64x96.onnx"]


@needs_ov
def test_bfloat16_stays_close_to_float32(random_xfeat, tmp_path):
    """Where the CPU computes bfloat16 the descriptors move a little (cosine above 0.999); float32 stays float32
    there (OpenVINO would lower it to bfloat16 unless told)."""
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    img = torch.rand(1, 3, 128, 128)
    half = OvBackbone(random_xfeat, threads=1, cache_dir=tmp_path, bfloat16=True)
    with torch.inference_mode():
        expect = random_xfeat(img)
        exact = OvBackbone(random_xfeat, threads=1, cache_dir=tmp_path)(img)
        got = half(img)
    assert torch.allclose(exact, expect, atol=1e-4)
    cos = torch.nn.functional.cosine_similarity(got, expect, dim=1)
    assert float(cos.min()) > 0.999
    if "bfloat16" in str(half.session((128, 128)).get_property("INFERENCE_PRECISION_HINT")):
        assert not torch.allclose(got, expect, atol=1e-5)  # it did compute in bfloat16


@needs_ov
def test_compiled_for_the_threads_asked_and_unpinned(random_xfeat, tmp_path):
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    compiled = OvBackbone(random_xfeat, threads=2, cache_dir=tmp_path).session((64, 64))
    assert compiled.get_property("INFERENCE_NUM_THREADS") == 2
    assert compiled.get_property("ENABLE_CPU_PINNING") is False
    assert "float32" in str(compiled.get_property("INFERENCE_PRECISION_HINT"))


@needs_ov
def test_one_compiled_graph_per_batch_size_with_every_axis_fixed(random_xfeat, tmp_path):
    """A batch of three and its images one by one: the same descriptors, from two compiled graphs of the one export,
    each with a fixed input shape."""
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    backbone = OvBackbone(random_xfeat, threads=1, cache_dir=tmp_path)
    imgs = torch.rand(3, 3, 64, 64)
    with torch.inference_mode():
        batch = backbone(imgs)
        single = torch.cat([backbone(imgs[i : i + 1]) for i in range(3)])
    assert torch.allclose(batch, single, atol=1e-6)
    assert sorted(backbone.sessions) == [(1, 64, 64), (3, 64, 64)]
    for (b, h, w), compiled in backbone.sessions.items():
        shape = compiled.input(0).get_partial_shape()
        assert shape.is_static and list(shape.to_shape()) == [b, 1, h, w]
    assert len(list(tmp_path.iterdir())) == 1


@needs_ov
def test_the_first_graph_compiled_runs_once_before_any_thread_gets_it(random_xfeat, tmp_path, monkeypatch):
    """OpenVINO's Python binding sets up process-wide state on a process's first inference, where two threads that
    first infer at once can deadlock: the first graph compiled runs once on zeros, under the lock that compiling
    takes, before it is handed out; later graphs do not."""
    from geoloc.models.loretta import openvino_runtime
    from geoloc.models.loretta.openvino_runtime import OvBackbone

    monkeypatch.setattr(openvino_runtime, "_FIRST_RUN", threading.Event())
    runs = []
    run = OvBackbone._run

    def recorded(self, compiled, x):
        runs.append((tuple(x.shape), float(np.abs(x).max()), openvino_runtime._OPENING.locked()))
        return run(self, compiled, x)

    monkeypatch.setattr(OvBackbone, "_run", recorded)
    backbone = OvBackbone(random_xfeat, threads=1, cache_dir=tmp_path)
    backbone.session((64, 64))
    assert runs == [((1, 1, 64, 64), 0.0, True)]
    backbone.session((64, 64), batch=2)
    with torch.inference_mode():
        backbone(torch.rand(2, 3, 64, 64))
    assert runs[1:] == [((2, 1, 64, 64), runs[1][1], False)] and runs[1][1] > 0


@needs_ov
def test_threads_that_first_infer_at_once_all_finish():
    """Four backbones compiled, then run for the first time at once on four threads of a fresh process (without the
    first run above 2 processes of 17 deadlocked so: openvino_first_inference.py)."""
    import subprocess

    script = Path(__file__).with_name("openvino_first_inference.py")
    kept = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=240)
    assert kept.returncode == 0, kept.stderr[-2000:]
    assert kept.stdout.split()[-1] == "0"


@needs_ov
def test_aligner_openvino_gives_the_onnx_matches_on_a_real_pair(align_s2_pair):
    """The shipped model on OpenVINO in float32 on the real Sentinel-2 pair: the quarter turn and the affine prior of
    ONNX Runtime's, within 0.05 px at the query corners; in bfloat16 the same turn, within 4 px (a tenth of a model
    token of the reference here)."""
    res, at = align_s2_pair(
        {
            "onnx": {"runtime": "onnx"},
            "f32": {"runtime": "openvino", "precision": "float32"},
            "bf16": {"runtime": "openvino", "precision": "bfloat16"},
        }
    )
    turns = {name: r.timing["quarter_turns"] for name, r in res.items()}
    assert turns["f32"] == turns["bf16"] == turns["onnx"]
    assert np.abs(at["f32"] - at["onnx"]).max() < 0.05
    assert np.abs(at["bf16"] - at["onnx"]).max() < 4.0
