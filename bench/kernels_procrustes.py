"""Procrustes forward + backward against Kabsch through torch.linalg.svd autograd (the best plain
torch a user would write: batched centring, one bmm, batched SVD, the determinant fix)."""

from __future__ import annotations

import torch
from _timing import median_ms, row

from pymeshpose.ops import procrustes

N_POINTS = 1000
TARGETS = {8: 5.0, 1024: 3.0}  # minimum speedup asked for, per batch size


def torch_kabsch(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    x = src - src.mean(1, keepdim=True)
    y = dst - dst.mean(1, keepdim=True)
    u, _, vh = torch.linalg.svd(y.mT @ x)
    d = torch.linalg.det(u @ vh)
    ones = torch.ones_like(d)
    return (u * torch.stack([ones, ones, d], -1)[:, None, :]) @ vh


def _step(fn, src, dst, grad):
    def run():
        src.grad = dst.grad = None
        (fn(src, dst) * grad).sum().backward()

    return run


def cases(threads: int, quick: bool) -> list[dict]:
    rows = []
    g = torch.Generator().manual_seed(0)
    for b, target in TARGETS.items():
        src = torch.randn(b, N_POINTS, 3, generator=g) * 50
        q, _ = torch.linalg.qr(torch.randn(b, 3, 3, generator=g))
        dst = (src @ q.mT + torch.randn(b, N_POINTS, 3, generator=g)).requires_grad_()
        src.requires_grad_()
        grad = torch.randn(b, 3, 3, generator=g)
        repeat = 5 if quick else (50 if b <= 64 else 20)
        ours = median_ms(_step(procrustes, src, dst, grad), repeat=repeat, warmup=2)
        ref = median_ms(_step(torch_kabsch, src, dst, grad), repeat=repeat, warmup=2)
        rows.append(row("procrustes", f"fwd+bwd B={b} N={N_POINTS} f32", ours, "torch.linalg.svd Kabsch", ref, target))
    return rows
