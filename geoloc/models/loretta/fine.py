"""Fine stage: correlation refinement of a coarse dense warp to sub-pixel accuracy.

As multi-sensor co-registration tools refine a global shift by local matching: the sensed image is resampled
through the current warp into the reference frame; patches on a regular grid are matched by normalized
cross-correlation (OpenCV ``TM_CCOEFF_NORMED``) within a small search radius, on gradient-magnitude images (which
keep edges where a band change or a contrast inversion changes intensities); each peak is fitted to sub-pixel
precision by parabolas; a robust homography through the patch shifts plus a smooth field of its inliers'
residuals (normalized convolution on the patch grid) becomes the dense correction, and the corrected warp feeds
the next level (coarse to fine, :data:`LEVELS`). Matchability: the peak correlation of the patches that agree with
the correction, spread over the grid the same way.

Coordinates are pixel centres (x, y), (0, 0) the centre of the top-left pixel. A warp (h, w, 2) gives for every
reference pixel its position in the sensed image.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from geoloc.geometry import estimate_homography, project_points

# (resolution factor, search radius in level pixels): ±16 px at half resolution, then ±3 px at full resolution
LEVELS = ((0.5, 8), (1.0, 3))
# then, where the sensed image is finer than the reference (magnification above SENSED_LEVEL_MIN), one more level
# on the reference grid upsampled to the sensed image's resolution (at most SENSED_LEVEL_MAX×), ±2 level pixels:
# sub-pixel precision in reference pixels is a magnification times coarser in sensed pixels
SENSED_LEVEL_MIN, SENSED_LEVEL_MAX, SENSED_LEVEL_RADIUS = 1.25, 3.0, 2
# level pixels; the residual field lives on the STRIDE grid, so it follows non-rigid detail down to ~2 strides
# (on the LEVIR-GM val pairs the localization finds, PCK@1 of the refined warp: 32/16 px 16 %, 24/8 px 34 %)
PATCH, STRIDE = 24, 8
MIN_PATCHES = 12  # consistent patches a level needs to move the warp
MIN_PEAK = 0.3  # lowest normalized correlation a patch match counts with
MIN_AGREEMENT = 0.25  # share of the matched patches that must agree with the correction
HOMOGRAPHY_PX = 3.0  # inlier threshold of the global homography (at most radius/2), level pixels
FIELD_SIGMA = 1.0  # residual-field smoothing, in grid cells
CAUCHY_PX = (1.0, 0.5)  # scales of the residual field's robust reweighting rounds, level pixels
SHRINK = 0.05  # prior weight of a zero residual in the field (where patches are sparse)


@dataclasses.dataclass(frozen=True)
class FineResult:
    """``warp`` (h, w, 2) float32 sensed pixel coordinates; ``matchability`` (h, w) float32 in [0, 1]; ``ok``:
    every level found enough consistent patches (``MIN_PATCHES`` and ``MIN_AGREEMENT`` of the matched ones;
    otherwise refinement stopped at the first level that did not, and matchability is 0); ``patches``:
    consistent patches at the last level; ``residual_px``: their median shift there (how far the last level
    still moved, in pixels)."""

    warp: np.ndarray
    matchability: np.ndarray
    ok: bool
    patches: int
    residual_px: float


def refine_warp(
    ref: np.ndarray,
    sensed: np.ndarray,
    warp: np.ndarray,
    ref_mask: np.ndarray | None = None,
    sensed_mask: np.ndarray | None = None,
    levels=LEVELS,
) -> FineResult:
    """Refine ``warp`` (h, w, 2), reference → sensed pixel coordinates, of images ``ref`` (h, w) and ``sensed``
    (hs, ws) (gray or RGB, any dtype) with optional valid masks (True = valid). See the module docstring."""
    ref, sensed = _gray(ref), _gray(sensed)
    h, w = ref.shape
    ref_mask = np.ones((h, w), bool) if ref_mask is None else np.asarray(ref_mask, bool)
    sensed_mask = np.ones(sensed.shape, bool) if sensed_mask is None else np.asarray(sensed_mask, bool)
    warp = _AffinePlusResidual(np.asarray(warp, np.float32))
    for factor, radius in levels:
        result = _level(ref, sensed, warp.warp, ref_mask, sensed_mask, factor, radius)
        if result is None:  # later levels search less far: they cannot recover
            return FineResult(warp.warp, np.zeros((h, w), np.float32), False, 0, float("nan"))
        warp.compose(result[0])
    magnification = _scale(warp.warp)
    if magnification > SENSED_LEVEL_MIN:
        # optional: where the upsampled reference finds too few consistent patches the warp stays as it is
        # patches and grid scaled with the level: each patch covers the ground of a full-resolution one (an even
        # stride, so that the patch, PATCH / STRIDE strides, is even too)
        f = min(magnification, SENSED_LEVEL_MAX)
        stride = 2 * round(STRIDE * f / 2)
        finer = _level(
            ref, sensed, warp.warp, ref_mask, sensed_mask, f, SENSED_LEVEL_RADIUS, PATCH // STRIDE * stride, stride
        )
        if finer is not None:
            warp.compose(finer[0])
            result = finer
    dense = warp.warp
    _, match, patches, residual = result
    inside = _inside(dense, sensed_mask) & ref_mask
    return FineResult(dense, np.where(inside, match(), 0).astype(np.float32), True, patches, residual)


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img, np.float32)
    return img.mean(axis=2) if img.ndim == 3 else img


def _structure(img: np.ndarray, derivatives: np.ndarray | None = None) -> np.ndarray:
    """Gradient magnitude after a light blur: what NCC compares. ``derivatives``: (2, h, w) float32 to hold the
    Sobel derivatives in (so that calls on images of one size need not allocate them anew)."""
    import cv2

    g = cv2.GaussianBlur(img, (0, 0), 1.0)
    dx, dy = (None, None) if derivatives is None else derivatives
    dx, dy = cv2.Sobel(g, cv2.CV_32F, 1, 0, dx, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, dy, ksize=3)
    # not cv2.magnitude: its vector and scalar paths round differently, and which elements take which depends on
    # the arrays' addresses, so the same images gave other results from one process to the next
    return np.sqrt(np.add(np.multiply(dx, dx, out=dx), np.multiply(dy, dy, out=dy), out=dx), out=g)


def _inside(warp: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(h, w) bool: the warp lands on a valid pixel of ``mask`` (nearest pixel)."""
    import cv2

    hs, ws = mask.shape
    if mask.all():  # −½ < x < ws − ½ and the same for y, as inclusive float32 bounds (NaN: outside)
        lo, hi = np.nextafter(np.float32(-0.5), np.float32(1)), np.nextafter(np.float32([ws, hs]) - 0.5, 0)
        return cv2.inRange(np.asarray(warp, np.float32), (float(lo), float(lo)), tuple(map(float, hi))) > 0
    c = np.rint(np.nan_to_num(warp, nan=-1.0)).astype(np.int64)
    ok = (c[..., 0] >= 0) & (c[..., 0] < ws) & (c[..., 1] >= 0) & (c[..., 1] < hs)
    out = np.zeros(warp.shape[:2], bool)
    out[ok] = mask[c[ok][:, 1], c[ok][:, 0]]
    return out


