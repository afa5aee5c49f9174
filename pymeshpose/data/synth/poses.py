"""Random object poses: a camera on a sphere around the object (:class:`PoseRanges`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pymeshpose._checks import check_pair as _check_pair
from pymeshpose.geometry import lift_pose


@dataclass(frozen=True)
class PoseRanges:
    """Ranges of the random poses (uniform in each range). Defaults: the LINEMOD recipe of BOP's PBR data.

    The defaults are the camera ranges of the official BOP Challenge training renders of LINEMOD
    (BlenderProc's ``main_lm_upright``: objects upright on a plane, rotated about the vertical only;
    the camera on a shell of radius 0.35-1.5 m at elevations 5-89 degrees, at least 0.3 m from any
    object, rolled by up to +-45 degrees about its optical axis). They are a prior for objects on a
    table in general, not a fit to any test set: distance 400-1500 mm (the shell's radius, which is
    to the scene's centre, made the distance to the object: 0.3 m at least, and objects far from
    the centre), full azimuth, elevation 5-89, in-plane -45 to 45.

    The viewpoint: the camera sits at ``d (cos e cos a, cos e sin a, sin e)`` in the model frame
    (azimuth a about the model's z axis from its x axis, elevation e above its xy plane), looks at
    the origin with the model's +z axis pointing up in the image, and rolls by the in-plane angle
    (a positive angle turns the image content clockwise on screen, i.e. counter-clockwise about the
    optical axis +z: ``R_a = Rz(inplane) R_lookat``).

    Attributes:
        distance: (min, max) |t| in mm, the camera-centre to model-origin distance (400-1500 mm).
        azimuth_deg: (min, max) azimuth in degrees (full circle).
        elevation_deg: (min, max) elevation in degrees, within [-90, 90] (5-89: the upper hemisphere).
        inplane_deg: (min, max) in-plane rotation in degrees (-45 to 45).
        inside: how much of the object stays in the image: the projected centroid is drawn
            uniformly among pixels at least ``inside * r_px`` from the image border, with
            ``r_px = fx * radius / d`` the projected radius of the model's bounding sphere about
            its origin; 1 keeps that circle inside (the whole object), 0 lets the centroid reach
            the border. In [0, 1]; default 0.8 ("mostly inside").
    """

    distance: tuple[float, float] = (400.0, 1500.0)
    azimuth_deg: tuple[float, float] = (0.0, 360.0)
    elevation_deg: tuple[float, float] = (5.0, 89.0)
    inplane_deg: tuple[float, float] = (-45.0, 45.0)
    inside: float = 0.8

    def __post_init__(self):
        lo, _ = _check_pair(self.distance, "distance")
        if lo <= 0:
            raise ValueError(f"distance: expected distances > 0 (mm), got {self.distance}")
        object.__setattr__(self, "distance", _check_pair(self.distance, "distance"))
        object.__setattr__(self, "azimuth_deg", _check_pair(self.azimuth_deg, "azimuth_deg"))
        object.__setattr__(self, "elevation_deg", _check_pair(self.elevation_deg, "elevation_deg", -90.0, 90.0))
        object.__setattr__(self, "inplane_deg", _check_pair(self.inplane_deg, "inplane_deg"))
        if not (0.0 <= self.inside <= 1.0):
            raise ValueError(f"inside: expected 0 <= inside <= 1, got {self.inside}")


def look_at_rotation(azimuth: float, elevation: float, inplane: float = 0.0) -> np.ndarray:
    """Allocentric rotation ``R_a`` of a camera looking at the model origin (see :class:`PoseRanges`).

    The camera's axes in the model frame: z (forward) = -c / |c| with c = (cos e cos a, cos e sin a,
    sin e); y (image down) = the model's -z axis made orthogonal to z (the model's +y axis at the
    poles, |e| = 90 degrees); x = y x z. ``R_a = Rz(inplane) [x; y; z]`` (rows), so the model origin
    lies on the optical axis: with ``t = (0, 0, d)`` the camera sits at ``d c``.

    Args:
        azimuth, elevation, inplane: angles in radians.

    Returns:
        (3, 3) float64 rotation, model to (virtual) camera.
    """
    c = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    z = -c
    up = np.array([0.0, 0.0, 1.0])
    if abs(z @ up) > 1.0 - 1e-9:
        up = np.array([0.0, 1.0, 0.0])
    y = -(up - (up @ z) * z)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    ci, si = np.cos(inplane), np.sin(inplane)
    roll = np.array([[ci, -si, 0.0], [si, ci, 0.0], [0.0, 0.0, 1.0]])
    return roll @ np.stack([x, y, z])


def sample_pose(
    rng: np.random.Generator,
    K: np.ndarray,
    width: int,
    height: int,
    radius: float,
    ranges: PoseRanges = PoseRanges(),
) -> tuple[np.ndarray, np.ndarray]:
    """A random pose of one object (see :class:`PoseRanges` for the distribution).

    Args:
        rng: the random generator.
        K: (3, 3) pinhole intrinsics of the image.
        width, height: image size in pixels.
        radius: mm, radius of the model's bounding sphere about its origin (max vertex norm).
        ranges: the ranges to draw from.

    Returns:
        R (3, 3) float64 and t (3,) float64 in mm; ``x_cam = R @ x_model + t``.
    """
    a = np.radians(rng.uniform(*ranges.azimuth_deg))
    e = np.radians(rng.uniform(*ranges.elevation_deg))
    roll = np.radians(rng.uniform(*ranges.inplane_deg))
    d = rng.uniform(*ranges.distance)
    margin = ranges.inside * float(K[0, 0]) * radius / d
    uv = []
    for size in (width, height):
        lo, hi = margin, size - 1 - margin
        uv.append(rng.uniform(lo, hi) if lo < hi else 0.5 * (size - 1))
    R, t = lift_pose(
        torch.from_numpy(look_at_rotation(a, e, roll)),
        torch.tensor(uv, dtype=torch.float64),
        torch.tensor(d, dtype=torch.float64),
        torch.tensor(np.asarray(K, dtype=np.float64)),  # a copy: K may be a read-only array
    )
    return R.numpy(), t.numpy()
