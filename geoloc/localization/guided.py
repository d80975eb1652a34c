"""Guided matching: match features only where a first placement predicts them.

Once a first aligner has placed the query, every query keypoint has a predicted position in the reference.
A second, detector-based aligner then compares each query descriptor only with the reference keypoints
within ``radius`` pixels of that prediction, and applies Lowe's ratio test among those: a far smaller set of
competitors than the whole image, so true matches survive appearance changes (season, haze, tilt) that make
the global ratio test drop them. The matches are the second aligner's own evidence: they come from its
descriptors, and the first placement only restricts where it looks.
"""

from __future__ import annotations

import numpy as np

from geoloc.aligners.base import Correspondences, Features
from geoloc.geometry.verify import project_points

#: Guided matching compares descriptors; without a ratio setting of its own an aligner gets this one.
DEFAULT_RATIO = 0.8


def _distances(dq: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """Row-wise descriptor distances of paired rows: Hamming for packed binary (uint8) descriptors, Euclidean
    otherwise."""
    if dq.dtype == np.uint8:
        return np.unpackbits(np.bitwise_xor(dq, dr), axis=1).sum(axis=1).astype(np.float32)
    return np.linalg.norm(dq.astype(np.float32) - dr.astype(np.float32), axis=1)


def guided_match(
    query: Features, reference: Features, H: np.ndarray, radius: float, ratio: float = DEFAULT_RATIO
) -> Correspondences:
    """Match ``query`` to ``reference`` features inside windows around ``H`` (3×3, query pixels → reference
    pixels) applied to each query keypoint.

    A query keypoint keeps its nearest reference descriptor among the reference keypoints within ``radius``
    pixels of its prediction when that distance is below ``ratio`` × the second nearest in the window (a
    lone candidate passes). Each reference keypoint keeps only its best query keypoint (mutual within the
    windows). ``confidence`` is 1 − the distance ratio.
    """
    from scipy.spatial import cKDTree

    if len(query) == 0 or len(reference) == 0:
        return Correspondences.empty(query.image_size, reference.image_size)
    pred = project_points(H, query.keypoints)
    ok = np.isfinite(pred).all(axis=1)
    tree_r = cKDTree(reference.keypoints)
    tree_q = cKDTree(pred[ok])
    pairs = tree_q.sparse_distance_matrix(tree_r, radius, output_type="ndarray")
    if len(pairs) == 0:
        return Correspondences.empty(query.image_size, reference.image_size)
    iq = np.flatnonzero(ok)[pairs["i"]]
    ir = pairs["j"].astype(np.int64)
    d = _distances(query.descriptors[iq], reference.descriptors[ir])
    order = np.lexsort((d, iq))
    iq, ir, d = iq[order], ir[order], d[order]
    first = np.ones(len(iq), bool)
    first[1:] = iq[1:] != iq[:-1]
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, len(iq)))
    d1 = d[starts]
    d2 = np.where(counts > 1, d[np.minimum(starts + 1, len(d) - 1)], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(d2 > 0, d1 / d2, 1.0)
    keep = r < ratio
    bq, br, bratio = iq[starts][keep], ir[starts][keep], r[keep]
    # One query keypoint per reference keypoint: the one with the lowest ratio.
    order = np.lexsort((bratio, br))
    bq, br, bratio = bq[order], br[order], bratio[order]
    uniq = np.ones(len(br), bool)
    uniq[1:] = br[1:] != br[:-1]
    bq, br, bratio = bq[uniq], br[uniq], bratio[uniq]
    conf = np.clip(1.0 - np.nan_to_num(bratio, nan=1.0), 0.0, 1.0).astype(np.float32)
    return Correspondences(query.keypoints[bq], reference.keypoints[br], conf, query.image_size, reference.image_size)
