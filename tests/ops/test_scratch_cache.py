"""The native core's cache of work buffers (cpp/common/scratch.hpp, pymeshpose.empty_cache): buffers
come back for the next call without changing any result, the cache stays within its 64 MB, and
empty_cache() frees it."""

from __future__ import annotations

import torch
import trimesh

import pymeshpose
from pymeshpose import _core
from pymeshpose.graph import scaled_laplacian
from pymeshpose.ops import cheb_conv

LIMIT = 64 << 20


def _sphere_lap(subdivisions: int) -> torch.Tensor:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return scaled_laplacian(mesh.faces, len(mesh.vertices))


def _fwd_bwd(lap, batch, fin, fout, k, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, lap.shape[0], fin, generator=g).requires_grad_()
    w = (torch.randn(k, fin, fout, generator=g) / fin**0.5).requires_grad_()
    b = torch.randn(fout, generator=g).requires_grad_()
    y = cheb_conv(x, lap, w, b)
    y.backward(torch.randn(y.shape, generator=g))
    return y.detach(), x.grad, w.grad, b.grad


def _equal(a, b):
    return all(torch.equal(p, q) for p, q in zip(a, b))


def test_reused_buffers_give_the_results_of_fresh_ones():
    small, large = _sphere_lap(2), _sphere_lap(3)
    # (batch, F_in, F_out, K): output space with the batch folded (Q, its folded copy, S), output space
    # at B = 1, input space (the backward's work buffer)
    shapes = [(4, 16, 3, 6), (1, 16, 5, 3), (3, 8, 12, 4)]
    pymeshpose.empty_cache()
    fresh = {}
    for lap_name, lap in (("small", small), ("large", large)):
        for shape in shapes:
            pymeshpose.empty_cache()
            fresh[lap_name, shape] = _fwd_bwd(lap, *shape)
    assert _core._scratch_cached_bytes() > 0  # the last call's buffers were kept
    # now in an order where every call finds buffers that earlier, larger or smaller, calls left
    # (with their old contents): results bitwise equal
    for lap_name, lap in (("large", large), ("small", small), ("large", large)):
        for shape in reversed(shapes):
            assert _equal(_fwd_bwd(lap, *shape), fresh[lap_name, shape]), (lap_name, shape)


def test_cache_stays_within_its_limit_and_empty_cache_frees_it():
    # Q and its batch-folded copy are 63 MB each here (B = 8, V = 10242, K * F_out = 192 floats a
    # row): the second cannot join the first in a 64 MB cache
    lap = _sphere_lap(5)
    x = torch.randn(8, lap.shape[0], 64)
    w = torch.randn(6, 64, 32) / 8
    with torch.no_grad():
        first = cheb_conv(x, lap, w)
        held = _core._scratch_cached_bytes()
        assert 0 < held <= LIMIT
        assert torch.equal(cheb_conv(x, lap, w), first)
        assert _core._scratch_cached_bytes() <= LIMIT
    pymeshpose.empty_cache()
    assert _core._scratch_cached_bytes() == 0
    pymeshpose.empty_cache()  # twice is fine
    assert _core._scratch_cached_bytes() == 0
