import math

import pytest
import torch

from pymeshpose.models.detector import (
    CenterNetDetector,
    Detections,
    decode_detections,
    detector_loss,
    detector_targets,
    focal_loss,
)

IDS = [1, 5, 8]


def _logit(p):
    p = p.clamp(1e-6, 1 - 1e-6)
    return torch.log(p / (1 - p))


def test_forward_shapes():
    det = CenterNetDetector(IDS, input_size=(64, 48))
    out = det(torch.rand(2, 3, 48, 64))
    assert out["heatmap"].shape == (2, 3, 6, 8)
    assert out["size"].shape == (2, 2, 6, 8) and out["offset"].shape == (2, 2, 6, 8)
    assert all(t.dtype == torch.float32 for t in out.values())
    assert det.feature_geometry((640, 480)) == ((6, 8), (80.0, 80.0))
    assert det.object_ids.tolist() == IDS and det.num_classes == 3


def test_targets_peaks_and_round_trip():
    boxes = torch.tensor([[100.0, 50.0, 220.0, 190.0], [400.3, 300.7, 470.1, 420.9], [10.0, 400.0, 90.0, 470.0]])
    obj = torch.tensor([5, 1, 5])
    (h, w), stride = (60, 80), (8.0, 8.0)
    t = detector_targets(boxes, obj, IDS, (h, w), stride)
    assert t["heatmap"].shape == (3, h, w) and t["mask"].sum() == 3
    assert t["heatmap"].max() == 1 and int((t["heatmap"] == 1).sum()) == 3
    centre = ((boxes[0, :2] + boxes[0, 2:]) / 2 + 0.5) / 8 - 0.5
    cell = torch.floor(centre + 0.5).long()
    assert t["heatmap"][1, cell[1], cell[0]] == 1  # obj 5 is channel 1
    assert t["heatmap"][2].max() == 0  # no obj 8
    # decode(encode(boxes)) returns the boxes (up to float rounding)
    dets = decode_detections(
        _logit(t["heatmap"])[None],
        t["size"][None],
        t["offset"][None],
        torch.tensor(IDS),
        stride,
        k=10,
        score_threshold=0.5,
    )
    assert isinstance(dets[0], Detections) and dets[0].boxes.shape == (3, 4)
    order = [int(torch.argmin((dets[0].boxes - b).abs().sum(1))) for b in boxes]
    torch.testing.assert_close(dets[0].boxes[order], boxes, atol=1e-3, rtol=0)
    assert dets[0].obj_ids[order].tolist() == obj.tolist()


def test_round_trip_anisotropic_stride():
    # 640x480 image, 256x192 input: 32x24 cells of 20 x 20 px; and a non-square stride
    boxes = torch.tensor([[123.4, 56.7, 201.2, 143.9]])
    for stride, size in (((20.0, 20.0), (24, 32)), ((16.0, 24.0), (20, 40))):
        t = detector_targets(boxes, torch.tensor([8]), IDS, size, stride)
        d = decode_detections(
            _logit(t["heatmap"])[None],
            t["size"][None],
            t["offset"][None],
            torch.tensor(IDS),
            stride,
            image_size=(640, 480),
        )[0]
        assert d.obj_ids.tolist() == [8]
        torch.testing.assert_close(d.boxes, boxes, atol=1e-3, rtol=0)


def test_targets_skip_centres_outside_and_validate():
    t = detector_targets(torch.tensor([[-50.0, -50.0, -10.0, -10.0]]), torch.tensor([1]), IDS, (6, 8), (8.0, 8.0))
    assert t["mask"].sum() == 0 and t["heatmap"].sum() == 0
    empty = detector_targets(torch.zeros(0, 4), torch.zeros(0, dtype=torch.int64), IDS, (6, 8), (8.0, 8.0))
    assert empty["heatmap"].shape == (3, 6, 8) and empty["heatmap"].sum() == 0
    with pytest.raises(ValueError, match=r"obj_ids: expected ids among \[1, 5, 8\], got \[3\]"):
        detector_targets(torch.tensor([[0.0, 0, 10, 10]]), torch.tensor([3]), IDS, (6, 8), (8.0, 8.0))
    with pytest.raises(ValueError, match="boxes: expected x1 > x0"):
        detector_targets(torch.tensor([[0.0, 0, 0, 10]]), torch.tensor([1]), IDS, (6, 8), (8.0, 8.0))
    with pytest.raises(ValueError, match=r"boxes: expected shape \(N, 4\)"):
        detector_targets(torch.zeros(2, 3), torch.tensor([1, 1]), IDS, (6, 8), (8.0, 8.0))


