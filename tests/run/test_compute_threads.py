"""geoloc.run.compute_threads: OpenCV's and torch's compute threads set together and restored."""

import json
import sys

import cv2

from geoloc.run.compute_threads import compute_threads, set_compute_threads


def test_the_counts_are_set_together_and_restored():
    import torch

    cv2.setNumThreads(2)
    torch.set_num_threads(2)
    assert compute_threads() == {"opencv": 2, "torch": 2}
    restore = set_compute_threads(1)
    try:
        assert compute_threads() == {"opencv": 1, "torch": 1}
    finally:
        restore()
    assert compute_threads() == {"opencv": 2, "torch": 2}


def test_torch_is_not_imported_to_set_its_threads():
    """In a process without torch only OpenCV's count is set, and torch stays unimported."""
    import subprocess

    code = (
        "import json, sys; from geoloc.run.compute_threads import compute_threads, set_compute_threads; "
        "set_compute_threads(1); print(json.dumps([compute_threads(), 'torch' in sys.modules]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert json.loads(out.stdout) == [{"opencv": 1, "torch": None}, False]
