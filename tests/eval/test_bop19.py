"""BOP19 scoring: hand-computed matching cases, recalls against an independent computation on the
shared LM-O images, VSD against a ray-cast reference, the CSV round trip and ``pymeshpose score``."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pymeshpose.data.bop import BopDataset, load_json, save_bop_results
from pymeshpose.eval.bop19 import (
    MSPD_THRESHOLDS_PX,
    MSSD_THRESHOLDS,
    _matched_counts,
    _valid_instances,
    load_score_objects,
    score_estimates,
    scores_table,
)
from pymeshpose.eval.vsd import vsd


class _Inst:
    def __init__(self, obj_id, visib_fract):
        self.obj_id, self.visib_fract = obj_id, visib_fract


def test_valid_instances_are_the_most_visible_per_target():
    insts = [_Inst(1, 0.3), _Inst(1, 0.9), _Inst(2, 0.5), _Inst(1, 0.9), _Inst(3, 1.0)]
    # object 1: one instance to find, the most visible (the first of the two at 0.9); object 3 is no target
    np.testing.assert_array_equal(_valid_instances(insts, {1: 1, 2: 1}), [False, True, True, False, False])
    np.testing.assert_array_equal(_valid_instances(insts, {1: 2}), [False, True, False, True, False])


def test_matching_follows_the_score_order():
    valid = np.array([True])
    # two estimates (by decreasing score) of one instance: the first takes it where it is below the
    # threshold; only where it is not does the second get its chance
    errors = np.array([[0.3], [0.1]])
    assert _matched_counts(errors, valid, [0.2, 0.5]).tolist() == [1, 1]
    # one instance is matched once: two good estimates still find one target
    assert _matched_counts(np.array([[0.1], [0.1]]), valid, [0.5]).tolist() == [1]
    # each estimate takes its lowest-error free instance: the first takes instance 1, the second instance 0
    errors = np.array([[0.10, 0.05], [0.08, 0.06]])
    assert _matched_counts(errors, np.array([True, True]), [0.07, 0.09, 0.2]).tolist() == [1, 2, 2]
    # strictly below the threshold; an invalid instance is never counted nor taken
    assert _matched_counts(np.array([[0.1]]), valid, [0.1]).tolist() == [0]
    assert _matched_counts(np.array([[0.01, 0.5]]), np.array([False, True]), [0.6]).tolist() == [1]
    # no estimate: a missed target
    assert _matched_counts(np.zeros((0, 1)), valid, [0.5]).tolist() == [0]


def _project(K, X):
    x = X @ K.T
    return x[:, :2] / x[:, 2:]


@pytest.fixture(scope="module")
def lmo_perturbed(shared_data):
    """Estimates from the LM-O ground truth: shifted sideways by up to 0.6 diameters (a known MSSD), a
    tenth of the targets left without an estimate, and wrong estimates of lower score beside some."""
    rng = np.random.default_rng(3)
    ds = BopDataset(shared_data, "lmo", "test", targets="bop19")
    objs = load_score_objects(shared_data / "lmo", [1, 5, 6, 8, 9, 10, 11, 12])
    rows, expected = [], []
    for inst in ds:
        obj = objs[inst.obj_id]
        if rng.random() < 0.1:
            expected.append((inst.obj_id, np.inf, np.inf, np.inf, np.inf))  # missed
            continue
        shift = np.array([rng.uniform(0, 0.6) * obj.diameter, 0.0, 0.0])
        R_e, t_e = inst.R, inst.t + shift
        rows.append(dict(scene_id=inst.scene_id, im_id=inst.im_id, obj_id=inst.obj_id, score=0.9, R=R_e, t=t_e))
        if rng.random() < 0.3:  # a worse guess of lower score: n_top = inst_count keeps only the first
            rows.append(
                dict(scene_id=inst.scene_id, im_id=inst.im_id, obj_id=inst.obj_id, score=0.1, R=inst.R, t=inst.t)
            )
        # independent errors: every symmetry brute force, numpy, models_eval vertices
        X = obj.points
        est = X @ R_e.T + t_e
        mssd = min(
            np.linalg.norm(est - ((X @ S[:3, :3].T + S[:3, 3]) @ inst.R.T + inst.t), axis=1).max()
            for S in obj.symmetries
        )
        mspd = min(
            np.linalg.norm(
                _project(inst.K, est) - _project(inst.K, (X @ S[:3, :3].T + S[:3, 3]) @ inst.R.T + inst.t), axis=1
            ).max()
            for S in obj.symmetries
        )
        gt = X @ inst.R.T + inst.t
        add_s = (
            cKDTree(est).query(gt, k=1)[0].mean()
            if obj.symmetric  # the toolkit's ADI
            else np.linalg.norm(est - gt, axis=1).mean()
        )
        proj = np.linalg.norm(_project(inst.K, est) - _project(inst.K, gt), axis=1).mean()
        if np.linalg.norm(shift) >= obj.diameter:
            mssd = add_s = np.inf
        expected.append((inst.obj_id, mssd / obj.diameter, mspd, add_s / obj.diameter, proj))
    # estimates of objects that are not targets of the image are ignored
    rows.append(dict(scene_id=2, im_id=int(ds[0].im_id), obj_id=2, score=1.0, R=np.eye(3), t=np.array([0, 0, 900.0])))
    return rows, expected, objs


def test_recalls_match_an_independent_computation(shared_data, lmo_perturbed):
    rows, expected, objs = lmo_perturbed
    scores = score_estimates(rows, shared_data, "lmo", objects=objs)
    e = np.array([x[1:] for x in expected])
    ids = np.array([x[0] for x in expected])
    assert scores["targets"] == len(expected) == 365
    ar_mssd = np.mean([(e[:, 0] < th).mean() for th in MSSD_THRESHOLDS])
    ar_mspd = np.mean([(e[:, 1] < th).mean() for th in MSPD_THRESHOLDS_PX])
    assert scores["ar_mssd"] == pytest.approx(ar_mssd, abs=1e-12)
    assert scores["ar_mspd"] == pytest.approx(ar_mspd, abs=1e-12)
    assert scores["add_s_recall"] == pytest.approx((e[:, 2] < 0.1).mean(), abs=1e-12)
    assert scores["proj_recall"] == pytest.approx((e[:, 3] < 5.0).mean(), abs=1e-12)
    assert 0.2 < ar_mssd < 0.9 and 0.0 < ar_mspd < 0.9  # a test that can fail: not all right, not all wrong
    assert scores["ar_vsd"] is None and scores["ar"] is None  # LM-O's shared images have no depth
    assert scores["ar_mssd_mspd"] == pytest.approx((ar_mssd + ar_mspd) / 2)
    for o in (1, 10):  # a plain object and a symmetric one
        mine = e[ids == o]
        per = scores["per_object"][o]
        assert per["targets"] == len(mine)
        assert per["ar_mssd"] == pytest.approx(np.mean([(mine[:, 0] < th).mean() for th in MSSD_THRESHOLDS]), abs=1e-12)
        assert per["add_s_recall"] == pytest.approx((mine[:, 2] < 0.1).mean(), abs=1e-12)
    assert scores["scored"] == sum(np.isfinite(e[:, 3]))  # the lower-scored extras and the non-target are dropped


def test_ground_truth_scores_one_and_a_pose_behind_the_camera_fails(shared_data):
    ds = BopDataset(shared_data, "lmo", "test", targets="bop19")
    objs = load_score_objects(shared_data / "lmo", [1, 10])
    insts = [i for i in ds if i.obj_id in (1, 10)]
    rows = [dict(scene_id=i.scene_id, im_id=i.im_id, obj_id=i.obj_id, score=1.0, R=i.R, t=i.t) for i in insts]
    one = score_estimates(rows, shared_data, "lmo", objects=objs, targets=_targets_of(shared_data, (1, 10)))
    assert one["ar_mssd"] == one["ar_mspd"] == one["add_s_recall"] == one["proj_recall"] == 1.0
    # the eggbox turned by its symmetry is as right as the truth
    S = objs[10].symmetries[1]
    flipped = [dict(r, R=r["R"] @ S[:3, :3], t=r["R"] @ S[:3, 3] + r["t"]) if r["obj_id"] == 10 else r for r in rows]
    sym = score_estimates(flipped, shared_data, "lmo", objects=objs, targets=_targets_of(shared_data, (1, 10)))
    assert sym["per_object"][10]["ar_mssd"] == 1.0 and sym["per_object"][10]["add_s_recall"] == 1.0
    # behind the camera (t mirrored): the spheres are apart, MSSD and ADD fail; MSPD is projected
    behind = [dict(r, t=-r["t"]) for r in rows]
    bad = score_estimates(behind, shared_data, "lmo", objects=objs, targets=_targets_of(shared_data, (1, 10)))
    assert bad["ar_mssd"] == 0.0 and bad["add_s_recall"] == 0.0


def _targets_of(shared_data, obj_ids):
    import tempfile

    from pymeshpose.data.bop import load_targets, save_targets

    kept = [t for t in load_targets(shared_data / "lmo" / "test_targets_bop19.json") if t["obj_id"] in obj_ids]
    path = tempfile.NamedTemporaryFile(suffix=".json", delete=False).name
    save_targets(path, kept)
    return path


# -- VSD -----------------------------------------------------------------------------------------


def _ray_depth(mesh, R, t, K, h, w):
    """Depth (mm) by ray casting, pixel (x, y) sampled at (x + 0.5, y + 0.5) as the toolkit's renderer."""
    posed = mesh.copy()
    posed.apply_transform(np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]]))
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1], np.ones_like(xs)], -1).reshape(-1, 3)
    locs, index_ray, _ = posed.ray.intersects_location(np.zeros_like(d), d, multiple_hits=False)
    depth = np.zeros(h * w)
    depth[index_ray] = locs[:, 2]
    return depth.reshape(h, w)


