"""Turn any raster pixels into display-ready 8-bit images for matching.

Rule (documented in README and data_specs): 8-bit data is used as is. Any other dtype (uint16
Sentinel-2 reflectance, float) is stretched linearly per band between its 2nd and 98th
percentile computed over valid pixels only, then clipped to 0..255. Nodata and non-finite
pixels become 0 and are excluded through the returned mask. One band gives a gray image; three
or more give RGB from the first three (or the ``bands`` asked for).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from geoloc.errors import InputError
from geoloc.georef.raster import GeoRaster

PERCENTILES = (2.0, 98.0)


@dataclasses.dataclass(frozen=True)
class PreparedImage:
    """An aligner input: ``image`` (H, W) or (H, W, 3) uint8 and ``mask`` (H, W) bool (True = valid)."""

    image: np.ndarray
    mask: np.ndarray

    @property
    def gray(self) -> np.ndarray:
        if self.image.ndim == 2:
            return self.image
        import cv2

        return cv2.cvtColor(self.image, cv2.COLOR_RGB2GRAY)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.image.shape[1], self.image.shape[0]


def stretch_to_uint8(band: np.ndarray, valid: np.ndarray, percentiles=PERCENTILES) -> np.ndarray:
    """One band → uint8 by the percentile stretch over ``valid`` pixels."""
    if band.dtype == np.uint8:
        return np.where(valid, band, 0).astype(np.uint8)
    values = band[valid].astype(np.float64)
    if values.size == 0:
        return np.zeros(band.shape, np.uint8)
    lo, hi = np.percentile(values, percentiles)
    if hi <= lo:
        hi = lo + 1.0
    out = (band.astype(np.float64) - lo) * (255.0 / (hi - lo))
    out = np.clip(np.nan_to_num(out, nan=0.0), 0, 255)
    return np.where(valid, out, 0).round().astype(np.uint8)


def prepare_image(
    pixels, nodata: float | None = None, bands: tuple[int, ...] | None = None, name: str | None = None
) -> PreparedImage:
    """Pixels as (H, W), (H, W, C) uint8 image or (bands, H, W) raster array, or a GeoRaster → PreparedImage.

    Raises :class:`InputError` when no pixel is valid (all nodata / NaN).
    """
    if isinstance(pixels, PreparedImage):
        return pixels
    if isinstance(pixels, GeoRaster):
        name = name or pixels.path
        nodata = pixels.nodata if nodata is None else nodata
        arr = pixels.read()
    else:
        arr = np.asarray(pixels)
        if arr.ndim == 3 and arr.shape[2] in (1, 3, 4) and arr.shape[0] not in (1, 3, 4):
            arr = np.moveaxis(arr, 2, 0)  # (H, W, C) image → (C, H, W)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] < 2 or arr.shape[2] < 2:
        raise InputError(f"expected an image or (bands, rows, cols) raster, got shape {arr.shape}", path=name)
    if bands is not None:
        arr = arr[[b - 1 for b in bands]]
    elif arr.shape[0] >= 3:
        arr = arr[:3]
    else:
        arr = arr[:1]
    valid = np.ones(arr.shape[1:], bool)
    if np.issubdtype(arr.dtype, np.floating):
        valid &= np.isfinite(arr).all(axis=0)
    if nodata is not None and np.isfinite(nodata):
        valid &= ~(arr == nodata).all(axis=0)
    if not valid.any():
        raise InputError(
            "no valid pixels (all nodata or NaN)",
            path=name,
            hint="check the band and the nodata value; the raster may be empty there",
        )
    out = np.stack([stretch_to_uint8(b, valid) for b in arr], axis=-1)
    image = out[..., 0] if out.shape[-1] == 1 else out
    return PreparedImage(np.ascontiguousarray(image), valid)
