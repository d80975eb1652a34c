"""Pluggable aligners behind one contract: ``align(query, reference) -> Correspondences``."""

from geoloc.aligners.base import Aligner, Availability, Correspondences, DetectorAligner, Features
from geoloc.aligners.registry import available, list_aligners, register

__all__ = [
    "Aligner",
    "Availability",
    "Correspondences",
    "DetectorAligner",
    "Features",
    "available",
    "list_aligners",
    "register",
]
