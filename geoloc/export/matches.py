"""The evidence of a placement: a capped sample of its inlier correspondences, kept beside the run's records, and
the match view drawn from it (the photo and its reference side by side, the inliers joined by lines).

``OUT/matches/<key>.json`` (written at run time, atomically, for every placed item): ``query_px`` the photo's
keypoints (pixel centres of the photo file), ``reference_lonlat`` the matched reference points (WGS84, so any
view of the reference can draw them), ``inliers`` how many the fit had, ``corners_lonlat`` the photo's outer
corners TL, TR, BR, BL through its homography (what the report drapes the photo along); for an astronaut photo
that was not localized, its best rejected attempt, with ``accepted: false`` and its ``candidate_rank``. At most
:data:`MAX_PAIRS` pairs, spread over the photo (:func:`geoloc.export.gcps.balanced_subset`).
``OUT/matches/<key>-match.jpg`` is drawn from it by the report, for the items it shows.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from geoloc.export.gcps import balanced_subset
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.crs import to_wgs84
from geoloc.georef.transform import pixel_to_crs
from geoloc.run.atomicio import atomic_write_bytes, atomic_write_text
from geoloc.run.safepath import safe_stem

FOLDER = "matches"
MAX_PAIRS = 200
#: Lines a match view draws at most (spread over the photo).
MAX_DRAWN = 80
#: A match view's width (px) and size (bytes) at most; its JPEG quality is lowered until it fits.
VIEW_WIDTH, VIEW_BYTES = 1024, 200_000


def inliers_path(out_dir: str | Path, key: str) -> Path:
    return Path(out_dir) / FOLDER / f"{safe_stem(key)}.json"


def view_path(out_dir: str | Path, key: str) -> Path:
    return Path(out_dir) / FOLDER / f"{safe_stem(key)}-match.jpg"


def _lonlat(px: np.ndarray, transform, crs) -> list:
    x, y = pixel_to_crs(transform, px[:, 0], px[:, 1])
    lon, lat = to_wgs84(crs, x, y)
    return np.column_stack([lon, lat]).round(8).tolist()


def write_inliers(
    out_dir: str | Path, key: str, H, photo_size, query_px, ref_px, ref_transform, ref_crs, **facts
) -> Path:
    """Keep one placement's evidence: ``H`` (photo pixels → reference pixels of ``ref_transform``/``ref_crs``)
    as the photo's corners (``photo_size`` = (width, height)), and a sample of its inliers: ``query_px`` (N, 2)
    photo keypoints, ``ref_px`` (N, 2) their matches in reference pixels; ``facts``: more fields of the file
    (``accepted: false`` and the ``candidate_rank`` of a rejected item's best attempt). Returns the file."""
    q, r = np.asarray(query_px, float).reshape(-1, 2), np.asarray(ref_px, float).reshape(-1, 2)
    keep = balanced_subset(q, photo_size, MAX_PAIRS)
    corners = project_points(np.asarray(H, float), image_corners(*photo_size))
    doc = {
        "key": str(key),
        "inliers": len(q),
        "corners_lonlat": _lonlat(corners, ref_transform, ref_crs),
        "query_px": np.round(q[keep], 2).tolist(),
        "reference_lonlat": _lonlat(r[keep], ref_transform, ref_crs),
        **facts,
    }
    path = inliers_path(out_dir, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps(doc))


def read_inliers(out_dir: str | Path, key: str) -> dict | None:
    path = inliers_path(out_dir, key)
    return json.loads(path.read_text()) if path.is_file() else None


def _rgb(img: np.ndarray) -> np.ndarray:
    return np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img[..., :3]


def match_view(photo: np.ndarray, reference: np.ndarray, query_px, reference_px) -> bytes:
    """The JPEG of ``photo`` and ``reference`` (uint8 images) side by side at one height, each inlier pair joined
    by a line (at most :data:`MAX_DRAWN`, spread over the photo; ``query_px`` in the photo's pixels,
    ``reference_px`` in the reference's), at most :data:`VIEW_WIDTH` px wide and :data:`VIEW_BYTES` large."""
    import cv2
    from PIL import Image

    a, b = _rgb(photo), _rgb(reference)
    h = min(a.shape[0], b.shape[0], 480)
    sa, sb = h / a.shape[0], h / b.shape[0]
    wa, wb = max(1, round(a.shape[1] * sa)), max(1, round(b.shape[1] * sb))
    if wa + wb > VIEW_WIDTH:
        f = VIEW_WIDTH / (wa + wb)
        h, sa, sb, wa, wb = max(1, round(h * f)), sa * f, sb * f, max(1, round(wa * f)), max(1, round(wb * f))
    canvas = np.concatenate(
        [
            cv2.resize(np.ascontiguousarray(a), (wa, h), interpolation=cv2.INTER_AREA),
            cv2.resize(np.ascontiguousarray(b), (wb, h), interpolation=cv2.INTER_AREA),
        ],
        axis=1,
    )
    rng = np.random.default_rng(0)
    query_px, reference_px = np.asarray(query_px, float).reshape(-1, 2), np.asarray(reference_px, float)
    drawn = balanced_subset(query_px, (a.shape[1], a.shape[0]), MAX_DRAWN)
    for (u, v), (x, y) in zip(query_px[drawn], reference_px[drawn]):
        colour = tuple(int(c) for c in rng.integers(64, 256, 3))
        p, q = (round((u + 0.5) * sa), round((v + 0.5) * sa)), (wa + round((x + 0.5) * sb), round((y + 0.5) * sb))
        cv2.line(canvas, p, q, colour, 1, cv2.LINE_AA)
        cv2.circle(canvas, p, 2, colour, -1, cv2.LINE_AA)
        cv2.circle(canvas, q, 2, colour, -1, cv2.LINE_AA)
    for quality in (85, 70, 55, 40, 25):
        buf = io.BytesIO()
        Image.fromarray(canvas).save(buf, "JPEG", quality=quality)
        if buf.tell() <= VIEW_BYTES:
            break
    return buf.getvalue()


def write_match_view(path: str | Path, photo, reference, query_px, reference_px) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, match_view(photo, reference, query_px, reference_px))
