"""Synthetic test pairs with a known homography, built from the real sample imagery."""

from geoloc.synthetic.pairs import (
    HARD_CASES,
    MODERATE_CASES,
    REAL_CROPS,
    PairCase,
    SyntheticPair,
    corner_error,
    homography_about_center,
    load_real_crop,
    make_pair,
    warp_pair,
)

__all__ = [
    "HARD_CASES",
    "MODERATE_CASES",
    "REAL_CROPS",
    "PairCase",
    "SyntheticPair",
    "corner_error",
    "homography_about_center",
    "load_real_crop",
    "make_pair",
    "warp_pair",
]