def _distance_image(depth, K):
    """The toolkit's depth_im_to_dist_im_fast: pixel (x, y) at integer coordinates."""
    h, w = depth.shape
    xs = (np.arange(w) - K[0, 2]) / K[0, 0]
    ys = (np.arange(h) - K[1, 2]) / K[1, 1]
    return np.asarray(depth, np.float64) * np.sqrt(xs[None, :] ** 2 + ys[:, None] ** 2 + 1.0)


def _ref_vsd(d_est, d_gt, d_test, K, delta, taus, diameter):
    dist = [_distance_image(x, K) for x in (d_est, d_gt, d_test)]
    de, dg, dt = dist

    def vis(dm):
        return ((dm - dt <= delta) | (dt == 0)) & (dm > 0)

    vg = vis(dg)
    ve = vis(de) | (vg & (de > 0))
    union, inter = vg | ve, vg & ve
    diffs = np.abs(dg[inter] - de[inter]) / diameter
    return np.array([((diffs >= tau).sum() + union.sum() - inter.sum()) / union.sum() for tau in taus])


def test_vsd_kernel_against_the_formula():
    from pymeshpose import _core

    rng = np.random.default_rng(0)
    h, w = 37, 53
    K = np.array([[90.0, 0, 26.0], [0, 95.0, 18.0], [0, 0, 1]])
    d_test = rng.uniform(400, 500, (h, w)).astype(np.float32)
    d_test[rng.random((h, w)) < 0.1] = 0  # missing measurements count as visible
    d_gt = np.where(rng.random((h, w)) < 0.6, rng.uniform(380, 520, (h, w)), 0).astype(np.float32)
    d_est = np.where(rng.random((h, w)) < 0.6, rng.uniform(380, 520, (h, w)), 0).astype(np.float32)
    taus = np.array([0.05, 0.1, 0.2, 0.5])
    out = np.empty(4)
    _core.vsd_errors(d_test, d_est, d_gt, K, 15.0, 120.0, taus, out)
    np.testing.assert_allclose(out, _ref_vsd(d_est, d_gt, d_test, K, 15.0, taus, 120.0), rtol=0, atol=1e-12)
    assert 0 < out[0] < 1 and (np.diff(out) <= 0).all()  # a larger tolerance forgives more
    empty = np.zeros((h, w), np.float32)
    _core.vsd_errors(d_test, empty, empty, K, 15.0, 120.0, taus, out)
    assert out.tolist() == [1.0] * 4  # nothing visible: the worst error
    with pytest.raises(ValueError, match="diameter"):
        _core.vsd_errors(d_test, d_est, d_gt, K, 15.0, 0.0, taus, out)
    with pytest.raises(ValueError, match="depth_est"):
        _core.vsd_errors(d_test, d_est[:5], d_gt, K, 15.0, 1.0, taus, out)


