"""Overview PNG of a region's run (as LoRetta's UAVLoc-M3 figure): tile thumbnail, the localized frames drawn
where their homographies put them (at most ``MAX_PHOTOS``, evenly spread), GPS track, footprints, predicted
centres and annotated → predicted vectors. Drawn with OpenCV (no plotting dependency).

Colours: GPS track and positions blue, footprints green (valid) / orange (weak), predicted centres
red, annotated centres yellow, annotated → predicted vectors white.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geoloc.errors import GeolocError
from geoloc.export.overlay import draw_photo
from geoloc.imaging import prepare_image
from geoloc.localization.record import Status
from geoloc.plotting import write_png
from geoloc.uav.frames import Region
from geoloc.uav.localize import read_frame

MAX_SIDE = 1600
MAX_PHOTOS = 64
_BLUE, _GREEN, _ORANGE, _RED, _YELLOW, _WHITE = (
    (60, 120, 255),
    (40, 220, 60),
    (255, 150, 0),
    (255, 40, 40),
    (255, 230, 0),
    (255, 255, 255),
)


def _extent(records: list[dict], width: int, height: int, margin: float = 0.15) -> tuple[int, int, int, int]:
    pts = []
    for r in records:
        for k in ("gps_px", "centre_px", "truth_px"):
            if r.get(k):
                pts.append(r[k])
        pts += r.get("footprint_px") or []
    if not pts:
        return 0, 0, width, height
    p = np.asarray(pts, float)
    lo, hi = p.min(0), p.max(0)
    pad = np.maximum((hi - lo) * margin, 64)
    c0, r0 = np.floor(np.maximum(lo - pad, 0)).astype(int)
    c1, r1 = np.ceil(np.minimum(hi + pad, [width, height])).astype(int)
    if c1 <= c0 or r1 <= r0:
        return 0, 0, width, height
    return int(c0), int(r0), int(c1 - c0), int(r1 - r0)


def render_overview(region: Region, tile_name: str, records: list[dict]) -> np.ndarray:
    """(H, W, 3) RGB uint8 overview of ``records`` on tile ``tile_name`` (thumbnail read decimated)."""
    import cv2

    tile = region.tiles.by_name(tile_name)
    c0, r0, w, h = _extent(records, tile.raster.width, tile.raster.height)
    s = min(1.0, MAX_SIDE / max(w, h))
    out_shape = (max(1, int(round(h * s))), max(1, int(round(w * s))))
    pix = tile.reader().read((c0, r0, w, h), out_shape=out_shape)
    img = prepare_image(pix).image
    img = np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img)
    img = (img.astype(np.float32) * 0.75).astype(np.uint8)  # dim the map so the overlay reads
    sx, sy = out_shape[1] / w, out_shape[0] / h

    def px(p):
        return int(round((p[0] + 0.5 - c0) * sx)), int(round((p[1] + 0.5 - r0) * sy))

    to_thumb = np.array([[sx, 0.0, (0.5 - c0) * sx - 0.5], [0.0, sy, (0.5 - r0) * sy - 0.5], [0.0, 0.0, 1.0]])
    _draw_frames(img, records, to_thumb)
    thick = max(1, int(round(max(out_shape) / 800)))
    track = [px(r["gps_px"]) for r in sorted(records, key=lambda r: r.get("id") or 0) if r.get("gps_px")]
    if len(track) >= 2:
        cv2.polylines(img, [np.array(track, np.int32)], False, _BLUE, thick, cv2.LINE_AA)
    for r in records:
        if r.get("footprint_px"):
            colour = _GREEN if r.get("status") == Status.LOCALIZED else _ORANGE
            cv2.polylines(
                img, [np.array([px(p) for p in r["footprint_px"]], np.int32)], True, colour, thick, cv2.LINE_AA
            )
    for p in track:
        cv2.circle(img, p, 3 * thick, _BLUE, -1, cv2.LINE_AA)
    for r in records:
        if r.get("truth_px"):
            t = px(r["truth_px"])
            cv2.drawMarker(img, t, _YELLOW, cv2.MARKER_TILTED_CROSS, 8 * thick, thick, cv2.LINE_AA)
            if r.get("centre_px"):
                cv2.arrowedLine(img, t, px(r["centre_px"]), _WHITE, thick, cv2.LINE_AA, tipLength=0.3)
        if r.get("centre_px"):
            cv2.circle(img, px(r["centre_px"]), 3 * thick, _RED, -1, cv2.LINE_AA)
    legend = [
        ("GPS track", _BLUE),
        ("footprint valid", _GREEN),
        ("footprint weak", _ORANGE),
        ("predicted centre", _RED),
        ("annotated centre", _YELLOW),
        ("annotated -> predicted", _WHITE),
    ]
    scale = 0.45 * thick
    cv2.rectangle(img, (4, 4), (int(220 * thick), int((18 * len(legend) + 30) * thick)), (0, 0, 0), -1)
    cv2.putText(
        img,
        f"{region.name} / {tile_name}",
        (10, int(20 * thick)),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        _WHITE,
        1,
        cv2.LINE_AA,
    )
    for i, (label, colour) in enumerate(legend):
        y = int((38 + 18 * i) * thick)
        cv2.circle(img, (int(16 * thick), y - 4 * thick), 4 * thick, colour, -1)
        cv2.putText(img, label, (int(28 * thick), y), cv2.FONT_HERSHEY_SIMPLEX, scale, _WHITE, 1, cv2.LINE_AA)
    return img


def _draw_frames(img: np.ndarray, records: list[dict], to_thumb: np.ndarray) -> None:
    """The localized frames warped onto the thumbnail (``to_thumb``: tile pixel centres → thumbnail's)."""
    placed = [r for r in records if r.get("H_crop") and r.get("crop") and r.get("centre_px")]
    for r in placed[:: max(1, -(-len(placed) // MAX_PHOTOS))]:
        try:
            frame = read_frame(r["image"])
        except GeolocError:  # moved or deleted since the run: the outline alone is drawn
            continue
        offset = np.array([[1.0, 0.0, r["crop"][0]], [0.0, 1.0, r["crop"][1]], [0.0, 0.0, 1.0]])
        draw_photo(img, frame, to_thumb @ offset @ np.asarray(r["H_crop"], float).reshape(3, 3), opacity=0.8)


def plot_region(region: Region, records: list[dict], path: str | Path) -> list[Path]:
    """Write one overview PNG per tile used (``path`` itself for a single tile, else ``<stem>_<tile>.png``)."""
    path = Path(path)
    by_tile: dict[str, list[dict]] = {}
    for r in records:
        if r.get("tile"):
            by_tile.setdefault(r["tile"], []).append(r)
    written = []
    for name, rs in sorted(by_tile.items()):
        target = path if len(by_tile) == 1 else path.with_name(f"{path.stem}_{Path(name).stem}.png")
        img = render_overview(region, name, rs)
        written.append(write_png(target, img))
    return written
