"""Boxes: the BOP and COCO conventions, and one instance's box through data, training and inference."""

import numpy as np
import pytest

from pymeshpose.geometry.boxes import (
    ROI_PAD,
    bop_to_corners,
    coco_to_corners,
    corners_to_bop,
    corners_to_coco,
    mask_to_bop,
    square_roi,
)


def test_bop_box_covers_w_plus_one_pixels():
    mask = np.zeros((20, 30), bool)
    mask[4:9, 10:17] = True  # rows 4..8, columns 10..16
    bop = mask_to_bop(mask)
    assert bop.tolist() == [10, 4, 6, 4] and bop.dtype == np.int64  # the toolkit's calc_2d_bbox
    corners = bop_to_corners(bop)
    # the pixel edges of the mask: columns 10..16 span [9.5, 16.5]
    assert corners.tolist() == [9.5, 3.5, 16.5, 8.5]
    assert corners[2] - corners[0] == 7 == mask.any(axis=0).sum()
    assert corners_to_bop(corners).tolist() == bop.tolist()
    assert mask_to_bop(mask, offset=(-3, 5)).tolist() == [7, 9, 6, 4]
    assert mask_to_bop(np.zeros((4, 4), bool)).tolist() == [-1, -1, -1, -1]


def test_one_pixel_box():
    mask = np.zeros((5, 5), bool)
    mask[2, 3] = True
    assert mask_to_bop(mask).tolist() == [3, 2, 0, 0]
    assert bop_to_corners([3, 2, 0, 0]).tolist() == [2.5, 1.5, 3.5, 2.5]


def test_coco_box_has_extent_w():
    assert coco_to_corners([10, 20, 5, 4]).tolist() == [9.5, 19.5, 14.5, 23.5]
    assert corners_to_coco([9.5, 19.5, 14.5, 23.5]).tolist() == [10, 20, 5, 4]
    # the same pixels in both conventions: BOP's w is COCO's w - 1
    np.testing.assert_array_equal(bop_to_corners([10, 20, 4, 3]), coco_to_corners([10, 20, 5, 4]))


def test_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(50):
        bop = np.concatenate([rng.integers(-5, 600, 2), rng.integers(0, 200, 2)])
        assert corners_to_bop(bop_to_corners(bop)).tolist() == bop.tolist()
        coco = np.concatenate([rng.uniform(-5, 600, 2), rng.uniform(0.1, 200, 2)])
        np.testing.assert_allclose(corners_to_coco(coco_to_corners(coco)), coco, rtol=0, atol=1e-9)


def test_corners_to_bop_takes_the_pixels_whose_centres_are_inside():
    assert corners_to_bop([0.2, 0.2, 2.9, 1.1]).tolist() == [1, 1, 1, 0]
    assert corners_to_bop([0.0, 0.0, 2.0, 2.0]).tolist() == [0, 0, 2, 2]  # centres on edges count
    assert corners_to_bop([0.1, 0.1, 0.9, 0.9]).tolist() == [-1, -1, -1, -1]  # no centre inside


def test_square_roi():
    assert square_roi([0, 0, 10, 20]).tolist() == [-10.0, -5.0, 20.0, 25.0]
    assert square_roi([0, 0, 10, 20], pad=1.0).tolist() == [-5.0, 0.0, 15.0, 20.0]
    assert ROI_PAD == 1.5


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: bop_to_corners([0, 0, -2, 3]), "bbox: expected w, h >= 0"),
        (lambda: bop_to_corners([0, 0, 2]), r"bbox: expected 4 numbers"),
        (lambda: bop_to_corners([0, 0, float("nan"), 3]), "bbox: expected finite"),
        (lambda: coco_to_corners([0, 0, 0, 3]), "bbox: expected a COCO box with w, h > 0"),
        (lambda: corners_to_coco([0, 0, 0, 3]), "box: expected finite"),
        (lambda: corners_to_bop([5, 0, 1, 3]), "x1 > x0"),
        (lambda: square_roi([0, 0, 1, 1], pad=0.0), "pad"),
        (lambda: square_roi([0, 0, 1, 1], pad=float("inf")), "pad"),
        (lambda: square_roi("abcd"), "box: expected 4 numbers"),
        (lambda: mask_to_bop(np.zeros(4, bool)), "mask: expected an"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


@pytest.fixture(scope="module")
def one_image_split(tmp_path_factory, small_demo):
    """A BOP root with the demo object and a 2-image synthetic split (instances with scene_gt_info)."""
    from pymeshpose.data.synth import Occlusion, PoseRanges, synthesize

    root = tmp_path_factory.mktemp("boxes")
    small_demo(root, 160, 120)
    synthesize(
        root,
        "demo",
        [1],
        root,
        2,
        split="train_synth",
        workers=1,
        progress=False,
        poses=PoseRanges(distance=(450.0, 600.0), inside=1.0),
        occlusion=Occlusion(objects=(0, 0), shapes=(0, 0)),
    )
    return root


def test_one_instance_gives_the_same_box_in_data_training_and_inference(one_image_split):
    """The detector's target, the training crop's ROI and inference's ROI of that target agree."""
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.data.crops import RoiDataset
    from pymeshpose.data.crops import square_roi as crop_square_roi
    from pymeshpose.inference import roi_from_box
    from pymeshpose.train.detector import DetectionImages

    bop = BopDataset(one_image_split, "demo", "train_synth")
    inst = bop[0]
    mask = inst.mask_visib
    # data: the BOP box written by the synthesiser is the mask's
    assert inst.bbox_visib.tolist() == mask_to_bop(mask).tolist()
    edges = bop_to_corners(inst.bbox_visib)
    cols, rows = np.flatnonzero(mask.any(axis=0)), np.flatnonzero(mask.any(axis=1))
    assert edges.tolist() == [cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5]
    # training the detector: its target is that box, pixel edge for pixel edge
    det = DetectionImages(one_image_split, "demo", "train_synth", [1], (160, 120))
    boxes, ids = det.boxes(0)
    np.testing.assert_array_equal(boxes[0], edges)
    # training the pose network: the crop's ROI (no jitter) is the square about that box
    crops = RoiDataset(one_image_split, "demo", "train_synth", 1, size=64, train=False)
    roi = np.asarray(crops[0]["roi"], dtype=np.float64)
    np.testing.assert_allclose(roi, crop_square_roi(inst.bbox_visib), rtol=0, atol=1e-6)
    # inference: a detector that returns the target box gets the same ROI
    np.testing.assert_allclose(roi_from_box(boxes[0], ROI_PAD), roi, rtol=0, atol=1e-6)
