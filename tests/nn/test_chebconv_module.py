import math

import pytest
import torch
import trimesh

from pymeshpose.graph import scaled_laplacian
from pymeshpose.nn import ChebConv
from pymeshpose.ops import cheb_conv


@pytest.fixture(scope="module")
def lap():
    m = trimesh.creation.icosphere(subdivisions=2)
    return scaled_laplacian(m.faces, len(m.vertices))


class TestChebConvModule:
    def test_parameters_and_init(self):
        torch.manual_seed(0)
        conv = ChebConv(16, 32, K=3)
        assert conv.weight.shape == (3, 16, 32) and conv.bias.shape == (32,)
        assert conv.weight.abs().max() <= math.sqrt(6 / (16 + 32))
        assert torch.count_nonzero(conv.bias) == 0
        assert ChebConv(4, 5, K=2, bias=False).bias is None
        assert sum(p.numel() for p in ChebConv(4, 5, K=2, bias=False).parameters()) == 2 * 4 * 5
        assert repr(ChebConv(4, 5, K=2)) == "ChebConv(4, 5, K=2, bias=True)"

    def test_forward_is_the_op(self, lap):
        conv = ChebConv(6, 3, K=4)
        x = torch.randn(2, lap.shape[0], 6)
        torch.testing.assert_close(conv(x, lap), cheb_conv(x, lap, conv.weight, conv.bias))
        assert conv(x[0], lap).shape == (lap.shape[0], 3)

    def test_trains(self, lap):
        torch.manual_seed(0)
        target_conv = ChebConv(4, 2, K=3)
        x = torch.randn(4, lap.shape[0], 4)
        with torch.no_grad():
            target = target_conv(x, lap)
        conv = ChebConv(4, 2, K=3)
        opt = torch.optim.Adam(conv.parameters(), lr=0.05)
        losses = []
        for _ in range(30):
            opt.zero_grad()
            loss = (conv(x, lap) - target).square().mean()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        assert losses[-1] < 0.1 * losses[0]

    def test_double_precision(self, lap):
        conv = ChebConv(3, 2, K=2).double()
        assert conv(torch.randn(lap.shape[0], 3, dtype=torch.float64), lap.double()).dtype == torch.float64

    @pytest.mark.parametrize(
        "args, match",
        [
            ((0, 4, 3), r"in_channels: expected an integer >= 1, got 0"),
            ((4, -1, 3), r"out_channels: expected an integer >= 1, got -1"),
            ((4, 4, 0), r"K: expected an integer >= 1, got 0"),
            ((4, 4, 2.0), r"K: expected an integer >= 1, got 2.0"),
        ],
    )
    def test_bad_arguments(self, args, match):
        with pytest.raises(ValueError, match=match):
            ChebConv(*args)
