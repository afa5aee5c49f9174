import math

import pytest
import torch
import trimesh

from pymeshpose.geometry import random_rotations
from pymeshpose.geometry.hierarchy import build_mesh_hierarchy
from pymeshpose.graph import mesh_edges
from pymeshpose.models.localizer import localizer_targets
from pymeshpose.models.losses import MeshPoseLoss
from pymeshpose.models.posenet import MeshPoseNet, align_to_canonical

ROI = 64


@pytest.fixture(scope="module")
def hierarchy():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    # an ellipsoid with distinct axes, so that its rotation is well defined
    return build_mesh_hierarchy(
        mesh.vertices * [1.5, 1.0, 0.6], mesh.faces, num_vertices=160, num_levels=3, use_cache=False
    )


def _net(h, **kw):
    return MeshPoseNet.from_hierarchy(
        h,
        diameter=120.0,
        roi_size=ROI,
        localizer_widths=(8, 8, 16, 16, 32),
        encoder_widths=(8, 16, 32, 32),
        latent=32,
        hidden=(16, 16, 16),
        **kw,
    )


def _batch(b=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(b, 3, ROI, ROI, generator=g) * 0.3
    mask = torch.zeros(b, 1, ROI, ROI)
    uv = torch.zeros(b, 2)
    for i in range(b):
        r0, c0 = 8 + 12 * i, 10 + 9 * i
        mask[i, 0, r0 : r0 + 30, c0 : c0 + 26] = 1
        uv[i] = torch.tensor([c0 + 12.5, r0 + 14.5])
        images[i] += 0.5 * mask[i] * torch.rand(3, 1, 1, generator=g)
    return images, localizer_targets(mask, uv)


def test_forward_shapes(hierarchy):
    net = _net(hierarchy)
    images, _ = _batch(3)
    out = net(images)
    assert [tuple(t.shape) for t in out["masks"]] == [(3, 1, ROI >> i, ROI >> i) for i in range(3)]
    assert [tuple(t.shape) for t in out["heatmaps"]] == [(3, 1, ROI >> i, ROI >> i) for i in range(3)]
    assert out["mesh"].shape == (3, hierarchy.num_vertices[0], 3)
    assert out["R_a"].shape == (3, 3, 3) and out["residual"].shape == (3,)
    assert all(t.dtype == torch.float32 for t in (out["mesh"], out["R_a"], out["residual"]))
    eye = torch.eye(3).expand(3, 3, 3)
    torch.testing.assert_close(out["R_a"] @ out["R_a"].mT, eye, atol=1e-5, rtol=0)
    assert torch.allclose(torch.linalg.det(out["R_a"]), torch.ones(3), atol=1e-5)
    assert (out["residual"] >= 0).all()
    net.eval()
    pred = net.predict(images)
    assert pred["centroid"].shape == (3, 2) and pred["centroid_score"].shape == (3,)
    assert pred["mask"].shape == (3, 1, ROI, ROI) and 0 <= pred["mask"].min() <= pred["mask"].max() <= 1
    assert net.roi_size == ROI


def test_rotation_head(hierarchy):
    plain = _net(hierarchy)
    assert plain.graphcnn.rotation_head is None and "R_head" not in plain(_batch(2)[0])
    with pytest.raises(RuntimeError, match="rotation_head"):
        plain.graphcnn.head_rotation(torch.zeros(1, 32))
    torch.manual_seed(0)
    net = _net(hierarchy, rotation_head=True)
    images, targets = _batch(2)
    out = net(images)
    R = out["R_head"]
    assert R.shape == (2, 3, 3)
    assert "R_head" not in net.eval()(images)  # inference does not evaluate the head
    net.train()
    torch.testing.assert_close(R @ R.mT, torch.eye(3).expand(2, 3, 3), atol=1e-5, rtol=0)
    assert set(net.state_dict()) - set(plain.state_dict()) == {
        "graphcnn.rotation_head.weight",
        "graphcnn.rotation_head.bias",
    }
    # L_r trains the encoder through the head, and nothing of the decoder
    loss = MeshPoseLoss(net.canonical, mesh_edges(hierarchy.faces[0], hierarchy.num_vertices[0]), 120.0, lambda_r=1.0)
    tgt = {**targets, "R_a": random_rotations(2, torch.Generator().manual_seed(1))}
    res = loss(out, tgt)
    res["L_r"].backward()
    assert net.graphcnn.rotation_head.weight.grad.abs().sum() > 0
    assert net.graphcnn.encoder.fc.weight.grad.abs().sum() > 0
    assert net.graphcnn.decoder.fc.weight.grad is None


def test_teacher_blends_the_ground_truth_into_the_graphcnns_input(hierarchy):
    torch.manual_seed(0)
    net = _net(hierarchy).eval()
    images, targets = _batch(2)
    gt_mask, gt_heat = targets["masks"][0], targets["heatmaps"][0]
    loc = net.localizer(images)
    pred_mask, pred_heat = torch.sigmoid(loc["masks"][0]), loc["heatmaps"][0]
    for share in (0.0, 0.3, 1.0):
        got = net(images, gt_mask, gt_heat, teacher=share)["mesh"]
        mask = share * gt_mask + (1 - share) * pred_mask
        heat = share * gt_heat + (1 - share) * pred_heat
        torch.testing.assert_close(got, net.graphcnn(images, mask, heat))
    torch.testing.assert_close(net(images, gt_mask, gt_heat)["mesh"], net.graphcnn(images, gt_mask, gt_heat))
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="teacher: expected a share in"):
            net(images, gt_mask, gt_heat, teacher=bad)


