import math

import pytest
import torch

from pymeshpose.models.localizer import Localizer, decode_centroid, gaussian_heatmap, localizer_targets
from pymeshpose.models.losses import localizer_loss


@pytest.mark.parametrize("size", [64, 128])
def test_forward_shapes(size):
    net = Localizer(size)
    out = net(torch.rand(2, 3, size, size))
    for key in ("masks", "heatmaps"):
        assert [tuple(t.shape) for t in out[key]] == [(2, 1, size // 2**i, size // 2**i) for i in range(3)]
        assert all(t.dtype == torch.float32 for t in out[key])


def test_constructor_and_input_validation():
    with pytest.raises(ValueError, match="in_size: expected a positive multiple of 16"):
        Localizer(100)
    with pytest.raises(ValueError, match=r"images: expected shape \(B, 3, 64, 64\)"):
        Localizer(64)(torch.rand(1, 3, 32, 32))


def test_gaussian_heatmap_values():
    uv = torch.tensor([[10.0, 7.0], [3.25, 4.5]], dtype=torch.float64)
    h = gaussian_heatmap(uv, (16, 20), 5.0)
    assert h.shape == (2, 1, 16, 20) and h.dtype == torch.float64
    # row 7, column 10 is the pixel centred at (u, v) = (10, 7)
    assert h[0, 0, 7, 10] == 1 and h.reshape(2, -1)[0].argmax() == 7 * 20 + 10
    assert h[0, 0, 7, 15].item() == pytest.approx(math.exp(-0.5))
    assert h[0, 0, 12, 10].item() == pytest.approx(math.exp(-0.5))
    assert h[1, 0, 4, 3].item() == pytest.approx(math.exp(-(0.25**2 + 0.5**2) / 50))
    assert gaussian_heatmap(torch.tensor([1.0, 2.0]), 4, 1.0).shape == (1, 4, 4)
    with pytest.raises(ValueError, match="sigma: expected > 0"):
        gaussian_heatmap(uv, 4, 0.0)
    with pytest.raises(ValueError, match=r"uv: expected shape \(B, 2\)"):
        gaussian_heatmap(torch.zeros(2, 3), 4, 1.0)


def test_targets_scales():
    side = 64
    mask = torch.zeros(2, 1, side, side, dtype=torch.bool)
    mask[0, 0, 10:30, 20:44] = True
    mask[1, 0, 0:3, 0:3] = True
    uv = torch.tensor([[31.0, 19.0], [-5.0, 70.0]])
    t = localizer_targets(mask, uv)
    assert [tuple(m.shape) for m in t["masks"]] == [(2, 1, side // 2**i, side // 2**i) for i in range(3)]
    assert [tuple(m.shape) for m in t["heatmaps"]] == [(2, 1, side // 2**i, side // 2**i) for i in range(3)]
    # masks: block averages of the full mask, the object's area preserved
    for i, m in enumerate(t["masks"]):
        assert m.sum().item() * 4**i == pytest.approx(mask.float().sum().item())
    assert t["masks"][1][1, 0, 1, 1].item() == pytest.approx(0.25)  # 1 of 4 pixels of block (1, 1)
    # heatmaps: peak at (u + 0.5) / 2^i - 0.5, sigma 5 / 2^i
    for i, h in enumerate(t["heatmaps"]):
        f = 2**i
        c = (uv[0] + 0.5) / f - 0.5
        ref = gaussian_heatmap(c, side // f, 5.0 / f)
        torch.testing.assert_close(h[0], ref)
    assert t["heatmaps"][0][0, 0, 19, 31] == 1
    u1 = (31.0 + 0.5) / 4 - 0.5  # 7.375 at scale 2, one pixel right: exp(-(1 - 0.375)^2 / (2 * 1.25^2))
    assert t["heatmaps"][2][0, 0, 4, 8].item() == pytest.approx(
        math.exp(-((8 - u1) ** 2 + (4 - ((19 + 0.5) / 4 - 0.5)) ** 2) / (2 * 1.25**2)), rel=1e-5
    )
    single = localizer_targets(mask[0].float(), uv[0], scales=2, sigma=3.0)
    assert len(single["masks"]) == 2 and single["masks"][1].shape == (1, 32, 32)


def test_targets_validation():
    with pytest.raises(ValueError, match="mask: expected a side divisible by 4"):
        localizer_targets(torch.zeros(1, 1, 30, 30), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="both batched or both unbatched"):
        localizer_targets(torch.zeros(1, 1, 32, 32), torch.zeros(2))
    with pytest.raises(ValueError, match=r"mask: expected shape \(2, 1, S, S\)"):
        localizer_targets(torch.zeros(1, 1, 32, 32), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="scales: expected an integer >= 1"):
        localizer_targets(torch.zeros(1, 1, 32, 32), torch.zeros(1, 2), scales=0)


def test_decode_centroid_subpixel():
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(16, 2, generator=g, dtype=torch.float64) * 50 + 7
    h = gaussian_heatmap(uv, 64, 5.0)
    est, peak = decode_centroid(h)
    torch.testing.assert_close(est, uv, atol=1e-6, rtol=0)
    assert est.shape == (16, 2) and peak.shape == (16,) and (peak <= 1).all()
    # noisy, scaled heatmaps: still well below a pixel
    noisy = 0.8 * h + 0.01 * torch.randn(h.shape, generator=g, dtype=torch.float64)
    est, _ = decode_centroid(noisy)
    assert (est - uv).norm(dim=1).max() < 0.3
    # unbatched, float32, peak on the border
    e1, p1 = decode_centroid(gaussian_heatmap(torch.tensor([0.0, 63.0]), 64, 5.0))
    assert e1.shape == (2,) and p1.item() == pytest.approx(1.0)
    torch.testing.assert_close(e1, torch.tensor([0.0, 63.0]), atol=1e-4, rtol=0)


def test_decode_centroid_degenerate():
    flat = torch.zeros(1, 1, 8, 8)
    uv, peak = decode_centroid(flat)
    assert torch.isfinite(uv).all() and uv.tolist() == [[0.0, 0.0]] and peak.item() == 0
    with pytest.raises(ValueError, match=r"heatmap: expected shape \(B, 1, H, W\)"):
        decode_centroid(torch.zeros(1, 2, 8, 8))


def test_training_lowers_loss_and_reaches_every_parameter():
    torch.manual_seed(0)
    side = 64
    net = Localizer(side)
    images = torch.rand(2, 3, side, side) * 0.3
    mask = torch.zeros(2, 1, side, side)
    mask[0, 0, 10:40, 12:30] = 1
    mask[1, 0, 30:60, 20:58] = 1
    images = images + 0.6 * mask
    uv = torch.tensor([[21.0, 25.0], [39.0, 45.0]])
    t = localizer_targets(mask, uv)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for it in range(30):
        out = net(images)
        loss = localizer_loss(out["masks"], out["heatmaps"], t["masks"], t["heatmaps"]).mean()
        loss.backward()
        if it == 0:
            missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
            assert not missing
        opt.step()
        opt.zero_grad()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    net.eval()
    with torch.no_grad():
        fused_ref = net(images)
        net.fuse_batchnorm()
        fused = net(images)
    for a, b in zip(fused["heatmaps"], fused_ref["heatmaps"]):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)


def test_decode_centroid_radius_validation():
    with pytest.raises(ValueError, match="radius: expected an integer >= 1"):
        decode_centroid(torch.zeros(1, 1, 8, 8), radius=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_decode_centroid_cpu_kernel_equals_the_torch_path(dtype):
    from pymeshpose.models.localizer import _decode_centroid_torch

    g = torch.Generator().manual_seed(3)
    uv = torch.rand(12, 2, generator=g, dtype=torch.float64) * 40 - 2  # some peaks near or past the border
    h = gaussian_heatmap(uv, (36, 40), 4.0) + 0.02 * torch.randn(12, 1, 36, 40, generator=g, dtype=torch.float64)
    h = h.to(dtype)
    h[0] = torch.randn(1, 36, 40, generator=g).to(dtype)  # noise: the fit may fail and fall back
    h[1] = 0.0  # no usable pixel
    h[2, 0, 5, 7] = float("nan")  # a NaN is the maximum, as torch.max has it
    h[3, 0, 10:12, 20] = h[3].max() + 1  # two equal maxima: the first one
    est, peak = decode_centroid(h, radius=3)
    ref, ref_peak = _decode_centroid_torch(h, 3)
    assert est.dtype == dtype and torch.equal(peak.isnan(), ref_peak.isnan())
    torch.testing.assert_close(est, ref, atol=1e-4 if dtype == torch.float32 else 1e-9, rtol=0, equal_nan=True)
    torch.testing.assert_close(peak, ref_peak, equal_nan=True)
    assert est[3].tolist() == pytest.approx([20.0, 10.0], abs=3)
    assert decode_centroid(torch.zeros(0, 1, 8, 8, dtype=dtype))[0].shape == (0, 2)
    # a gradient to compute takes the differentiable path
    assert decode_centroid(h[4:].clone().requires_grad_())[0].requires_grad
