import json

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

import pymeshpose
from pymeshpose import _core
from pymeshpose.render import (
    MAX_PIXELS,
    MAX_SIDE,
    Rendering,
    RenderObject,
    render,
    render_masks,
)

IM_ID = "102"  # an LM-O test image of scene 2 with all 8 objects annotated
H, W = 480, 640


# ---------------------------------------------------------------- helpers


def load_lmo(shared_data, obj_id: int, im_id: str = IM_ID):
    """Model, GT pose and K of one LM-O instance."""
    scene = shared_data / "lmo" / "test" / "000002"
    gt = next(g for g in json.loads((scene / "scene_gt.json").read_text())[im_id] if g["obj_id"] == obj_id)
    K = np.reshape(json.loads((scene / "scene_camera.json").read_text())[im_id]["cam_K"], (3, 3))
    mesh = trimesh.load(shared_data / "lmo" / "models" / f"obj_{obj_id:06d}.ply", process=False)
    return mesh, np.reshape(gt["cam_R_m2c"], (3, 3)), np.asarray(gt["cam_t_m2c"], float), K


def lmo_object(mesh, R, t, colors=True) -> RenderObject:
    return RenderObject(
        np.asarray(mesh.vertices, np.float32),
        np.asarray(mesh.faces, np.int64),
        R,
        t,
        colors=mesh.visual.vertex_colors if colors else None,
    )


def pixel_rays(K, rows, cols):
    """Camera-frame ray directions (z = 1) through the centres of pixels (rows[k], cols[k])."""
    y = (rows - K[1, 2]) / K[1, 1]
    x = (cols - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float64)


def ray_cast(vertices_cam, faces, K, rows, cols, near=None):
    """Independent reference: trimesh ray casting from the camera centre through pixel centres.

    Returns hit (N,) bool, z (N,) mm, triangle index (N,), hit points (N, 3); with ``near`` the
    nearest hit with z >= near, else the first hit.
    """
    mesh = trimesh.Trimesh(vertices_cam, faces, process=False)
    d = pixel_rays(K, rows.ravel(), cols.ravel())
    n = len(d)
    hit, z, tri, pts = np.zeros(n, bool), np.zeros(n), np.full(n, -1), np.zeros((n, 3))
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(np.zeros_like(d), d, multiple_hits=near is not None)
    order = np.argsort(-locs[:, 2])  # far to near: the nearest hit is written last
    for k in order:
        if near is not None and locs[k, 2] < near:
            continue
        r = ray_idx[k]
        hit[r], z[r], tri[r], pts[r] = True, locs[k, 2], tri_idx[k], locs[k]
    return hit, z, tri, pts


def to_cam(mesh, R, t):
    return np.asarray(mesh.vertices, float) @ R.T + t


def plane_K(f=1000.0):
    """K with u = x, v = y on the plane z = f (a screen-space test bench)."""
    return np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])


def flat(xy, faces, z=1000.0, colors=None):
    """A mesh lying in the plane z (camera frame, identity pose) with vertices given in pixels."""
    xy = np.asarray(xy, float)
    v = np.column_stack([xy, np.full(len(xy), z)])
    return RenderObject(v, np.asarray(faces, np.int64), np.eye(3), np.zeros(3), colors=colors)


def covered(obj, height, width, K=None, **kw):
    return render(obj, plane_K() if K is None else K, height, width, outputs=("ids",), **kw).ids >= 0


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.fixture(scope="module")
def ape(shared_data):
    return load_lmo(shared_data, 1)


@pytest.fixture(scope="module")
def ape_ray_cast(ape):
    """Ray casting of the ape at its GT pose over a window around its projection (3 px margin)."""
    mesh, R, t, K = ape
    cam = to_cam(mesh, R, t)
    u = cam[:, 0] / cam[:, 2] * K[0, 0] + K[0, 2]
    v = cam[:, 1] / cam[:, 2] * K[1, 1] + K[1, 2]
    cols = np.arange(int(u.min()) - 3, int(u.max()) + 4)
    rows = np.arange(int(v.min()) - 3, int(v.max()) + 4)
    jj, ii = np.meshgrid(cols, rows)
    hit, z, tri, pts = ray_cast(cam, mesh.faces, K, ii, jj)
    shape = ii.shape
    return {
        "rows": rows,
        "cols": cols,
        "hit": hit.reshape(shape),
        "z": z.reshape(shape),
        "tri": tri.reshape(shape),
        "pts": pts.reshape(shape + (3,)),
        "cam": cam,
    }


# ---------------------------------------------------------------- agreement with ray casting


