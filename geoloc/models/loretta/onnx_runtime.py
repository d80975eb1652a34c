"""The LoRetta backbone exported to ONNX, once per input size and cached outside the repository, and run on ONNX
Runtime (here) or OpenVINO (geoloc.models.loretta.openvino_runtime).

Only the backbone runs there. The Transformer with the correlation and heads exports as well (outputs within 3e-5
of torch's) but ONNX Runtime ran it no faster than torch on a CPU (126 against 127 ms for a 512² pair, one
thread), and the affine locator's sampled consensus stays in torch. The exported graph has a fixed image size and
a free batch axis; the file is keyed by a hash of the backbone's parameters (and its ``graph_variant``, where
it has one), the export code's :data:`GRAPH_REVISION`, its input channels and that size
(``<cache>/onnx/loretta-backbone-<hash>-r<revision>-<C>x<H>x<W>.onnx``, the cache being ``$GEOLOC_CACHE`` or
``~/.cache/geoloc``), so changed weights or a changed graph never reuse an old export. ONNX Runtime
runs the graph in float32 (bfloat16 autocast does not apply).
"""

from __future__ import annotations

import hashlib
import importlib
import io
import logging
import threading
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from geoloc.errors import AlignerUnavailableError
from geoloc.models.loretta.backbones import channel_mean
from geoloc.run.atomicio import atomic_write_bytes
from geoloc.weights import user_cache_dir

log = logging.getLogger(__name__)
ONNX_HINT = "install the extra: pip install 'geoloc[onnx]'"
OPSET = 17
# part of every export's file name: raised whenever the graphs exported from the same parameters change, so that a
# cache holding the former ones exports them anew
GRAPH_REVISION = 3
# torch's ONNX exporter keeps process-wide state and refuses a second export while one runs: aligners on several
# item threads (each with its own backbone) export, and look up the cache, one at a time
_EXPORTING = threading.Lock()


def require_runtime(runtime: str, module: str, hint: str):
    """The runtime's ``module``, imported with ``onnx`` (which the export needs); AlignerUnavailableError naming
    ``hint``'s extra when either is missing."""
    try:
        importlib.import_module("onnx")
        return importlib.import_module(module)
    except ImportError as exc:
        raise AlignerUnavailableError(
            f'runtime = "{runtime}" needs {module} and onnx ({exc.name} is missing)', hint=hint
        ) from exc


def runtime_installed(require) -> bool:
    """``require()`` succeeds: its modules import (an installed but broken build does not count)."""
    try:
        require()
    except AlignerUnavailableError:
        return False
    return True


def onnxruntime_installed() -> bool:
    """ONNX Runtime and ``onnx`` import."""
    return runtime_installed(require_onnxruntime)


def require_onnxruntime():
    """The ``onnxruntime`` module; AlignerUnavailableError naming the extra when it (or ``onnx``) is missing."""
    return require_runtime("onnx", "onnxruntime", ONNX_HINT)


def parameters_hash(module: nn.Module) -> str:
    """16 hex digits of SHA-256 over the module's parameters and buffers (names, shapes and values)."""
    h = hashlib.sha256()
    for name, t in list(module.state_dict().items()):
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