def test_align_to_canonical():
    g = torch.Generator().manual_seed(3)
    can = torch.randn(50, 3, generator=g, dtype=torch.float64) * 30
    R = random_rotations(4, generator=g, dtype=torch.float64)
    mesh = can @ R.mT + torch.randn(4, 1, 3, generator=g, dtype=torch.float64) * 100
    R_a, residual = align_to_canonical(can, mesh)
    torch.testing.assert_close(R_a, R)
    assert residual.abs().max() < 1e-9
    noisy = mesh + torch.randn(mesh.shape, generator=g, dtype=torch.float64)
    _, res = align_to_canonical(can, noisy)
    # ~ mean norm of 3D unit Gaussian noise, sqrt(8 / pi) ~ 1.6
    assert (res > 1.0).all() and (res < 2.2).all()
    with pytest.raises(ValueError, match=r"mesh: expected shape \(B, 50, 3\)"):
        align_to_canonical(can, mesh[:, :10])


def test_constructor_validation(hierarchy):
    net = _net(hierarchy)
    with pytest.raises(ValueError, match="graphcnn: expected the localizer.s ROI size 128, got 64"):
        MeshPoseNet(type(net.localizer)(128), net.graphcnn, hierarchy.vertices[0])
    with pytest.raises(ValueError, match=r"canonical: expected shape \(161, 3\)|canonical: expected shape"):
        MeshPoseNet(net.localizer, net.graphcnn, hierarchy.vertices[1])


def test_end_to_end_and_teacher_forcing_gradients(hierarchy):
    torch.manual_seed(0)
    net = _net(hierarchy)
    images, t = _batch()
    # end to end: a loss on the mesh alone trains the localizer through the GraphCNN's input
    net(images)["mesh"].pow(2).mean().backward()
    for name, p in net.localizer.named_parameters():
        if name.startswith(("head2.", "head4.")):  # the 1/2 and 1/4 scales do not feed the GraphCNN
            assert p.grad is None, name
        else:
            assert p.grad is not None and p.grad.abs().sum() > 0, name
    net.zero_grad(set_to_none=True)
    # teacher forcing: ground-truth inputs cut that path
    out = net(images, gt_mask=t["masks"][0], gt_heatmap=t["heatmaps"][0])
    out["mesh"].pow(2).mean().backward()
    assert all(p.grad is None for p in net.localizer.parameters())
    with torch.no_grad():
        assert not torch.allclose(net(images)["mesh"], out["mesh"])


def test_training_lowers_every_loss(hierarchy):
    torch.manual_seed(0)
    net = _net(hierarchy)
    images, t = _batch()
    R_gt = random_rotations(2, generator=torch.Generator().manual_seed(5))
    targets = {"masks": t["masks"], "heatmaps": t["heatmaps"], "R_a": R_gt}
    edges = mesh_edges(hierarchy.faces[0], hierarchy.num_vertices[0])
    criterion = MeshPoseLoss(hierarchy.vertices[0].float(), edges, diameter=120.0)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    names = ("loss", "L_s", "L_m", "L_c", "L_v", "L_e", "L_l", "L_a")
    history = []
    for it in range(40):
        res = criterion(net(images), targets)
        res["loss"].backward()
        if it == 0:
            missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
            assert not missing
            assert all(math.isfinite(res[k].item()) for k in names)
        opt.step()
        opt.zero_grad()
        history.append({k: res[k].item() for k in names})
    first, last = history[0], history[-1]
    for k in names:
        assert last[k] < first[k], (k, first[k], last[k])


def test_real_symmetric_model(shared_data):
    from pymeshpose.data.objects import ObjectModel

    model = ObjectModel.from_bop(shared_data / "lmo" / "models", 10)  # eggbox: a discrete symmetry
    h = model.mesh_hierarchy(num_vertices=200, num_levels=2, use_cache=False)
    net = MeshPoseNet.from_hierarchy(
        h,
        diameter=model.diameter,
        roi_size=ROI,
        localizer_widths=(8, 8, 16, 16, 32),
        encoder_widths=(8, 16, 32, 32),
        latent=32,
        hidden=(16, 16),
    )
    images, t = _batch()
    out = net(images)
    sym = torch.from_numpy(model.symmetries.copy()).float()
    assert sym.shape[0] >= 2
    can = h.vertices[0].float()
    criterion = MeshPoseLoss(can, mesh_edges(h.faces[0], h.num_vertices[0]), model.diameter, symmetries=sym)
    res = criterion(out, {"masks": t["masks"], "heatmaps": t["heatmaps"], "R_a": out["R_a"].detach()})
    assert all(math.isfinite(res[k].item()) for k in ("loss", "L_v", "L_e", "L_l", "L_a"))
    # a reconstruction in the pose of the last symmetry: picked, with zero rotation error
    R_gt = random_rotations(2, generator=torch.Generator().manual_seed(1))
    S = sym[-1]
    mesh = (can @ S[:3, :3].T + S[:3, 3]) @ R_gt.mT
    R_a, residual = align_to_canonical(can, mesh)
    res = criterion(dict(out, mesh=mesh, R_a=R_a), {"masks": t["masks"], "heatmaps": t["heatmaps"], "R_a": R_gt})
    assert res["symmetry"].tolist() == [sym.shape[0]] * 2  # index 0 is the annotated pose, s + 1 is sym[s]
    assert res["L_v"].item() < 1e-8 and res["L_a"].item() < 1e-3 and residual.max() < 0.5
