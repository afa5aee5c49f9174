import math

import numpy as np
import pytest
import torch
from torch import nn

from pymeshpose import PoseEstimator
from pymeshpose.data.crops import crop_roi, roi_matrix
from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object
from pymeshpose.geometry import ego_to_allo
from pymeshpose.inference import SCORE_ALPHA, parse_detections, roi_from_box
from pymeshpose.models.localizer import gaussian_heatmap
from pymeshpose.render import RenderObject, render

K = DEMO_CAMERA["K"]
H, W = DEMO_CAMERA["height"], DEMO_CAMERA["width"]
S = 64


class OracleNet(nn.Module):
    """Stands in for MeshPoseNet with the outputs a perfect network would give for known ROIs.

    ``targets`` maps an ROI crop's bytes to (mask (S, S) bool, centroid (2,) ROI px, R_a, residual);
    the test computes them from the ground truth, so the estimator's bookkeeping (crops, batching,
    centroid decoding, lifting, scores) is checked against the truth, independently of training.
    """

    def __init__(self, canonical: torch.Tensor, targets: dict):
        super().__init__()
        self.register_buffer("canonical", canonical.float())
        self.targets = targets
        self.roi_size = S
        self.calls = 0

    def forward(self, x, gt_mask=None, gt_heatmap=None):
        self.calls += 1
        crops = (x.permute(0, 2, 3, 1) * 255).round().to(torch.uint8).numpy()
        masks, heats, Rs, res = [], [], [], []
        for c in crops:
            mask, uv, R_a, r = self.targets[c.tobytes()]
            masks.append(torch.from_numpy(np.where(mask, 20.0, -20.0)).float()[None])
            heats.append(gaussian_heatmap(torch.tensor(uv, dtype=torch.float32), S, 5.0))
            Rs.append(torch.from_numpy(R_a).float())
            res.append(r)
        R_a = torch.stack(Rs)
        mesh = self.canonical[None] @ R_a.mT
        return {
            "masks": [torch.stack(masks)],
            "heatmaps": [torch.stack(heats)],
            "mesh": mesh,
            "R_a": R_a,
            "residual": torch.tensor(res, dtype=torch.float32),
        }


@pytest.fixture(scope="module")
def obj():
    return make_demo_object(subdivisions=3)


def _scene(obj, poses):
    """Renders the object in each pose into one image; returns the image, GT masks and tight boxes."""
    objs = [RenderObject(obj.vertices, obj.faces, R, t, colors=obj.colors) for R, t in poses]
    out = render(objs, K, H, W, outputs=("rgb", "ids"), background=(30, 30, 30))
    masks, boxes = [], []
    for k in range(len(poses)):
        m = out.ids == k
        ys, xs = np.nonzero(m)
        masks.append(m)
        boxes.append(np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]))
    return out.rgb, np.stack(masks), np.stack(boxes)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


POSES = [
    (_rotation([1, 2, 0.5], 0.7), np.array([-60.0, -20.0, 520.0])),
    (_rotation([0.2, -1, 0.3], 2.1), np.array([70.0, 30.0, 610.0])),
]


def _oracle(obj, image, masks, boxes, residuals=(1.0, 5.0), pad=1.5, poses=POSES):
    """An OracleNet knowing the true outputs for the ROIs the estimator will crop from ``boxes``
    (box k shows ``poses[k]``, whose mask is ``masks[k]``)."""
    targets = {}
    if len(residuals) != len(boxes):
        residuals = [residuals[k % len(residuals)] for k in range(len(boxes))]
    for (R, t), m, box, r in zip(poses, masks, boxes, residuals):
        roi = roi_from_box(box, pad)
        A = roi_matrix(roi, S)
        crop = crop_roi(image, roi, S)
        p = A @ (K @ t)
        mask = crop_roi(m.astype(np.float32), roi, S) >= 0.5
        R_a = ego_to_allo(torch.from_numpy(R), torch.from_numpy(t)).numpy()
        targets[crop.tobytes()] = (mask, p[:2] / p[2], R_a, r)
    canonical = torch.tensor(np.asarray(obj.vertices, np.float64))
    return OracleNet(canonical, targets)


