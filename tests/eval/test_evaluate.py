import json
import math

import numpy as np
import pytest

from pymeshpose.eval import EvalObject, accuracy_curve, evaluate_poses, rank_correlation, write_report
from pymeshpose.eval.evaluate import residual_bands

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def _add_ref(points, R, t, R_gt, t_gt):
    return np.linalg.norm(points @ R.T + t - (points @ R_gt.T + t_gt), axis=1).mean()


def _proj_ref(points, R, t, R_gt, t_gt):
    def pi(X):
        uvw = X @ K.T
        return uvw[:, :2] / uvw[:, 2:]

    return np.linalg.norm(pi(points @ R.T + t) - pi(points @ R_gt.T + t_gt), axis=1).mean()


@pytest.fixture(scope="module")
def obj():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(400, 3)) * np.array([40.0, 25.0, 15.0])
    d = float(np.max(np.linalg.norm(points[:, None] - points[None], axis=2)))
    return EvalObject(obj_id=1, points=points, diameter=d, name="blob")


def _gt(n=5, obj_id=1, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        R = _rot(rng.normal(size=3), rng.uniform(0, math.pi))
        t = np.array([rng.uniform(-100, 100), rng.uniform(-80, 80), rng.uniform(600, 1100)])
        out.append({"scene_id": 2, "im_id": k, "obj_id": obj_id, "R": R, "t": t, "K": K})
    return out


def test_ground_truth_poses_score_perfectly(obj):
    gt = _gt()
    ev = evaluate_poses([dict(g, score=0.5) for g in gt], gt, [obj])
    m = ev.per_object[1]
    assert m["count"] == m["found"] == 5
    for key in ("add_recall", "proj_recall", "auc"):
        assert m[key] == 1.0
    assert m["mean_rot_deg"] == pytest.approx(0, abs=1e-5) and m["mean_trans_mm"] == pytest.approx(0, abs=1e-9)
    assert ev.mean["add_recall"] == 1.0 and ev.false_positives == 0


@pytest.mark.parametrize("fraction, correct", [(0.2, False), (0.05, True)])
def test_a_translation_offset_of_known_size(obj, fraction, correct):
    gt = _gt()
    offset = np.array([fraction * obj.diameter, 0.0, 0.0])
    preds = [dict(g, t=g["t"] + offset) for g in gt]
    ev = evaluate_poses(preds, gt, [obj])
    for row, g in zip(ev.instances, gt):
        # every point moves by the same vector: ADD is exactly its length
        assert row["add_mm"] == pytest.approx(fraction * obj.diameter, rel=1e-9)
        assert row["trans_mm"] == pytest.approx(fraction * obj.diameter, rel=1e-9)
        assert row["rot_deg"] == pytest.approx(0, abs=1e-5)
        assert row["proj_px"] == pytest.approx(_proj_ref(obj.points, g["R"], g["t"] + offset, g["R"], g["t"]), rel=1e-9)
    m = ev.per_object[1]
    assert m["add_recall"] == (1.0 if correct else 0.0)
    # the YCB-Video toolbox's AUC of M equal errors e <= T: (1 - e / T) + e / (M T)
    e = fraction * obj.diameter
    assert m["auc"] == pytest.approx(1 - e / 100.0 + e / (len(gt) * 100.0), rel=1e-9)
    assert m["proj_recall"] == np.mean([r["proj_px"] < 5 for r in ev.instances])


def test_a_rotation_of_known_angle(obj):
    gt = _gt()
    preds = [dict(g, R=g["R"] @ _rot([0.3, 1, 0.2], math.radians(12))) for g in gt]
    ev = evaluate_poses(preds, gt, [obj])
    for row, p, g in zip(ev.instances, preds, gt):
        assert row["rot_deg"] == pytest.approx(12.0, abs=1e-6)
        assert row["add_mm"] == pytest.approx(_add_ref(obj.points, p["R"], p["t"], g["R"], g["t"]), rel=1e-9)


def test_symmetric_objects_use_adi_and_the_closest_symmetry():
    corners = np.array([[x, y, z] for x in (-30, 30) for y in (-30, 30) for z in (-20, 20)], float)
    sym = np.stack([_rot([0, 0, 1], k * math.pi / 2) for k in range(4)])
    cube = EvalObject(
        obj_id=4, points=corners, diameter=float(np.linalg.norm([60, 60, 40])), symmetric=True, symmetries=sym
    )
    gt = _gt(3, obj_id=4)
    preds = [dict(g, R=g["R"] @ sym[1]) for g in gt]  # a symmetric pose: indistinguishable
    ev = evaluate_poses(preds, gt, [cube])
    for row in ev.instances:
        assert row["add_mm"] == pytest.approx(0, abs=1e-9)  # ADI
        assert row["rot_deg"] == pytest.approx(0, abs=1e-5)
    assert ev.per_object[4]["add_recall"] == 1.0 and ev.per_object[4]["symmetric"]


def test_matching_missing_and_extra_predictions(obj):
    gt = _gt(3)
    twin = dict(gt[0], t=gt[0]["t"] + np.array([150.0, 0, 0]), inst_id=1)
    gt0 = dict(gt[0], inst_id=0)
    ground_truth = [gt0, twin, gt[1], gt[2]]
    preds = [
        dict(twin, score=0.9),
        dict(gt0, score=0.8),  # two instances of one object, order swapped
        dict(gt0, score=0.1),  # a third estimate in that image: a false positive
        dict(gt[1], im_id=99),  # an image without targets: a false positive
        dict(gt[2], t=gt[2]["t"] + 1.0),
    ]
    ev = evaluate_poses(preds, ground_truth, {1: obj})
    rows = {(r["im_id"], r["inst_id"]): r for r in ev.instances}
    assert rows[(0, 0)]["add_mm"] == pytest.approx(0, abs=1e-9) and rows[(0, 1)]["add_mm"] == pytest.approx(0, abs=1e-9)
    assert rows[(0, 0)]["score"] == 0.8 and rows[(0, 1)]["score"] == 0.9
    assert not rows[(1, 0)]["found"] and rows[(1, 0)]["add_mm"] == math.inf and not rows[(1, 0)]["add_correct"]
    assert ev.false_positives == 2
    m = ev.per_object[1]
    assert m["count"] == 4 and m["found"] == 3 and m["add_recall"] == 0.75
    assert m["mean_trans_mm"] == pytest.approx(math.sqrt(3) / 3)  # over found instances only
    assert json.loads(json.dumps(ev.to_dict()))["per_object"]["1"]["count"] == 4


def test_auc_is_the_area_under_the_accuracy_curve(obj):
    errors = np.array([0.0, 5.0, 37.5, 99.0, 140.0, math.inf])
    x = np.linspace(0, 100, 200001)
    numeric = np.trapezoid(accuracy_curve(errors, x), x) / 100
    assert numeric == pytest.approx(np.clip(1 - errors / 100, 0, 1).mean(), abs=1e-4)
    gt = _gt(6)
    preds = [dict(g, t=g["t"] + np.array([0.0, 0.0, e])) for g, e in zip(gt, errors) if math.isfinite(e)]
    m = evaluate_poses(preds, gt, [obj])
    # the toolbox's step sum exceeds the exact area by d_max / (M T) (pymeshpose.metrics.auc)
    assert m.per_object[1]["auc"] == pytest.approx(numeric + 99.0 / (6 * 100), abs=1e-4)
    np.testing.assert_array_equal(accuracy_curve([1.0, 2.0], [0.5, 1.0, 1.5, 3.0]), [0, 0, 0.5, 1.0])
    assert accuracy_curve([], [1.0]).tolist() == [0.0]


def test_rank_correlation_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    x = rng.integers(0, 6, 40).astype(float)  # with ties
    y = x * 0.5 + rng.normal(size=40)
    assert rank_correlation(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)
    assert rank_correlation([1, 2, 3, 4], [8, 6, 4, 2]) == pytest.approx(-1.0)
    assert math.isnan(rank_correlation([1, 2], [1, 2]))
    assert math.isnan(rank_correlation([1, 1, 1], [1, 2, 3]))
    assert rank_correlation([1, 2, np.nan, 3, 4, 5], [1, 2, 5, np.inf, 4, 3]) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="one length"):
        rank_correlation([1, 2], [1, 2, 3])


