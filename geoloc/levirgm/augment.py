"""Augmented LEVIR-GM pairs from an aligned source pair.

Geometry (all pixel-centre coordinates; the pair is ``size``×``size``, c = (size − 1)/2):

- reference R samples the reference source at q_r(p) = c_r + k·(p + d(p) − c), an axis-aligned
  crop of ``crop`` = k·size source pixels (1024 → 512 when the region allows, smaller for small
  scenes) carrying the non-rigid perturbation d;
- sensed S samples the sensed source at q_s(p) = c_s + k·L·(p − c) with L = R(θ)·Sh(φ)/s
  (rotation θ ∈ ±π, shear φ ∈ ±π/6, scale s: S shows a region s× smaller, magnified);
- the dense target W̄(p) = L⁻¹·(q_r(p) − c_s)/k + c (sensed pixels), stored normalized;
- the affine target Ā = [L⁻¹ | L⁻¹·(c_r − c_s)/(k·size/2)] on normalized coordinates (x, y, 1);
- M̄ = M_init(q_r(p)) == 1 (nearest cell) and W̄(p) inside S.

Validity: both sampling maps must stay inside the region block and the sources' valid mask (so no
artificial black border exists); otherwise the draw is rejected and redrawn.

Oblique view (``p_tilt``): the sensed image is then a pinhole camera tilted by τ ≤ ``max_tilt`` about its centre,
q_s(p) = c_s + k·L·(G(p) − c) with G the homography oblique pixel → nadir pixel (normalized to G(c) = c and unit
area scale at c); W̄(p) = G⁻¹(L⁻¹·(q_r(p) − c_s)/k + c), and Ā is the least-squares affine of W̄ over M̄ = 1.

Appearance (``appearance``, :mod:`geoloc.levirgm.appearance`): season, sensor colour, haze, clouds, blur,
resolution loss and JPEG on the rendered sensed image; geometry is untouched, M̄ = 0 where W̄ lands under a cloud.

Scale range by ground sampling distance: 1.0–4.0 for ≤ 4 m sources, 0.8–1.5 for ≥ 128 m sources,
log-linearly interpolated in between. Non-rigid levels (centres, max amplitude in px at a
1024-px crop) (8, 32), (16, 24), (24, 16), (32, 8): ≤ 1 m sources get all four, ≤ 4 m the finest
three, ≤ 32 m two, coarser ones the finest only. Each level is a sum of Gaussian bumps of random
vectors (|v| ≤ amplitude) at random centres, σ = 0.6·size/√centres, rescaled to stay ≤ the amplitude
and fold-free.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from geoloc.config.frozen import FrozenConfig
from geoloc.errors import InputError
from geoloc.levirgm.appearance import AppearanceConfig, photo_appearance
from geoloc.levirgm.dataset import LevirPair
from geoloc.levirgm.matchability import PseudoMatchability
from geoloc.levirgm.sources import AlignedSource, Block

PERTURB_LEVELS = ((8, 32.0), (16, 24.0), (24, 16.0), (32, 8.0))


@dataclasses.dataclass(frozen=True)
class AugmentConfig(FrozenConfig):
    size: int = 512
    max_crop: int = 1024
    min_crop: int = 256
    crop_fit: float = 1.8  # crop ≤ block side / crop_fit (room for rotation and translation)
    rotation: float = math.pi
    shear: float = math.pi / 6
    translation: float = 0.25  # |t| ≤ translation·crop per axis, before clipping into the block
    scale_fine: tuple = (1.0, 4.0)  # sources ≤ 4 m
    scale_coarse: tuple = (0.8, 1.5)  # sources ≥ 128 m
    perturb: bool = True
    min_positive: float = 0.02  # minimum fraction of M̄ = 1 pixels
    max_tries: int = 100
    p_tilt: float = 0.0  # probability of an oblique sensed view
    max_tilt: float = math.radians(60)


def scale_range(gsd_m: float, cfg: AugmentConfig) -> tuple[float, float]:
    t = float(np.clip(math.log(max(gsd_m, 1e-6) / 4.0) / math.log(128.0 / 4.0), 0.0, 1.0))
    lo = cfg.scale_fine[0] + t * (cfg.scale_coarse[0] - cfg.scale_fine[0])
    hi = cfg.scale_fine[1] + t * (cfg.scale_coarse[1] - cfg.scale_fine[1])
    return lo, hi


def perturb_levels(gsd_m: float) -> tuple[tuple[int, float], ...]:
    n = 4 if gsd_m <= 1 else 3 if gsd_m <= 4 else 2 if gsd_m <= 32 else 1
    return PERTURB_LEVELS[-n:]


def linear_part(theta: float, shear: float, scale: float) -> np.ndarray:
    """L = R(θ)·Sh(φ)/s, (2, 2)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]]) @ np.array([[1.0, math.tan(shear)], [0.0, 1.0]]) / scale


