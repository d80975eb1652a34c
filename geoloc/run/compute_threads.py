"""The compute threads of this process: OpenCV's, and torch's when torch is imported, read and set together
(a run that never imports torch does not import it for this)."""

from __future__ import annotations

import sys
from typing import Callable


def compute_threads() -> dict:
    """{``opencv``: its thread count, ``torch``: torch's, or None when torch is not imported}."""
    import cv2

    torch = sys.modules.get("torch")
    return {"opencv": cv2.getNumThreads(), "torch": torch.get_num_threads() if torch is not None else None}


def set_compute_threads(n: int) -> Callable[[], None]:
    """``n`` OpenCV and torch (when imported) compute threads in this process; returns what restores the counts
    from before (torch's only if it was imported then)."""
    import cv2

    before = compute_threads()
    cv2.setNumThreads(n)
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)

    def restore() -> None:
        cv2.setNumThreads(before["opencv"])
        if before["torch"] is not None and sys.modules["torch"].get_num_threads() != before["torch"]:
            sys.modules["torch"].set_num_threads(before["torch"])

    return restore