def test_residual_bands():
    z = np.array([-2.0, -0.7, -0.2, 0.1, 0.6, 1.5, 3.0])
    rot = np.arange(7.0)
    bands = residual_bands(z, rot, rot / 10, rot < 3)
    assert [b["count"] for b in bands] == [1, 1, 1, 1, 1, 2]
    assert bands[-1]["mean_rot_deg"] == 5.5 and bands[0]["add_recall"] == 1.0 and bands[-1]["add_recall"] == 0.0
    empty = residual_bands([], [], [], [])
    assert all(b["count"] == 0 and math.isnan(b["mean_rot_deg"]) for b in empty)


def test_self_validation_sees_a_residual_that_tracks_the_error(obj):
    gt = _gt(30, seed=5)
    preds = []
    for k, g in enumerate(gt):
        angle = math.radians(1 + k)
        preds.append(dict(g, R=g["R"] @ _rot([0, 0, 1], angle), residual=2.0 + 0.1 * k, score=math.exp(-0.1 * k)))
    ev = evaluate_poses(preds, gt, [obj])
    sv = ev.self_validation
    assert sv["spearman_score_rot"] == pytest.approx(-1.0)
    assert sv["spearman_residual_rot"] == pytest.approx(1.0)
    means = [b["mean_rot_deg"] for b in sv["bands"] if b["count"]]
    assert means == sorted(means)
    assert sum(b["count"] for b in sv["bands"]) == 30
    z = np.array([r["residual_z"] for r in ev.instances])
    assert abs(z.mean()) < 1e-9 and z.std() == pytest.approx(1.0)