def test_constructor_validation():
    with pytest.raises(ValueError, match="object_ids: expected distinct ids"):
        CenterNetDetector([1, 1])
    with pytest.raises(ValueError, match="input_size: expected"):
        CenterNetDetector(IDS, input_size=(100, 60))


def test_decode_threshold_k_and_clip():
    heat = torch.full((1, 2, 4, 4), -10.0)
    heat[0, 0, 1, 1] = 3.0  # score 0.95
    heat[0, 1, 2, 3] = 0.0  # score 0.5
    heat[0, 1, 2, 2] = -0.5  # a neighbour of a higher peak: suppressed
    size = torch.full((1, 2, 4, 4), math.log(3.0))
    offset = torch.zeros(1, 2, 4, 4)
    ids = torch.tensor([4, 9])
    d = decode_detections(heat, size, offset, ids, (10.0, 10.0), k=5, score_threshold=0.3, image_size=(40, 40))[0]
    assert d.obj_ids.tolist() == [4, 9]
    assert d.scores[0] > d.scores[1]
    # cell (1, 1) of 10 px cells: centre 14.5, box 30 px wide
    torch.testing.assert_close(d.boxes[0], torch.tensor([-0.5, -0.5, 29.5, 29.5]))  # clipped at -0.5
    assert decode_detections(heat, size, offset, ids, (10.0, 10.0), k=1)[0].obj_ids.tolist() == [4]
    assert len(decode_detections(heat, size, offset, ids, (10.0, 10.0), score_threshold=0.99)[0].boxes) == 0
    with pytest.raises(ValueError, match="k: expected >= 1"):
        decode_detections(heat, size, offset, ids, (10.0, 10.0), k=0)


def test_decode_keeps_each_class_its_own_best_peaks():
    g = torch.Generator().manual_seed(3)
    heat = torch.full((2, 3, 9, 9), -10.0)
    # isolated peaks (every other cell, so none suppresses another): class 0 has 12 strong ones,
    # class 1 three weak ones, class 2 none above the threshold
    cells = [(r, c) for r in range(0, 9, 2) for c in range(0, 9, 2)]
    for b in range(2):
        for r, c in cells[:12]:
            heat[b, 0, r, c] = 2.0 + torch.rand(1, generator=g).item()
        for r, c in cells[12:15]:
            heat[b, 1, r, c] = -0.5 - torch.rand(1, generator=g).item()
    size, offset = torch.zeros(2, 2, 9, 9), torch.zeros(2, 2, 9, 9)
    ids = torch.tensor([1, 5, 6])
    every = decode_detections(heat, size, offset, ids, (8.0, 8.0), k=100, score_threshold=0.1)
    capped = decode_detections(heat, size, offset, ids, (8.0, 8.0), k=100, score_threshold=0.1, k_per_class=4)
    plain = decode_detections(heat, size, offset, ids, (8.0, 8.0), k=8, score_threshold=0.1)
    for e, c, p in zip(every, capped, plain):
        assert e.obj_ids.tolist().count(1) == 12 and e.obj_ids.tolist().count(5) == 3
        # the best 4 of class 1 and all 3 of class 5, in decreasing score, as a filter of the full list
        ranks = [e.obj_ids.tolist()[:k].count(i) for k, i in enumerate(e.obj_ids.tolist())]
        keep = [k for k, r in enumerate(ranks) if r < 4]
        assert c.obj_ids.tolist() == [e.obj_ids.tolist()[k] for k in keep]
        torch.testing.assert_close(c.scores, e.scores[keep])
        torch.testing.assert_close(c.boxes, e.boxes[keep])
        assert p.obj_ids.tolist() == [1] * 8  # without it the strong class takes every slot
    two = decode_detections(heat, size, offset, ids, (8.0, 8.0), k=2, score_threshold=0.1, k_per_class=4)
    assert [d.obj_ids.tolist() for d in two] == [[1, 1], [1, 1]]  # k still caps the total
    with pytest.raises(ValueError, match="k_per_class: expected None or >= 1, got 0"):
        decode_detections(heat, size, offset, ids, (8.0, 8.0), k_per_class=0)


