"""One PNG per query: the photo beside its best candidate's surround with the photo drawn where its homography
puts it, inlier matches as lines, the predicted footprint (green when accepted, orange otherwise) and the
candidate footprint (white)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geoloc.export.overlay import draw_photo
from geoloc.geometry.verify import image_corners, project_points
from geoloc.localization.record import Status
from geoloc.plotting import write_png

PANEL = 512
MAX_LINES = 150


def _rgb(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img.copy()


def plot_query(path: Path, outcome) -> Path:
    """Write ``path`` (PNG) for a :class:`~geoloc.astronaut.verify.QueryOutcome`."""
    import cv2

    rec = outcome.record
    if outcome.query is None:
        left = np.zeros((PANEL, PANEL, 3), np.uint8)
    else:
        left = cv2.resize(_rgb(outcome.query.image), (PANEL, PANEL), interpolation=cv2.INTER_AREA)
    right = np.zeros((PANEL, PANEL, 3), np.uint8)
    best = outcome.best
    if best is not None:
        s = best.surround
        sh, sw = s.image.shape[:2]
        k = PANEL / max(sh, sw)
        right[: int(round(sh * k)), : int(round(sw * k))] = cv2.resize(
            _rgb(s.image), (int(round(sw * k)), int(round(sh * k))), interpolation=cv2.INTER_AREA
        )
        to_right = np.array([[k, 0, 0.5 * k - 0.5], [0, k, 0.5 * k - 0.5], [0, 0, 1]])  # pixel centres
        cv2.polylines(right, [_pts(project_points(to_right, s.footprint_quad))], True, (255, 255, 255), 1, cv2.LINE_AA)
        res = best.result
        if res.H is not None and outcome.query is not None:
            draw_photo(right, outcome.query.image, to_right @ res.H, opacity=0.6)
            qw, qh = outcome.query.size
            quad = project_points(to_right @ res.H, image_corners(qw, qh))
            colour = (0, 220, 0) if rec["status"] == Status.LOCALIZED else (255, 150, 0)
            cv2.polylines(right, [_pts(quad)], True, colour, 2, cv2.LINE_AA)
    canvas = np.concatenate([left, right], axis=1)
    if best is not None and best.result.inliers_query is not None and outcome.query is not None:
        qk = PANEL / outcome.query.size[0]
        a = (best.result.inliers_query + 0.5) * qk - 0.5
        b = project_points(to_right, best.result.inliers_ref) + [PANEL, 0]
        step = max(1, len(a) // MAX_LINES)
        for p, q in zip(a[::step], b[::step]):
            cv2.line(
                canvas, tuple(int(round(v)) for v in p), tuple(int(round(v)) for v in q), (0, 200, 255), 1, cv2.LINE_AA
            )
    label = f"{rec['query_id']}: {rec['status']}"
    if rec.get("rank") is not None:
        label += f" | cand {rec['rank']} | {rec['inliers']} inliers | success {rec['success']}"
    elif best is not None:
        label += f" | best cand {best.rank} ({best.result.inliers} inliers)"
    cv2.rectangle(canvas, (0, 0), (canvas.shape[1] - 1, 27), (0, 0, 0), -1)
    cv2.putText(canvas, label[:110], (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return write_png(path, canvas)


def _pts(p: np.ndarray) -> np.ndarray:
    return np.round(p).astype(np.int32).reshape(-1, 1, 2)