def displacement_field(size: int, levels, rng: np.random.Generator, step: int = 8) -> np.ndarray:
    """Smooth fold-free displacement (size, size, 2) float32 in output pixels (sum over ``levels``,
    amplitudes given for a 1024-px crop and scaled by size/1024)."""
    import cv2

    g = np.arange(0, size + step, step, dtype=np.float64)
    gx, gy = np.meshgrid(g, g)
    total = np.zeros(gx.shape + (2,))
    for n_centres, amp1024 in levels:
        amp = amp1024 * size / 1024.0
        centres = rng.uniform(0, size, (n_centres, 2))
        ang = rng.uniform(0, 2 * np.pi, n_centres)
        mag = rng.uniform(0, amp, n_centres)
        vec = np.stack([np.cos(ang), np.sin(ang)], 1) * mag[:, None]
        sigma = 0.6 * size / math.sqrt(n_centres)
        w = np.exp(-((gx[..., None] - centres[:, 0]) ** 2 + (gy[..., None] - centres[:, 1]) ** 2) / (2 * sigma**2))
        field = w @ vec
        peak = np.linalg.norm(field, axis=-1).max()
        if peak > amp > 0:
            field *= amp / peak
        total += field
    # Fold-free: the Jacobian of p + d(p) keeps a positive determinant well away from 0.
    for _ in range(8):
        dxx = np.gradient(total[..., 0], step, axis=1)
        dxy = np.gradient(total[..., 0], step, axis=0)
        dyx = np.gradient(total[..., 1], step, axis=1)
        dyy = np.gradient(total[..., 1], step, axis=0)
        if ((1 + dxx) * (1 + dyy) - dxy * dyx).min() > 0.5:
            break
        total *= 0.5
    pix = np.arange(size, dtype=np.float32) / step
    mx, my = np.meshgrid(pix, pix)
    return cv2.remap(total.astype(np.float32), mx, my, cv2.INTER_LINEAR)


def tilt_homography(size: int, tilt: float, azimuth: float, half_fov: float) -> np.ndarray:
    """G (3, 3): pixel of a ``size``² view tilted by ``tilt`` toward ``azimuth`` → pixel of the nadir view, for a
    pinhole camera rotating about its centre (G = K·R·K⁻¹, focal length from the half-diagonal field of view),
    then a similarity so that G(c) = c with unit area scale at c (c the image centre)."""
    c = (size - 1) / 2.0
    f = c * math.sqrt(2) / math.tan(half_fov)
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    ca, sa = math.cos(azimuth), math.sin(azimuth)
    Rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])
    ct, st = math.cos(tilt), math.sin(tilt)
    Rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    G = K @ Rz @ Rx @ Rz.T @ np.linalg.inv(K)
    centre = _project(G, np.array([c, c]))
    eps = 0.5
    jac = np.stack(
        [
            (_project(G, np.array([c + eps, c])) - _project(G, np.array([c - eps, c]))) / (2 * eps),
            (_project(G, np.array([c, c + eps])) - _project(G, np.array([c, c - eps]))) / (2 * eps),
        ],
        1,
    )
    s = 1.0 / math.sqrt(abs(np.linalg.det(jac)))
    S = np.array([[s, 0, c - s * centre[0]], [0, s, c - s * centre[1]], [0, 0, 1.0]])
    G = S @ G
    return G / (G[2] @ np.array([c, c, 1.0]))


