"""One UAV frame against its tile: GPS → tile pixel → crop → align → homography → centre and footprint.

Pixel coordinates are keypoint (pixel-centre) coordinates throughout; ``H`` maps frame pixels to
crop pixels and the crop offset maps crop pixels to tile pixels.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from geoloc.config.frozen import FrozenConfig, setting
from geoloc.config.match import MatchSettings
from geoloc.errors import InputError, RasterReadError
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.crs import to_wgs84
from geoloc.georef.transform import Georeference, pixel_to_crs
from geoloc.imagefile import image_size, require_complete, require_pixels
from geoloc.imaging import prepare_image
from geoloc.localization import AcceptancePolicy, AlignerChain, Localization, Placement, localize
from geoloc.localization.core import Expectation
from geoloc.uav.frames import Pose
from geoloc.uav.tiles import Tile


@dataclasses.dataclass(frozen=True)
class LocalizeConfig(FrozenConfig):
    """``[localize]``: the crop around the GPS position and what the frame's metadata adds to the match."""

    crop_size: int = setting(1024, ge=16)  # px
    #: The frame's yaw orients it (yaw = heading of the image top, clockwise from north): an aligner that
    #: searches quarter turns itself (loretta) runs at that orientation (:func:`known_pose`); for the others the
    #: frame is turned north-up, the yaw being the rotation search's hint.
    yaw_prior: bool = False
    #: Horizontal field of view of the camera (0: unknown). With the frame's altitude it gives the frame's
    #: footprint, and the frame is resampled to the tile's pixel size before matching.
    fov_deg: float = setting(0.0, ge=0, lt=180)


#: The smallest frame side that can be matched.
MIN_FRAME_PX = 8
#: The rotation search a frame without yaw gets when the yaw prior is on: the angles the aligner needs.
NO_YAW_ROTATIONS = "auto"