def test_vsd_against_a_ray_cast_reference():
    mesh = trimesh.creation.box((60.0, 40.0, 30.0)).subdivide()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    diameter = float(np.linalg.norm([60, 40, 30]))
    K = np.array([[150.0, 0, 39.5], [0, 150.0, 29.5], [0, 0, 1]])
    h, w = 60, 80
    R_g = Rotation.from_euler("xyz", [20, 30, 10], degrees=True).as_matrix()
    t_g = np.array([5.0, -3.0, 400.0])
    # the measured scene: the object in its true pose in front of a wall at 460 mm
    d_gt = _ray_depth(mesh, R_g, t_g, K, h, w)
    d_test = np.where(d_gt > 0, d_gt, 460.0)
    taus = [0.05, 0.1, 0.3]
    assert vsd(R_g, t_g, R_g, t_g, d_test, K, v, f, diameter, taus=taus).tolist() == [0.0, 0.0, 0.0]
    for R_e, t_e in [
        (R_g, t_g + [0, 0, 8.0]),
        (Rotation.from_euler("z", 25, degrees=True).as_matrix() @ R_g, t_g),
        (R_g, t_g + [12.0, 4.0, 0.0]),
    ]:
        ours = vsd(R_e, t_e, R_g, t_g, d_test, K, v, f, diameter, taus=taus)
        ref = _ref_vsd(_ray_depth(mesh, R_e, t_e, K, h, w), d_gt, d_test, K, 15.0, taus, diameter)
        assert 0 < ref[0] <= 1
        np.testing.assert_allclose(ours, ref, atol=0.03)  # edge pixels: rasteriser and ray caster may differ
    # apart: the projected bounding spheres do not overlap, 1 without rendering
    assert vsd(R_g, t_g + [300.0, 0, 0], R_g, t_g, d_test, K, v, f, diameter, taus=taus).tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(ValueError, match="depth"):
        vsd(R_g, t_g, R_g, t_g, np.zeros(5), K, v, f, diameter)