class TestAgainstRayCasting:
    def test_mask_and_depth(self, ape, ape_ray_cast):
        mesh, R, t, K = ape
        rc = ape_ray_cast
        out = render(lmo_object(mesh, R, t), K, H, W)
        win = np.ix_(rc["rows"], rc["cols"])
        mask = out.ids[win] >= 0
        assert mask.sum() > 1000
        assert iou(mask, rc["hit"]) >= 0.995
        both = mask & rc["hit"]
        assert np.median(np.abs(out.depth[win][both] - rc["z"][both])) <= 0.5
        # nothing drawn outside the window, background values where empty
        assert (out.ids >= 0).sum() == mask.sum()
        assert (out.depth[out.ids < 0] == 0).all() and (out.rgb[out.ids < 0] == 0).all()

    def test_colours_interpolated_perspective_correctly(self, ape, ape_ray_cast):
        mesh, R, t, K = ape
        rc = ape_ray_cast
        out = render(lmo_object(mesh, R, t), K, H, W, outputs=("rgb", "ids"), ambient=1.0, diffuse=0.0)
        win = np.ix_(rc["rows"], rc["cols"])
        both = (out.ids[win] >= 0) & rc["hit"]
        tri = rc["tri"][both]
        bary = trimesh.triangles.points_to_barycentric(rc["cam"][mesh.faces[tri]], rc["pts"][both])
        colors = mesh.visual.vertex_colors[:, :3].astype(float) / 255
        expected = np.einsum("nk,nkc->nc", bary, colors[mesh.faces[tri]]) * 255
        err = np.abs(out.rgb[win][both].astype(float) - expected)
        assert np.median(err) <= 1.0
        assert np.mean(err) <= 3.0  # silhouette pixels may hit a different triangle

    def test_flat_lambert_shading(self, ape, ape_ray_cast):
        mesh, R, t, K = ape
        rc = ape_ray_cast
        light = np.array([0.3, -0.5, -1.0])
        obj = lmo_object(mesh, R, t, colors=False)
        out = render(obj, K, H, W, outputs=("rgb", "ids"), light=light, ambient=0.1, diffuse=0.9)
        win = np.ix_(rc["rows"], rc["cols"])
        both = (out.ids[win] >= 0) & rc["hit"]
        tri_cam = rc["cam"][mesh.faces[rc["tri"][both]]]
        n = np.cross(tri_cam[:, 1] - tri_cam[:, 0], tri_cam[:, 2] - tri_cam[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        shade = 0.1 + 0.9 * np.abs(n @ (light / np.linalg.norm(light)))
        err = np.abs(out.rgb[win][both][:, 0].astype(float) - 255 * shade)
        assert np.median(err) <= 0.5
        assert (out.rgb[..., 0] == out.rgb[..., 2]).all()  # white object: grey image

    def test_mesh_crossing_the_near_plane(self, ape):
        mesh, _, _, K = ape
        # The ape (about 80 mm across) centred 100 mm in front of the camera and cut by z = 90 mm
        # inside the view: through the cut one sees the inside of the far wall. Rays on a grid of
        # every 10th pixel, nearest hit in front of the near plane.
        R = np.eye(3)
        t = -np.asarray(mesh.vertices).mean(axis=0) + [0.0, 0.0, 100.0]
        cam = to_cam(mesh, R, t)
        assert cam[:, 2].min() < 90 < cam[:, 2].max()
        out = render(lmo_object(mesh, R, t), K, H, W, outputs=("depth", "ids"), near=90.0)
        jj, ii = np.meshgrid(np.arange(4, W, 10), np.arange(4, H, 10))
        hit, z, _, _ = ray_cast(cam, mesh.faces, K, ii, jj, near=90.0)
        mask = out.ids[ii, jj].ravel() >= 0
        assert hit.sum() > 500
        assert (mask == hit).mean() >= 0.995  # dropping the cut triangles instead gives 0.990
        both = mask & hit
        err = np.abs(out.depth[ii, jj].ravel()[both] - z[both])
        assert np.median(err) <= 0.5 and (err <= 1.0).mean() >= 0.999
        assert out.depth[out.ids >= 0].min() >= 90.0 - 1e-3


# ---------------------------------------------------------------- coverage rule


class TestCoverage:
    def test_single_triangle_hand_computed(self):
        # Vertices between pixel centres: centres strictly inside are (j, i) >= 1 with j + i <= 4.
        tri = covered(flat([[0.5, 0.5], [4.5, 0.5], [0.5, 4.5]], [[0, 1, 2]]), 8, 8)
        expected = np.zeros((8, 8), bool)
        for i, j in [(1, 1), (1, 2), (1, 3), (2, 1), (2, 2), (3, 1)]:
            expected[i, j] = True
        np.testing.assert_array_equal(tri, expected)
        # Vertices on pixel centres: the top edge (row 0) and the left edge (column 0) own their
        # centres, the hypotenuse j + i = 4 (a right edge) does not.
        tri = covered(flat([[0, 0], [4, 0], [0, 4]], [[0, 2, 1]]), 8, 8)
        ii, jj = np.mgrid[:8, :8]
        np.testing.assert_array_equal(tri, (jj + ii <= 3))

    def test_quad_covers_exact_pixel_count(self):
        # Square with corners on pixel centres: top and left sides owned, bottom and right not.
        for faces in ([[0, 1, 2], [0, 2, 3]], [[0, 1, 3], [1, 2, 3]]):
            obj = flat([[2, 3], [10, 3], [10, 11], [2, 11]], faces)
            out = render(obj, plane_K(), 16, 16, outputs=("depth", "ids"))
            expected = np.zeros((16, 16), bool)
            expected[3:11, 2:10] = True
            np.testing.assert_array_equal(out.ids >= 0, expected)
            np.testing.assert_allclose(out.depth[expected], 1000.0, rtol=1e-6)

    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_shared_edges_neither_overlap_nor_gap(self, seed):
        # A perturbed grid mesh of the square [0.3, 24.7]^2, some vertices exactly on pixel centres:
        # drawn one triangle at a time, every centre in the square is covered exactly once.
        rng = np.random.default_rng(seed)
        n = 12
        g = np.linspace(0.3, 24.7, n + 1)
        xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
        inner = np.array([0 < k % (n + 1) < n and 0 < k // (n + 1) < n for k in range(len(xy))])
        xy[inner] += rng.uniform(-0.8, 0.8, (inner.sum(), 2))
        on_centres = inner & (rng.random(len(xy)) < 0.4)
        xy[on_centres] = np.round(xy[on_centres])
        quads = [
            (r * (n + 1) + c, r * (n + 1) + c + 1, (r + 1) * (n + 1) + c + 1, (r + 1) * (n + 1) + c)
            for r in range(n)
            for c in range(n)
        ]
        faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
        count = np.zeros((28, 28), int)
        for f in faces:
            count += covered(flat(xy, [f]), 28, 28)
        expected = np.zeros((28, 28), int)
        expected[1:25, 1:25] = 1
        np.testing.assert_array_equal(count, expected)
        np.testing.assert_array_equal(covered(flat(xy, faces), 28, 28), expected > 0)

    def test_mask_bbox_equals_projected_vertex_bbox(self, ape):
        mesh, R, t, K = ape
        mask = render(lmo_object(mesh, R, t), K, H, W, outputs=("ids",)).ids >= 0
        cam = to_cam(mesh, R, t)
        u = cam[:, 0] / cam[:, 2] * K[0, 0] + K[0, 2]
        v = cam[:, 1] / cam[:, 2] * K[1, 1] + K[1, 2]
        rows, cols = np.nonzero(mask)
        assert abs(cols.min() - u.min()) <= 1 and abs(cols.max() - u.max()) <= 1
        assert abs(rows.min() - v.min()) <= 1 and abs(rows.max() - v.max()) <= 1

    def test_window_is_exact_crop(self, ape):
        mesh, R, t, K = ape
        obj = lmo_object(mesh, R, t)
        full = render(obj, K, H, W)
        win = render(obj, K, 50, 70, origin=(380, 270))
        for a, b in ((full.rgb, win.rgb), (full.depth, win.depth), (full.ids, win.ids)):
            np.testing.assert_array_equal(a[270:320, 380:450], b)

    def test_object_partly_and_wholly_outside(self, ape):
        mesh, R, t, K = ape
        obj = lmo_object(mesh, R, t)
        # The ape spans columns ~396..443: an image ending at column 419 cuts it in two.
        part = render(obj, K, H, 420)
        big = render(obj, K, H + 200, W + 200, origin=(-100, -100))
        for a, b in ((part.rgb, big.rgb), (part.depth, big.depth), (part.ids, big.ids)):
            np.testing.assert_array_equal(a, b[100 : 100 + H, 100:520])
        assert 0 < (part.ids >= 0).sum() < (big.ids >= 0).sum()
        gone = render(obj, K, H, W, origin=(1000, 0))
        assert (gone.ids == -1).all() and (gone.depth == 0).all() and (gone.rgb == 0).all()
        behind = render(RenderObject(obj.vertices, obj.faces, R, -t), K, H, W)
        assert (behind.ids == -1).all()


# ---------------------------------------------------------------- near plane, analytic


class TestNearPlane:
    @pytest.mark.parametrize("near", [1.0, 500.0])
    def test_floor_crossing_the_camera_plane(self, near):
        # The floor y = 100 mm for x in [-5000, 5000], z in [-1000, 3000]: it passes behind the camera
        # (vertices at z < 0 must be clipped, not wrapped) and its clipped corners project outside the
        # guard band. Where a pixel's ray (x_d, y_d, 1) meets it, z = 100 / y_d.
        K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
        v = np.array([[-5000, 100, -1000], [5000, 100, -1000], [5000, 100, 3000], [-5000, 100, 3000.0]])
        obj = RenderObject(v, np.array([[0, 1, 2], [0, 2, 3]]), np.eye(3), np.zeros(3))
        out = render(obj, K, H, W, outputs=("depth", "ids"), near=near)
        ii, jj = np.mgrid[:H, :W]
        d = pixel_rays(K, ii.ravel(), jj.ravel()).reshape(H, W, 3)
        with np.errstate(divide="ignore"):
            z = np.where(d[..., 1] > 0, 100.0 / d[..., 1], np.inf)
        expected = (z >= near) & (z <= 3000) & (np.abs(d[..., 0] * z) <= 5000)
        mask = out.ids >= 0
        assert not mask[ii <= K[1, 2]].any()  # nothing above the horizon
        assert (mask != expected).sum() <= 0.002 * expected.sum()
        both = mask & expected
        np.testing.assert_allclose(out.depth[both], z[both], rtol=1e-4)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 1.0, 100.0]))
def test_random_extreme_triangles_are_drawn_safely(seed, near):
    # Coordinates from micrometres to kilometres, many crossing the camera plane or projecting far
    # outside the guard band: whatever is drawn is finite, in front of the near plane, consistent.
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(90, 3)) * 10.0 ** rng.uniform(-3, 6, (90, 1))
    faces = rng.integers(0, 90, (60, 3))
    obj = RenderObject(v, faces, np.eye(3), [0.0, 0.0, float(rng.uniform(-10, 100))])
    out = render([obj, obj], plane_K(50.0), 24, 32, near=near, origin=(-16, -12))
    drawn = out.ids >= 0
    np.testing.assert_array_equal(drawn, out.depth > 0)
    assert np.isfinite(out.depth).all() and (out.depth[drawn] >= near * (1 - 1e-5)).all()
    assert set(np.unique(out.ids)) <= {-1, 0}  # the second copy never beats the first at a tie


