"""The core's measured float32 multiply-add ceiling, which bench/kernels_cheb.py divides dense flops by
(its rows' ``bound``: the highest speedup any implementation of those products could reach here)."""

import math

import pytest

import pymeshpose
from pymeshpose import _core


@pytest.mark.parametrize("threads", [1, 2])
def test_is_a_finite_positive_rate_at_each_thread_count(threads, simd):
    before = pymeshpose.get_num_threads()
    try:
        pymeshpose.set_num_threads(threads)
        rate = _core._fma_peak_gflops(0.01)
    finally:
        pymeshpose.set_num_threads(before)
    assert isinstance(rate, float) and math.isfinite(rate) and rate > 0


@pytest.mark.parametrize("seconds", [0.0, -1.0, 10.5, math.nan, math.inf])
def test_rejects_a_duration_outside_the_range(seconds):
    with pytest.raises(ValueError, match=r"seconds: expected a duration in \(0, 10\]"):
        _core._fma_peak_gflops(seconds)
