"""Rendered video sequences with known poses: an object moving smoothly in front of a camera.

For tracking, which needs consecutive frames: :func:`orbit_poses` gives a smooth trajectory (the
camera circling the object while the object drifts across the image and its distance swings),
:func:`render_sequence` draws the object in those poses over a background, leaving it out of the
frames asked to be hidden (as if something covered the whole view of it).

Conventions: poses map model to camera, ``x_cam = R @ x_model + t``, millimetres; the viewpoint
angles are those of :class:`pymeshpose.data.synth.PoseRanges`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from pymeshpose.geometry.camera import lift_pose
from pymeshpose.render import RenderObject, render

__all__ = ["orbit_poses", "render_sequence"]


def orbit_poses(
    count: int,
    K,
    width: int,
    height: int,
    *,
    distance: tuple[float, float] = (700.0, 900.0),
    elevation_deg: tuple[float, float] = (30.0, 50.0),
    azimuth_deg: tuple[float, float] = (0.0, 90.0),
    inplane_deg: float = 10.0,
    drift: float = 0.15,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` poses along a smooth trajectory.

    Frame k of n at phase s = k / max(n - 1, 1): azimuth from ``azimuth_deg[0]`` to
    ``azimuth_deg[1]`` linearly; elevation and distance swing once between their bounds
    (``lo + (hi - lo) (1 - cos 2 pi s) / 2``); the in-plane angle swings by +-``inplane_deg``
    (``sin 2 pi s``); the projected model origin circles the image centre on an ellipse of half
    axes ``drift * (width, height)``.

    Args:
        count: number of poses, >= 1. K: (3, 3) intrinsics. width, height: image size, pixels.

    Returns:
        [(R (3, 3), t (3,) mm)], float64.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"count: expected an integer >= 1, got {count!r}")
    if not (0.0 <= drift < 0.5):
        raise ValueError(f"drift: expected 0 <= drift < 0.5 (a share of the image size), got {drift!r}")
    if not (0 < distance[0] <= distance[1]):
        raise ValueError(f"distance: expected 0 < min <= max (mm), got {distance!r}")
    from pymeshpose.data.synth import look_at_rotation

    K = np.asarray(K, np.float64)
    poses = []
    for k in range(int(count)):
        s = k / max(count - 1, 1)
        swing = 0.5 * (1.0 - np.cos(2 * np.pi * s))
        a = np.radians(azimuth_deg[0] + (azimuth_deg[1] - azimuth_deg[0]) * s)
        e = np.radians(elevation_deg[0] + (elevation_deg[1] - elevation_deg[0]) * swing)
        roll = np.radians(inplane_deg * np.sin(2 * np.pi * s))
        d = distance[0] + (distance[1] - distance[0]) * swing
        uv = [
            0.5 * (width - 1) + drift * width * np.cos(2 * np.pi * s),
            0.5 * (height - 1) + drift * height * np.sin(2 * np.pi * s),
        ]
        R, t = lift_pose(
            torch.from_numpy(look_at_rotation(a, e, roll)),
            torch.tensor(uv, dtype=torch.float64),
            torch.tensor(d, dtype=torch.float64),
            torch.from_numpy(K),
        )
        poses.append((R.numpy(), t.numpy()))
    return poses


def render_sequence(
    model,
    K,
    width: int,
    height: int,
    poses: Sequence[tuple[np.ndarray, np.ndarray]],
    background: np.ndarray | None = None,
    *,
    hidden: Sequence[int] = (),
    ambient: float = 0.7,
    diffuse: float = 0.3,
) -> list[np.ndarray]:
    """The frames of ``model`` in each pose over ``background``.

    Args:
        model: an object with vertices (V, 3) mm, faces (F, 3), colors (V, 3) or None and normals
            (V, 3) or None (:class:`pymeshpose.data.objects.ObjectModel`).
        K: (3, 3) intrinsics. width, height: frame size, pixels.
        poses: [(R, t)], one per frame.
        background: (height, width, 3) uint8 RGB, the same in every frame (None: mid grey).
        hidden: indices of the frames without the object (the background alone).
        ambient, diffuse: the renderer's shading weights, with the light at the camera.

    Returns:
        [(height, width, 3) uint8 RGB], one per pose.
    """
    if background is None:
        background = np.full((int(height), int(width), 3), 128, np.uint8)
    background = np.asarray(background)
    if background.shape != (int(height), int(width), 3) or background.dtype != np.uint8:
        raise ValueError(
            f"background: expected a ({int(height)}, {int(width)}, 3) uint8 image, got {background.shape} "
            f"{background.dtype}"
        )
    skip = {int(i) for i in hidden}
    vertices = np.ascontiguousarray(model.vertices, dtype=np.float32)
    faces = np.ascontiguousarray(model.faces, dtype=np.int64)
    frames = []
    for k, (R, t) in enumerate(poses):
        frame = background.copy()
        if k not in skip:
            out = render(
                RenderObject(vertices, faces, R, t, colors=model.colors, normals=model.normals),
                K,
                int(height),
                int(width),
                outputs=("rgb", "ids"),
                ambient=ambient,
                diffuse=diffuse,
            )
            drawn = out.ids >= 0
            frame[drawn] = out.rgb[drawn]
        frames.append(frame)
    return frames
