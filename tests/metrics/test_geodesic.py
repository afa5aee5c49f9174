"""The evaluation's rotation error and the training's rotation angle are one formula."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from pymeshpose.geometry import rotation_angle
from pymeshpose.metrics import rotation_error_deg


def test_evaluation_and_training_angles_agree_near_zero_pi_and_between():
    rng = np.random.default_rng(0)
    Rg = Rotation.random(300, random_state=1).as_matrix()
    angles = np.concatenate([[0.0, 1e-9, 1e-5, np.pi - 1e-7, np.pi], rng.uniform(0, np.pi, 295)])
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    Re = Rotation.from_rotvec(axes * angles[:, None]).as_matrix() @ Rg
    evaluation = rotation_error_deg(Rg, Re)
    training = np.degrees(rotation_angle(torch.from_numpy(Rg), torch.from_numpy(Re)).numpy())
    np.testing.assert_allclose(evaluation, np.degrees(angles), rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(training, evaluation, rtol=1e-12, atol=1e-10)
