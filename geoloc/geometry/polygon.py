"""Planar polygon measures: signed and absolute area, convexity.

Polygons are (N, 2) vertex arrays in order, not closed (the last vertex is not a copy of the first).
In image pixels (y down) a positive signed area means the vertices run clockwise on screen; in map
coordinates (y up) it means counter-clockwise.
"""

from __future__ import annotations

import numpy as np


def signed_area(poly) -> float:
    """Shoelace area of ``poly`` (N, 2); positive when the vertices run counter-clockwise in y-up axes."""
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_area(poly) -> float:
    """Absolute area of ``poly`` (N, 2)."""
    return abs(signed_area(poly))


def is_convex(poly) -> bool:
    """True when ``poly`` (N, 2) turns the same way at every vertex (strictly: collinear vertices fail)."""
    p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
    d = np.roll(p, -1, axis=0) - p
    nxt = np.roll(d, -1, axis=0)
    cross = d[:, 0] * nxt[:, 1] - d[:, 1] * nxt[:, 0]
    return bool((cross > 0).all() or (cross < 0).all())