def test_bad_input(obj):
    gt = _gt(1)
    with pytest.raises(ValueError, match="no EvalObject for obj_id 1"):
        evaluate_poses([], gt, [])
    with pytest.raises(ValueError, match=r"predictions\[0\]: expected R \(3, 3\)"):
        evaluate_poses([dict(gt[0], R=np.eye(2))], gt, [obj])
    with pytest.raises(ValueError, match="finite"):
        evaluate_poses([dict(gt[0], t=np.array([np.nan, 0, 1]))], gt, [obj])
    with pytest.raises(ValueError, match="add_threshold"):
        evaluate_poses([], gt, [obj], add_threshold=0)
    ev = evaluate_poses([], [], [obj])
    assert ev.instances == [] and ev.per_object == {}


def test_report_files(obj, tmp_path):
    from pymeshpose.data.bop import load_image

    gt = _gt(6)
    step = 0.04 * obj.diameter
    preds = [
        dict(g, t=g["t"] + np.array([step * k, 0, 0]), residual=1.0 + k, score=1 / (1 + k)) for k, g in enumerate(gt)
    ]
    ev = evaluate_poses(preds, gt, [obj])
    files = write_report(ev, tmp_path / "rep", title="T", paper={1: 42.5}, notes="some notes")
    md = files["markdown"].read_text()
    assert "# T" in md and "| blob |" in md and "42.50" in md and "Spearman" in md
    lines = files["csv"].read_text().splitlines()
    assert lines[0].startswith("obj_id,name") and lines[1].startswith("1,blob") and lines[-1].startswith("mean")
    # the measured columns, not only the paper's number the report was given: prediction k is
    # shifted by k x 0.04 diameters, so its ADD is that, correct below 0.1 diameter: k = 0, 1, 2
    row = dict(zip(lines[0].split(","), lines[1].split(",")))
    expected = 0.5
    assert float(row["add_recall"]) == pytest.approx(expected)
    assert float(row["mean_add_mm"]) == pytest.approx(np.mean([step * k for k in range(6)]), rel=1e-5)
    assert f"| {100 * expected:.2f} |" in md
    data = json.loads(files["json"].read_text())
    assert data["per_object"]["1"]["count"] == 6 and len(data["instances"]) == 6
    for key in ("curve", "histogram"):
        assert load_image(files[key]).shape[2] == 3


def test_reference_columns(obj, tmp_path):
    from pymeshpose.eval import metrics_table
    from pymeshpose.eval.report import GDRNET_PBR_ADDS, GDRNET_PBR_PROJ2D, LMO_REFERENCES

    ev = evaluate_poses([], _gt(2), [obj])
    table = metrics_table(ev, {1: 42.5}, references={"A [%]": {1: 72.4}, "B [%]": {5: 1.0}})
    header, _, row = table.splitlines()
    assert header.endswith("| paper 2D proj [%] | A [%] | B [%] |")
    assert row.endswith("| 42.50 | 72.40 | - |")
    assert list(LMO_REFERENCES.values()) == [GDRNET_PBR_PROJ2D, GDRNET_PBR_ADDS]
    assert sorted(GDRNET_PBR_PROJ2D) == sorted(GDRNET_PBR_ADDS) == [1, 5, 6, 8, 9, 10, 11, 12]
    assert round(sum(GDRNET_PBR_PROJ2D.values()) / 8, 1) == 73.0 and round(sum(GDRNET_PBR_ADDS.values()) / 8, 1) == 51.4
    md = write_report(ev, tmp_path / "rep", references={"A [%]": {1: 72.4}})["markdown"].read_text()
    assert "| A [%] |" in md and "72.40" in md