def test_perfect_network_outputs_give_the_true_poses(obj):
    image, masks, boxes = _scene(obj, POSES)
    net = _oracle(obj, image, masks, boxes)
    est = PoseEstimator({1: net}, {1: obj})
    dets = [{"obj_id": 1, "box": boxes[0], "score": 0.9}, {"obj_id": 1, "box": boxes[1]}]
    poses = est.predict(image, K, dets)
    assert net.calls == 1, "all ROIs of one object run as one batch"
    assert len(poses) == 2
    for pose, (R, t), box in zip(poses, POSES, boxes):
        assert pose.obj_id == 1
        np.testing.assert_allclose(pose.R, R, atol=2e-3)
        # the distance comes from the mask's box (whole pixels): within ~1.5% here
        assert np.linalg.norm(pose.t - t) < 0.015 * np.linalg.norm(t)
        np.testing.assert_allclose(pose.t / np.linalg.norm(pose.t), t / np.linalg.norm(t), atol=1e-3)
        proj = K @ t
        np.testing.assert_allclose(pose.centroid, proj[:2] / proj[2], atol=0.05)
        np.testing.assert_allclose(pose.box, box)
        assert abs(np.linalg.det(pose.R) - 1) < 1e-9
        assert pose.mesh.shape == (obj.num_vertices, 3) and pose.mask.shape == (S, S)
        np.testing.assert_allclose(pose.mesh_camera(), obj.vertices @ R.T + t, atol=0.02 * np.linalg.norm(t))
    # reconstruction score = exp(-residual / (alpha * diameter)); the default score is the silhouette
    # IoU, near 1 for the true masks (the rendered model against its own mask, cropped to the ROI)
    d = obj.diameter
    assert poses[0].reconstruction_score == pytest.approx(math.exp(-1.0 / (SCORE_ALPHA * d)), rel=1e-6)
    assert poses[1].reconstruction_score == pytest.approx(math.exp(-5.0 / (SCORE_ALPHA * d)), rel=1e-6)
    for pose in poses:
        assert pose.score == pose.silhouette_iou and pose.silhouette_iou > 0.95
    # the paper's: the reconstruction score times the detection score
    paper = PoseEstimator({1: net}, {1: obj}, score="reconstruction").predict(image, K, dets)
    assert paper[0].score == pytest.approx(math.exp(-1.0 / (SCORE_ALPHA * d)) * 0.9, rel=1e-6)
    assert paper[1].score == pytest.approx(math.exp(-5.0 / (SCORE_ALPHA * d)), rel=1e-6)
    assert paper[0].silhouette_iou == poses[0].silhouette_iou
    assert set(est.last_timings) >= {"crop", "network", "lift", "total"}
    m = poses[0].image_mask(H, W)
    inter, union = (m & masks[0]).sum(), (m | masks[0]).sum()
    assert inter / union > 0.85


def _framed(box, scales, shift):
    """The framings PoseEstimator(roi_scales=scales, roi_shift=shift) tries of one box (its docstring)."""
    c, half = 0.5 * (box[:2] + box[2:]), 0.5 * (box[2:] - box[:2])
    side = 2 * half.max()
    moves = [(0.0, 0.0)] + [(dx, dy) for dx in (-shift, shift) for dy in (-shift, shift)]
    return [np.r_[c + np.array(m) * side - f * half, c + np.array(m) * side + f * half] for f in scales for m in moves]


def test_each_detection_keeps_its_best_framing(obj):
    image, masks, boxes = _scene(obj, POSES)
    scales, shift = (0.9, 1.0, 1.2), 0.1
    framed = [_framed(b, scales, shift) for b in boxes]
    # a network right for every framing but one of each box's: its rotation there is off by 60 degrees,
    # so its rendered silhouette leaves the predicted mask
    net = _oracle(
        obj, image, np.repeat(masks, 15, 0), np.concatenate(framed), poses=[p for p in POSES for _ in range(15)]
    )
    wrong = _rotation([0, 0, 1], math.pi / 3)
    for box in boxes:
        crop = crop_roi(image, roi_from_box(box, 1.5), S).tobytes()
        mask, uv, R_a, r = net.targets[crop]
        net.targets[crop] = (mask, uv, wrong @ R_a, r)
    est = PoseEstimator({1: net}, {1: obj}, roi_scales=scales, roi_shift=shift)
    dets = [{"obj_id": 1, "box": boxes[0], "score": 0.9}, {"obj_id": 1, "box": boxes[1]}]
    poses = est.predict(image, K, dets)
    assert net.calls == 1, "all framings of all boxes run as one batch"
    assert len(poses) == 2
    for pose, (R, t), box, rois in zip(poses, POSES, boxes, framed):
        np.testing.assert_allclose(pose.R, R, atol=2e-3)
        assert np.linalg.norm(pose.t - t) < 0.03 * np.linalg.norm(t)
        np.testing.assert_allclose(pose.box, box)  # the detection's box, whichever framing won
        assert not np.allclose(pose.roi, roi_from_box(box, 1.5))
        assert any(np.allclose(pose.roi, roi_from_box(f, 1.5)) for f in rois)
        assert pose.score == pose.silhouette_iou > 0.9
    # one framing, the default: the wrong rotations are what comes out, with a low silhouette IoU
    plain = PoseEstimator({1: net}, {1: obj}).predict(image, K, dets)
    for pose, (R, _) in zip(plain, POSES):
        assert np.degrees(np.arccos(np.clip((np.trace(pose.R.T @ R) - 1) / 2, -1, 1))) > 50
        assert pose.silhouette_iou < poses[0].silhouette_iou - 0.1
    # estimate() takes its boxes as they are
    assert len(est.estimate(image, K, 1, boxes)) == 2 and net.calls == 3


