"""The appearance gap between a photo and a satellite mosaic, applied to the sensed image of a LEVIR-GM pair.

Every transform here is photometric or geometry-preserving (cv2 resampling maps pixel centres onto pixel
centres), so the dense warp target stays exact; only clouds change the targets: the sensed pixels they hide
(opacity ≥ 0.5) are returned as a mask and the pair's matchability is 0 wherever the warp lands on one.

Order of one draw: season → sensor colour response → haze → clouds with their shadows → blur → resolution loss
→ JPEG. Images are (H, W) or (H, W, 3) uint8 RGB; each transform is applied with its probability in
:class:`AppearanceConfig`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from geoloc.config.frozen import FrozenConfig


@dataclasses.dataclass(frozen=True)
class AppearanceConfig(FrozenConfig):
    p_season: float = 0.5
    p_sensor: float = 0.5
    p_haze: float = 0.35
    p_clouds: float = 0.3
    cloud_cover: tuple = (0.03, 0.35)  # fraction of the sensed image under opaque cloud
    shadow_offset: float = 0.08  # |cloud → shadow shift| ≤ this × side
    p_blur: float = 0.35
    p_resolution: float = 0.3
    resolution_factor: tuple = (1.5, 3.0)
    p_jpeg: float = 0.5
    jpeg_quality: tuple = (30, 90)


def smooth_noise(
    shape: tuple[int, int], rng: np.random.Generator, octaves: int = 5, base: int = 4, persistence: float = 0.55
) -> np.ndarray:
    """Fractal value noise (H, W) float32 scaled to [0, 1]: octaves of bilinearly upsampled random grids."""
    import cv2

    h, w = shape
    total = np.zeros((h, w), np.float32)
    amp = 1.0
    for o in range(octaves):
        n = base * 2**o
        grid = rng.random((n + 1, n + 1)).astype(np.float32)
        total += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= persistence
    lo, hi = total.min(), total.max()
    return (total - lo) / max(hi - lo, 1e-6)


def _tone_curve(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random monotone tone curve on [0, 1]: gamma, then a mild S or inverse-S contrast."""
    gamma = float(np.exp(rng.uniform(np.log(0.6), np.log(1.6))))
    s = float(rng.uniform(-0.6, 0.6))
    y = np.clip(x, 0, 1) ** gamma
    return np.clip(y + s * y * (1 - y) * (y - 0.5) * 4, 0, 1)


