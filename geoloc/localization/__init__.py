"""The one localization core shared by ``geoloc align``, the astronaut coregistration and the UAV frames:
views (rotation, scale, photometric normalization) → match → homography → checks → evidence → acceptance
→ footprint, through one aligner or a cascade."""

from geoloc.localization.acceptance import AcceptancePolicy, CalibratedRule, FixedRule, fit_rule
from geoloc.localization.cascade import AlignerChain, Attempt
from geoloc.localization.core import Localization, Placement, localize

__all__ = [
    "AcceptancePolicy",
    "AlignerChain",
    "Attempt",
    "CalibratedRule",
    "FixedRule",
    "Localization",
    "Placement",
    "fit_rule",
    "localize",
]