@pytest.mark.parametrize(
    "options, match",
    [
        ({"roi_scales": ()}, "roi_scales: expected a non-empty sequence of finite factors > 0"),
        ({"roi_scales": (1.0, -1.0)}, "roi_scales: expected a non-empty sequence"),
        ({"roi_scales": 1.0}, "roi_scales: expected a sequence of factors > 0, got 1.0"),
        ({"roi_shift": 1.5}, r"roi_shift: expected a fraction of the box side in \[0, 1\), got 1.5"),
        ({"score": "iou"}, "score: expected one of silhouette, reconstruction, got 'iou'"),
        ({"max_per_object": 0}, "max_per_object: expected None or an integer >= 1, got 0"),
    ],
)
def test_bad_search_options_are_refused(obj, options, match):
    with pytest.raises(ValueError, match=match):
        PoseEstimator({1: OracleNet(torch.zeros(4, 3), {})}, {1: obj}, **options)


def test_batched_equals_one_by_one(obj):
    image, masks, boxes = _scene(obj, POSES)
    est = PoseEstimator({1: _oracle(obj, image, masks, boxes)}, {1: obj})
    both = est.estimate(image, K, 1, boxes)
    for k in range(2):
        one = est.estimate(image, K, 1, boxes[k : k + 1])[0]
        np.testing.assert_allclose(one.R, both[k].R, atol=1e-9)
        np.testing.assert_allclose(one.t, both[k].t, atol=1e-6)


def test_ground_truth_priors_replace_the_network_outputs(obj):
    image, masks, boxes = _scene(obj, POSES)
    net = _oracle(obj, image, masks, boxes)
    for key, (mask, _, R_a, r) in list(net.targets.items()):
        net.targets[key] = (np.zeros_like(mask), np.array([3.0, 3.0]), R_a, r)  # a useless mask and centroid
    est = PoseEstimator({1: net}, {1: obj})
    centroids = np.stack([(K @ t)[:2] / (K @ t)[2] for _, t in POSES])
    poses = est.estimate(image, K, 1, boxes, gt_masks=masks, gt_centroids=centroids)
    for pose, (R, t) in zip(poses, POSES):
        np.testing.assert_allclose(pose.R, R, atol=2e-3)
        assert np.linalg.norm(pose.t - t) < 0.015 * np.linalg.norm(t)
    bad = est.estimate(image, K, 1, boxes)
    assert np.linalg.norm(bad[0].t - POSES[0][1]) > 100  # without the priors the useless outputs show


def test_empty_and_unknown_detections(obj):
    image, masks, boxes = _scene(obj, POSES)
    est = PoseEstimator({1: _oracle(obj, image, masks, boxes)}, {1: obj})
    assert est.predict(image, K, []) == []
    assert est.predict(image, K, np.zeros((0, 5))) == []
    assert est.predict(image, K, [{"obj_id": 7, "box": boxes[0]}]) == []
    with pytest.raises(ValueError, match="no detector"):
        est.predict(image, K)


