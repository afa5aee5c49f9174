import pytest

import pymeshpose


def test_threads_round_trip():
    before = pymeshpose.get_num_threads()
    pymeshpose.set_num_threads(1)
    assert pymeshpose.get_num_threads() == 1
    pymeshpose.set_num_threads(before)
    assert pymeshpose.get_num_threads() == before


@pytest.mark.parametrize("bad", [0, -3, 1.5, "2", True])
def test_threads_bad_input(bad):
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        pymeshpose.set_num_threads(bad)


def test_core_rejects_bad_threads_directly():
    with pytest.raises(ValueError, match="num_threads"):
        pymeshpose._core.set_num_threads(0)
