"""Geometric verification shared by all pipelines."""

from geoloc.geometry.verify import (
    GeometricModel,
    check_homography,
    estimate_affine,
    estimate_homography,
    homography_jacobian,
    image_corners,
    local_turn_and_scale,
    project_points,
)

__all__ = [
    "GeometricModel",
    "check_homography",
    "estimate_affine",
    "estimate_homography",
    "homography_jacobian",
    "image_corners",
    "local_turn_and_scale",
    "project_points",
]