def test_bad_images_and_intrinsics(obj):
    image, masks, boxes = _scene(obj, POSES)
    est = PoseEstimator({1: _oracle(obj, image, masks, boxes)}, {1: obj})
    det = [{"obj_id": 1, "box": boxes[0]}]
    with pytest.raises(TypeError, match="dtype uint8"):
        est.predict(image.astype(np.float32), K, det)
    with pytest.raises(ValueError, match=r"image: expected shape \(H, W, 3\)"):
        est.predict(image[..., :2], K, det)
    with pytest.raises(ValueError, match=r"image: expected shape \(H, W, 3\)"):
        est.predict(image[..., 0], K, det)
    with pytest.raises(TypeError, match="numpy array"):
        est.predict(torch.from_numpy(image), K, det)
    singular = K.copy()
    singular[0, 0] = 0
    with pytest.raises(ValueError, match="K: expected an invertible"):
        est.predict(image, singular, det)
    not_pinhole = K.copy()
    not_pinhole[2, 2] = 2
    with pytest.raises(ValueError, match="last row"):
        est.predict(image, not_pinhole, det)
    with pytest.raises(ValueError, match="finite"):
        est.predict(image, K * np.nan, det)
    with pytest.raises(ValueError, match=r"K: expected a \(3, 3\)"):
        est.predict(image, K[:2], det)
    with pytest.raises(ValueError, match="obj_id: expected one of"):
        est.estimate(image, K, 5, boxes)


def test_parse_detections_formats():
    from pymeshpose.models.detector import Detections

    box = [10.0, 20.0, 50.0, 80.0]
    a = parse_detections([{"obj_id": 3, "box": box, "score": 0.5}])
    assert a[0][0] == 3 and a[0][2] == 0.5
    np.testing.assert_allclose(a[0][1], box)
    # BOP default detections: category_id and a COCO [x, y, w, h] box with corners on pixel edges
    b = parse_detections([{"category_id": 3, "bbox": [10.5, 20.5, 40, 60]}])
    np.testing.assert_allclose(b[0][1], box)
    assert b[0][2] is None
    c = parse_detections(np.array([[3, *box], [4, *box]]))
    assert [x[0] for x in c] == [3, 4] and c[0][2] is None
    d = parse_detections(np.array([[3, *box, 0.25]]))
    assert d[0][2] == 0.25
    e = parse_detections(Detections(torch.tensor([box]), torch.tensor([0.75]), torch.tensor([2])))
    assert e[0][0] == 2 and e[0][2] == pytest.approx(0.75)
    assert parse_detections([]) == [] and parse_detections(np.zeros((0, 6))) == []


@pytest.mark.parametrize(
    "bad, error, match",
    [
        ([{"box": [0, 0, 1, 1]}], ValueError, "obj_id"),
        ([{"obj_id": 1}], ValueError, "'box'"),
        ([{"obj_id": 1, "box": [5, 5, 1, 9]}], ValueError, "x1 > x0"),
        ([{"obj_id": 1, "box": [0, 0, 1]}], ValueError, "4 finite"),
        ([{"obj_id": 1, "bbox": [0, 0, 0, 3]}], ValueError, "w, h > 0"),
        ([{"obj_id": 1, "box": [0, 0, np.nan, 1]}], ValueError, "4 finite"),
        (np.zeros((2, 4)), ValueError, r"\(N, 5\)"),
        (np.array([[1.5, 0, 0, 1, 1]]), ValueError, "integer obj_id"),
        ("boxes", TypeError, "list of dicts"),
        ([(1, 0, 0, 1, 1)], TypeError, "expected a dict"),
    ],
)
def test_parse_detections_errors(bad, error, match):
    with pytest.raises(error, match=match):
        parse_detections(bad)


def test_roi_from_box():
    roi = roi_from_box([10, 20, 50, 40], pad=1.5)
    np.testing.assert_allclose(roi, [0, 0, 60, 60])
    with pytest.raises(ValueError, match="x1 > x0"):
        roi_from_box([10, 20, 10, 40])
    with pytest.raises(ValueError, match="pad"):
        roi_from_box([0, 0, 1, 1], pad=0)


