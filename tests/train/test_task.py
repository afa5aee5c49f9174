import numpy as np
import pytest

from pymeshpose.train.task import split_by_image


def test_split_by_image_keeps_images_whole_and_is_seeded():
    keys = [(0, i // 3) for i in range(60)] + [(1, i) for i in range(10)]  # 20 images x 3 + 10 x 1
    held = split_by_image(keys, 0.2, seed=4)
    assert held.shape == (70,) and held.dtype == bool
    images = {k for k, h in zip(keys, held) if h}
    assert len(images) == 6  # round(0.2 * 30)
    assert all(h == (k in images) for k, h in zip(keys, held))
    np.testing.assert_array_equal(split_by_image(keys, 0.2, seed=4), held)
    assert not np.array_equal(split_by_image(keys, 0.2, seed=5), held)


def test_split_by_image_bounds():
    keys = [(0, i) for i in range(3)]
    assert split_by_image(keys, 0.0, 0).sum() == 0
    assert split_by_image(keys, 0.01, 0).sum() == 1  # some validation when asked for any
    assert split_by_image(keys, 0.99, 0).sum() == 2  # never every image
    assert split_by_image(keys[:1], 0.5, 0).sum() == 0
    assert split_by_image([], 0.5, 0).shape == (0,)