@pytest.fixture(scope="module")
def depth_split(tmp_path_factory, small_demo):
    """A tiny BOP dataset with depth: the demo object in 3 images, rendered depth as the measurement."""
    from pymeshpose.data.bop import BopWriter, gt_info_from_masks, save_targets
    from pymeshpose.render import RenderObject, render

    root = tmp_path_factory.mktemp("vsd")
    dataset_dir, cam = small_demo(root, 160, 120)
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    objs = load_score_objects(dataset_dir, [1])
    o = objs[1]
    poses = []
    with BopWriter(root, "demo", "test", image_ext=".png") as w:
        for k in range(3):
            R = Rotation.from_euler("xyz", [30 * k, 10, 20], degrees=True).as_matrix()
            t = np.array([10.0 * k, 0.0, 600.0])
            r = render(RenderObject(o.points.astype(np.float32), o.faces, R, t), K, 120, 160, outputs=("depth", "ids"))
            mask = r.ids == 0
            depth = np.where(mask, r.depth, 900.0)
            w.add_image(
                0,
                k,
                np.zeros((120, 160, 3), np.uint8),
                K,
                [{"obj_id": 1, "cam_R_m2c": R, "cam_t_m2c": t}],
                gt_info=[gt_info_from_masks(mask, mask)],
                depth=depth,
                depth_scale=0.1,
            )
            poses.append((R, t))
    save_targets(
        dataset_dir / "test_targets_bop19.json",
        [{"scene_id": 0, "im_id": k, "obj_id": 1, "inst_count": 1} for k in range(3)],
    )
    return root, poses


def test_vsd_in_the_scores_where_the_split_has_depth(depth_split):
    root, poses = depth_split
    rows = [dict(scene_id=0, im_id=k, obj_id=1, score=1.0, R=R, t=t) for k, (R, t) in enumerate(poses)]
    s = score_estimates(rows, root, "demo")
    assert s["vsd"] == "computed" and s["ar_vsd"] == 1.0 and s["ar"] == 1.0
    # one estimate 30 mm too far: VSD fails it at every tau below 30 mm / diameter
    rows[1] = dict(rows[1], t=poses[1][1] + [0, 0, 30.0])
    s = score_estimates(rows, root, "demo")
    assert 2 / 3 < s["ar_vsd"] < 1.0
    assert s["ar"] == pytest.approx((s["ar_vsd"] + s["ar_mssd"] + s["ar_mspd"]) / 3)
    assert score_estimates(rows, root, "demo", vsd=False)["ar_vsd"] is None


# -- CSV and the command -------------------------------------------------------------------------


def test_score_command_round_trips_a_csv(shared_data, tmp_path, lmo_perturbed, capsys):
    from pymeshpose.cli.main import main

    rows, _, objs = lmo_perturbed
    csv = tmp_path / "method_lmo-test.csv"
    save_bop_results(csv, rows)
    out = tmp_path / "scores"
    assert main(["score", str(csv), "--bop-root", str(shared_data), "--dataset", "lmo", "--out", str(out)]) == 0
    written = load_json(out / "scores.json")
    direct = score_estimates(rows, shared_data, "lmo", objects=objs)
    for key in ("ar", "ar_vsd", "ar_mssd", "ar_mspd", "add_s_recall", "proj_recall"):
        assert written[key] == direct[key]
    assert set(written["per_object"]) == {str(o) for o in (1, 5, 6, 8, 9, 10, 11, 12)}
    assert "AR_MSSD" in (out / "scores.md").read_text() and "AR_MSSD" in capsys.readouterr().out
    assert scores_table(direct).count("\n| ") == 10  # header, 8 objects, all


def test_score_command_names_a_bad_line(shared_data, tmp_path, capsys):
    from pymeshpose.cli.main import main

    csv = tmp_path / "bad.csv"
    csv.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.5,1 0 0 0 1 0 0 0 1,0 0 900,-1\n2,3,1,0.5,1 0 0,0 0 900,-1\n"
    )
    args = ["score", str(csv), "--bop-root", str(shared_data), "--dataset", "lmo", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "line 3" in capsys.readouterr().err
    assert main(["score", str(tmp_path / "none.csv"), *args[2:]]) == 2
    assert "not found" in capsys.readouterr().err