def test_real_lmo_images_end_to_end(shared_data, tmp_path, fresh_checkpoint):
    from pymeshpose.data.bop import BopDataset

    ckpts = [fresh_checkpoint(tmp_path / f"obj{o}.pt", shared_data, "lmo", o) for o in (1, 5)]
    est = PoseEstimator.load(ckpts)
    assert est.obj_ids == (1, 5) and est.detector is None
    ds = BopDataset(shared_data, "lmo", "test", obj_ids=[1, 5])
    for scene_id, im_id in ds.image_keys[:3]:
        img = ds.image(scene_id, im_id)
        dets = []
        for inst in img.instances:
            if inst.obj_id in (1, 5) and inst.bbox_visib[2] > 0:
                x, y, w, h = inst.bbox_visib
                dets.append({"obj_id": inst.obj_id, "bbox": [x, y, w + 1, h + 1], "score": 0.8})
        poses = est.predict(img.image, img.K, dets)
        assert len(poses) == len(dets) >= 1
        for pose, det in zip(poses, dets):
            assert pose.obj_id == det["obj_id"]
            assert pose.R.shape == (3, 3) and pose.t.shape == (3,) and pose.centroid.shape == (2,)
            assert np.isfinite(pose.R).all() and np.isfinite(pose.t).all() and np.isfinite(pose.mesh).all()
            assert abs(np.linalg.det(pose.R) - 1) < 1e-9
            np.testing.assert_allclose(pose.R @ pose.R.T, np.eye(3), atol=1e-9)
            assert 0 < pose.score <= 0.8 and pose.t[2] > 0
            assert pose.mesh.shape == (est.mesh_vertices(pose.obj_id).shape[0], 3)
            assert pose.mask.shape == pose.heatmap.shape == (32, 32)


def test_load_refuses_another_mesh(shared_data, tmp_path, fresh_checkpoint):
    from pymeshpose.data.objects import ObjectModel
    from pymeshpose.train import CheckpointError

    ckpt = fresh_checkpoint(tmp_path / "ape.pt", shared_data, "lmo", 1)
    cat = ObjectModel.from_bop(shared_data / "lmo" / "models", 6)
    with pytest.raises(CheckpointError, match="mesh hierarchy"):
        PoseEstimator.load(ckpt, objects={1: cat})
    with pytest.raises(FileNotFoundError, match="obj_000001.ply"):
        PoseEstimator.load(ckpt, models_dir=tmp_path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        PoseEstimator.load(tmp_path / "junk.pt")


def test_from_config_builds_the_training_architecture_with_fresh_weights(obj):
    from pymeshpose.geometry.hierarchy import build_mesh_hierarchy
    from pymeshpose.models.posenet import MeshPoseNet
    from pymeshpose.train import TrainConfig

    config = TrainConfig(roi_size=32, mesh_vertices=100, seed=3)
    rng_before = torch.get_rng_state()
    est = PoseEstimator.from_config(config, {2: obj}, fuse=False)
    assert torch.equal(torch.get_rng_state(), rng_before)
    assert est.obj_ids == (2,) and est.detector.object_ids.tolist() == [2]
    hierarchy = build_mesh_hierarchy(obj.vertices, obj.faces, 100, config.mesh_levels, config.mesh_factor)
    torch.manual_seed(3)
    expected = MeshPoseNet.from_hierarchy(hierarchy, obj.diameter, roi_size=32, rotation_head=True).state_dict()
    got = est._net(2).network.state_dict()
    assert got.keys() == expected.keys()
    assert all(torch.equal(got[k], expected[k]) for k in expected)
    np.testing.assert_array_equal(est.mesh_faces(2), np.asarray(hierarchy.faces[0]))
    image = np.full((H, W, 3), 90, np.uint8)
    poses = est.predict(image, K, [{"obj_id": 2, "box": (100, 80, 180, 150)}])
    assert len(poses) == 1 and poses[0].mask.shape == (32, 32) and np.isfinite(poses[0].t).all()
    fused = PoseEstimator.from_config(config, {2: obj}, detector=False)
    assert fused.detector is None
    np.testing.assert_allclose(
        fused.predict(image, K, [{"obj_id": 2, "box": (100, 80, 180, 150)}])[0].t, poses[0].t, rtol=1e-4
    )
    with pytest.raises(ValueError, match="objects"):
        PoseEstimator.from_config(config, {})


def test_objects_run_by_parallel_workers_give_the_sequential_poses(obj):
    from pymeshpose.train import TrainConfig

    config = TrainConfig(roi_size=32, mesh_vertices=100, seed=3)
    objects = {1: obj, 2: obj, 3: obj}
    image, _, boxes = _scene(obj, POSES)
    dets = [
        {"obj_id": 3, "box": boxes[0]},
        {"obj_id": 1, "box": boxes[1]},
        {"obj_id": 2, "box": boxes[0]},
        {"obj_id": 1, "box": boxes[0]},
        {"obj_id": 9, "box": boxes[1]},
    ]
    threads = torch.get_num_threads()
    seq = PoseEstimator.from_config(config, objects, detector=False, object_workers=1).predict(image, K, dets)
    estimator = PoseEstimator.from_config(config, objects, detector=False, object_workers=3)
    par = estimator.predict(image, K, dets)
    assert torch.get_num_threads() == threads, "the caller's thread count is left as it was"
    assert [p.obj_id for p in par] == [p.obj_id for p in seq] == [3, 1, 2, 1]
    for p, q in zip(par, seq):
        np.testing.assert_array_equal(p.box, q.box)
        np.testing.assert_allclose(p.mesh, q.mesh, rtol=1e-4, atol=1e-3)  # float rounding of other thread counts
        np.testing.assert_allclose(p.R, q.R, atol=1e-4)
        np.testing.assert_allclose(p.t, q.t, rtol=1e-3)
    assert estimator.last_timings["total"] > 0 and set(estimator.last_timings) >= {"detect", "network", "lift"}
    again = estimator.predict(image, K, dets)  # a given setting always gives the same poses
    for p, q in zip(again, par):
        np.testing.assert_array_equal(p.R, q.R)
        np.testing.assert_array_equal(p.mesh, q.mesh)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="object_workers: expected None or an integer >= 1"):
            PoseEstimator.from_config(config, {1: obj}, detector=False, object_workers=bad)


