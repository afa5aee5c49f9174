import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pymeshpose.data.splits import (
    linemod_split,
    load_split,
    min_pairwise_angle,
    rotation_angles,
    save_split,
    select_training_poses,
    split_sequence,
)


def _random_rotations(n, seed=0, max_angle=None):
    rots = Rotation.random(n, random_state=seed)
    if max_angle is not None:  # a dense cluster around the identity
        rv = rots.as_rotvec()
        rv *= max_angle / np.pi
        rots = Rotation.from_rotvec(rv)
    return rots.as_matrix()


def _reference_greedy(R, min_angle, seed):
    order = np.random.default_rng(seed).permutation(len(R))
    rots = Rotation.from_matrix(R)
    kept = []
    for i in order:
        if not kept or (rots[i].inv() * rots[kept]).magnitude().min() > min_angle:
            kept.append(int(i))
    return kept


class TestRotationAngles:
    def test_matches_scipy(self):
        a, b = _random_rotations(5, 1), _random_rotations(7, 2)
        ref = np.array([[(Rotation.from_matrix(x).inv() * Rotation.from_matrix(y)).magnitude() for y in b] for x in a])
        np.testing.assert_allclose(rotation_angles(a, b), ref, atol=1e-6)

    def test_slightly_non_orthonormal_is_finite(self):
        R = _random_rotations(3) * 1.01
        theta = rotation_angles(R, R)
        assert np.isfinite(theta).all() and (theta >= 0).all()

    def test_bad_shape(self):
        with pytest.raises(ValueError, match=r"R1: expected shape \(N, 3, 3\)"):
            rotation_angles(np.zeros((3, 3)), np.zeros((1, 3, 3)))
        with pytest.raises(TypeError, match="R2: expected a numpy array"):
            rotation_angles(np.zeros((1, 3, 3)), [[0]])


class TestSelectTrainingPoses:
    def test_sparse_sequence_meets_the_angle_constraint(self):
        R = _random_rotations(400, 3)
        idx = select_training_poses(R, 0.15, np.pi / 12, seed=0)
        assert len(idx) == 60
        assert min_pairwise_angle(R[idx]) > np.pi / 12
        assert np.all(np.diff(idx) > 0)

    def test_dense_sequence_is_topped_up_with_the_greedy_set_inside(self):
        R = _random_rotations(300, 4, max_angle=np.radians(40))
        greedy = _reference_greedy(R, np.pi / 12, seed=1)
        n = round(0.3 * 300)
        assert len(greedy) < n
        idx = select_training_poses(R, 0.3, np.pi / 12, seed=1)
        assert len(idx) == n
        assert set(greedy) <= set(idx.tolist())
        assert min_pairwise_angle(R[greedy]) > np.pi / 12

    def test_top_up_takes_farthest_poses(self):
        # 3 poses near the identity and one far: with min_angle larger than everything, the greedy pass
        # keeps the first pose only, and the farthest-point top-up must take the far one next.
        R = Rotation.from_rotvec([[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02], [0, 0, 3.0]]).as_matrix()
        idx = select_training_poses(R, 0.5, min_angle=3.14, seed=0)
        first = int(np.random.default_rng(0).permutation(4)[0])
        expected = {first, 3} if first != 3 else {3, 0}
        assert set(idx.tolist()) == expected

    def test_seeded(self):
        R = _random_rotations(200, 5)
        a = select_training_poses(R, seed=7)
        np.testing.assert_array_equal(a, select_training_poses(R, seed=7))
        assert not np.array_equal(a, select_training_poses(R, seed=8))

    def test_on_lmo_poses(self, shared_data):
        gt = json.loads((shared_data / "lmo/test/000002/scene_gt.json").read_text())
        ids, R = [], []
        for im_id, insts in gt.items():
            for inst in insts:
                if inst["obj_id"] == 1:
                    ids.append(int(im_id))
                    R.append(np.array(inst["cam_R_m2c"]).reshape(3, 3))
        split = split_sequence(ids, np.array(R))
        assert len(split["train"]) == round(0.15 * len(ids))
        assert sorted(split["train"] + split["test"]) == sorted(ids)
        train_R = np.array([R[ids.index(i)] for i in split["train"]])
        assert min_pairwise_angle(train_R) > np.pi / 12

    def test_degenerate(self):
        assert select_training_poses(np.zeros((0, 3, 3))).shape == (0,)
        np.testing.assert_array_equal(select_training_poses(np.eye(3)[None]), [0])
        same = np.repeat(np.eye(3)[None], 10, axis=0)
        assert len(select_training_poses(same, 0.5)) == 5
        np.testing.assert_array_equal(select_training_poses(_random_rotations(9), 1.0), np.arange(9))

    @pytest.mark.parametrize(
        "kwargs, match",
        [({"fraction": 0.0}, "fraction: expected 0 < fraction <= 1"), ({"min_angle": -1.0}, "min_angle")],
    )
    def test_bad_arguments(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            select_training_poses(_random_rotations(4), **kwargs)

    def test_nan_rejected(self):
        R = _random_rotations(4)
        R[1, 0, 0] = np.nan
        with pytest.raises(ValueError, match="rotations: expected finite values"):
            select_training_poses(R)


class TestSplitSequence:
    def test_partition(self):
        R = _random_rotations(100, 6)
        ids = np.arange(100) * 3 + 5
        split = split_sequence(ids, R, fraction=0.2)
        assert len(split["train"]) == 20 and len(split["test"]) == 80
        assert sorted(split["train"] + split["test"]) == ids.tolist()

    def test_bad_ids(self):
        with pytest.raises(ValueError, match="im_ids: expected 4 ids"):
            split_sequence([1, 2], _random_rotations(4))
        with pytest.raises(ValueError, match="im_ids: expected distinct"):
            split_sequence([1, 1, 2, 3], _random_rotations(4))

    def test_save_load_round_trip(self, tmp_path):
        split = split_sequence(np.arange(30), _random_rotations(30, 7))
        save_split(tmp_path / "sub" / "split.json", split)
        assert load_split(tmp_path / "sub" / "split.json") == split
        assert [p.name for p in (tmp_path / "sub").iterdir()] == ["split.json"]


def test_linemod_split_on_a_bop_split(shared_data):
    split = linemod_split(shared_data, "lmo", "test", 5)
    keys = [tuple(k) for k in split["train"] + split["test"]]
    assert len(keys) == 50 and len(set(keys)) == 50 and all(k[0] == 2 for k in keys)
    assert len(split["train"]) == 8
    gt = json.loads((shared_data / "lmo/test/000002/scene_gt.json").read_text())
    R = np.array(
        [
            next(np.array(g["cam_R_m2c"]).reshape(3, 3) for g in gt[str(im)] if g["obj_id"] == 5)
            for _, im in split["train"]
        ]
    )
    assert min_pairwise_angle(R) > np.pi / 12
