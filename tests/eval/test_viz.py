import numpy as np
import pytest

from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object
from pymeshpose.eval import viz


@pytest.fixture(scope="module")
def obj():
    return make_demo_object(subdivisions=2)


def _pose(distance=400.0):
    return np.eye(3), np.array([0.0, 0.0, distance])


def test_contours_outline_the_silhouette(obj):
    K = DEMO_CAMERA["K"]
    image = np.zeros((240, 320, 3), np.uint8)
    R, t = _pose()
    out = viz.draw_pose_contours(image, obj.vertices, obj.faces, K, [(R, t, viz.GREEN)], thickness=1)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert not image.any(), "the input is not modified"
    sil = viz.silhouette(obj.vertices, obj.faces, R, t, K, 240, 320)
    drawn = (out != 0).any(axis=2)
    # the outline lies on the silhouette's boundary: near it, not deep inside nor far outside
    import cv2

    inner = cv2.erode(sil.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    outer = cv2.dilate(sil.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert drawn.sum() > 50
    assert not (drawn & inner).any() and not (drawn & ~outer).any()
    green = out[drawn]
    assert (green[:, 1] >= green[:, 0]).all()


def test_contours_of_an_object_behind_the_camera_draw_nothing(obj):
    image = np.full((60, 80, 3), 7, np.uint8)
    out = viz.draw_pose_contours(image, obj.vertices, obj.faces, DEMO_CAMERA["K"], [(np.eye(3), np.array([0, 0, -500.0]),
                                                                                     viz.BLUE)])
    np.testing.assert_array_equal(out, image)


def test_box3d_draws_inside_projected_extent(obj):
    K = DEMO_CAMERA["K"]
    R, t = _pose()
    out = viz.draw_box3d(np.zeros((240, 320, 3), np.uint8), obj.bbox_min, obj.bbox_size, K, R, t)
    ys, xs = np.nonzero(out.any(axis=2))
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * obj.bbox_size + obj.bbox_min
    uv = (corners + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    assert xs.min() >= uv[:, 0].min() - 3 and xs.max() <= uv[:, 0].max() + 3
    assert ys.min() >= uv[:, 1].min() - 3 and ys.max() <= uv[:, 1].max() + 3


def test_overlay_and_mesh_rendering(obj):
    roi = np.full((32, 32, 3), 100, np.uint8)
    mask = np.zeros((32, 32), np.float32)
    mask[8:24, 8:24] = 1
    heat = np.zeros((32, 32), np.float32)
    heat[16, 16] = 1
    out = viz.overlay_localization(roi, mask, heat, centroid=(16.0, 16.0), gt_centroid=(10.0, 10.0), scale=2)
    assert out.shape == (64, 64, 3)
    assert out[4, 4].tolist() == [100, 100, 100]  # outside the mask: untouched
    assert out[20, 40, 0] > out[20, 40, 1]  # magenta tint on the mask
    with pytest.raises(ValueError, match="mask: expected shape"):
        viz.overlay_localization(roi, mask[:5])
    with pytest.raises(TypeError, match="dtype uint8"):
        viz.overlay_localization(roi.astype(np.float32), mask)
    im = viz.render_mesh(obj.vertices, obj.faces, size=64)
    covered = (im != 255).any(axis=2)
    assert 0.1 < covered.mean() < 0.8
    dots = viz.render_mesh(obj.vertices, None, size=64)
    assert (dots != 255).any(axis=2).mean() > 0.05


def test_plots_and_tile():
    x = np.linspace(0, 100, 11)
    curve = viz.plot_curves({"a": (x, x), "b": (x, x / 2)}, "x", "y", "t", ylim=(0, 100), size=(320, 240))
    assert curve.shape == (240, 320, 3)
    bars = viz.plot_bars(["a", "b"], [1.0, np.nan], "x", "y", annotations=["n=1", "n=0"], size=(320, 240))
    assert bars.shape == (240, 320, 3)
    assert (bars == viz.BLUE).all(axis=2).sum() > 100
    t = viz.tile([curve, bars], height=120, labels=["c", "b"])
    assert t.shape[0] == 120 + 22 and t.shape[1] == 160 + 4 + 160
    with pytest.raises(ValueError, match="one label per value"):
        viz.plot_bars(["a"], [1.0, 2.0], "x", "y")
    with pytest.raises(ValueError, match="at least one"):
        viz.plot_curves({}, "x", "y")


def test_save_png_round_trip(tmp_path):
    from pymeshpose.data.bop import load_image

    image = np.random.default_rng(0).integers(0, 255, (10, 12, 3), dtype=np.uint8)
    path = viz.save_png(tmp_path / "sub" / "a.png", image)
    np.testing.assert_array_equal(load_image(path), image)