def test_clean_masks_drops_speckle_and_keeps_split_objects():
    from pymeshpose.inference import clean_masks

    m = np.zeros((2, 32, 32), np.float32)
    m[0, 8:20, 8:20] = 0.9  # the object
    m[0, 0, 31] = 0.7  # speckle, far away
    m[0, 30:32, 0:2] = 0.6
    m[1, 4:14, 4:14] = 0.8  # an object cut in two by an occluder
    m[1, 16:24, 4:14] = 0.8
    out = clean_masks(m, 0.5)
    assert out[0, 0, 31] == 0 and not out[0, 30:, :2].any()
    np.testing.assert_array_equal(out[0, 8:20, 8:20], m[0, 8:20, 8:20])
    np.testing.assert_array_equal(out[1], m[1])
    assert m[0, 0, 31] == 0.7, "the input is not modified"
    np.testing.assert_array_equal(clean_masks(np.zeros((1, 4, 4))), np.zeros((1, 4, 4)))


def test_the_roi_pad_comes_from_each_checkpoint(small_demo, fresh_checkpoint, tmp_path):
    """The pad a network was trained with is recorded in its config and used by inference; a
    config from before it was recorded means the pad of that time, ROI_PAD."""
    from pymeshpose.geometry.boxes import ROI_PAD

    dataset_dir, cam = small_demo(tmp_path / "data", 160, 120)
    wide = fresh_checkpoint(tmp_path / "wide.pt", tmp_path / "data", dataset_dir.name, 1, roi_pad=2.0)
    est = PoseEstimator.load(wide)
    assert est.roi_pad(1) == 2.0
    Kc = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]])
    image = np.zeros((120, 160, 3), np.uint8)
    box = (60.0, 40.0, 80.0, 60.0)
    (pose,) = est.predict(image, Kc, [{"obj_id": 1, "box": box}])
    np.testing.assert_allclose(pose.roi, roi_from_box(box, 2.0))
    # an explicit pad overrides the checkpoint's
    assert PoseEstimator.load(wide, pad=1.5).roi_pad(1) == 1.5
    # a checkpoint whose config has no roi_pad (written before it was recorded)
    state = torch.load(wide, weights_only=True)
    del state["config"]["roi_pad"]
    old = tmp_path / "old.pt"
    torch.save(state, old)
    assert PoseEstimator.load(old).roi_pad(1) == ROI_PAD
    with pytest.raises(ValueError, match="pad: expected a finite factor > 0 for object 1"):
        PoseEstimator.load(wide, pad=float("nan"))


def test_import_pymeshpose_is_light(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys, pymeshpose; heavy = sorted(m for m in sys.modules if m in ('cv2', 'trimesh') or "
        "m.startswith(('pymeshpose.inference', 'pymeshpose.data', 'pymeshpose.models', 'pymeshpose.render'))); "
        "print(heavy); pymeshpose.PoseEstimator; pymeshpose.ops.cheb_conv; print('pymeshpose.inference' in sys.modules)"
    )
    # from outside the source tree, whose pymeshpose/ (no built core) would shadow the installed package
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert run.stdout.split("\n")[:2] == ["[]", "True"]