# ---------------------------------------------------------------- instances and shading


class TestInstancesAndShading:
    def test_nearer_object_wins(self, ape):
        mesh, R, t, K = ape
        a = lmo_object(mesh, R, t)
        b = lmo_object(mesh, R, t + [15.0, 10.0, 40.0])  # behind a, overlapping it
        lone_a, lone_b = render(a, K, H, W), render(b, K, H, W)
        overlap = (lone_a.ids >= 0) & (lone_b.ids >= 0)
        assert overlap.sum() > 300
        for order in ((a, b), (b, a)):
            out = render(list(order), K, H, W)
            ia = 0 if order[0] is a else 1
            np.testing.assert_array_equal(out.ids[lone_a.ids >= 0], ia)
            only_b = (lone_b.ids >= 0) & (lone_a.ids < 0)
            np.testing.assert_array_equal(out.ids[only_b], 1 - ia)
            expected_depth = np.where(lone_a.ids >= 0, lone_a.depth, lone_b.depth)
            np.testing.assert_array_equal(out.depth, expected_depth)
            np.testing.assert_array_equal(out.rgb, np.where((lone_a.ids >= 0)[..., None], lone_a.rgb, lone_b.rgb))

    @pytest.mark.parametrize("faces", [[[0, 1, 2], [0, 2, 3]], [[0, 2, 1], [0, 3, 2]]])
    def test_flat_colour_lit_head_on(self, faces):
        colour = np.array([51, 128, 204], np.uint8)
        obj = flat([[2, 2], [12, 2], [12, 12], [2, 12]], faces, colors=np.tile(colour, (4, 1)))
        out = render(obj, plane_K(), 16, 16, background=(7, 8, 9))
        inside = out.ids >= 0
        np.testing.assert_array_equal(out.rgb[inside], np.broadcast_to(colour, (inside.sum(), 3)))
        np.testing.assert_array_equal(out.rgb[~inside], np.broadcast_to([7, 8, 9], ((~inside).sum(), 3)))
        float_colour = np.tile(colour / 255.0, (4, 1))
        obj = flat([[2, 2], [12, 2], [12, 12], [2, 12]], faces, colors=float_colour)
        np.testing.assert_array_equal(render(obj, plane_K(), 16, 16).rgb[inside], out.rgb[inside])

    def test_tilted_plane_lambert(self):
        # A plane at 60 degrees to the viewing direction: |n . l| = 1/2.
        c, s = np.cos(np.pi / 3), np.sin(np.pi / 3)
        R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        v = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0.0]])
        colour = np.array([[0.2, 0.6, 1.0]] * 4)
        obj = RenderObject(v, np.array([[0, 1, 2], [0, 2, 3]]), R, [0, 0, 500.0], colors=colour)
        K = np.array([[500.0, 0, 32], [0, 500, 32], [0, 0, 1]])
        out = render(obj, K, 64, 64, ambient=0.2, diffuse=0.8)
        expected = np.round(255 * colour[0] * (0.2 + 0.8 * 0.5))
        np.testing.assert_array_equal(out.rgb[out.ids >= 0], np.broadcast_to(expected, ((out.ids >= 0).sum(), 3)))

    def test_smooth_normals_on_a_sphere(self):
        # Sphere of radius 50 mm at z = 400; head-on light, diffuse only: the exact sphere's
        # |n . l| at the ray hit is the reference. Vertex normals shade it smoothly, face normals not.
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
        v = np.asarray(sphere.vertices)
        K = np.array([[500.0, 0, 40], [0, 500, 40], [0, 0, 1]])
        ii, jj = np.mgrid[:80, :80]
        d = pixel_rays(K, ii.ravel(), jj.ravel())
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        c = np.array([0, 0, 400.0])
        b = d @ c
        disc = b**2 - (c @ c - 50.0**2)
        inner = (disc > 0.15 * 50.0**2).reshape(80, 80)  # away from the silhouette
        hit = d * (b - np.sqrt(np.maximum(disc, 0)))[:, None]
        expected = np.abs(((hit - c) / 50.0)[:, 2]).reshape(80, 80)
        errors = {}
        for name, normals in (("smooth", v / 50.0), ("flat", None)):
            obj = RenderObject(v, np.asarray(sphere.faces), np.eye(3), c, normals=normals)
            out = render(obj, K, 80, 80, outputs=("rgb",), ambient=0.0, diffuse=1.0)
            errors[name] = np.abs(out.rgb[..., 1][inner] / 255.0 - expected[inner])
        assert errors["smooth"].max() <= 0.03
        assert errors["flat"].mean() > 2 * errors["smooth"].mean()