def test_focal_loss_reference():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1, 2, 5, 5, generator=g, dtype=torch.float64)
    target = torch.rand(1, 2, 5, 5, generator=g, dtype=torch.float64) * 0.9
    target[0, 0, 2, 2] = 1
    target[0, 1, 0, 4] = 1
    total = 0.0
    for p, y in zip(torch.sigmoid(logits).flatten().tolist(), target.flatten().tolist()):
        total += (1 - p) ** 2 * math.log(p) if y == 1 else (1 - y) ** 4 * p**2 * math.log(1 - p)
    assert focal_loss(logits, target).item() == pytest.approx(-total / 2)
    # a prediction equal to the target scores better than a random one
    assert focal_loss(_logit(target), target) < focal_loss(logits, target)


def test_fused_batchnorm_matches():
    torch.manual_seed(0)
    det = CenterNetDetector(IDS, input_size=(64, 48))
    det.train()
    for _ in range(3):  # give the BNs non-trivial running statistics
        det(torch.rand(4, 3, 48, 64))
    det.eval()
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        ref = det(x)
        det.fuse_batchnorm()
        fused = det(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in det.modules())
    for k in ref:
        torch.testing.assert_close(fused[k], ref[k], atol=1e-4, rtol=1e-4)


def test_training_lowers_loss_and_reaches_every_parameter():
    torch.manual_seed(0)
    det = CenterNetDetector(IDS, input_size=(64, 64), widths=(8, 16, 16, 24, 32), head_channels=16)
    images = torch.rand(2, 3, 64, 64) * 0.2
    boxes = [torch.tensor([[8.0, 10.0, 30.0, 34.0]]), torch.tensor([[30.0, 28.0, 60.0, 56.0], [2.0, 2.0, 14.0, 16.0]])]
    obj = [torch.tensor([5]), torch.tensor([1, 8])]
    for b, bx in enumerate(boxes):  # bright boxes on a dark background
        for x0, y0, x1, y1 in bx.long().tolist():
            images[b, :, y0:y1, x0:x1] = 0.9
    size, stride = det.feature_geometry((64, 64))
    per = [detector_targets(bx, o, IDS, size, stride) for bx, o in zip(boxes, obj)]
    targets = {k: torch.stack([p[k] for p in per]) for k in per[0]}
    opt = torch.optim.Adam(det.parameters(), lr=3e-3)
    first = None
    for _ in range(40):
        loss = detector_loss(det(images), targets)
        if first is None:
            first = {k: v.item() for k, v in loss.items()}
            loss["loss"].backward()
            missing = [n for n, p in det.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
            assert not missing
        else:
            loss["loss"].backward()
        opt.step()
        opt.zero_grad()
    last = {k: v.item() for k, v in detector_loss(det(images), targets).items()}
    for k in first:
        assert last[k] < first[k], k
    det.eval()
    dets = det.detect(images, score_threshold=0.05)
    assert len(dets) == 2 and all(d.boxes.dtype == torch.float32 for d in dets)


def test_detect_restricted_to_some_objects():
    torch.manual_seed(0)
    det = CenterNetDetector(IDS, input_size=(64, 48)).eval()
    with torch.no_grad():
        det.heatmap.bias.copy_(torch.tensor([5.0, -20.0, 2.0]))  # object 1 everywhere, 8 weaker, 5 never
    image = torch.rand(1, 3, 96, 128)
    every = det.detect(image, k=100, score_threshold=0.5)[0]
    only8 = det.detect(image, k=10, score_threshold=0.0, obj_ids=[8])[0]
    assert set(every.obj_ids.tolist()) == {1, 8} and every.obj_ids[0] == 1
    assert only8.obj_ids.tolist() == [8] * len(only8.obj_ids) and len(only8.boxes) > 0
    same = det.detect(image, k=10, score_threshold=0.0, obj_ids=[8, 5, 8])[0]
    assert set(same.obj_ids.tolist()) <= {5, 8}
    for bad in ([], [2]):
        with pytest.raises(ValueError, match="obj_ids: expected a non-empty subset of"):
            det.detect(image, obj_ids=bad)
