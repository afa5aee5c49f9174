import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pymeshpose.data.augment import Augment
from pymeshpose.data.crops import RoiDataset, crop_roi, jitter_roi, roi_matrix, square_roi
from pymeshpose.data.objects import ObjectModel
from pymeshpose.data.synth import Occlusion, synthesize
from pymeshpose.geometry import project, ray_rotation


def _ramp(h=120, w=160):
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return u, v, (0.7 * u - 0.3 * v + 50.0).astype(np.float32)


class TestRoiGeometry:
    def test_square_roi_of_a_bop_box(self):
        # BOP box: columns 10..30 (w = 20), rows 5..15 (h = 10); extent [9.5, 30.5] x [4.5, 15.5]
        np.testing.assert_allclose(square_roi([10, 5, 20, 10], pad=1.0), [9.5, -0.5, 30.5, 20.5])
        np.testing.assert_allclose(square_roi([10, 5, 20, 10], pad=2.0), [-1.0, -11.0, 41.0, 31.0])

    def test_roi_matrix_maps_the_box_onto_the_crop_extent(self):
        A = roi_matrix([9.5, -0.5, 30.5, 20.5], 42)
        np.testing.assert_allclose(A @ [9.5, -0.5, 1], [-0.5, -0.5, 1])
        np.testing.assert_allclose(A @ [30.5, 20.5, 1], [41.5, 41.5, 1])

    def test_crop_samples_the_image_at_the_mapped_points(self):
        _, _, img = _ramp()
        for roi, size in (([40.3, 20.7, 90.3, 70.7], 128), ([20.0, 10.0, 120.0, 110.0], 32)):  # up- and downscaled
            out = crop_roi(img, roi, size)
            A_inv = np.linalg.inv(roi_matrix(roi, size))
            r, c = np.mgrid[0:size, 0:size]
            src = np.einsum("ij,jrc->irc", A_inv, np.stack([c, r, np.ones_like(c)]).astype(np.float64))
            ref = 0.7 * src[0] - 0.3 * src[1] + 50.0  # bilinear sampling and a symmetric blur keep a ramp
            np.testing.assert_allclose(out, ref, atol=2e-3)

    def test_downscaling_does_not_alias(self):
        img = np.zeros((200, 200), np.float32)
        img[:, ::2] = 1.0  # a 2-pixel-period grating, shrunk 4x: should average to 0.5
        out = crop_roi(img, [20, 20, 180, 180], 40)
        assert abs(out.mean() - 0.5) < 0.02 and out.std() < 0.05

    def test_outside_is_zero_and_channels_kept(self):
        img = np.full((50, 60, 3), 200, np.uint8)
        out = crop_roi(img, [-100.0, -100.0, -60.0, -60.0], 16)
        assert out.shape == (16, 16, 3) and out.dtype == np.uint8 and not out.any()
        half = crop_roi(img, [-29.5, 0.0, 30.5, 60.0], 60)
        assert not half[:, :28].any() and (half[:48, 32:] == 200).all()  # the image has 50 rows

    def test_jitter(self):
        roi = np.array([10.0, 20.0, 110.0, 120.0])
        rng = np.random.default_rng(0)
        out = np.array([jitter_roi(roi, rng, shift=0.1, scale=0.25) for _ in range(500)])
        side = out[:, 2] - out[:, 0]
        np.testing.assert_allclose(side, out[:, 3] - out[:, 1])
        assert side.min() >= 100 * 2**-0.25 - 1e-9 and side.max() <= 100 * 2**0.25 + 1e-9
        cu = 0.5 * (out[:, 0] + out[:, 2])
        assert np.abs(cu - 60.0).max() <= 10.0 + 1e-9 and np.abs(cu - 60.0).max() > 8.0
        np.testing.assert_array_equal(
            jitter_roi(roi, np.random.default_rng(3)), jitter_roi(roi, np.random.default_rng(3))
        )
        np.testing.assert_array_equal(jitter_roi(roi, rng, 0.0, 0.0), roi)

    @pytest.mark.parametrize(
        "call, exc, match",
        [
            (lambda: square_roi([0, 0, -2, 3]), ValueError, "bbox: expected w, h >= 0"),
            (lambda: square_roi([0, 0, 2, 3], pad=0), ValueError, "pad"),
            (lambda: roi_matrix([5, 5, 5, 9], 10), ValueError, "roi: expected x1 > x0"),
            (lambda: roi_matrix([0, 0, 5, 5], 0), ValueError, "size: expected an integer >= 1"),
            (lambda: crop_roi(np.zeros((4, 4), np.int32), [0, 0, 2, 2], 4), TypeError, "image: expected dtype"),
            (lambda: crop_roi(np.zeros(4, np.uint8), [0, 0, 2, 2], 4), ValueError, "image: expected a"),
            (lambda: jitter_roi([0, 0, 1, 1], np.random.default_rng(0), -1.0), ValueError, "shift, scale"),
        ],
    )
    def test_bad_input(self, call, exc, match):
        with pytest.raises(exc, match=match):
            call()


