"""Whole-file checks on JPEG and PNG images that decoders do not make.

OpenCV and GDAL decode a JPEG or PNG cut short (a copy interrupted, a download that stopped) as a partial
image, grey or black below the cut, and matching then fails with "too few matches". :func:`truncation`
reads the file's first and last bytes and says when the end-of-image marker is missing; every image reader
(:meth:`geoloc.georef.raster.GeoRaster.open`, the UAV frame reader) calls :func:`require_complete` first.

A small file can decode to a huge image (a 1 MB PNG of 20000×20000 px): every read that decodes pixels first
checks their number against :func:`max_image_pixels` (``GEOLOC_MAX_IMAGE_PIXELS``, default 200 million:
a 6000×4000 photo is 24 million) with :func:`require_pixels`, from the header alone.
"""

from __future__ import annotations

import os

from geoloc.errors import ConfigError, RasterReadError

JPEG_START, JPEG_END = b"\xff\xd8", b"\xff\xd9"
PNG_START = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"  # the IEND chunk type and its CRC: the last 8 bytes of every complete PNG
TAIL_BYTES = 4096
#: Pixels (width × height) an image may decode to, unless ``GEOLOC_MAX_IMAGE_PIXELS`` says otherwise.
MAX_IMAGE_PIXELS = 200_000_000
PIXELS_ENV = "GEOLOC_MAX_IMAGE_PIXELS"


def truncation(path: str | os.PathLike) -> str | None:
    """``"truncated JPEG file (…)"`` / ``"truncated PNG file (…)"`` when ``path`` is a JPEG or PNG whose end
    is missing; None for a complete one, another format, or a file that cannot be opened (the reader
    reports that)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(PNG_START))
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - TAIL_BYTES))
            tail = fh.read()
    except OSError:
        return None
    if head.startswith(JPEG_START):
        # Some writers pad after the end-of-image marker with zero bytes.
        if not tail.rstrip(b"\x00").endswith(JPEG_END):
            return f"truncated JPEG file (no end-of-image marker; {size} bytes)"
    elif head == PNG_START:
        if PNG_END not in tail[-64:]:
            return f"truncated PNG file (no IEND chunk; {size} bytes)"
    return None


def truncated(path: str | os.PathLike, what: str) -> str | None:
    """``"<what>: <path>: truncated … file (…)"`` when :func:`truncation` finds the end missing, else None."""
    why = truncation(path)
    return f"{what}: {path}: {why}" if why else None


def require_complete(path: str | os.PathLike) -> None:
    """:class:`RasterReadError` naming ``path`` when :func:`truncation` finds its end missing."""
    why = truncation(path)
    if why:
        raise RasterReadError(why, path=path, hint="the copy or download was cut short: fetch the file again")


def max_image_pixels() -> int:
    """The most pixels an image may decode to: ``GEOLOC_MAX_IMAGE_PIXELS`` when set, else :data:`MAX_IMAGE_PIXELS`."""
    raw = os.environ.get(PIXELS_ENV, "").strip()
    if not raw:
        return MAX_IMAGE_PIXELS
    try:
        value = int(raw.replace("_", ""))
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"{PIXELS_ENV} must be a positive whole number of pixels, got {raw!r}")
    return value


def require_pixels(path: str | os.PathLike | None, width: int, height: int) -> None:
    """:class:`RasterReadError` naming ``path`` when ``width`` × ``height`` is over :func:`max_image_pixels`."""
    limit = max_image_pixels()
    if width * height > limit:
        raise RasterReadError(
            f"image of {width}×{height} px is over the limit of {limit:,} pixels: not decoded",
            path=path,
            hint=f"downscale it, or raise the limit with {PIXELS_ENV}=<pixels>",
        )


def quiet_not_georeferenced() -> None:
    """Silence rasterio's ``NotGeoreferencedWarning`` in this process: geoloc opens plain photos on purpose and
    says itself where a raster has no georeference. A process-wide filter, put first when it is not, not
    ``warnings.catch_warnings``, which is not thread-safe: items may run on threads."""
    import warnings

    from rasterio.errors import NotGeoreferencedWarning

    first = warnings.filters[0] if warnings.filters else None
    if first is None or first[0] != "ignore" or first[2] is not NotGeoreferencedWarning:
        warnings.filterwarnings("ignore", category=NotGeoreferencedWarning)  # only then: a change resets caches


def image_size(path: str | os.PathLike) -> tuple[int, int] | None:
    """(width, height) from the file's header (nothing is decoded); None when GDAL cannot open it."""
    import rasterio
    from rasterio.errors import RasterioError

    quiet_not_georeferenced()
    try:
        with rasterio.open(path) as ds:
            return ds.width, ds.height
    except RasterioError:
        return None
