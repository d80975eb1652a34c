"""Pseudo-matchability of two co-registered images (the LEVIR-GM protocol).

For each coarse grid cell u a ``template``×``template`` patch of the reference (64×64) is slid over
a ``search``×``search`` window of the sensed image (80×80), giving 17×17 response maps over shifts
δ ∈ {−8..8}²:

- NMI (normalized mutual information, (H(A)+H(B))/H(A,B) ∈ [1, 2], with ``bins`` rank-quantized
  gray levels) normalized to [0, 1] as NMI − 1;
- NCC (zero-mean normalized cross-correlation ∈ [−1, 1]) normalized to [0, 1] as (NCC + 1)/2.

The maps are normalized by these fixed affine maps (not per-map min–max), so the 0.05 threshold
measures signal strength: an identical patch scores 1, unrelated noise ≈ 0.003.
Hybrid H_u = NMI·NCC; S_u = H_u(δ_H) at its peak δ_H; verified
G_u = [S_u ≥ 0.05 ∧ ‖δ_NMI − δ_NCC‖ ≤ 2 ∧ δ_H not on the search boundary ∧ template not flat].
M_init(u) = 1 if verified else min(S_u/0.05, 0.5) (0 for flat or uncomputable cells).

Coarse-to-fine: stage k of ``stages`` works at 1/2^(stages−1−k) resolution; after each stage but
the last a thin-plate spline fitted from the verified cells (reference centre → sensed match)
resamples the sensed image, so the next stage searches only the residual. The last (full-resolution)
stage gives G_u and M_init.

Grid geometry (full resolution): cell (i, j) has its template's top-left corner at
(``margin`` + j·stride, ``margin`` + i·stride) with margin = search radius, and stands for the
stride×stride square at the template's centre; :meth:`PseudoMatchability.lookup` maps pixel
coordinates to cells (nearest, clipped).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from geoloc.config.frozen import FrozenConfig
from geoloc.errors import GeolocError, InputError
from geoloc.levirgm.tps import ThinPlateSpline


@dataclasses.dataclass(frozen=True)
class MatchabilityConfig(FrozenConfig):
    template: int = 64
    search: int = 80
    stride: int = 32  # template must be a multiple of stride (block-wise NMI)
    bins: int = 16
    threshold: float = 0.05  # S_u ≥ threshold
    max_peak_gap: float = 2.0  # ‖δ_NMI − δ_NCC‖ ≤ this
    stages: int = 3
    flat_std: float = 2.0  # gray-level std below which a template counts as flat
    min_tps_points: int = 8  # fewer verified cells: keep the previous warp
    tps_smoothing: float = 1e-2
    tps_max_centres: int = 400

    def __post_init__(self):
        if self.template % self.stride or self.search <= self.template or (self.search - self.template) % 2:
            raise ValueError("template must be a multiple of stride and search − template a positive even number")
        if not 2 <= self.bins <= 64:
            raise ValueError("bins must be in 2..64")

    @property
    def radius(self) -> int:
        return (self.search - self.template) // 2


@dataclasses.dataclass(frozen=True)
class ResponseMaps:
    """Per-cell responses at one scale: ``nmi``/``ncc``/``hybrid`` (gh, gw, K, K) in [0, 1] with
    K = 2r + 1 (index [r+dy, r+dx] is shift (dx, dy)); ``flat`` (gh, gw) bool."""

    nmi: np.ndarray
    ncc: np.ndarray
    flat: np.ndarray

    @property
    def hybrid(self) -> np.ndarray:
        return self.nmi * self.ncc


@dataclasses.dataclass(frozen=True)
class PseudoMatchability:
    """Result on the full-resolution cell grid (gh, gw).

    ``verified`` bool, ``score`` S_u, ``m_init`` float32, ``shift`` (gh, gw, 2) δ_H (x, y) in
    pixels relative to the last stage's warp, ``stride``/``origin``: cell (i, j) covers pixels
    [origin + i·stride, origin + (i+1)·stride) in y (same in x). ``stage_verified``: verified count
    per stage.
    """

    verified: np.ndarray
    score: np.ndarray
    m_init: np.ndarray
    shift: np.ndarray
    stride: int
    origin: int
    image_size: tuple[int, int]
    stage_verified: tuple[int, ...] = ()

    @property
    def verified_ratio(self) -> float:
        return float(self.verified.mean()) if self.verified.size else 0.0

    def lookup(self, x, y, values: np.ndarray | None = None) -> np.ndarray:
        """Nearest cell value (default ``verified``) at pixel-centre coordinates ``x``, ``y`` (any shape);
        coordinates outside the image give 0."""
        values = self.verified if values is None else values
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        gh, gw = values.shape
        j = np.clip(np.floor((x + 0.5 - self.origin) / self.stride), 0, gw - 1).astype(np.int64)
        i = np.clip(np.floor((y + 0.5 - self.origin) / self.stride), 0, gh - 1).astype(np.int64)
        out = values[i, j]
        w, h = self.image_size
        inside = (x >= -0.5) & (x < w - 0.5) & (y >= -0.5) & (y < h - 0.5)
        return np.where(inside, out, np.zeros((), out.dtype))

    def to_npz_dict(self) -> dict:
        return {
            "verified": self.verified,
            "score": self.score,
            "m_init": self.m_init,
            "shift": self.shift,
            "stride": self.stride,
            "origin": self.origin,
            "image_size": np.array(self.image_size),
            "stage_verified": np.array(self.stage_verified),
        }

    @classmethod
    def from_npz_dict(cls, d) -> "PseudoMatchability":
        return cls(
            d["verified"].astype(bool),
            d["score"],
            d["m_init"],
            d["shift"],
            int(d["stride"]),
            int(d["origin"]),
            tuple(int(v) for v in d["image_size"]),
            tuple(int(v) for v in d["stage_verified"]),
        )


def _quantize(img: np.ndarray, bins: int) -> np.ndarray:
    """Rank (equal-frequency) quantization to ``bins`` levels, uint8."""
    edges = np.unique(np.quantile(img, np.linspace(0, 1, bins + 1)[1:-1]))
    return np.searchsorted(edges, img, side="right").astype(np.uint8)


def _xlogx_table(n: int) -> np.ndarray:
    c = np.arange(n + 1, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(c > 0, c * np.log(np.maximum(c, 1)), 0.0)


def _entropy(counts: np.ndarray, table: np.ndarray, n: int, axis) -> np.ndarray:
    """Shannon entropy (nats) of integer histograms with ``n`` samples, summed over ``axis``."""
    return np.log(n) - table[counts].sum(axis=axis) / n


def _grid_shape(h: int, w: int, cfg: MatchabilityConfig) -> tuple[int, int]:
    r = cfg.radius
    gh = (h - 2 * r - cfg.template) // cfg.stride + 1
    gw = (w - 2 * r - cfg.template) // cfg.stride + 1
    return max(gh, 0), max(gw, 0)


def response_maps(ref: np.ndarray, sen: np.ndarray, cfg: MatchabilityConfig = MatchabilityConfig()) -> ResponseMaps:
    """NMI and NCC maps of every grid cell of two same-size gray images (H, W) (uint8 or float)."""
    import cv2

    ref = np.asarray(ref, np.float32)
    sen = np.asarray(sen, np.float32)
    if ref.shape != sen.shape or ref.ndim != 2:
        raise InputError(f"pseudo-matchability needs two gray images of one shape, got {ref.shape} and {sen.shape}")
    h, w = ref.shape
    gh, gw = _grid_shape(h, w, cfg)
    r, t, s, B = cfg.radius, cfg.template, cfg.stride, cfg.bins
    K = 2 * r + 1
    if gh == 0 or gw == 0:
        z = np.zeros((gh, gw, K, K), np.float32)
        return ResponseMaps(z, z.copy(), np.ones((gh, gw), bool))

    # --- NCC: one matchTemplate per cell (fast in OpenCV). A flat template or window is undefined → 0.
    ncc = np.zeros((gh, gw, K, K), np.float32)
    flat = np.zeros((gh, gw), bool)
    for i in range(gh):
        y0 = r + i * s
        for j in range(gw):
            x0 = r + j * s
            tpl = ref[y0 : y0 + t, x0 : x0 + t]
            win = sen[y0 - r : y0 + t + r, x0 - r : x0 + t + r]
            if tpl.std() < cfg.flat_std or win.std() < cfg.flat_std:
                flat[i, j] = True
                continue
            ncc[i, j] = cv2.matchTemplate(win, tpl, cv2.TM_CCOEFF_NORMED)
    ncc = (np.clip(np.nan_to_num(ncc, nan=0.0), -1, 1) + 1) / 2
    ncc[flat] = 0.0

    # --- NMI: joint histograms of stride×stride blocks per shift, summed m×m into templates.
    m = t // s
    nbh, nbw = gh + m - 1, gw + m - 1
    qa = _quantize(ref, B)
    qb = _quantize(sen, B)
    a = qa[r : r + nbh * s, r : r + nbw * s].astype(np.int64) * B
    block = (np.arange(nbh * s)[:, None] // s * nbw + np.arange(nbw * s)[None, :] // s) * (B * B)
    base = (block + a).ravel()
    n = t * t
    table = _xlogx_table(n)
    nmi = np.zeros((gh, gw, K, K), np.float32)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            b = qb[r + dy : r + dy + nbh * s, r + dx : r + dx + nbw * s].ravel()
            hist = np.bincount(base + b, minlength=nbh * nbw * B * B).reshape(nbh, nbw, B, B)
            if m > 1:  # sum the m×m blocks of every template (sliding sum over block rows/cols)
                c = np.cumsum(np.cumsum(hist, 0), 1)
                c = np.pad(c, ((1, 0), (1, 0), (0, 0), (0, 0)))
                hist = c[m:, m:] - c[:-m, m:] - c[m:, :-m] + c[:-m, :-m]
            h_ab = _entropy(hist.reshape(gh, gw, B * B), table, n, axis=-1)
            h_a = _entropy(hist.sum(3), table, n, axis=-1)
            h_b = _entropy(hist.sum(2), table, n, axis=-1)
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.where(h_ab > 1e-12, (h_a + h_b) / h_ab, 1.0)
            nmi[:, :, dy + r, dx + r] = np.clip(v - 1.0, 0.0, 1.0)
    nmi[flat] = 0.0
    return ResponseMaps(nmi, ncc, flat)


def verify(maps: ResponseMaps, cfg: MatchabilityConfig = MatchabilityConfig()):
    """Peaks and verification of response maps → (verified, score S_u, shift δ_H (gh, gw, 2) as (dx, dy))."""
    gh, gw, K, _ = maps.nmi.shape
    r = (K - 1) // 2

    def peak(v):
        idx = v.reshape(gh, gw, K * K).argmax(-1)
        return np.stack([idx % K - r, idx // K - r], -1)

    hyb = maps.hybrid
    d_nmi, d_ncc, d_h = peak(maps.nmi), peak(maps.ncc), peak(hyb)
    score = hyb.reshape(gh, gw, K * K).max(-1)
    interior = (np.abs(d_h) < r).all(-1)
    agree = np.linalg.norm((d_nmi - d_ncc).astype(np.float64), axis=-1) <= cfg.max_peak_gap
    ok = (score >= cfg.threshold) & agree & interior & ~maps.flat
    return ok, score.astype(np.float32), d_h.astype(np.float32)


def _cell_centres(gh: int, gw: int, cfg: MatchabilityConfig) -> tuple[np.ndarray, np.ndarray]:
    """Template centres of every cell in pixel-centre coordinates, (gh, gw) each for x and y."""
    off = cfg.radius + cfg.template / 2 - 0.5
    return np.meshgrid(off + np.arange(gw) * cfg.stride, off + np.arange(gh) * cfg.stride)


def _resize(img: np.ndarray, factor: int) -> np.ndarray:
    import cv2

    if factor == 1:
        return img
    h, w = img.shape
    return cv2.resize(img, (max(1, w // factor), max(1, h // factor)), interpolation=cv2.INTER_AREA)


def pseudo_matchability(
    ref: np.ndarray, sen: np.ndarray, cfg: MatchabilityConfig = MatchabilityConfig()
) -> PseudoMatchability:
    """Three-stage (``cfg.stages``) coarse-to-fine pseudo-matchability of two co-registered gray images."""
    import cv2

    ref = np.asarray(ref, np.float32)
    sen = np.asarray(sen, np.float32)
    if ref.shape != sen.shape or ref.ndim != 2:
        raise InputError(f"pseudo-matchability needs two gray images of one shape, got {ref.shape} and {sen.shape}")
    h, w = ref.shape
    warp = None  # (h, w, 2) sensed coordinates of every reference pixel; None = identity
    counts = []
    for k in range(cfg.stages):
        f = 2 ** (cfg.stages - 1 - k)
        warped = (
            sen
            if warp is None
            else cv2.remap(sen, warp[..., 0], warp[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        )
        maps = response_maps(_resize(ref, f), _resize(warped, f), cfg)
        ok, score, shift = verify(maps, cfg)
        counts.append(int(ok.sum()))
        if k == cfg.stages - 1:
            break
        if ok.sum() < cfg.min_tps_points:
            continue
        cx, cy = _cell_centres(*ok.shape, cfg)
        p_ref = np.stack([(cx[ok] + 0.5) * f - 0.5, (cy[ok] + 0.5) * f - 0.5], 1)
        p_tgt = p_ref + shift[ok] * f
        if warp is not None:  # a match in the warped image sits at warp(p) in the sensed image
            p_tgt = np.stack(
                [
                    cv2.remap(
                        warp[..., c],
                        p_tgt[:, 0:1].astype(np.float32),
                        p_tgt[:, 1:2].astype(np.float32),
                        cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE,
                    ).ravel()
                    for c in (0, 1)
                ],
                1,
            )
        try:
            tps = ThinPlateSpline(p_ref, p_tgt, smoothing=cfg.tps_smoothing, max_centres=cfg.tps_max_centres)
        except GeolocError:
            continue
        warp = tps.dense(w, h, step=16)
    m_init = np.where(ok, 1.0, np.minimum(score / cfg.threshold, 0.5)).astype(np.float32)
    m_init[maps.flat] = 0.0
    origin = cfg.radius + (cfg.template - cfg.stride) // 2
    return PseudoMatchability(ok, score, m_init, shift, cfg.stride, origin, (w, h), tuple(counts))