@pytest.fixture(scope="module")
def synth_lmo(shared_data, tmp_path_factory):
    """3 synthetic LM-O images of object 1 (no occluding objects), its model and hierarchy (cached in tmp)."""
    out = tmp_path_factory.mktemp("crops")
    synthesize(
        shared_data,
        "lmo",
        [1],
        out,
        3,
        occlusion=Occlusion(objects=(0, 0), shapes=(0, 1)),
        image_ext=".png",
        workers=1,
        progress=False,
    )
    model = ObjectModel.from_bop(shared_data / "lmo" / "models", 1)
    hierarchy = model.mesh_hierarchy(cache_dir=out / "cache")
    return out, {"model": model, "hierarchy": hierarchy}


class TestRoiDataset:
    def test_targets_are_consistent(self, synth_lmo):
        root, objs = synth_lmo
        hierarchy = objs["hierarchy"]
        ds = RoiDataset(root, "lmo", "train_synth", 1, size=64, train=False, mask="full", **objs)
        assert len(ds) == 3
        V0 = hierarchy.vertices[0].double()
        for i in range(len(ds)):
            it = ds[i]
            assert it["image"].shape == (3, 64, 64) and it["image"].dtype == torch.float32
            assert 0.0 <= it["image"].min() and it["image"].max() <= 1.0
            assert [m.shape[-1] for m in it["masks"]] == [64, 32, 16]
            K, R, t, R_allo = (it[k].double() for k in ("K", "R", "t", "R_allo"))
            A = torch.from_numpy(roi_matrix(it["roi"].double().numpy(), 64))
            # the centroid is the projection of the model origin, in ROI pixels
            uv_img = project(torch.zeros(1, 3, dtype=torch.float64), K, R, t)[0]
            np.testing.assert_allclose(
                (A @ torch.cat([uv_img, torch.ones(1, dtype=torch.float64)]))[:2], it["uv"], atol=1e-3
            )
            # lifting the GT back: R = R_c(centroid) R_allo, R_c from the centroid's ray in the image
            np.testing.assert_allclose(ray_rotation(uv_img, K) @ R_allo, R, atol=1e-5)
            np.testing.assert_allclose(it["K_roi"].double(), A @ K, rtol=1e-6, atol=1e-4)
            # the allocentric mesh is the hierarchy's level 0 rotated by R_allo
            np.testing.assert_allclose(it["mesh"].double(), V0 @ R_allo.T, atol=1e-3)
            # the mesh in the GT pose projects onto the ROI mask
            uv = project(V0, it["K_roi"].double(), R, t).numpy()
            mask = F.max_pool2d(it["masks"][0][None], 3, 1, 1)[0, 0].numpy() > 0.5
            cols, rows = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
            inside = (cols >= 0) & (cols < 64) & (rows >= 0) & (rows < 64)
            assert inside.all()
            assert mask[rows, cols].mean() > 0.97
            # the heatmap peaks at the centroid; coarser scales are 2x2 averages
            peak = np.unravel_index(int(it["heatmaps"][0].argmax()), (64, 64))
            assert abs(peak[1] - float(it["uv"][0])) <= 0.5 and abs(peak[0] - float(it["uv"][1])) <= 0.5
            np.testing.assert_allclose(it["masks"][1], F.avg_pool2d(it["masks"][0], 2), atol=1e-6)
            assert set(np.unique(it["masks"][0].numpy())) <= {0.0, 1.0}
            np.testing.assert_allclose(it["symmetries"][0], np.eye(3))
            assert float(it["diameter"]) == pytest.approx(102.099, abs=1e-3)
            assert int(it["obj_id"]) == 1

    def test_train_randomness_is_seeded_per_item_and_epoch(self, synth_lmo):
        root, objs = synth_lmo
        ds = RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs, seed=3)
        a, b = ds[1], ds[1]
        for k in ("image", "roi", "uv"):
            torch.testing.assert_close(a[k], b[k])
        ds.set_epoch(1)
        assert not torch.equal(ds[1]["roi"], a["roi"])
        plain = RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs, train=False)
        jittered = RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs, augment=None, shift=0.0, scale=0.0)
        torch.testing.assert_close(plain[0]["image"], jittered[0]["image"])  # no augmentation, no jitter
        torch.testing.assert_close(
            RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs, augment=Augment(), shift=0.0, scale=0.0)[0][
                "roi"
            ],
            plain[0]["roi"],
        )

    def test_batches(self, synth_lmo):
        root, objs = synth_lmo
        hierarchy = objs["hierarchy"]
        ds = RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs)
        batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
        assert batch["image"].shape == (3, 3, 32, 32)
        assert [m.shape for m in batch["heatmaps"]] == [(3, 1, 32, 32), (3, 1, 16, 16), (3, 1, 8, 8)]
        assert batch["mesh"].shape == (3, hierarchy.num_vertices[0], 3) and batch["symmetries"].shape == (
            3,
            1,
            3,
            3,
        )

    def test_boxes_and_image_filter(self, synth_lmo):
        root, objs = synth_lmo
        boxes = {(0, 1, 0): [100, 100, 40, 40]}
        ds = RoiDataset(root, "lmo", "train_synth", 1, size=32, **objs, images=[(0, 1)], boxes=boxes)
        assert len(ds) == 1
        np.testing.assert_allclose(ds[0]["roi"], square_roi([100, 100, 40, 40], 1.5))

    def test_bad_arguments(self, synth_lmo, shared_data):
        root, objs = synth_lmo
        for kwargs, match in (
            ({"box": "full"}, "box"),
            ({"mask": "all"}, "mask"),
            ({"size": 30}, "size"),
            ({"mask_source": "disk"}, "mask_source"),
        ):
            with pytest.raises(ValueError, match=match):
                RoiDataset(root, "lmo", "train_synth", 1, **objs, **kwargs)
        with pytest.raises(FileNotFoundError, match="no mask_visib file; use mask_source='render'"):
            RoiDataset(shared_data, "lmo", "test", 1, **objs)
        with pytest.raises(IndexError, match="index"):
            RoiDataset(root, "lmo", "train_synth", 1, **objs)[3]


@pytest.mark.slow
def test_real_lmo_with_rendered_masks(shared_data, synth_lmo):
    _, objs = synth_lmo
    hierarchy = objs["hierarchy"]
    ds = RoiDataset(
        shared_data,
        "lmo",
        "test",
        1,
        size=64,
        train=False,
        mask="full",
        mask_source="render",
        images=[(2, 79), (2, 102)],
        **objs,
    )
    assert len(ds) == 2
    for it in (ds[0], ds[1]):
        uv = project(hierarchy.vertices[0].double(), it["K_roi"].double(), it["R"].double(), it["t"].double()).numpy()
        cols, rows = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        mask = F.max_pool2d(it["masks"][0][None], 3, 1, 1)[0, 0].numpy() > 0.5  # decimated vertices: 1 px slack
        assert mask[rows.clip(0, 63), cols.clip(0, 63)].mean() > 0.97
