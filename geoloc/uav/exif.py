"""GPS position in JPEG EXIF (read and write, through piexif)."""

from __future__ import annotations

import os
from fractions import Fraction

import piexif

from geoloc.errors import InputError


def _to_dms(value: float) -> tuple[tuple[int, int], ...]:
    value = abs(value)
    deg = int(value)
    minutes_f = (value - deg) * 60
    minutes = int(minutes_f)
    sec = Fraction((minutes_f - minutes) * 60).limit_denominator(1_000_000)
    return (deg, 1), (minutes, 1), (sec.numerator, sec.denominator)


def _from_dms(dms) -> float:
    d, m, s = (num / den if den else 0.0 for num, den in dms)
    return d + m / 60.0 + s / 3600.0


def gps_ifd(lon: float, lat: float, alt: float | None = None) -> dict:
    """A piexif GPS IFD for WGS84 (lon, lat) and altitude (m above sea level)."""
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise InputError(f"GPS out of range: lon={lon}, lat={lat}")
    ifd = {
        piexif.GPSIFD.GPSVersionID: (2, 3, 0, 0),
        piexif.GPSIFD.GPSLatitudeRef: b"N" if lat >= 0 else b"S",
        piexif.GPSIFD.GPSLatitude: _to_dms(lat),
        piexif.GPSIFD.GPSLongitudeRef: b"E" if lon >= 0 else b"W",
        piexif.GPSIFD.GPSLongitude: _to_dms(lon),
        piexif.GPSIFD.GPSMapDatum: b"WGS-84",
    }
    if alt is not None:
        a = Fraction(abs(alt)).limit_denominator(1000)
        ifd[piexif.GPSIFD.GPSAltitudeRef] = 0 if alt >= 0 else 1
        ifd[piexif.GPSIFD.GPSAltitude] = (a.numerator, a.denominator)
    return ifd


def exif_bytes(lon: float, lat: float, alt: float | None = None) -> bytes:
    """EXIF block to pass to ``PIL.Image.save(..., exif=...)``."""
    return piexif.dump({"0th": {}, "Exif": {}, "GPS": gps_ifd(lon, lat, alt), "1st": {}, "thumbnail": None})


def read_gps(path: str | os.PathLike) -> tuple[float, float, float | None] | None:
    """(lon, lat, altitude or None) from a JPEG's EXIF, or None when it has no (complete) GPS."""
    try:
        exif = piexif.load(os.fspath(path))
    except Exception:  # piexif raises ValueError/struct.error/InvalidImageDataError on non-EXIF data
        return None
    gps = exif.get("GPS") or {}
    try:
        lat = _from_dms(gps[piexif.GPSIFD.GPSLatitude])
        lon = _from_dms(gps[piexif.GPSIFD.GPSLongitude])
    except (KeyError, TypeError, ValueError):
        return None
    if gps.get(piexif.GPSIFD.GPSLatitudeRef, b"N") in (b"S", "S"):
        lat = -lat
    if gps.get(piexif.GPSIFD.GPSLongitudeRef, b"E") in (b"W", "W"):
        lon = -lon
    alt = None
    if piexif.GPSIFD.GPSAltitude in gps:
        num, den = gps[piexif.GPSIFD.GPSAltitude]
        alt = num / den if den else None
        if alt is not None and gps.get(piexif.GPSIFD.GPSAltitudeRef, 0) == 1:
            alt = -alt
    return lon, lat, alt