def _project(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(…, 2) points through the homography H (no check of the sign of w)."""
    h = pts @ H[:, :2].T + H[:, 2]
    return h[..., :2] / h[..., 2:]


def _inside(q: np.ndarray, block: Block, margin: float = 1.0) -> bool:
    return bool(
        q[..., 0].min() >= block.x0 + margin
        and q[..., 0].max() <= block.x1 - 1 - margin
        and q[..., 1].min() >= block.y0 + margin
        and q[..., 1].max() <= block.y1 - 1 - margin
    )


def _all_valid(q: np.ndarray, valid: np.ndarray) -> bool:
    x = np.rint(q[..., 0]).astype(np.int64)
    y = np.rint(q[..., 1]).astype(np.int64)
    # Bilinear sampling touches the 2×2 neighbourhood: check floor and ceil.
    xf = np.floor(q[..., 0]).astype(np.int64)
    yf = np.floor(q[..., 1]).astype(np.int64)
    return bool(valid[y, x].all() and valid[yf, xf].all() and valid[yf + 1, xf + 1].all())


def _render(img: np.ndarray, q: np.ndarray, step_src: float) -> np.ndarray:
    """Sample ``img`` at source coordinates ``q`` (H, W, 2); low-pass first when one output pixel
    spans more than one source pixel (``step_src`` > 1)."""
    import cv2

    pad = 8
    x0 = max(int(np.floor(q[..., 0].min())) - pad, 0)
    x1 = min(int(np.ceil(q[..., 0].max())) + pad + 1, img.shape[1])
    y0 = max(int(np.floor(q[..., 1].min())) - pad, 0)
    y1 = min(int(np.ceil(q[..., 1].max())) + pad + 1, img.shape[0])
    region = img[y0:y1, x0:x1].astype(np.float32)
    if step_src > 1.05:
        region = cv2.GaussianBlur(region, (0, 0), 0.5 * math.sqrt(step_src**2 - 1))
    out = cv2.remap(
        region,
        (q[..., 0] - x0).astype(np.float32),
        (q[..., 1] - y0).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def radiometric_change(img: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Random gamma, contrast/brightness, blur, noise, channel shuffle or gray for same-image pairs."""
    import cv2

    x = img.astype(np.float32) / 255.0
    gamma = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
    contrast = float(rng.uniform(0.6, 1.4))
    bright = float(rng.uniform(-0.15, 0.15))
    x = np.clip((x**gamma - 0.5) * contrast + 0.5 + bright, 0, 1)
    info = {"gamma": gamma, "contrast": contrast, "brightness": bright}
    if x.ndim == 3:
        u = rng.random()
        if u < 0.3:
            x = cv2.cvtColor(x, cv2.COLOR_RGB2GRAY)
            info["gray"] = True
        elif u < 0.5:
            perm = rng.permutation(3)
            x = x[..., perm]
            info["channels"] = perm.tolist()
    blur = float(rng.uniform(0, 1.5))
    if blur > 0.3:
        x = cv2.GaussianBlur(x, (0, 0), blur)
    noise = float(rng.uniform(0, 0.03))
    x = x + rng.normal(0, noise, x.shape).astype(np.float32)
    info.update(blur=blur, noise=noise)
    return np.clip(np.rint(x * 255), 0, 255).astype(np.uint8), info


def _coarse_positive(pm: PseudoMatchability, c_r, c_s, k, L, n, step: int = 16) -> float:
    g = np.arange(step / 2, n, step)
    gx, gy = np.meshgrid(g, g)
    q = c_r + k * (np.stack([gx, gy], -1) - (n - 1) / 2)
    w = ((q - c_s) / k) @ np.linalg.inv(L).T + (n - 1) / 2
    inside = ((w > -0.5) & (w < n - 0.5)).all(-1)
    return float((pm.lookup(q[..., 0], q[..., 1]) & inside).mean())


def crop_size(block: Block, cfg: AugmentConfig) -> int:
    return int(np.clip(min(block.width, block.height) / cfg.crop_fit, cfg.min_crop, cfg.max_crop)) // 2 * 2


def _fit_affine(grid: np.ndarray, warp_px: np.ndarray, use: np.ndarray, n: int) -> np.ndarray:
    """Least-squares affine (2, 3) on normalized coordinates of the pixel warp over the pixels ``use``."""
    src = (grid[use] + 0.5) * (2.0 / n) - 1.0
    dst = (warp_px[use] + 0.5) * (2.0 / n) - 1.0
    X = np.hstack([src, np.ones((len(src), 1))])
    return np.linalg.lstsq(X, dst, rcond=None)[0].T.astype(np.float32)


def generate_pair(
    source: AlignedSource,
    pm: PseudoMatchability,
    block: Block,
    rng: np.random.Generator,
    cfg: AugmentConfig = AugmentConfig(),
    appearance: AppearanceConfig | None = None,
) -> LevirPair | None:
    """One random pair inside ``block`` of ``source`` (``pm``: its pseudo-matchability), or None when
    ``cfg.max_tries`` draws all fail the validity checks. ``appearance``: the photo appearance gap on the
    sensed image (None: none)."""
    n = cfg.size
    c = (n - 1) / 2.0
    crop = crop_size(block, cfg)
    if min(block.width, block.height) < crop + 4:
        raise InputError(
            f"block {block.index} of {source.name} ({block.width}×{block.height}) is smaller than a {crop}-px crop"
        )
    k = crop / n
    lo, hi = scale_range(source.gsd_m, cfg)
    levels = perturb_levels(source.gsd_m) if cfg.perturb else ()
    # The anti-alias blur reaches ~3σ past a sample: erode the valid mask by that much, so no
    # nodata pixel leaks into a crop.
    import cv2

    sigma = 0.5 * math.sqrt(max(max(k, k / lo) ** 2 - 1.0, 0.0))
    radius = int(math.ceil(3 * sigma)) + 1
    valid = source.valid
    if not valid.all():
        valid = cv2.erode(
            valid.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8), borderValue=0
        ).astype(bool)
    pix = np.arange(n, dtype=np.float64)
    gx, gy = np.meshgrid(pix, pix)
    grid = np.stack([gx, gy], -1)
    edge = np.zeros((n, n), bool)
    edge[[0, -1], :] = True
    edge[:, [0, -1]] = True
    for attempt in range(cfg.max_tries):
        theta = float(rng.uniform(-cfg.rotation, cfg.rotation))
        shear = float(rng.uniform(-cfg.shear, cfg.shear))
        scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        L = linear_part(theta, shear, scale)
        G, tilt = None, None
        if cfg.p_tilt > 0 and rng.random() < cfg.p_tilt:
            tilt = float(rng.uniform(0, cfg.max_tilt))
            half_fov = float(
                rng.uniform(math.radians(10), max(math.radians(12), min(math.radians(30), math.radians(75) - tilt)))
            )
            G = tilt_homography(n, tilt, float(rng.uniform(0, 2 * math.pi)), half_fov)
        nadir = grid if G is None else _project(G, grid)
        # Sensed footprint half extents in source pixels.
        ext = k * np.abs((nadir - c) @ L.T).reshape(-1, 2).max(0)
        room_x = (block.width - 4) / 2 - ext[0]
        room_y = (block.height - 4) / 2 - ext[1]
        if room_x < 0 or room_y < 0:
            continue
        cx_b = (block.x0 + block.x1 - 1) / 2
        cy_b = (block.y0 + block.y1 - 1) / 2
        c_s = np.array([cx_b + rng.uniform(-room_x, room_x), cy_b + rng.uniform(-room_y, room_y)])
        q_s = c_s + k * (nadir - c) @ L.T
        if not (_inside(q_s, block) and _all_valid(q_s[edge], valid)):  # cheap rejection first
            continue
        # Cheap matchability estimate on a sparse grid (no perturbation) before the full maps.
        c_r0 = c_s + rng.uniform(-cfg.translation, cfg.translation, 2) * crop
        if G is None and _coarse_positive(pm, c_r0, c_s, k, L, n) < 0.5 * cfg.min_positive:
            continue
        disp = displacement_field(n, levels, rng) if levels else np.zeros((n, n, 2), np.float32)
        half_r = k * (c + 0.5 + float(np.abs(disp).max()))
        c_r = c_r0.copy()
        c_r[0] = np.clip(c_r[0], block.x0 + 2 + half_r, block.x1 - 3 - half_r)
        c_r[1] = np.clip(c_r[1], block.y0 + 2 + half_r, block.y1 - 3 - half_r)
        q_r = c_r + k * (grid + disp - c)
        if not (_inside(q_r, block) and _all_valid(q_r[edge], valid)):
            continue
        if not (_all_valid(q_r, valid) and _all_valid(q_s, valid)):
            continue
        Linv = np.linalg.inv(L)
        warp_px = ((q_r - c_s) / k) @ Linv.T + c
        front = np.ones((n, n), bool)
        if G is not None:
            h = warp_px @ np.linalg.inv(G)[:, :2].T + np.linalg.inv(G)[:, 2]
            front = h[..., 2] > 1e-9  # nadir points behind the tilted camera have no image
            warp_px = np.where(front[..., None], h[..., :2] / np.where(front, h[..., 2], 1.0)[..., None], -n)
        inside = ((warp_px > -0.5) & (warp_px < n - 0.5)).all(-1) & front
        m = (pm.lookup(q_r[..., 0], q_r[..., 1]) & inside).astype(np.uint8)
        positive = float(m.mean())
        if positive < cfg.min_positive:
            continue
        ref = _render(source.ref, q_r, k)
        sen = _render(source.sen, q_s, k * float(np.sqrt(abs(np.linalg.det(L)))))
        radiometry, applied = {}, {}
        if source.radiometric:
            sen, radiometry = radiometric_change(sen, rng)
        if appearance is not None:
            sen, hidden, applied = photo_appearance(sen, rng, appearance)
            if hidden.any():
                xi = np.clip(np.rint(warp_px[..., 0]), 0, n - 1).astype(np.int64)
                yi = np.clip(np.rint(warp_px[..., 1]), 0, n - 1).astype(np.int64)
                m[hidden[yi, xi]] = 0
                positive = float(m.mean())
        if G is None:
            affine = np.hstack([Linv, (Linv @ (c_r - c_s) / (k * n / 2))[:, None]]).astype(np.float32)
        else:
            affine = _fit_affine(grid, warp_px, m.astype(bool) if m.any() else inside, n)
        meta = {
            "source": source.name,
            "scene": source.scene,
            "block": block.index,
            "gsd_m": source.gsd_m,
            "crop": crop,
            "rotation": theta,
            "rotation_deg": math.degrees(theta),
            "shear": shear,
            "shear_deg": math.degrees(shear),
            "scale": scale,
            "translation": ((c_r - c_s) / k).tolist(),
            "perturb_max_px": float(np.linalg.norm(disp, axis=-1).max()),
            "positive_ratio": positive,
            "attempts": attempt + 1,
            "ref_center_src": c_r.tolist(),
            "sen_center_src": c_s.tolist(),
        }
        if tilt is not None:
            meta["tilt_deg"] = math.degrees(tilt)
        if applied:
            meta["appearance"] = applied
        if radiometry:
            meta["radiometry"] = radiometry
        warp_n = ((warp_px + 0.5) * (2.0 / n) - 1.0).astype(np.float32)
        return LevirPair(ref, sen, warp_n, m, affine, meta)
    return None