def season(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Another season: vegetation hues (yellow-green to cyan) move toward brown/yellow with a saturation change,
    then a tone curve. x float32 in [0, 1]; gray images get the tone curve only."""
    import cv2

    if x.ndim == 3:
        hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)  # float input: H in degrees [0, 360), S, V in [0, 1]
        hue, sat = hsv[..., 0], hsv[..., 1]
        veg = np.clip((sat - 0.08) / 0.15, 0, 1) * np.exp(-(((hue - 105.0) / 45.0) ** 2))
        target = float(rng.uniform(25.0, 50.0))
        amount = float(rng.uniform(0.4, 1.0))
        hsv[..., 0] = np.mod(hue + veg * amount * (target - hue), 360.0)
        hsv[..., 1] = np.clip(sat * (1 + veg * float(rng.uniform(-0.5, 0.4))), 0, 1)
        hsv[..., 2] = np.clip(hsv[..., 2] * (1 + veg * float(rng.uniform(-0.15, 0.3))), 0, 1)
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return _tone_curve(x, rng).astype(np.float32)


def sensor_response(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Another camera: a colour-mixing matrix near identity (rows sum to 1), white-balance gains, gamma."""
    if x.ndim == 3:
        m = np.eye(3) + rng.normal(0, 0.08, (3, 3))
        m /= m.sum(1, keepdims=True)
        x = x @ m.T.astype(np.float32) * rng.uniform(0.8, 1.2, 3).astype(np.float32)
    else:
        x = x * np.float32(rng.uniform(0.8, 1.2))
    return np.clip(x, 0, 1) ** np.float32(np.exp(rng.uniform(np.log(0.75), np.log(1.35))))


def haze(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Atmospheric scattering I = J·t + A·(1 − t), transmission t = exp(−β·d) over a smooth random optical depth
    d (with a gradient, as toward the horizon of an oblique view); airlight A bluish for colour images."""
    h, w = x.shape[:2]
    d = 0.6 * smooth_noise((h, w), rng, octaves=3, base=2) + 0.4
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = np.cos(ang) * xx / w + np.sin(ang) * yy / h
    d = d * (1 + float(rng.uniform(0, 1.0)) * (ramp - ramp.min()))
    t = np.exp(-float(rng.uniform(0.2, 1.0)) * d / d.mean()).astype(np.float32)
    a = float(rng.uniform(0.65, 0.95))
    if x.ndim == 3:
        airlight = np.array([a * 0.94, a * 0.97, a], np.float32)
        return x * t[..., None] + airlight * (1 - t[..., None])
    return x * t + a * (1 - t)


def clouds(
    x: np.ndarray, rng: np.random.Generator, cover: tuple, shadow_offset: float
) -> tuple[np.ndarray, np.ndarray]:
    """Clouds of fractal shape covering a random fraction in ``cover``, and their shadows (the cloud mask
    shifted, darkening the ground below but leaving its texture). Returns the image and the hidden mask (H, W)
    bool: cloud opacity ≥ 0.5."""
    import cv2

    h, w = x.shape[:2]
    field = smooth_noise((h, w), rng, octaves=5, base=int(rng.integers(2, 5)))
    frac = float(rng.uniform(*cover))
    thr = float(np.quantile(field, 1 - frac))
    soft = float(rng.uniform(0.03, 0.1))
    alpha = np.clip((field - thr) / soft + 0.5, 0, 1).astype(np.float32)
    shift = rng.uniform(-shadow_offset, shadow_offset, 2) * (w, h)
    shadow = cv2.warpAffine(
        alpha,
        np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]),
        (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    shadow = cv2.GaussianBlur(shadow, (0, 0), 3.0)
    dark = 1 - float(rng.uniform(0.3, 0.6)) * shadow
    brightness = (0.88 + 0.12 * smooth_noise((h, w), rng, octaves=4, base=8)).astype(np.float32)
    if x.ndim == 3:
        dark, a, brightness = dark[..., None], alpha[..., None], brightness[..., None]
    else:
        a = alpha
    return x * dark * (1 - a) + brightness * a, alpha >= 0.5


def blur(x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Defocus (Gaussian σ 0.5–2) or motion blur (a centred line kernel, so nothing shifts)."""
    import cv2

    if rng.random() < 0.6:
        return cv2.GaussianBlur(x, (0, 0), float(rng.uniform(0.5, 2.0)))
    n = int(rng.integers(1, 5)) * 2 + 1
    k = np.zeros((n, n), np.float32)
    k[n // 2, :] = 1.0 / n
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), float(rng.uniform(0, 180)), 1.0)
    k = cv2.warpAffine(k, rot, (n, n))
    return cv2.filter2D(x, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)


def resolution_loss(x: np.ndarray, rng: np.random.Generator, factor: tuple) -> np.ndarray:
    """Down- and upsample by a factor in ``factor`` (cv2 resize maps pixel centres: geometry unchanged)."""
    import cv2

    h, w = x.shape[:2]
    f = float(rng.uniform(*factor))
    small = cv2.resize(x, (max(8, round(w / f)), max(8, round(h / f))), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def jpeg(img: np.ndarray, rng: np.random.Generator, quality: tuple) -> np.ndarray:
    """JPEG round trip (uint8 in, uint8 out)."""
    import cv2

    q = int(rng.integers(quality[0], quality[1] + 1))
    arr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", arr, [cv2.IMWRITE_JPEG_QUALITY, q])
    out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return out if img.ndim == 2 else cv2.cvtColor(out, cv2.COLOR_BGR2RGB)


def photo_appearance(
    img: np.ndarray, rng: np.random.Generator, cfg: AppearanceConfig = AppearanceConfig()
) -> tuple[np.ndarray, np.ndarray, dict]:
    """One random draw of the appearance gap on ``img`` → (image uint8, hidden (H, W) bool, applied: dict)."""
    x = img.astype(np.float32) / 255.0
    hidden = np.zeros(img.shape[:2], bool)
    applied: dict = {}
    if rng.random() < cfg.p_season:
        x = season(x, rng)
        applied["season"] = True
    if rng.random() < cfg.p_sensor:
        x = sensor_response(x, rng)
        applied["sensor"] = True
    if rng.random() < cfg.p_haze:
        x = haze(x, rng)
        applied["haze"] = True
    if rng.random() < cfg.p_clouds:
        x, hidden = clouds(x, rng, cfg.cloud_cover, cfg.shadow_offset)
        applied["clouds"] = float(hidden.mean())
    if rng.random() < cfg.p_blur:
        x = blur(x, rng)
        applied["blur"] = True
    if rng.random() < cfg.p_resolution:
        x = resolution_loss(x, rng, cfg.resolution_factor)
        applied["resolution_loss"] = True
    out = np.clip(np.rint(x * 255), 0, 255).astype(np.uint8)
    if rng.random() < cfg.p_jpeg:
        out = jpeg(out, rng, cfg.jpeg_quality)
        applied["jpeg"] = True
    return out, hidden, applied
