"""Geometry: rotations, the pinhole camera, allocentric <-> egocentric poses."""

from pymeshpose.geometry.camera import allo_to_ego, ego_to_allo, lift_pose, pixel_rays, project, ray_rotation
from pymeshpose.geometry.rotations import (
    axis_angle_to_matrix,
    matrix_to_axis_angle,
    matrix_to_rotation_6d,
    orthonormalize,
    random_rotations,
    rotation_6d_to_matrix,
    rotation_angle,
    skew,
)

__all__ = [
    "allo_to_ego",
    "axis_angle_to_matrix",
    "ego_to_allo",
    "lift_pose",
    "matrix_to_axis_angle",
    "matrix_to_rotation_6d",
    "orthonormalize",
    "pixel_rays",
    "project",
    "random_rotations",
    "ray_rotation",
    "rotation_6d_to_matrix",
    "rotation_angle",
    "skew",
]
