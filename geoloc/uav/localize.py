"""One UAV frame against its tile: GPS → tile pixel → crop → align → homography → centre and footprint.

Pixel coordinates are keypoint (pixel-centre) coordinates throughout; ``H`` maps frame pixels to
crop pixels and the crop offset maps crop pixels to tile pixels.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from geoloc.config import FrozenConfig
from geoloc.errors import InputError, RasterReadError
from geoloc.imaging.warp import rotate_image
from geoloc.geometry.verify import check_homography, estimate_homography, image_corners, project_points
from geoloc.uav.tiles import Tile


@dataclasses.dataclass(frozen=True)
class LocalizeConfig(FrozenConfig):
    """Crop and verification settings (UAVLoc-M3 thresholds: ≥ 1000 correspondences, inlier ratio ≥ 0.8)."""

    crop_size: int = 1024
    method: str = "magsac"
    threshold: float = 3.0
    min_inliers: int = 10  # fewer robust inliers than this: a fit among random matches, not a localization
    min_correspondences: int = 1000
    min_inlier_ratio: float = 0.8
    min_pair_confidence: float = 0.0  # for aligners that report one (dense): their inlier counts prove nothing
    max_area_ratio: float = 9.0
    #: Rotate each frame north-up by its yaw before matching (for aligners that are not rotation
    #: invariant); needs yaw = heading of the image top, clockwise from north.
    yaw_prior: bool = False
    #: Quarter-turn search (geoloc.aligners.rotation): "none", "all" or degrees such as "0,180".
    rotations: str = "none"

    def __post_init__(self):
        if self.crop_size < 16:
            raise ValueError(f"crop_size must be ≥ 16, got {self.crop_size}")
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise ValueError(f"min_inlier_ratio must be in [0, 1], got {self.min_inlier_ratio}")
        if not 0.0 <= self.min_pair_confidence <= 1.0:
            raise ValueError(f"min_pair_confidence must be in [0, 1], got {self.min_pair_confidence}")


@dataclasses.dataclass(frozen=True)
class Localization:
    """Result of :func:`localize_frame`.

    ``status``: ``valid`` (thresholds met), ``weak`` (a usable homography, thresholds not met) or
    ``failed`` (no usable homography; ``reason`` says why). Points are tile pixels unless named ``*_lonlat``.
    """

    status: str
    reason: str
    tile: str
    gps_px: tuple[float, float]
    crop: tuple[int, int, int, int]
    correspondences: int = 0
    inliers: int = 0
    inlier_ratio: float = 0.0
    H_crop: np.ndarray | None = None
    pair_confidence: float | None = None
    centre_px: tuple[float, float] | None = None
    footprint_px: np.ndarray | None = None
    centre_lonlat: tuple[float, float] | None = None
    footprint_lonlat: list | None = None
    timing: dict = dataclasses.field(default_factory=dict)

    @property
    def localized(self) -> bool:
        return self.centre_lonlat is not None

    @property
    def valid(self) -> bool:
        return self.status == "valid"


def read_frame(path: str | Path) -> np.ndarray:
    """A frame image as (H, W, 3) RGB uint8; RasterReadError for a missing, empty or corrupt file."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise RasterReadError("frame file not found", path=path)
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None or img.shape[0] < 8 or img.shape[1] < 8:
        raise RasterReadError("corrupt or unreadable frame image", path=path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def north_up(frame: np.ndarray, yaw_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame rotated clockwise by ``yaw_deg`` on a canvas that holds all of it.

    Returns (image, valid mask (H', W') bool, R 3×3: frame keypoint pixels → rotated keypoint pixels).
    """
    return rotate_image(frame, -float(yaw_deg))


def _match(frame: np.ndarray, ref, aligner, cfg: "LocalizeConfig", yaw: float | None):
    """Correspondences in the frame's own pixels (yaw prior and rotation search undone)."""
    from geoloc.aligners.rotation import align_best_rotation, parse_rotations

    query, qmask, R = frame, None, None
    if cfg.yaw_prior:
        if yaw is None:
            raise InputError("yaw_prior is on but the frame has no yaw")
        query, qmask, R = north_up(frame, yaw)
    ks = parse_rotations(cfg.rotations)
    if ks == (0,):
        corr = aligner.align(query, ref, query_mask=qmask)
    else:
        corr = align_best_rotation(aligner, query, ref, rotations=ks, query_mask=qmask, method=cfg.method,
                                   threshold=cfg.threshold).correspondences
    if R is not None and len(corr):
        corr = dataclasses.replace(corr, kpts_query=project_points(np.linalg.inv(R), corr.kpts_query)
                                   .astype(np.float32), warp=None, matchability=None, affine_prior=None)
    return corr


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


def localize_frame(frame: np.ndarray, tile: Tile, lon: float, lat: float, aligner, cfg: LocalizeConfig,
                   yaw: float | None = None) -> Localization:
    """Localize one frame (H, W, 3 or H, W uint8) in ``tile`` around GPS (lon, lat); ``yaw`` for the yaw prior."""
    from geoloc.georef.crs import to_wgs84
    from geoloc.georef.footprint import footprint_from_homography
    from geoloc.georef.transform import pixel_to_crs
    from geoloc.imaging import prepare_image

    t0 = time.perf_counter()
    u, v = gps_pixel(tile, lon, lat)
    window = crop_window(tile.raster.width, tile.raster.height, u, v, cfg.crop_size)
    crop = tile.reader().crop(*window, clamp=False)  # windowed read: only these pixels leave the file
    ref = prepare_image(crop)
    t1 = time.perf_counter()
    corr = _match(frame, ref, aligner, cfg, yaw)
    t2 = time.perf_counter()
    base = dict(tile=tile.name, gps_px=(u, v), crop=window, correspondences=len(corr))
    timing = {"crop": t1 - t0, "align": t2 - t1}
    model = estimate_homography(corr.kpts_query, corr.kpts_ref, method=cfg.method, threshold=cfg.threshold)
    if not model.ok:
        return Localization("failed", model.reason, timing={**timing, "verify": time.perf_counter() - t2}, **base)
    qh, qw = frame.shape[:2]
    bad = None if model.n_inliers >= cfg.min_inliers else f"only {model.n_inliers} inliers (< {cfg.min_inliers})"
    bad = bad or check_homography(model.matrix, qw, qh, reference_area=float(window[2] * window[3]),
                           max_area_ratio=cfg.max_area_ratio)
    stats = dict(inliers=model.n_inliers, inlier_ratio=model.inlier_ratio, H_crop=model.matrix,
                 pair_confidence=corr.pair_confidence)
    if bad:
        return Localization("failed", bad, timing={**timing, "verify": time.perf_counter() - t2}, **base, **stats)
    offset = np.array([window[0], window[1]], float)
    centre = project_points(model.matrix, [[(qw - 1) / 2.0, (qh - 1) / 2.0]])[0] + offset
    corners = project_points(model.matrix, image_corners(qw, qh)) + offset
    fp = footprint_from_homography(model.matrix, (qw, qh), crop.transform, crop.crs, points_per_edge=1)
    ring = [list(c) for c in fp.geometry.exterior.coords] if hasattr(fp.geometry, "exterior") else None
    x, y = pixel_to_crs(tile.raster.transform, centre[0], centre[1])
    clon, clat = to_wgs84(tile.raster.crs, x, y)
    conf = corr.pair_confidence
    if model.n_matches < cfg.min_correspondences:
        reason = f"{model.n_matches} correspondences (< {cfg.min_correspondences})"
    elif model.inlier_ratio < cfg.min_inlier_ratio:
        reason = f"inlier ratio {model.inlier_ratio:.2f} (< {cfg.min_inlier_ratio:g})"
    elif conf is not None and conf < cfg.min_pair_confidence:
        reason = f"pair confidence {conf:.3f} (< {cfg.min_pair_confidence:g})"
    else:
        reason = ""
    ok = not reason
    return Localization("valid" if ok else "weak", reason, centre_px=(float(centre[0]), float(centre[1])),
                        footprint_px=corners, centre_lonlat=(float(clon), float(clat)), footprint_lonlat=ring,
                        timing={**timing, "verify": time.perf_counter() - t2}, **base, **stats)
