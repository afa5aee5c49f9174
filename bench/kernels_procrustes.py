"""Procrustes forward + backward against Kabsch through torch.linalg.svd autograd (the best plain
torch a user would write: batched centring, one bmm, batched SVD, the determinant fix).

The timed step is the op alone: ``R = fn(src, dst)`` then ``R.backward(G)`` for a fixed upstream
gradient G, gradients for src and dst. A second row per batch size times it inside a loss,
``(fn(src, dst) * G).sum().backward()``: the product, the sum and their backward are not Procrustes
but cost the same for both (about 60 us at 1 thread on the 2-core test machine, where one autograd
node costs about 10 us), so that row shows how much of the op's speedup a small loss keeps. The two sides run in turn
(ours, reference, ours, ...), so that the machine's drift over the run affects both alike; timing
one side's 500 runs after the other's gave 5.0-6.3x at batch 8 where in turn gave 4.6-5.0x (before
the glue cut of commit 431dd73; 4.7-5.3x after it, 5.1-5.4x after the C-apply entry of ff3bf3f).
"""

from __future__ import annotations

import torch
from _timing import medians_ms, row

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
        fn(src, dst).backward(grad)

    return run


def _step_in_loss(fn, src, dst, grad):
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
        # a step of ~0.3 ms: 500 of them make the median robust to this machine's bursts of noise
        repeat = 5 if quick else (500 if b <= 64 else 20)
        for label, step, goal in (("fwd+bwd", _step, target), ("fwd+bwd in a loss", _step_in_loss, None)):
            # In turn (ours, reference, ours, ...): the machine's drift affects both sides alike.
            ours, ref = medians_ms(
                [step(procrustes, src, dst, grad), step(torch_kabsch, src, dst, grad)], repeat=repeat, warmup=5
            )
            rows.append(
                row("procrustes", f"{label} B={b} N={N_POINTS} f32", ours, "torch.linalg.svd Kabsch", ref, goal)
            )
    return rows