def _scale(warp: np.ndarray, step: int = 8) -> float:
    """Median linear magnification of the warp (sensed pixels per reference pixel), on a ``step``-pixel grid."""
    sub = warp[::step, ::step]
    dx = np.diff(sub, axis=1)[:-1]
    dy = np.diff(sub, axis=0)[:, :-1]
    det = np.abs(dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0])
    det = det[np.isfinite(det)]
    return float(np.sqrt(np.median(det))) / step if det.size else 1.0


def _level(ref, sensed, warp, ref_mask, sensed_mask, factor, radius, patch=PATCH, stride=STRIDE):
    """One refinement at ``factor`` × the reference resolution with ``patch``² patches every ``stride`` level
    pixels → (displacement D (h, w, 2) such that the refined warp is W(p + D(p)), a function giving the
    matchability (h, w) (only the kept level's is needed), patches, residual) or None when too few patches agree."""
    import cv2

    h, w = ref.shape
    size = (max(patch + 2 * radius + 1, round(w * factor)), max(patch + 2 * radius + 1, round(h * factor)))
    fx, fy = size[0] / w, size[1] / h
    # the level's images are temporaries: freed as soon as the patches are matched
    centres, shift, peak = _match_grid(
        *_level_images(ref, sensed, warp, ref_mask, sensed_mask, size), radius, patch, stride
    )
    good = np.isfinite(shift).all(axis=-1) & (peak >= MIN_PEAK)
    if good.sum() < MIN_PATCHES:
        return None
    p = centres[good]
    model = estimate_homography(p, p + shift[good], method="magsac", threshold=min(HOMOGRAPHY_PX, radius / 2))
    if not model.ok or model.n_inliers < MIN_PATCHES:
        return None
    H = model.matrix
    # residual field: robust local means of the residuals, reweighted (Cauchy) with a shrinking scale so that
    # non-rigid parts that the one homography missed come in while isolated wrong matches drop out
    grid_res = np.zeros(centres.shape, np.float64)
    grid_res[good] = p + shift[good] - project_points(H, p)
    support = np.where(good, peak, 0.0)
    field = _smooth_field(grid_res, support)
    for scale in CAUCHY_PX:
        weight = support / (1 + (np.linalg.norm(grid_res - field, axis=-1) / scale) ** 2)
        field = _smooth_field(grid_res, weight)
    # matchability: patches whose shift the correction reproduces within a pixel, by their peak correlation
    predicted = project_points(H, centres.reshape(-1, 2)).reshape(centres.shape) + field
    agree = good & (np.linalg.norm(centres + np.where(good[..., None], shift, 0) - predicted, axis=-1) < 1.0)
    if agree.sum() < max(MIN_PATCHES, MIN_AGREEMENT * good.sum()):
        return None
    match_grid = cv2.GaussianBlur(
        np.where(agree, peak, 0).astype(np.float32), (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE
    )
    # dense correction on the level grid, then at full resolution: level pixel u is full-resolution pixel
    # (u + ½)/f − ½ (cv2.resize's convention), displacements scale by 1/f
    to_grid = np.array([[1 / stride, 0, -centres[0, 0, 0] / stride], [0, 1 / stride, -centres[0, 0, 1] / stride]])
    spread = dict(dsize=size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    disp = _add_homography(cv2.warpAffine(field.astype(np.float32), to_grid, **spread), H.astype(np.float32))
    if size != (w, h):
        disp = cv2.resize(disp, (w, h), interpolation=cv2.INTER_LINEAR)
        disp[..., 0] /= np.float32(fx)  # per channel: a broadcast (2,) divisor loops two elements at a time
        disp[..., 1] /= np.float32(fy)
    residual = float(np.median(np.linalg.norm(shift[agree], axis=-1) / factor)) if agree.any() else float("nan")
    return disp, lambda: np.clip(_spread(match_grid, to_grid, size, (w, h)), 0, 1), int(agree.sum()), residual


def _add_homography(disp: np.ndarray, H: np.ndarray, rows: int = 64) -> np.ndarray:
    """``disp`` (h, w, 2) += H(u) − u at every pixel u (float32 ``H``), in place, ``rows`` rows at a time so that
    the temporaries stay in cache → ``disp``."""
    h, w = disp.shape[:2]
    xs = np.arange(w, dtype=np.float32)
    for top in range(0, h, rows):
        ys = np.arange(top, min(top + rows, h), dtype=np.float32)[:, None]
        den = H[2, 0] * xs + (H[2, 1] * ys + H[2, 2])
        for i in range(2):  # broadcast (1, w) and (rows, 1) coordinates: no coordinate grids
            t = H[i, 0] * xs + (H[i, 1] * ys + H[i, 2])
            t /= den
            t -= (xs, ys)[i]
            disp[top : top + rows, :, i] += t
    return disp


def _spread(grid: np.ndarray, to_grid: np.ndarray, size, out_size) -> np.ndarray:
    """A grid field (gy, gx) float32 as cv2.warpAffine (linear, replicated border) spreads it over the level grid
    ``size`` (w, h) by the axis-aligned ``to_grid`` (level pixel → grid cell) and cv2.resize (linear) then takes it
    to ``out_size``, without the level grid: both are separable, so each axis's weights are those same calls on an
    identity, and the field is their product (up to float32 rounding) → (h, w) float32."""
    import cv2

    (lw, lh), (w, h) = size, out_size
    gy, gx = grid.shape
    flags = dict(flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    along_x = np.array([[to_grid[0, 0], 0, to_grid[0, 2]], [0, 1, 0]])  # the other axis maps onto itself
    along_y = np.array([[1, 0, 0], [0, to_grid[1, 1], to_grid[1, 2]]])
    wx = cv2.warpAffine(np.eye(gx, dtype=np.float32), along_x, (lw, gx), **flags)  # (gx, lw)
    wy = cv2.warpAffine(np.eye(gy, dtype=np.float32), along_y, (gy, lh), **flags)  # (lh, gy)
    if size != out_size:
        wx = cv2.resize(wx, (w, gx), interpolation=cv2.INTER_LINEAR)
        wy = cv2.resize(wy, (gy, h), interpolation=cv2.INTER_LINEAR)
    return wy @ (grid @ wx)


def _level_images(ref, sensed, warp, ref_mask, sensed_mask, size):
    """The images a level matches on its grid ``size`` (w, h): the reference and the sensed image resampled through
    ``warp`` as gradient magnitudes centred on their means (what :func:`_match_grid` takes), the valid reference
    pixels and the warped pixels that land on valid sensed ones → ((h, w) float32, (h, w) float32, (h, w) bool,
    (h, w) bool)."""
    import cv2

    h, w = ref.shape
    up = size[0] > w
    ref_l = cv2.resize(ref, size, interpolation=cv2.INTER_CUBIC if up else cv2.INTER_AREA) if size != (w, h) else ref
    if size == (w, h):
        valid_l = ref_mask
    elif ref_mask.all():  # what the resized mask would be: its weights sum to 1
        valid_l = np.ones(size[::-1], bool)
    else:
        valid_l = cv2.resize(ref_mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.999
    warp_l = cv2.resize(warp, size, interpolation=cv2.INTER_LINEAR) if size != (w, h) else warp
    # equalize the resolution of the two images before comparing them; an upsampled reference has no more
    # detail than the reference itself
    spacing = max(_scale(warp_l), _scale(warp)) if up else _scale(warp_l)
    src = sensed
    if spacing > 1.05:
        src = cv2.GaussianBlur(sensed, (0, 0), 0.5 * np.sqrt(spacing**2 - 1))
    elif spacing < 1 / 1.05:
        ref_l = cv2.GaussianBlur(ref_l, (0, 0), 0.5 * np.sqrt(1 / spacing**2 - 1))
    warp_l = np.ascontiguousarray(warp_l, np.float32)
    warped = cv2.remap(src, warp_l, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    hs, ws = sensed.shape
    covered = cv2.inRange(warp_l, (0, 0), (ws - 1, hs - 1)) > 0  # both coordinates inside (NaN: not)
    if not sensed_mask.all():
        covered &= (
            cv2.remap(
                sensed_mask.astype(np.float32),
                warp_l,
                None,
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            > 0.999
        )
    derivatives = np.empty((2, *warped.shape), np.float32)
    images = _structure(ref_l, derivatives), _structure(warped, derivatives)
    for img in images:  # in place: its own array
        img -= img.mean()
    return *images, valid_l, covered


def _match_grid(ref_c, warped_c, ref_valid, covered, radius, patch=PATCH, stride=STRIDE):
    """NCC of ``patch``² reference patches on a ``stride`` grid against the warped image within ±``radius`` →
    centres (gy, gx, 2), sub-pixel shifts (gy, gx, 2) (NaN: no usable peak), peak correlation (gy, gx).

    The correlation is OpenCV's ``TM_CCOEFF_NORMED``, computed for all patches at once. A patch is a block of
    (``patch``/``stride``)² cells of ``stride``² pixels, so the raw numerators Σts are per-cell correlations (one
    grouped convolution that sees every pixel once, not (``patch``/``stride``)² times) summed over each patch's
    cells; every mean and energy comes from integral images (Σ(t − t̄)s = Σts − t̄Σs), so no per-window array is
    centred; both images ``ref_c`` and ``warped_c`` must be centred by their global mean (:func:`_level_images`),
    which keeps the float32 convolution accurate."""
    import cv2
    from numpy.lib.stride_tricks import sliding_window_view

    if patch % stride or patch % 2:
        raise ValueError(f"patch {patch} must be even and a multiple of stride {stride}")
    h, w = ref_c.shape
    half, n, m = patch // 2, 2 * radius + 1, patch // stride
    side = patch + 2 * radius
    ys = np.arange(half + radius, h - half - radius + 1, stride)
    xs = np.arange(half + radius, w - half - radius + 1, stride)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    corr = _cell_correlations(ref_c, warped_c, len(ys) - 1 + m, len(xs) - 1 + m, radius, stride)
    rows = _cell_sums(corr, m, len(ys), 0)  # each patch's m × m cells, separably, in float64
    num = _cell_sums(rows, m, len(xs), 1)  # (gy, gx, n, n)

    def box(ii, oy, ox, size=patch):  # size² window sums at top-left corners (oy, ox), from an integral image
        return ii[oy + size, ox + size] - ii[oy, ox + size] - ii[oy + size, ox] + ii[oy, ox]

    def rows(a):  # (rows, c) → (gy, n, c): the rows where windows start at every shift, stride·i + dy (a view)
        return sliding_window_view(a, n, axis=0)[::stride][: len(ys)].transpose(0, 2, 1)

    def cols(a):  # (gy, n, c) → (gy, n, gx, n): likewise the columns stride·j + dx
        return sliding_window_view(a, n, axis=2)[:, :, ::stride][:, :, : len(xs)]

    def shifted(ii):  # patch² window sums at every shift (gy, gx, n, n), a read-only view (windows overlap)
        # box sums only on the rows where some window starts, and on such columns only where they are few
        lo, hi = rows(ii[:-patch]), rows(ii[patch:])
        if 2 * len(xs) * n > w - patch + 1:
            sums = cols(hi[..., patch:] - lo[..., patch:] - hi[..., :-patch] + lo[..., :-patch])
        else:
            sums = cols(hi[..., patch:]) - cols(lo[..., patch:]) - cols(hi) + cols(lo)
        return sums.transpose(0, 2, 1, 3)

    ty, tx, wy, wx = gy - half, gx - half, gy - half - radius, gx - half - radius
    usable = np.ones(gy.shape, bool)
    if not ref_valid.all():
        usable &= box(cv2.integral((~ref_valid).view(np.uint8)), ty, tx) == 0
    usable &= box(cv2.integral(np.ascontiguousarray(covered).view(np.uint8)), wy, wx, side) == side * side
    # template sums and energies Σt² − (Σt)²/P², window sums and energies at every shift (float64 integral images;
    # the warped image's reuse the template's buffers)
    total, total_sq = cv2.integral2(ref_c, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    t_sum = box(total, ty, tx)
    t_norm = box(total_sq, ty, tx) - t_sum**2 / patch**2
    cv2.integral2(warped_c, sum=total, sqsum=total_sq, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    s_sum = shifted(total)
    num -= t_sum[..., None, None] / patch**2 * s_sum
    s_sq = s_sum * s_sum
    s_sq /= patch**2
    energy = shifted(total_sq) - s_sq
    np.maximum(energy, 1e-6, out=energy)
    np.sqrt(energy, out=energy)
    energy *= np.sqrt(np.maximum(t_norm, 0))[..., None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        ncc = np.divide(num, energy, out=num)
    usable &= t_norm > 1e-6 * patch**2  # flat template: no meaningful correlation
    flat = np.where(usable[..., None, None] & np.isfinite(ncc), ncc, -2.0).reshape(*gy.shape, -1)
    centres = np.stack([gx - 0.5, gy - 0.5], axis=-1).astype(np.float64)
    best = flat.argmax(axis=-1)
    peak = np.take_along_axis(flat, best[..., None], axis=-1)[..., 0]
    by, bx = np.divmod(best, n)
    interior = (bx > 0) & (bx < n - 1) & (by > 0) & (by < n - 1) & (peak > -2)
    by_c, bx_c = np.clip(by, 1, n - 2), np.clip(bx, 1, n - 2)

    def at(dy, dx):
        return np.take_along_axis(flat, ((by_c + dy) * n + bx_c + dx)[..., None], axis=-1)[..., 0]

    c0 = at(0, 0)
    shift = np.stack(
        [bx_c - radius + _parabola(at(0, -1), c0, at(0, 1)), by_c - radius + _parabola(at(-1, 0), c0, at(1, 0))],
        axis=-1,
    )
    shift[~interior] = np.nan
    return centres, shift, np.where(interior, peak, np.nan)


def _cell_correlations(ref_c, warped_c, cy, cx, radius, stride):
    """Raw correlations Σts of the cy × cx reference cells of ``stride``² pixels (cell (i, j) has its top-left
    corner at radius + stride·(i, j)) with the warped image at every shift within ±``radius`` (its window starts at
    stride·(i, j)) → (cy, cx, n, n) float32, n = 2·radius + 1: one grouped convolution."""
    import torch
    import torch.nn.functional as F
    from numpy.lib.stride_tricks import sliding_window_view

    n, side = 2 * radius + 1, stride + 2 * radius
    cells = ref_c[radius : radius + cy * stride, radius : radius + cx * stride]
    cells = cells.reshape(cy, stride, cx, stride).transpose(0, 2, 1, 3).reshape(-1, 1, stride, stride)
    win = sliding_window_view(warped_c, (side, side))[::stride, ::stride][:cy, :cx]
    win = torch.from_numpy(np.ascontiguousarray(win).reshape(1, -1, side, side))
    corr = F.conv2d(win, torch.from_numpy(np.ascontiguousarray(cells)), groups=len(cells))[0]
    return corr.numpy().reshape(cy, cx, n, n)


def _cell_sums(a: np.ndarray, m: int, k: int, axis: int) -> np.ndarray:
    """Σ over i < ``m`` of ``a``'s slices i : i + ``k`` along ``axis`` (0 or 1), summed in order in float64."""
    part = [a[i : i + k] if axis == 0 else a[:, i : i + k] for i in range(m)]
    out = part[0].astype(np.float64) if m == 1 else np.add(part[0], part[1], dtype=np.float64)
    for p in part[2:]:
        out += p
    return out


def _parabola(left, centre, right):
    """Sub-pixel offset in (−½, ½) of the vertex of the parabola through three samples around a maximum."""
    curv = left - 2 * centre + right
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(curv < 0, 0.5 * (left - right) / curv, 0.0)
    return np.clip(off, -0.5, 0.5)


def _smooth_field(res: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Normalized convolution of residuals (gy, gx, 2) with weights (gy, gx): the local weighted mean, shrunk
    towards 0 (the homography) where few patches support it."""
    import cv2

    k = dict(ksize=(0, 0), sigmaX=FIELD_SIGMA, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(weight.astype(np.float32), **k)
    num = [cv2.GaussianBlur((res[..., i] * weight).astype(np.float32), **k) for i in range(2)]
    full = cv2.GaussianBlur(np.ones_like(den), **k)  # the kernel mass each cell sees
    return np.stack([n / (den + SHRINK * full) for n in num], axis=-1).astype(np.float64)


class _AffinePlusResidual:
    """A warp W(p) = A p̃ + R(p): its least-squares affine part A is evaluated exactly, so composing with a
    displacement that pushes points past the image border extrapolates correctly; only the residual R (zero for
    an affine warp) is sampled, with border replication."""

    def __init__(self, warp: np.ndarray):
        h, w = warp.shape[:2]
        self.grid = np.empty((h, w, 2), np.float32)
        self.grid[..., 0], self.grid[..., 1] = np.arange(w), np.arange(h)[:, None]
        sub = self.grid[::8, ::8].reshape(-1, 2).astype(np.float64)
        target = warp[::8, ::8].reshape(-1, 2).astype(np.float64)
        fin = np.isfinite(target).all(axis=1)
        X = np.concatenate([sub, np.ones((len(sub), 1))], axis=1)[fin]
        self.A = np.linalg.lstsq(X, target[fin], rcond=None)[0].T.astype(np.float32)  # (2, 3)
        self.base = self._affine(self.grid)
        self.warp = warp
        rest = warp - self.base
        self.rest = None if max(rest.max(), -rest.min()) < 1e-3 else rest  # None: the warp is affine

    def _affine(self, pts: np.ndarray) -> np.ndarray:
        """A p̃ for points (h, w, 2) float32."""
        import cv2

        return cv2.transform(pts, self.A)

    def compose(self, disp: np.ndarray) -> None:
        """W ← W(p + D(p)) for a displacement field D (h, w, 2) float32 (overwritten)."""
        import cv2

        q = np.add(disp, self.grid, out=disp)  # consumed: no new array
        self.warp = self._affine(q)
        if self.rest is not None:
            self.warp += cv2.remap(self.rest, q, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        self.rest = self.warp - self.base