class _ChannelsLast(nn.Module):
    """``backbone`` with its output (B, C, h, w) laid out as (B, h, w, C): OpenVINO computes the descriptors in that
    layout, and its reorder to (B, C, h, w) costs several times torch's (0.8 ms a 512² pass)."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.backbone = backbone

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        return self.backbone(img).permute(0, 2, 3, 1)


class ExportedBackbone(nn.Module):
    """``backbone``'s forward on a runtime that runs its ONNX export (one graph per input size, exported and opened on
    first use); the same ``out_channels``. ``threads``: the runtime's intra-op threads (None: torch's current number).
    A backbone that sees only the channel mean of its image (``channel_mean_input``, XFeat) gets that one channel: the
    graph then starts after the mean, and no copy of the three channels reaches the runtime (a one-channel image is
    taken as its own mean). Subclasses open a graph (:meth:`_open`) and run what they opened on an image batch
    (:meth:`_run`); one whose ``fixed_batch`` is true opens it once per batch size too."""

    fixed_batch = False

    def __init__(self, backbone: nn.Module, threads: int | None = None, cache_dir: Path | None = None):
        super().__init__()
        self.torch_backbone = backbone.eval()
        self.out_channels = backbone.out_channels
        self.threads = threads
        # backbones that share parameters but not their graph (``xfeat`` and ``xfeat-grid16``) differ by variant
        variant = getattr(backbone, "graph_variant", "")
        self.key = parameters_hash(backbone) + (f"-{variant}" if variant else "")
        self.channel_mean_input = getattr(backbone, "channel_mean_input", False)
        self.channels = 1 if self.channel_mean_input else 3
        self.folder = Path(cache_dir) if cache_dir is not None else user_cache_dir() / "onnx"
        self.sessions: dict[tuple[int, ...], object] = {}

    def path(self, hw: tuple[int, int]) -> Path:
        return self.folder / f"loretta-backbone-{self.key}-r{GRAPH_REVISION}-{self.channels}x{hw[0]}x{hw[1]}.onnx"

    def _export(self, hw: tuple[int, int]) -> bytes:
        """The backbone's graph at image size ``hw``, batch axis free. The tracer's warnings are about the traced
        shape branches and the input instance norm, both right for a graph of one fixed size."""
        buf = io.BytesIO()
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                _ChannelsLast(self.torch_backbone),
                (torch.zeros(1, self.channels, *hw),),
                buf,
                input_names=["image"],
                output_names=["descriptors"],
                dynamic_axes={"image": {0: "batch"}, "descriptors": {0: "batch"}},
                opset_version=OPSET,
                dynamo=False,
            )
        return buf.getvalue()

    def _graph(self, hw: tuple[int, int]) -> bytes | str:
        """The cached export's path, exporting it first where it is missing; the graph itself where the cache
        cannot be written (it is then exported again by the next process)."""
        path = self.path(hw)
        if path.is_file():
            return str(path)
        graph = self._export(hw)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, graph)
        except OSError as exc:
            log.warning("ONNX export not cached (%s): set GEOLOC_CACHE to a writable folder", exc)
            return graph
        return str(path)

    def session(self, hw: tuple[int, int], batch: int = 1):
        """The runtime's opened graph for images of size ``hw`` (and ``batch`` of them where ``fixed_batch``),
        exported and opened on first use."""
        key = (batch, *hw) if self.fixed_batch else hw
        if key not in self.sessions:
            with _EXPORTING:
                graph = self._graph(hw)
            self.sessions[key] = self._open(graph, (batch, self.channels, *hw))
        return self.sessions[key]

    def _open(self, graph: bytes | str, shape: tuple[int, int, int, int]):
        """The runtime's opened ``graph`` for inputs of ``shape`` (its batch free unless ``fixed_batch``)."""
        raise NotImplementedError

    def _run(self, session, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        hw = (int(img.shape[-2]), int(img.shape[-1]))
        x = img.detach().float().cpu()
        x = (channel_mean(x) if self.channels == 1 and x.shape[1] != 1 else x).contiguous().numpy()
        out = torch.from_numpy(self._run(self.session(hw, x.shape[0]), x))
        return out.permute(0, 3, 1, 2).contiguous().to(img.device)


class OrtBackbone(ExportedBackbone):
    """The backbone on ONNX Runtime (CPU), in float32."""

    def __init__(self, backbone: nn.Module, threads: int | None = None, cache_dir: Path | None = None):
        self.ort = require_onnxruntime()
        super().__init__(backbone, threads, cache_dir)

    def _open(self, graph: bytes | str, shape: tuple[int, int, int, int]):
        opts = self.ort.SessionOptions()
        opts.graph_optimization_level = self.ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = self.threads or torch.get_num_threads()
        opts.inter_op_num_threads = 1
        # its workers otherwise spin between runs, on the cores the model's torch operations need next
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        return self.ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])

    def _run(self, session, x: np.ndarray) -> np.ndarray:
        (out,) = session.run(None, {"image": x})
        return out
