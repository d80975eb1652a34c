"""Quicklooks (WebP) of georeferenced rasters for the report's image overlays.

Leaflet stretches an image overlay linearly between two corners in Web Mercator, so each quicklook is
resampled onto a north-up EPSG:3857 grid (rasterio's warp) and returned with its lat/lon bounds: drawn that
way it lands exactly where the raster lies, whatever its own CRS.
"""

from __future__ import annotations

import base64
import io
import math

import numpy as np
import rasterio
from PIL import Image
from pyproj import Transformer
from rasterio.enums import Resampling
from rasterio.transform import from_bounds
from rasterio.warp import reproject, transform_bounds

from geoloc.georef.raster import GeoRaster
from geoloc.imaging.stretch import prepare_image

MERCATOR = "EPSG:3857"
WEBP_QUALITY = 80
_TO_LONLAT = Transformer.from_crs(MERCATOR, "EPSG:4326", always_xy=True)


def _image_uri(rgba: np.ndarray) -> str:
    """WebP data URI: lossy colour, exact alpha (a sixth of a PNG's bytes for a photo with transparent corners,
    four fifths of a JPEG's for an opaque one)."""
    buf = io.BytesIO()
    if rgba[..., 3].min() == 255:
        Image.fromarray(rgba[..., :3], "RGB").save(buf, "WEBP", quality=WEBP_QUALITY)
    else:
        Image.fromarray(rgba, "RGBA").save(buf, "WEBP", quality=WEBP_QUALITY, alpha_quality=100)
    return "data:image/webp;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _to_mercator(bands: np.ndarray, alpha: np.ndarray, transform, crs, max_px: int) -> dict | None:
    """(3, h, w) uint8 + (h, w) alpha on ``transform``/``crs`` → the quicklook on a Mercator grid."""
    h, w = alpha.shape
    left, bottom, right, top = transform_bounds(crs, MERCATOR, *rasterio.transform.array_bounds(h, w, transform))
    if not all(map(math.isfinite, (left, bottom, right, top))) or right <= left or top <= bottom:
        return None
    scale = max_px / max(right - left, top - bottom)
    out_w, out_h = max(1, round((right - left) * scale)), max(1, round((top - bottom) * scale))
    dst_transform = from_bounds(left, bottom, right, top, out_w, out_h)
    out = np.zeros((4, out_h, out_w), np.uint8)
    reproject(
        np.concatenate([bands, alpha[None]]),
        out,
        src_transform=transform,
        src_crs=crs,
        dst_transform=dst_transform,
        dst_crs=MERCATOR,
        resampling=Resampling.bilinear,
        src_nodata=None,
        dst_nodata=0,
    )
    (west, east), (south, north) = _TO_LONLAT.transform([left, right], [bottom, top])
    return {
        "url": _image_uri(np.moveaxis(out, 0, -1)),
        "bounds": [[south, west], [north, east]],
        "width": out_w,
        "height": out_h,
    }


def cog_quicklook(path, max_px: int = 256) -> dict | None:
    """Quicklook of an exported COG (RGB or gray + alpha, see data_specs/exports.md), read from the overview
    that fits ``max_px``: ``{"url": data URI, "bounds": [[south, west], [north, east]], ...}``; None when its
    bounds have no Mercator equivalent."""
    with rasterio.open(path) as src:
        scale = min(1.0, max_px / max(src.width, src.height))
        shape = (max(1, round(src.height * scale)), max(1, round(src.width * scale)))
        data = src.read(out_shape=(src.count, *shape), resampling=Resampling.average)
        transform = src.transform @ src.transform.scale(src.width / shape[1], src.height / shape[0])
        crs = src.crs
    color, alpha = data[:-1], data[-1]
    bands = np.repeat(color, 3, axis=0) if color.shape[0] == 1 else color[:3]
    return _to_mercator(bands, alpha, transform, crs, max_px)


def raster_quicklook(raster: GeoRaster, max_px: int = 512) -> dict | None:
    """Quicklook of a reference raster (any bands and type: stretched as for matching)."""
    scale = min(1.0, max_px / max(raster.width, raster.height))
    shape = (max(1, round(raster.height * scale)), max(1, round(raster.width * scale)))
    prep = prepare_image(raster.read(out_shape=shape), nodata=raster.nodata, name=raster.path)
    image = prep.image if prep.image.ndim == 3 else np.repeat(prep.image[..., None], 3, axis=2)
    transform = raster.transform @ raster.transform.scale(raster.width / shape[1], raster.height / shape[0])
    return _to_mercator(np.moveaxis(image, -1, 0), prep.mask.astype(np.uint8) * 255, transform, raster.crs, max_px)


def photo_drape(photo, corners, max_px: int = 512) -> dict | None:
    """A placed photo warped onto a north-up Mercator grid of at most ``max_px`` a side, transparent outside the
    photo: ``{"url": WebP data URI, "bounds": [[south, west], [north, east]], ...}``. ``photo``: its file or
    pixels; ``corners``: where its outer corners TL, TR, BR, BL lie (lon/lat; the projective map between them
    is its homography's, to the curvature of the map projection across the photo). None without a Mercator
    equivalent."""
    import cv2

    from geoloc.export.geotiff import load_photo

    corners = np.asarray(corners, float)
    if not (np.abs(corners[:, 1]) < 85).all():
        return None
    x, y = _TO_LONLAT.transform(corners[:, 0], corners[:, 1], direction="INVERSE")
    left, right, bottom, top = min(x), max(x), min(y), max(y)
    if not all(map(math.isfinite, (left, right, bottom, top))) or right <= left or top <= bottom:
        return None
    scale = max_px / max(right - left, top - bottom)
    out_w, out_h = max(1, round((right - left) * scale)), max(1, round((top - bottom) * scale))
    prep = load_photo(photo)
    img = prep.image if prep.image.ndim == 3 else np.repeat(prep.image[..., None], 3, axis=2)
    h, w = img.shape[:2]
    shrink = min(1.0, 2 * max(out_w, out_h) / max(w, h))  # average first: no aliasing on the way down
    if shrink < 1.0:
        img = cv2.resize(img, (max(1, round(w * shrink)), max(1, round(h * shrink))), interpolation=cv2.INTER_AREA)
    alpha = cv2.resize(prep.mask.astype(np.uint8) * 255, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
    sh, sw = img.shape[:2]
    src = np.array([[0, 0], [sw, 0], [sw, sh], [0, sh]], np.float32) - 0.5  # outer corners, pixel-centre coords
    dst = np.column_stack([(np.array(x) - left) * scale, (top - np.array(y)) * scale]).astype(np.float32) - 0.5
    H = cv2.getPerspectiveTransform(src, dst)
    size = (out_w, out_h)
    rgb = cv2.warpPerspective(np.ascontiguousarray(img[..., :3]), H, size, flags=cv2.INTER_LINEAR)
    a = cv2.warpPerspective(alpha, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    (west, east), (south, north) = _TO_LONLAT.transform([left, right], [bottom, top])
    return {
        "url": _image_uri(np.dstack([rgb, a])),
        "bounds": [[south, west], [north, east]],
        "width": out_w,
        "height": out_h,
    }
