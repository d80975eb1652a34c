"""The LoRetta backbone on OpenVINO (CPU): the ONNX export of geoloc.models.loretta.onnx_runtime (the same cached
file), compiled by OpenVINO's CPU plugin, in bfloat16 or float32.

Where the CPU computes bfloat16 dot products itself (AVX-512 BF16 or AMX: OpenVINO then lists ``BF16`` among the
CPU's optimization capabilities) the plugin's bfloat16 convolutions run XFeat at 512² in 10.6 ms against 25.9 on
ONNX Runtime in float32 at one thread; in float32 OpenVINO takes 21.0 ms there. bfloat16 moves the descriptors
enough to change some searches' decisions (docs/benchmarks.md), so it runs only where asked. In float32, compiled
for fixed shapes, OpenVINO is the faster of the two runtimes with the same descriptors (within 1e-6), so
``runtime = "auto"`` takes it where it is installed.
"""

from __future__ import annotations

import functools
import threading
from pathlib import Path

import numpy as np
import torch
from torch import nn

from geoloc.models.loretta.onnx_runtime import ExportedBackbone, require_runtime, runtime_installed

OPENVINO_HINT = "install the extra: pip install 'geoloc[openvino]'"
# OpenVINO's Python binding initializes process-wide state on a process's first inference while it holds the
# interpreter lock, and two threads that first infer at once can deadlock there: graphs are compiled one at a time,
# and the first of them runs once before any other thread gets one
_OPENING = threading.Lock()
_FIRST_RUN = threading.Event()


def require_openvino():
    """The ``openvino`` module; AlignerUnavailableError naming the extra when it (or ``onnx``) is missing."""
    return require_runtime("openvino", "openvino", OPENVINO_HINT)


def openvino_installed() -> bool:
    """OpenVINO and ``onnx`` import."""
    return runtime_installed(require_openvino)


@functools.cache
def _core():
    return require_openvino().Core()


class OvBackbone(ExportedBackbone):
    """The backbone on OpenVINO's CPU plugin; ``bfloat16``: its inference precision is bfloat16 (else float32,
    which OpenVINO would otherwise lower to bfloat16 on a CPU that computes it). Each batch size gets its own
    compiled graph: with every axis fixed the plugin runs XFeat at 512² in 19.9 ms against 24.6 with the batch axis
    free (one thread, float32; bench/backbone.py)."""

    fixed_batch = True

    def __init__(
        self,
        backbone: nn.Module,
        threads: int | None = None,
        cache_dir: Path | None = None,
        bfloat16: bool = False,
    ):
        require_openvino()
        super().__init__(backbone, threads, cache_dir)
        self.bfloat16 = bfloat16

    def _open(self, graph: bytes | str, shape: tuple[int, int, int, int]):
        config = {
            "INFERENCE_NUM_THREADS": self.threads or torch.get_num_threads(),
            "INFERENCE_PRECISION_HINT": "bf16" if self.bfloat16 else "f32",
            "PERFORMANCE_HINT": "LATENCY",
            # pinned workers would keep the cores that the model's torch operations need next
            "ENABLE_CPU_PINNING": False,
        }
        with _OPENING:
            model = _core().read_model(graph)
            model.reshape(list(shape))
            compiled = _core().compile_model(model, "CPU", config)
            if not _FIRST_RUN.is_set():
                self._run(compiled, np.zeros(shape, np.float32))
                _FIRST_RUN.set()
        return compiled

    def _run(self, session, x: np.ndarray) -> np.ndarray:
        # a request per run: items on several threads may share nothing but the compiled model
        return session.create_infer_request().infer({0: x})[0].copy()