# ---------------------------------------------------------------- API properties


class TestApi:
    def test_outputs_subsets_agree(self, ape):
        mesh, R, t, K = ape
        obj = lmo_object(mesh, R, t)
        full = render(obj, K, H, W)
        for outputs in (("rgb",), ("depth",), ("ids",), ("depth", "ids"), ("rgb", "depth")):
            out = render(obj, K, H, W, outputs=outputs)
            for name in ("rgb", "depth", "ids"):
                got = getattr(out, name)
                if name in outputs:
                    np.testing.assert_array_equal(got, getattr(full, name))
                else:
                    assert got is None
        assert render(obj, K, H, W, outputs="depth").rgb is None

    def test_out_buffers_are_reused(self, ape):
        mesh, R, t, K = ape
        obj = lmo_object(mesh, R, t)
        ref = render(obj, K, H, W)
        out = Rendering(np.full((H, W, 3), 9, np.uint8), np.full((H, W), 9, np.float32), np.full((H, W), 9, np.int32))
        got = render(obj, K, H, W, out=out)
        assert got.rgb is out.rgb and got.depth is out.depth and got.ids is out.ids
        for name in ("rgb", "depth", "ids"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
        assert render(obj, K, H, W, outputs=("ids",), out=out).depth is None
        with pytest.raises(
            ValueError, match=r"out\.depth: expected a writeable C-contiguous float32 array of shape \(10, 10\)"
        ):
            render(obj, K, 10, 10, outputs=("depth",), out=out)
        with pytest.raises(ValueError, match="read-only"):
            ro = np.zeros((H, W), np.int32)
            ro.flags.writeable = False
            render(obj, K, H, W, outputs=("ids",), out=Rendering(None, None, ro))
        with pytest.raises(TypeError, match=r"out\.rgb: expected a numpy array, got NoneType"):
            render(obj, K, H, W, out=Rendering(None, out.depth, out.ids))

    def test_thread_count_does_not_change_the_image(self, scene):
        objs, K, _ = scene
        before = pymeshpose.get_num_threads()
        try:
            images = []
            for n in (1, 2, 3):
                pymeshpose.set_num_threads(n)
                images.append(render(objs, K, H, W, background=(10, 20, 30)))
        finally:
            pymeshpose.set_num_threads(before)
        for other in images[1:]:
            for name in ("rgb", "depth", "ids"):
                np.testing.assert_array_equal(getattr(other, name), getattr(images[0], name))

    def test_float64_and_torch_inputs_agree(self, ape):
        mesh, R, t, K = ape
        obj = lmo_object(mesh, R, t)
        ref = render(obj, K, H, W)
        as64 = RenderObject(obj.vertices.astype(np.float64), obj.faces, R, t, colors=obj.colors)
        tens = RenderObject(
            torch.from_numpy(obj.vertices),
            torch.from_numpy(obj.faces),
            torch.from_numpy(R),
            torch.from_numpy(t),
            colors=torch.from_numpy(np.asarray(obj.colors)),
        )
        for other in (render(as64, K, H, W), render(tens, torch.from_numpy(K), H, W)):
            np.testing.assert_array_equal(other.ids, ref.ids)
            np.testing.assert_allclose(other.depth, ref.depth, atol=1e-3)
            assert np.abs(other.rgb.astype(int) - ref.rgb).max() <= 1

    def test_objects_with_and_without_colours_and_normals(self, ape):
        mesh, R, t, K = ape
        a = lmo_object(mesh, R, t)
        b = RenderObject(a.vertices, a.faces, R, t + [120.0, 0, 0], normals=np.asarray(mesh.vertex_normals))
        both = render([a, b], K, H, W)
        lone = [render(obj, K, H, W) for obj in (a, b)]
        np.testing.assert_array_equal(both.ids >= 0, (lone[0].ids >= 0) | (lone[1].ids >= 0))
        for k in range(2):
            mine = lone[k].ids >= 0
            np.testing.assert_array_equal(both.ids[mine], k)
            np.testing.assert_array_equal(both.rgb[mine], lone[k].rgb[mine])

    def test_empty_and_degenerate(self, ape):
        mesh, R, t, K = ape
        out = render([], K, 4, 5, background=(1, 2, 3))
        assert (out.ids == -1).all() and (out.depth == 0).all() and (out.rgb == [1, 2, 3]).all()
        empty = RenderObject(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), R, t)
        no_faces = RenderObject(np.ones((3, 3), np.float32), np.zeros((0, 3), np.int64), R, t)
        line = RenderObject(
            np.array([[0, 0, 500], [10, 10, 500], [20, 20, 500]], np.float32),
            np.array([[0, 1, 2]]),
            np.eye(3),
            np.zeros(3),
        )
        out = render([empty, no_faces, line, lmo_object(mesh, R, t)], K, H, W)
        ref = render(lmo_object(mesh, R, t), K, H, W)
        np.testing.assert_array_equal(out.ids, np.where(ref.ids >= 0, 3, -1))
        np.testing.assert_array_equal(out.depth, ref.depth)

    def test_size_limit(self, ape):
        mesh, R, t, K = ape
        with pytest.raises(ValueError, match="height \\* width: expected at most"):
            render(lmo_object(mesh, R, t), K, MAX_SIDE, MAX_SIDE)
        with pytest.raises(ValueError, match=f"width: expected an integer in \\[1, {MAX_SIDE}\\]"):
            render([], K, 10, MAX_SIDE + 1)
        assert MAX_PIXELS < MAX_SIDE * MAX_SIDE

    @pytest.mark.parametrize(
        "change, error, match",
        [
            ({"vertices": "nan"}, ValueError, r"objects\[0\]\.vertices: expected finite values"),
            ({"vertices": "shape"}, ValueError, r"objects\[0\]\.vertices: expected shape \(V, 3\), got \(10, 2\)"),
            ({"vertices": "int"}, TypeError, r"objects\[0\]\.vertices: expected dtype float32 or float64"),
            ({"faces": "int32"}, TypeError, r"objects\[0\]\.faces: expected dtype int64, got int32"),
            ({"faces": "range"}, ValueError, r"objects\[0\]\.faces: expected indices in \[0, 10\), got 10"),
            ({"faces": "negative"}, ValueError, r"objects\[0\]\.faces: expected indices in \[0, 10\), got -1"),
            ({"R": "nan"}, ValueError, r"objects\[0\]\.R, t: expected finite values"),
            ({"t": "shape"}, ValueError, r"objects\[0\]\.t: expected shape \(3,\), got \(2,\)"),
            ({"colors": "range"}, ValueError, r"objects\[0\]\.colors: expected values in \[0, 1\]"),
            ({"colors": "shape"}, ValueError, r"objects\[0\]\.colors: expected shape \(10, 3\) or \(10, 4\)"),
            ({"normals": "nan"}, ValueError, r"objects\[0\]\.normals: expected finite values"),
            ({"K": "singular"}, ValueError, r"K: expected an invertible matrix"),
            ({"K": "negative"}, ValueError, r"K: expected a pinhole matrix \[\[fx, s, cx\]"),
            ({"K": "nan"}, ValueError, r"K: expected finite values"),
            ({"K": "shape"}, ValueError, r"K: expected shape \(3, 3\), got \(3, 4\)"),
            ({"height": 0}, ValueError, r"height: expected an integer in \[1, 16384\], got 0"),
            ({"width": 2.5}, TypeError, r"width: expected an integer, got float"),
            ({"near": 0.0}, ValueError, r"near: expected a finite value > 0, got 0.0"),
            ({"outputs": ("mask",)}, ValueError, r"outputs: expected names from"),
            ({"light": (0, 0, 0)}, ValueError, r"light: expected a finite non-zero direction"),
            ({"ambient": -1.0}, ValueError, r"ambient: expected a finite value >= 0"),
            ({"background": (0, 0, 256)}, ValueError, r"background: expected 3 integers in \[0, 255\]"),
            ({"origin": (0.5, 0)}, TypeError, r"origin\[0\]: expected an integer"),
            ({"objects": "list"}, TypeError, r"objects\[1\]: expected a RenderObject, got int"),
            ({"vertices": "list"}, TypeError, r"objects\[0\]\.vertices: expected a numpy array or a CPU torch tensor"),
        ],
    )
    def test_bad_input_raises(self, change, error, match):
        rng = np.random.default_rng(0)
        v = rng.uniform(-10, 10, (10, 3)) + [0, 0, 100]
        obj = {
            "vertices": v,
            "faces": rng.integers(0, 10, (6, 3)),
            "R": np.eye(3),
            "t": np.zeros(3),
            "colors": rng.random((10, 3)),
            "normals": rng.normal(size=(10, 3)),
        }
        kw = {"K": plane_K(), "height": 8, "width": 8}
        ((key, what),) = change.items()
        if key in obj:
            x = obj[key].copy()
            if what == "nan":
                x.flat[4] = np.nan
            elif what == "shape":
                x = x[..., :2] if x.ndim == 2 else x[:2]
            elif what == "int":
                x = x.astype(np.int64)
            elif what == "int32":
                x = x.astype(np.int32)
            elif what == "range":
                x.flat[5] = 10 if key == "faces" else 1.5
            elif what == "negative":
                x.flat[5] = -1
            elif what == "list":
                x = x.tolist()
            obj[key] = x
        elif key in kw and isinstance(what, str):
            K = plane_K()
            if what == "singular":
                K[1, 1] = 0.0
            elif what == "negative":
                K[0, 0] = -K[0, 0]
            elif what == "nan":
                K[0, 2] = np.nan
            elif what == "shape":
                K = np.zeros((3, 4))
            kw["K"] = K
        elif key != "objects":
            kw[key] = what
        objects = [RenderObject(**obj), 3] if key == "objects" else RenderObject(**obj)
        with pytest.raises(error, match=match):
            render(objects, **kw)

    def test_core_rejects_bad_packing(self):
        v = np.zeros((3, 3), np.float32)
        f = np.array([[0, 1, 2]])
        args = {
            "vertices": v,
            "faces": f,
            "vertex_offsets": np.array([0, 3]),
            "face_offsets": np.array([0, 1]),
            "rotations": np.eye(3)[None],
            "translations": np.zeros((1, 3)),
            "colors": None,
            "normals": None,
            "smooth": None,
            "K": plane_K(),
            "height": 4,
            "width": 4,
            "origin_x": 0,
            "origin_y": 0,
            "near": 1.0,
            "light": np.array([0, 0, -1.0]),
            "ambient": 0.3,
            "diffuse": 0.7,
            "background": np.zeros(3, np.uint8),
            "rgb": None,
            "depth": None,
            "ids": np.empty((4, 4), np.int32),
        }
        _core.rasterize(**args)
        for key, value, match in [
            ("vertex_offsets", np.array([0, 2]), "vertex_offsets: expected to end at the number of vertices"),
            ("face_offsets", np.array([0, 1, 1]), r"face_offsets: expected shape \(2,\)"),
            ("vertex_offsets", np.array([1, 3]), "vertex_offsets: expected to start at 0"),
            ("ids", np.empty((4, 5), np.int32), r"ids: expected shape \(4, 4\), got \(4, 5\)"),
            ("height", 1 << 20, "height, width: expected integers in"),
            ("near", -1.0, "near: expected a finite value > 0"),
            ("normals", v, "normals, smooth: expected both or neither"),
        ]:
            with pytest.raises(ValueError, match=match):
                _core.rasterize(**{**args, key: value})
        with pytest.raises(TypeError):  # float64 colours with float32 vertices: no silent cast
            _core.rasterize(**{**args, "colors": np.zeros((3, 3))})


