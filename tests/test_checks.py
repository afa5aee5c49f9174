"""One rule for the pinhole matrix K: every entry point that takes K accepts and rejects the same ones."""

import numpy as np
import pytest
import torch

from pymeshpose._checks import check_pinhole
from pymeshpose.geometry import pixel_rays
from pymeshpose.metrics import proj2d
from pymeshpose.render import RenderObject, render

BASE = np.array([[500.0, 0.0, 32.0], [0.0, 510.0, 24.0], [0.0, 0.0, 1.0]])


def _variant(name: str) -> np.ndarray:
    K = BASE.copy()
    if name == "last row within 1e-6":
        K[2] = (4e-7, -4e-7, 1.0 + 4e-7)
    elif name == "small focal length":  # pixels of another scale: the bound is relative
        K[:2] *= 1e-4
    elif name == "last row off":
        K[2, 2] = 1.0 + 1e-4
    elif name == "singular":
        K[1, 1] = 0.0
    elif name == "nan":
        K[0, 2] = np.nan
    return K


def _through_checks(K):
    check_pinhole(K)


def _through_metrics(K):
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    R, t = np.eye(3), np.array([0.0, 0.0, 500.0])
    proj2d(pts, K, R, t, R, t)


def _through_geometry(K):
    pixel_rays(torch.tensor([[10.0, 12.0]], dtype=torch.float64), torch.tensor(K))


def _through_renderer(K):
    tri = RenderObject(
        vertices=np.array([[-5.0, -5, 0], [5, -5, 0], [0, 5, 0]]),
        faces=np.array([[0, 1, 2]]),
        R=np.eye(3),
        t=np.array([0.0, 0.0, 500.0]),
    )
    render(tri, K, 48, 64, outputs=("depth",))


ENTRY_POINTS = [_through_checks, _through_metrics, _through_geometry, _through_renderer]


@pytest.mark.parametrize("entry", ENTRY_POINTS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("variant", ["last row within 1e-6", "small focal length"])
def test_every_entry_point_accepts_the_same_pinhole_matrices(entry, variant):
    entry(_variant(variant))


@pytest.mark.parametrize("entry", ENTRY_POINTS, ids=lambda f: f.__name__)
@pytest.mark.parametrize(
    "variant, match",
    [
        ("last row off", r"K: expected a pinhole matrix with last row \(0, 0, 1\)"),
        ("singular", r"K: expected an invertible matrix \(fx, fy != 0\)"),
        ("nan", r"K: expected finite values"),
    ],
)
def test_every_entry_point_rejects_the_same_matrices_with_one_message(entry, variant, match):
    with pytest.raises(ValueError, match=match):
        entry(_variant(variant))


def test_batched_matrices_name_the_bad_one():
    Ks = np.stack([BASE, _variant("singular")])
    with pytest.raises(ValueError, match="for pose 1"):
        check_pinhole(Ks, batched=True)
    with pytest.raises(ValueError, match=r"expected a \(3, 3\) intrinsic matrix, got shape \(2, 3, 3\)"):
        check_pinhole(Ks)
    assert check_pinhole(Ks[:0], batched=True).shape == (0, 3, 3)


@pytest.mark.parametrize("entry", ENTRY_POINTS, ids=lambda f: f.__name__)
def test_no_entry_point_writes_to_the_callers_matrix(entry):
    K = _variant("last row within 1e-6")
    K.setflags(write=False)
    before = K.copy()
    entry(K)
    np.testing.assert_array_equal(K, before)