def read_frame(path: str | Path) -> np.ndarray:
    """A frame image as (H, W, 3) RGB uint8; RasterReadError for a missing, empty, truncated or corrupt file."""
    import cv2

    path = Path(path)
    if path.is_dir():
        raise RasterReadError("is a folder, not a frame image", path=path)
    if not path.is_file():
        raise RasterReadError("frame file not found", path=path)
    require_complete(path)
    size = image_size(path)
    if size is not None:
        require_pixels(path, *size)
        if min(size) < MIN_FRAME_PX:
            raise RasterReadError(
                f"frame of {size[0]}×{size[1]} px is too small to match (at least {MIN_FRAME_PX}×{MIN_FRAME_PX} px)",
                path=path,
            )
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None or img.shape[0] < MIN_FRAME_PX or img.shape[1] < MIN_FRAME_PX:
        raise RasterReadError("corrupt or unreadable frame image", path=path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def crop_window(width: int, height: int, u: float, v: float, size: int) -> tuple[int, int, int, int]:
    """(col_off, row_off, w, h) of a ``size`` crop centred on keypoint (u, v), shifted to lie inside the tile."""
    w, h = min(size, width), min(size, height)
    col = int(round(u + 0.5 - w / 2))
    row = int(round(v + 0.5 - h / 2))
    return min(max(col, 0), width - w), min(max(row, 0), height - h), w, h


def gps_pixel(tile: Tile, lon: float, lat: float) -> tuple[float, float]:
    """The GPS position in tile keypoint pixels; InputError when it falls outside the tile."""
    u, v = tile.raster.lonlat_to_pixel(lon, lat)
    u, v = float(u), float(v)
    if not bool(tile.raster.contains_pixel(u, v)):
        raise InputError(f"GPS ({lon:.6f}, {lat:.6f}) falls outside tile {tile.name}")
    return u, v


def _mercator(wkt: str) -> bool:
    return "mercator" in wkt and "transverse" not in wkt


def footprint_side_px(tile: Tile, lat: float, alt: float | None, fov_deg: float, frame_size) -> float | None:
    """The frame's footprint side in tile pixels from its altitude (metres above ground) and horizontal field of
    view (flat ground, nadir view); None when either is unknown."""
    if not alt or alt <= 0 or not fov_deg:
        return None
    side_m = 2.0 * alt * math.tan(math.radians(fov_deg) / 2.0)
    T = tile.raster.transform
    gsd = math.sqrt(abs(T.a * T.e - T.b * T.d))  # CRS units per pixel
    if tile.raster.crs is not None and tile.raster.crs.is_geographic:
        gsd *= 111_320.0 * math.sqrt(abs(math.cos(math.radians(lat))))
    elif tile.raster.crs is not None and _mercator(tile.raster.crs.to_wkt().lower()):
        gsd *= math.cos(math.radians(lat))  # Web Mercator metres are 1/cos(lat) ground metres
    w, h = frame_size
    return side_m / gsd * math.sqrt(h / w)  # the side of the footprint's area-equivalent square


#: What a cascade entry at the orientation its frame's yaw gives is called in the attempts (``loretta@yaw``).
KNOWN_POSE_SUFFIX = "@yaw"


def known_pose(aligner, yaw: float, reference_over_query: float | None = None) -> tuple[AlignerChain, float] | None:
    """``aligner`` (an aligner or a cascade) for a frame of known ``yaw`` (degrees clockwise from north, the image
    top's heading) → (the cascade with each aligner that searches quarter turns itself (``at_known_pose``:
    loretta) at the one orientation the yaw gives, named ``<name>@yaw`` in the attempts, and after them those
    aligners with their own search, for a frame whose yaw is wrong (a cascade of mode ``best`` runs them all);
    the rotation hint of the frame), or None when no aligner of it can take it.

    The frame shows the ground turned counter-clockwise by its yaw, and those aligners turn the north-up crop to
    match instead of searching. When every other aligner of the cascade is rotation invariant the frame is left
    as it is (hint 0): turning it onto a canvas that holds it would shrink it in loretta's input (by up to 1/√2)
    and blacken its corners. Otherwise the hint is the yaw (north-up, as those aligners need) and the crop is not
    turned. ``reference_over_query``: the crop's ground over the frame's, per side (from the altitude and the
    field of view), when known."""
    chain = AlignerChain.of(aligner)
    aligners = [e.aligner for e in chain.entries if e.aligner is not None]
    if not any(hasattr(a, "at_known_pose") for a in aligners):
        return None
    hint = 0.0 if all(hasattr(a, "at_known_pose") or float(a.rotation_period_deg) <= 0 for a in aligners) else -yaw
    if reference_over_query is not None and hint:  # the canvas that holds the turned frame spans more ground
        t = math.radians(yaw)
        reference_over_query /= abs(math.cos(t)) + abs(math.sin(t))
    entries = [
        dataclasses.replace(
            e, name=e.name + KNOWN_POSE_SUFFIX, aligner=e.aligner.at_known_pose(yaw + hint, reference_over_query)
        )
        if hasattr(e.aligner, "at_known_pose")
        else e
        for e in chain.entries
    ]
    searching = [e for e in chain.entries if hasattr(e.aligner, "at_known_pose")]
    return AlignerChain(entries + searching, chain.mode), hint


def localize_frame(
    frame: np.ndarray,
    tile: Tile,
    pose: Pose,
    aligner,
    cfg: LocalizeConfig,
    match: MatchSettings,
    policy: AcceptancePolicy,
) -> Localization:
    """Localize one frame (H, W, 3 or H, W uint8) in ``tile`` around its ``pose``'s GPS position with ``aligner``
    (an aligner or a cascade), ``match`` settings and acceptance ``policy``; the pose's yaw for the yaw prior, its
    altitude (with ``cfg.fov_deg``) for scale normalization. With the yaw prior, the aligners that search quarter
    turns themselves run at the yaw's orientation first (:func:`known_pose`), and search only where that
    placement is not accepted (after the pose of an earlier aligner's placement, ``[match] placement_pose``).

    The core's :class:`~geoloc.localization.core.Localization` of the frame in its crop (``H`` (3, 3) maps frame
    pixels → crop pixels), with its ``placement`` on the tile (the crop window; with a usable homography the
    centre and corners in tile pixels and WGS84) and ``timing`` (seconds: crop, align, verify)."""
    t0 = time.perf_counter()
    u, v = gps_pixel(tile, pose.lon, pose.lat)
    window = crop_window(tile.raster.width, tile.raster.height, u, v, cfg.crop_size)
    crop = tile.reader().crop(*window, clamp=False)  # windowed read: only these pixels leave the file
    ref = prepare_image(crop)
    t1 = time.perf_counter()
    if cfg.yaw_prior and pose.yaw is None:  # no attitude for this frame: its rotation is searched instead
        cfg, match = cfg.replace(yaw_prior=False), match.replace(rotation_search=NO_YAW_ROTATIONS)
    hint = -float(pose.yaw) if cfg.yaw_prior else 0.0  # north-up: turn the frame clockwise by its yaw
    qh, qw = frame.shape[:2]
    side = footprint_side_px(tile, pose.lat, pose.alt, cfg.fov_deg, (qw, qh))
    ratio = math.sqrt(window[2] * window[3]) / side if side else None  # the crop's ground over the frame's
    known = known_pose(aligner, float(pose.yaw), ratio) if cfg.yaw_prior else None
    loc = localize(
        aligner if known is None else known[0],
        frame,
        ref,
        settings=match,
        policy=policy,
        expected=Expectation(
            rotation_deg=hint if known is None else known[1], side_px=side, area_px=side * side if side else None
        ),
        georef=Georeference(crop.transform, crop.crs),
        points_per_edge=1,
        # a detector's features of the crop come from blocks of the tile, each extracted once per run (the frames
        # of a flight crop overlapping windows); a photometric normalization is the crop's own, so it needs the crop
        reference_features=(
            (lambda al: tile.window_features(al, window, ref.mask)) if match.photometric == "none" else None
        ),
    )
    t2 = time.perf_counter()
    timing = {
        "crop": t1 - t0,
        "align": loc.timing.get("align", t2 - t1),
        "verify": max(0.0, (t2 - t1) - loc.timing.get("align", 0.0)),
    }
    if not loc.usable:
        return dataclasses.replace(loc, placement=Placement(tile.name, window), timing=timing)
    offset = np.array([window[0], window[1]], float)
    centre = project_points(loc.H, [[(qw - 1) / 2.0, (qh - 1) / 2.0]])[0] + offset
    corners = project_points(loc.H, image_corners(qw, qh)) + offset
    x, y = pixel_to_crs(tile.raster.transform, centre[0], centre[1])
    clon, clat = to_wgs84(tile.raster.crs, x, y)
    placement = Placement(
        tile.name,
        window,
        centre_px=(float(centre[0]), float(centre[1])),
        corners_px=corners,
        centre_lonlat=(float(clon), float(clat)),
    )
    return dataclasses.replace(loc, placement=placement, timing=timing)