# ---------------------------------------------------------------- render_masks


@pytest.fixture(scope="module")
def scene(shared_data):
    """All annotated objects of LM-O image IM_ID, with the image's scene_gt_info."""
    gt_path = shared_data / "lmo" / "test" / "000002"
    objs = []
    for g in json.loads((gt_path / "scene_gt.json").read_text())[IM_ID]:
        mesh, R, t, K = load_lmo(shared_data, g["obj_id"])
        objs.append(lmo_object(mesh, R, t, colors=False))
    info = json.loads((gt_path / "scene_gt_info.json").read_text())[IM_ID]
    return objs, K, info


class TestRenderMasks:
    def test_matches_bop_scene_gt_info(self, scene):
        # BOP computed these with its OpenGL renderer (pixel centres half a pixel off OpenCV's) and
        # its visibility from measured depth, so only the full-silhouette statistics compare.
        objs, K, info = scene
        masks = render_masks(objs, K, H, W)
        for ours, bop in zip(masks.gt_info(), info):
            assert abs(ours["px_count_all"] - bop["px_count_all"]) <= 0.01 * bop["px_count_all"]
            assert np.abs(np.subtract(ours["bbox_obj"], bop["bbox_obj"])).max() <= 1
        # object 10 (eggbox) reaches past the right border: BOP counts the part outside
        k = 5
        assert info[k]["bbox_obj"][0] + info[k]["bbox_obj"][2] >= W
        assert masks.px_count_all[k] > masks.full[k].sum()

    def test_masks_are_consistent(self, scene):
        objs, K, _ = scene
        m = render_masks(objs, K, H, W)
        ids = render(objs, K, H, W, outputs=("ids",)).ids
        assert not (m.visible & ~m.full).any()
        assert (m.visible.sum(axis=0) <= 1).all()
        np.testing.assert_array_equal(m.visible.any(axis=0), m.full.any(axis=0))
        for k, obj in enumerate(objs):
            np.testing.assert_array_equal(m.visible[k], ids == k)
            np.testing.assert_array_equal(m.full[k], render(obj, K, H, W, outputs=("ids",)).ids >= 0)
        np.testing.assert_array_equal(m.px_count_visib, m.visible.sum(axis=(1, 2)))
        np.testing.assert_allclose(m.visib_fract, m.px_count_visib / m.px_count_all)
        assert (m.visib_fract < 1).any() and (m.visib_fract > 0.3).all()
        rows, cols = np.nonzero(m.visible[0])
        np.testing.assert_array_equal(m.bbox_visib[0], [cols.min(), rows.min(), np.ptp(cols), np.ptp(rows)])

    def test_empty(self, scene):
        objs, K, _ = scene
        m = render_masks([], K, H, W)
        assert m.full.shape == (0, H, W) and m.gt_info() == []
        gone = RenderObject(objs[0].vertices, objs[0].faces, objs[0].R, objs[0].t + [5000.0, 0, 0])
        m = render_masks([gone], K, H, W)
        assert m.px_count_all[0] == 0 and m.visib_fract[0] == 0 and (m.bbox_obj[0] == -1).all()

    def test_crossing_the_near_plane(self, ape):
        mesh, _, _, K = ape
        t = -np.asarray(mesh.vertices).mean(axis=0) + [0.0, 0.0, 20.0]
        obj = lmo_object(mesh, np.eye(3), t, colors=False)
        m = render_masks(obj, K, H, W, near=15.0)
        np.testing.assert_array_equal(m.full[0], render(obj, K, H, W, outputs=("ids",), near=15.0).ids >= 0)
        assert m.px_count_all[0] > m.full[0].sum() > 0  # it fills the image and beyond
