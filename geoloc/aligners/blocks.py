"""A detector's features of one large image, extracted block by block and cut out for any window of it.

A UAV flight crops a window of its tile around every frame's GPS position, and consecutive windows overlap for the
most part. A detector whose keypoints and descriptors depend only on a neighbourhood of each keypoint (SIFT:
:meth:`~geoloc.aligners.base.DetectorAligner.block_detector`) finds in a window nearly what it finds in the image
around it, so each block of the image is extracted once, with a margin that holds its keypoints' support, and a
window takes the keypoints of the blocks it overlaps: those inside it and not within the detector's own border of
its edges, clear of its invalid pixels by half their diameter (as a masked extraction keeps them), then the
strongest, up to the aligner's budget. A keypoint near a window's edge gets its descriptor from the pixels beyond
that edge, where an extraction of the window alone replicates its border.

Coordinates are pixel centres, (0, 0) the centre of the image's top-left pixel.
"""

from __future__ import annotations

import collections
import threading
from typing import Callable

import numpy as np

from geoloc.aligners.base import DetectorAligner, Features

BLOCK = 1024  # px, the side of a block's core: a window of that side overlaps at most four blocks
MARGIN = 64  # px around a core that its extraction sees (SIFT's descriptor support at the first three octaves)
EDGE = 5  # px: OpenCV's SIFT keeps no keypoint this close to an image's edge
# blocks kept, the least recently used dropped first: two windows at a time (two threads) need at most eight;
# SIFT's features of a 1024² block of aerial imagery take a few MB
MAX_BLOCKS = 8


class BlockFeatures:
    """``aligner``'s features of an image of ``size`` (width, height) that ``read(col, row, width, height)``
    returns a window of, as (uint8 image, valid mask); thread-safe (a block is extracted once even when two
    threads need it at the same time)."""

    def __init__(
        self,
        aligner: DetectorAligner,
        read: Callable[[int, int, int, int], tuple[np.ndarray, np.ndarray]],
        size: tuple[int, int],
        block: int = BLOCK,
        margin: int = MARGIN,
        max_blocks: int = MAX_BLOCKS,
    ):
        detector = aligner.block_detector()
        if detector is None:
            raise ValueError(f"{aligner.name}'s features depend on the whole image: they cannot come from blocks")
        self.detector, self.budget = detector, aligner.config.max_keypoints
        self.read, self.size = read, size
        self.block, self.margin, self.max_blocks = block, margin, max_blocks
        self._lock = threading.Lock()
        self._blocks: collections.OrderedDict[tuple[int, int], Features] = collections.OrderedDict()
        self._extracting: dict[tuple[int, int], threading.Lock] = {}

    def window(self, col: int, row: int, width: int, height: int, mask: np.ndarray | None = None) -> Features:
        """The features of the window at (``col``, ``row``) of ``width`` × ``height`` pixels (it may reach past the
        image: nothing is found there) in the window's own pixels; ``mask`` (height, width) bool: its valid
        pixels."""
        import cv2

        w, h = self.size
        b = self.block
        cols = range(max(col, 0) // b, (min(col + width, w) - 1) // b + 1)
        rows = range(max(row, 0) // b, (min(row + height, h) - 1) // b + 1)
        parts = [self._block(i, j) for j in rows for i in cols]
        if not parts:  # the window lies off the image
            return self.detector.extract(np.zeros((height, width), np.uint8), np.zeros((height, width), bool))
        xy = np.concatenate([p.keypoints for p in parts]) - np.float32([col, row])
        diameter = np.concatenate([p.extra.get("diameter", np.zeros(len(p))) for p in parts])
        keep = (xy >= EDGE).all(axis=1) & (xy[:, 0] <= width - 1 - EDGE) & (xy[:, 1] <= height - 1 - EDGE)
        if mask is not None and not mask.all():
            dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
            px = np.rint(xy).astype(np.int64)
            inside = keep.copy()
            keep[inside] = dist[px[inside, 1], px[inside, 0]] >= diameter[inside] / 2
        idx = np.flatnonzero(keep)
        scores = np.concatenate([p.scores for p in parts])
        if len(idx) > self.budget:  # the strongest, in block and detection order
            idx = np.sort(idx[np.argsort(-scores[idx], kind="stable")[: self.budget]])
        desc = np.concatenate([p.descriptors for p in parts])
        return Features(xy[idx], desc[idx], scores[idx], (width, height), extra={"diameter": diameter[idx]})

    def _block(self, i: int, j: int) -> Features:
        """Block (i, j)'s features in image pixels: the keypoints of its core, extracted with its margin."""
        key = (i, j)
        with self._lock:
            if key in self._blocks:
                self._blocks.move_to_end(key)
                return self._blocks[key]
            busy = self._extracting.setdefault(key, threading.Lock())
        with busy:
            with self._lock:
                if key in self._blocks:
                    return self._blocks[key]
            features = self._extract(i, j)
            with self._lock:
                self._blocks[key] = features
                self._extracting.pop(key, None)
                while len(self._blocks) > self.max_blocks:
                    self._blocks.popitem(last=False)
        return features

    def _extract(self, i: int, j: int) -> Features:
        w, h = self.size
        x0, y0 = i * self.block, j * self.block
        x1, y1 = min(x0 + self.block, w), min(y0 + self.block, h)
        rx, ry = max(x0 - self.margin, 0), max(y0 - self.margin, 0)
        rw, rh = min(x1 + self.margin, w) - rx, min(y1 + self.margin, h) - ry
        image, mask = self.read(rx, ry, rw, rh)
        f = self.detector.extract(image, mask)
        xy = f.keypoints + np.float32([rx, ry])
        core = (xy[:, 0] >= x0 - 0.5) & (xy[:, 0] < x1 - 0.5) & (xy[:, 1] >= y0 - 0.5) & (xy[:, 1] < y1 - 0.5)
        diameter = f.extra.get("diameter", np.zeros(len(f), np.float32))
        return Features(xy[core], f.descriptors[core], f.scores[core], self.size, extra={"diameter": diameter[core]})
