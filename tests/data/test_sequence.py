import numpy as np
import pytest

from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object
from pymeshpose.data.sequence import orbit_poses, render_sequence
from pymeshpose.metrics.pose_error import rotation_error_deg
from pymeshpose.render import RenderObject, render

K = DEMO_CAMERA["K"]
H, W = DEMO_CAMERA["height"], DEMO_CAMERA["width"]


def test_orbit_is_smooth_and_follows_its_ranges():
    poses = orbit_poses(60, K, W, H, distance=(500.0, 800.0), azimuth_deg=(0.0, 60.0))
    assert len(poses) == 60
    d = np.array([np.linalg.norm(t) for _, t in poses])
    assert d.min() == pytest.approx(500.0) and d.max() == pytest.approx(800.0, rel=1e-3)
    for (R0, t0), (R1, t1) in zip(poses, poses[1:]):
        assert np.allclose(R0 @ R0.T, np.eye(3), atol=1e-12)
        assert float(rotation_error_deg(R0, R1)) < 5.0
        assert np.linalg.norm(t1 - t0) < 60.0
    # the projected origin circles the image centre at 15% of the image size
    uv = np.array([(K @ t)[:2] / (K @ t)[2] for _, t in poses])
    assert np.allclose(uv[0], [0.5 * (W - 1) + 0.15 * W, 0.5 * (H - 1)], atol=1e-6)


def test_render_sequence_draws_the_object_except_in_hidden_frames():
    obj = make_demo_object(subdivisions=2)
    poses = orbit_poses(4, K, W, H, distance=(500.0, 600.0))
    bg = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    frames = render_sequence(obj, K, W, H, poses, bg, hidden=[2])
    np.testing.assert_array_equal(frames[2], bg)
    for k in (0, 1, 3):
        ids = render(RenderObject(obj.vertices, obj.faces, *poses[k]), K, H, W, outputs=("ids",)).ids
        changed = (frames[k] != bg).any(axis=2)
        assert changed[ids < 0].sum() == 0 and changed[ids >= 0].mean() > 0.95


def test_bad_arguments():
    with pytest.raises(ValueError, match="count"):
        orbit_poses(0, K, W, H)
    with pytest.raises(ValueError, match="drift"):
        orbit_poses(3, K, W, H, drift=0.6)
    with pytest.raises(ValueError, match="distance"):
        orbit_poses(3, K, W, H, distance=(0.0, 10.0))
    with pytest.raises(ValueError, match="background"):
        render_sequence(make_demo_object(subdivisions=1), K, W, H, [], np.zeros((5, 5, 3), np.uint8))
