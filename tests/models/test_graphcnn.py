import pytest
import torch
import trimesh

from pymeshpose.geometry.hierarchy import build_mesh_hierarchy
from pymeshpose.models.graphcnn import GraphCNN, MeshDecoder, MeshEncoder


@pytest.fixture(scope="module")
def hierarchy():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    vertices = mesh.vertices * [1.5, 1.0, 0.7]
    return build_mesh_hierarchy(vertices, mesh.faces, num_vertices=160, num_levels=3, use_cache=False)


def _graphcnn(h, **kw):
    args = {"in_size": 64, "encoder_widths": (8, 16, 32, 64), "latent": 32, "hidden": (16, 16, 8)}
    args.update(kw)
    return GraphCNN(h.laplacians, h.upsample, 120.0, **args)


def test_encoder_shapes_and_validation():
    enc = MeshEncoder(5, 64, (8, 16, 32), 20)
    assert enc(torch.rand(3, 5, 64, 64)).shape == (3, 20)
    with pytest.raises(ValueError, match="in_size: expected a positive multiple of 2\\^len\\(widths\\) = 8"):
        MeshEncoder(5, 60, (8, 16, 32), 20)


def test_decoder_shapes_and_validation(hierarchy):
    h = hierarchy
    dec = MeshDecoder(h.laplacians, h.upsample, latent=12, hidden=(8, 8, 4), K=2)
    out = dec(torch.rand(2, 12))
    assert out.shape == (2, h.num_vertices[0], 3) and out.dtype == torch.float32
    with pytest.raises(ValueError, match="hidden: expected one channel count per level \\(3\\)"):
        MeshDecoder(h.laplacians, h.upsample, hidden=(8, 8))
    with pytest.raises(ValueError, match="upsample: expected 2 matrices for 3 Laplacians, got 1"):
        MeshDecoder(h.laplacians, h.upsample[:1])
    with pytest.raises(ValueError, match=r"upsample\[0\]: expected shape"):
        MeshDecoder(h.laplacians, (h.upsample[1], h.upsample[0]))
    single = MeshDecoder(h.laplacians[:1], (), latent=4, hidden=(8,))
    assert single(torch.rand(1, 4)).shape == (1, h.num_vertices[0], 3)


def test_graphcnn_output_in_millimetres(hierarchy):
    torch.manual_seed(0)
    net = _graphcnn(hierarchy).eval()
    x = torch.rand(2, 3, 64, 64), torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64)
    out = net(*x)
    assert out.shape == (2, hierarchy.num_vertices[0], 3) and out.dtype == torch.float32
    # the same weights with another diameter: the output scales with it
    other = _graphcnn(hierarchy).eval()
    state = net.state_dict()
    state["diameter"] = torch.tensor(240.0)
    other.load_state_dict(state)
    torch.testing.assert_close(other(*x), 2 * out)
    with pytest.raises(ValueError, match="diameter: expected > 0"):
        GraphCNN(hierarchy.laplacians, hierarchy.upsample, 0.0)
    with pytest.raises(ValueError, match=r"masks: expected shape \(2, 1, 64, 64\)"):
        net(x[0], torch.rand(2, 1, 32, 32), x[2])


def test_state_dict_double_and_fuse(hierarchy):
    torch.manual_seed(1)
    net = _graphcnn(hierarchy)
    x = torch.rand(2, 3, 64, 64), torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64)
    net.train()
    net(*x)  # running statistics
    net.eval()
    ref = net(*x)
    copy = _graphcnn(hierarchy)
    copy.load_state_dict(net.state_dict())
    torch.testing.assert_close(copy.eval()(*x), ref)
    dbl = copy.double()
    out64 = dbl(*(t.double() for t in x))
    assert out64.dtype == torch.float64
    torch.testing.assert_close(out64.float(), ref, atol=1e-3, rtol=1e-4)
    with torch.no_grad():
        fused = net.fuse_batchnorm()(*x)
    torch.testing.assert_close(fused, ref, atol=1e-3, rtol=1e-4)


def test_gradients_reach_every_parameter(hierarchy):
    torch.manual_seed(2)
    net = _graphcnn(hierarchy)
    out = net(torch.rand(2, 3, 64, 64), torch.rand(2, 1, 64, 64), torch.rand(2, 1, 64, 64))
    (out**2).mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [0, 1, 3])
def test_decoder_inference_path_equals_the_checked_one(hierarchy, dtype, batch):
    # without autograd the decoder calls the kernels directly; the result must be the same bits
    h = hierarchy
    torch.manual_seed(1)
    dec = MeshDecoder(h.laplacians, h.upsample, latent=12, hidden=(8, 8, 4), K=3).to(dtype)
    z = torch.rand(batch, 12, dtype=dtype)
    with torch.enable_grad():
        checked = dec(z)
    assert checked.requires_grad
    with torch.inference_mode():
        fast = dec(z)
    with torch.no_grad():
        fast_no_grad = dec(z)
    assert torch.equal(fast, checked.detach()) and torch.equal(fast_no_grad, fast)
    assert fast.shape == (batch, h.num_vertices[0], 3) and fast.dtype == dtype


def test_encoder_latent_is_linear():
    # No ReLU on the latent vector: behind the decoder's ReLU'd first layer it died in training.
    torch.manual_seed(0)
    enc = MeshEncoder(5, 32, (8, 16), 64).eval()
    x = torch.rand(6, 5, 32, 32)
    z = enc(x)
    assert (z < 0).any() and (z > 0).any()
    torch.testing.assert_close(z, enc.fc(enc.convs(x).flatten(1)))


def test_decoder_layer_pushed_negative_still_passes_a_gradient(hierarchy):
    # The failure ELUs avoid: a hidden layer negative for every input (a ReLU's would pass nothing).
    h = hierarchy
    torch.manual_seed(0)
    dec = MeshDecoder(h.laplacians, h.upsample, latent=12, hidden=(8, 8, 4), K=2)
    with torch.no_grad():
        dec.convs[-1].bias.fill_(-10.0)
    z = torch.randn(3, 12, requires_grad=True)
    out = dec(z)
    assert out.std(0).max() > 0  # the output still depends on the input
    (grad,) = torch.autograd.grad(out.square().sum(), z, retain_graph=True)
    assert grad.abs().max() > 0
    assert dec.fc.weight.grad is None
    out.square().sum().backward()
    assert dec.fc.weight.grad.abs().max() > 0
