import math

import pytest
import torch

from pymeshpose.models.losses import (
    MeshPoseLoss,
    closest_symmetry,
    edge_loss,
    heatmap_loss,
    laplacian_loss,
    localizer_loss,
    mask_loss,
    rotation_loss,
    symmetric_ground_truth,
    vertex_loss,
)

# two triangles (0, 1, 2), (0, 2, 3) on the unit square; undirected edges, each once
SQUARE = torch.tensor([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float64)
EDGES = torch.tensor([[0, 1], [1, 2], [0, 2], [2, 3], [0, 3]])


def axis_angle(axis, angle, dtype=torch.float64):
    a = torch.as_tensor(axis, dtype=dtype)
    a = a / a.norm()
    k = torch.zeros(3, 3, dtype=dtype)
    k[0, 1], k[0, 2], k[1, 2] = -a[2], a[1], -a[0]
    k = k - k.T
    return torch.eye(3, dtype=dtype) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def exp_so3(w):
    # differentiable Rodrigues for a (3,) tensor, via matrix_exp of the skew matrix
    zero = torch.zeros((), dtype=w.dtype)
    k = torch.stack(
        [
            torch.stack([zero, -w[2], w[1]]),
            torch.stack([w[2], zero, -w[0]]),
            torch.stack([-w[1], w[0], zero]),
        ]
    )
    return torch.linalg.matrix_exp(k)


class TestMaskAndHeatmapLoss:
    def test_bce_against_formula(self):
        g = torch.Generator().manual_seed(0)
        logits = torch.randn(2, 1, 4, 4, generator=g, dtype=torch.float64)
        target = torch.rand(2, 1, 4, 4, generator=g, dtype=torch.float64)
        p = 1 / (1 + torch.exp(-logits))
        ref = -(target * torch.log(p) + (1 - target) * torch.log(1 - p)).mean((1, 2, 3))
        torch.testing.assert_close(mask_loss(logits, target), ref)

    def test_heatmap_sum_and_mean(self):
        pred = torch.zeros(1, 1, 2, 2, dtype=torch.float64)
        target = torch.tensor([[[[1.0, 2.0], [0.0, 0.0]]]], dtype=torch.float64)
        assert heatmap_loss(pred, target).item() == pytest.approx(5.0)
        assert heatmap_loss(pred, target, "mean").item() == pytest.approx(1.25)
        with pytest.raises(ValueError, match="reduction: expected 'sum' or 'mean'"):
            heatmap_loss(pred, target, "max")

    def test_localizer_loss_weights_scales(self):
        g = torch.Generator().manual_seed(1)
        shapes = [(2, 1, 8, 8), (2, 1, 4, 4), (2, 1, 2, 2)]
        ml = [torch.randn(s, generator=g) for s in shapes]
        hm = [torch.randn(s, generator=g) for s in shapes]
        gm = [torch.rand(s, generator=g) for s in shapes]
        gh = [torch.rand(s, generator=g) for s in shapes]
        ref = sum((2.0 * mask_loss(ml[i], gm[i]) + 0.5 * heatmap_loss(hm[i], gh[i])) / 2**i for i in range(3))
        torch.testing.assert_close(localizer_loss(ml, hm, gm, gh, lambda_m=2.0, lambda_c=0.5), ref)

    def test_localizer_loss_bad_input(self):
        a = [torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 2, 2)]
        with pytest.raises(ValueError, match="gt_masks: expected a non-empty list"):
            localizer_loss(a, a, a[:1], a)
        with pytest.raises(ValueError, match=r"gt_heatmaps\[1\]: expected shape \(1, 1, 2, 2\)"):
            localizer_loss(a, a, a, [a[0], torch.zeros(1, 1, 3, 3)])
        with pytest.raises(ValueError, match="mask_logits: expected a non-empty list"):
            localizer_loss([], [], [], [])


class TestMeshLosses:
    def test_vertex_loss_hand_example(self):
        gt = SQUARE.unsqueeze(0)
        pred = gt.clone()
        pred[0, 1, 0] += 2.0
        # one of 4 vertices off by d = 2 mm: (2 / 2)^2 / 4
        assert vertex_loss(pred, gt, 2.0).item() == pytest.approx(0.25)

    def test_edge_loss_hand_example(self):
        gt = SQUARE.unsqueeze(0)
        pred = gt.clone()
        pred[0, 1] = torch.tensor([2.0, 0, 0], dtype=torch.float64)
        # squared lengths: GT (1, 1, 2, 1, 1), pred (4, 2, 2, 1, 1) -> differences 3, 1 -> (9 + 1) / 5,
        # divided by d^2 times the mean squared GT length 6 / 5
        assert edge_loss(pred, gt, EDGES, 1.0).item() == pytest.approx(2.0 / 1.2)
        assert edge_loss(pred, gt, EDGES, 2.0).item() == pytest.approx(2.0 / 1.2 / 4)
        # small errors: ~ 4 (delta l / d)^2 (one edge of 5 stretched by 1e-3 of unit length, d = 1)
        stretched = gt.clone()
        stretched[0, 3, 1] += 1e-3  # edge (2, 3) unchanged in length to first order, (0, 3) + 1e-3
        assert edge_loss(stretched, gt, EDGES, 1.0).item() == pytest.approx(4e-6 / 5 / 1.2, rel=1e-2)

    def test_laplacian_loss_hand_example(self):
        gt = SQUARE.unsqueeze(0)
        pred = gt.clone()
        pred[0, 1, 0] += 1.0
        # D = e_x at vertex 1; neighbours 0:{1,2,3} 1:{0,2} 2:{0,1,3} 3:{0,2}
        # |lap|^2 = 1/9, 1, 1/9, 0 -> mean 11/36
        assert laplacian_loss(pred, gt, EDGES, 1.0).item() == pytest.approx(11 / 36)

    def test_laplacian_isolated_vertex_and_translation(self):
        gt = torch.cat([SQUARE, torch.tensor([[5.0, 5, 5]], dtype=torch.float64)]).unsqueeze(0)
        shift = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
        pred = gt + shift
        # a translation has zero Laplacian except at the isolated vertex 4 (|shift|^2 / 5)
        assert laplacian_loss(pred, gt, EDGES, 1.0).item() == pytest.approx(float(shift @ shift) / 5)

    def test_edge_loss_rigid_invariance(self):
        g = torch.Generator().manual_seed(2)
        gt = torch.randn(3, 4, 3, generator=g, dtype=torch.float64)
        R = axis_angle([1.0, 2.0, 3.0], 0.7)
        moved = gt @ R.T + torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
        assert edge_loss(moved, gt, EDGES, 3.0).abs().max().item() < 1e-12

    def test_per_sample_diameter(self):
        g = torch.Generator().manual_seed(3)
        pred, gt = torch.randn(2, 4, 3, generator=g), torch.randn(2, 4, 3, generator=g)
        d = torch.tensor([1.0, 2.0])
        both = vertex_loss(pred, gt, d)
        assert both[1].item() == pytest.approx(vertex_loss(pred[1:], gt[1:], 2.0).item())
        assert both[0].item() == pytest.approx(vertex_loss(pred[:1], gt[:1], 1.0).item())

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(4)
        pred = torch.randn(2, 4, 3, generator=g, dtype=torch.float64, requires_grad=True)
        gt = torch.randn(2, 4, 3, generator=g, dtype=torch.float64)
        assert torch.autograd.gradcheck(lambda p: vertex_loss(p, gt, 1.5), (pred,))
        assert torch.autograd.gradcheck(lambda p: edge_loss(p, gt, EDGES, 1.5), (pred,))
        assert torch.autograd.gradcheck(lambda p: laplacian_loss(p, gt, EDGES, 1.5), (pred,))

    def test_no_edges(self):
        pred = torch.zeros(2, 3, 3)
        empty = torch.zeros(0, 2, dtype=torch.int64)
        assert edge_loss(pred, pred + 1, empty, 1.0).tolist() == [0.0, 0.0]
        assert laplacian_loss(pred, pred + 1, empty, 1.0).tolist() == pytest.approx([3.0, 3.0])

    def test_bad_input(self):
        x = torch.zeros(1, 4, 3)
        with pytest.raises(ValueError, match=r"gt: expected shape \(1, 4, 3\)"):
            vertex_loss(x, torch.zeros(1, 5, 3), 1.0)
        with pytest.raises(ValueError, match="diameter: expected a positive"):
            vertex_loss(x, x, 0.0)
        with pytest.raises(ValueError, match=r"edges: expected vertex indices in \[0, 4\)"):
            edge_loss(x, x, torch.tensor([[0, 4]]), 1.0)
        with pytest.raises(TypeError, match="edges: expected dtype int64"):
            laplacian_loss(x, x, EDGES.int(), 1.0)
        with pytest.raises(TypeError, match="gt: expected dtype float32"):
            vertex_loss(x, x.double(), 1.0)


class TestRotationLoss:
    @pytest.mark.parametrize("angle", [0.1, 1.0, 2.0, 3.0])
    def test_half_angle(self, angle):
        R = axis_angle([0.3, -1.0, 0.5], angle).unsqueeze(0)
        base = axis_angle([1.0, 1.0, 0.0], 0.4).unsqueeze(0)
        # ||R1 - R2||_F = 2 sqrt(2) sin(theta / 2), so L_a = theta / 2
        assert rotation_loss(base @ R, base).item() == pytest.approx(angle / 2, abs=1e-6)

    def test_gradient_finite_at_zero_error(self):
        R = axis_angle([0.2, 0.5, 1.0], 1.1).unsqueeze(0)
        pred = R.clone().requires_grad_(True)
        loss = rotation_loss(pred, R)
        loss.sum().backward()
        assert loss.item() == pytest.approx(0.0, abs=1e-12)
        assert torch.isfinite(pred.grad).all() and pred.grad.abs().max() == 0
        # through a rotation parametrisation, at and near zero error
        for scale in (0.0, 1e-9, 1e-4):
            w = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64) * scale
            w.requires_grad_(True)
            rotation_loss((exp_so3(w) @ R[0]).unsqueeze(0), R).sum().backward()
            assert torch.isfinite(w.grad).all()
            assert w.grad.norm() <= 0.55  # |dL/dtheta| = 1/2 (times <= 1.1 from the smooth norm)

    def test_gradient_finite_at_half_turn(self):
        R = axis_angle([0.0, 0.0, 1.0], math.pi).unsqueeze(0)
        pred = torch.eye(3, dtype=torch.float64).unsqueeze(0).requires_grad_(True)
        rotation_loss(pred, R).sum().backward()
        assert torch.isfinite(pred.grad).all()

    def test_gradcheck(self):
        R1 = axis_angle([1.0, 0.0, 0.2], 0.8).unsqueeze(0).requires_grad_(True)
        R2 = axis_angle([0.0, 1.0, 0.3], -0.5).unsqueeze(0)
        assert torch.autograd.gradcheck(lambda a: rotation_loss(a, R2), (R1,))

    def test_bad_input(self):
        with pytest.raises(ValueError, match=r"R_gt: expected shape \(2, 3, 3\)"):
            rotation_loss(torch.zeros(2, 3, 3), torch.zeros(1, 3, 3))


class TestSymmetry:
    def test_ground_truth_formula(self):
        g = torch.Generator().manual_seed(5)
        can = torch.randn(6, 3, generator=g, dtype=torch.float64)
        R_a = torch.stack([axis_angle([1.0, 0, 0], 0.3), axis_angle([0, 1.0, 1.0], -1.2)])
        sym = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
        sym[0, :3, :3] = axis_angle([0, 0, 1.0], math.pi)
        sym[1, :3, :3] = axis_angle([0, 1.0, 0], math.pi)
        sym[1, :3, 3] = torch.tensor([0.0, 0.0, 4.0])
        verts, rots = symmetric_ground_truth(can, R_a, sym)
        assert verts.shape == (2, 3, 6, 3) and rots.shape == (2, 3, 3, 3)
        for b in range(2):
            torch.testing.assert_close(verts[b, 0], can @ R_a[b].T)
            torch.testing.assert_close(rots[b, 0], R_a[b])
            for s in range(2):
                S = sym[s]
                torch.testing.assert_close(verts[b, s + 1], (can @ S[:3, :3].T + S[:3, 3]) @ R_a[b].T)
                torch.testing.assert_close(rots[b, s + 1], R_a[b] @ S[:3, :3])

    def test_closest_symmetry_matches_brute_force(self):
        g = torch.Generator().manual_seed(8)
        can = torch.randn(30, 3, generator=g, dtype=torch.float64) * 20
        R_a = torch.stack([axis_angle(torch.randn(3, generator=g), 0.3 * k) for k in range(6)])
        sym = torch.eye(4, dtype=torch.float64).repeat(12, 1, 1)
        for s in range(1, 12):
            sym[s, :3, :3] = axis_angle(torch.randn(3, generator=g), float(torch.rand(1, generator=g)) * 3)
            sym[s, :3, 3] = torch.randn(3, generator=g, dtype=torch.float64) * 5
        mesh = torch.randn(6, 30, 3, generator=g, dtype=torch.float64) * 20
        verts, _ = symmetric_ground_truth(can, R_a, sym)  # identity prepended: index s + 1 is sym[s]
        brute = ((mesh.unsqueeze(1) - verts[:, 1:]) ** 2).sum((-1, -2)).argmin(1)
        assert closest_symmetry(mesh, can, R_a, sym).tolist() == brute.tolist()
        # a mesh at a symmetric ground truth selects it
        picks = torch.tensor([3, 0, 7, 11, 5, 2])
        near = verts[torch.arange(6), picks + 1] + 0.01 * torch.randn(6, 30, 3, generator=g, dtype=torch.float64)
        assert closest_symmetry(near.float(), can.float(), R_a.float(), sym.float()).tolist() == picks.tolist()

    def test_minimum_picks_the_symmetric_ground_truth(self):
        g = torch.Generator().manual_seed(6)
        can = torch.cat([SQUARE, SQUARE + torch.tensor([0.0, 0, 1], dtype=torch.float64)]) - 0.5
        edges = torch.cat([EDGES, EDGES + 4, torch.tensor([[0, 4], [1, 5], [2, 6], [3, 7]])])
        sym = torch.eye(4, dtype=torch.float64).unsqueeze(0).repeat(3, 1, 1)
        for s, angle in enumerate((math.pi / 2, math.pi, 3 * math.pi / 2)):
            sym[s, :3, :3] = axis_angle([0, 0, 1.0], angle)
        loss = MeshPoseLoss(can, edges, diameter=2.0, symmetries=sym)
        R_gt = torch.stack([axis_angle([1.0, 2.0, 0.5], 0.9), axis_angle([0.0, 1.0, 0.0], 0.4)])
        # sample 0 predicts the pose rotated by the 2nd symmetry (pi), sample 1 the annotated one
        R_pred = torch.stack([R_gt[0] @ sym[1, :3, :3], R_gt[1]])
        mesh = (can.unsqueeze(0) @ R_pred.mT) + 0.01 * torch.randn(2, 8, 3, generator=g, dtype=torch.float64)
        mesh.requires_grad_(True)
        R_pred = R_pred.clone().requires_grad_(True)
        zeros = [torch.zeros(2, 1, 4, 4, dtype=torch.float64)]
        out = loss(
            {"masks": zeros, "heatmaps": zeros, "mesh": mesh, "R_a": R_pred},
            {"masks": zeros, "heatmaps": zeros, "R_a": R_gt},
        )
        assert out["symmetry"].tolist() == [2, 0]
        assert out["L_a"].item() == pytest.approx(0.0, abs=1e-6)
        assert out["L_v"].item() < 1e-3
        # without symmetries the same prediction is a half-turn away for sample 0: L_a = mean(pi/2, 0)
        plain = MeshPoseLoss(can, edges, diameter=2.0)
        out2 = plain(
            {"masks": zeros, "heatmaps": zeros, "mesh": mesh, "R_a": R_pred},
            {"masks": zeros, "heatmaps": zeros, "R_a": R_gt},
        )
        assert out2["L_a"].item() == pytest.approx(math.pi / 4, abs=1e-3)
        # the gradient flows to the chosen ground truth: at the symmetric GT (noise only) it is the noise
        out["L_v"].backward()
        chosen = (can @ sym[1, :3, :3].T) @ R_gt[0].T
        expected = 2 * (mesh[0].detach() - chosen) / (8 * 4.0) / 2
        torch.testing.assert_close(mesh.grad[0], expected)


class TestMeshPoseLoss:
    def _inputs(self, dtype=torch.float32):
        g = torch.Generator().manual_seed(7)
        can = (SQUARE * 10).to(dtype)
        R_gt = torch.stack([axis_angle([1.0, 0, 0], 0.2), axis_angle([0, 0, 1.0], 1.0)]).to(dtype)
        R_pred = torch.stack([axis_angle([1.0, 0, 0], 0.5), axis_angle([0, 0, 1.0], 1.3)]).to(dtype)
        mesh = can @ R_pred.mT + torch.randn(2, 4, 3, generator=g).to(dtype)
        shapes = [(2, 1, 8, 8), (2, 1, 4, 4), (2, 1, 2, 2)]
        out = {
            "masks": [torch.randn(s, generator=g).to(dtype) for s in shapes],
            "heatmaps": [torch.randn(s, generator=g).to(dtype) for s in shapes],
            "mesh": mesh,
            "R_a": R_pred,
        }
        tgt = {
            "masks": [torch.rand(s, generator=g).to(dtype) for s in shapes],
            "heatmaps": [torch.rand(s, generator=g).to(dtype) for s in shapes],
            "R_a": R_gt,
        }
        return can, out, tgt

    def test_combination(self):
        can, out, tgt = self._inputs()
        loss = MeshPoseLoss(
            can,
            EDGES,
            14.0,
            lambda_s=0.5,
            lambda_g=2.0,
            lambda_p=3.0,
            lambda_v=1.5,
            lambda_e=0.1,
            lambda_l=0.7,
            lambda_m=2.0,
            lambda_c=0.25,
        )
        res = loss(out, tgt)
        gt = can @ tgt["R_a"].mT
        l_v = vertex_loss(out["mesh"], gt, 14.0)
        l_e = edge_loss(out["mesh"], gt, EDGES, 14.0)
        l_l = laplacian_loss(out["mesh"], gt, EDGES, 14.0)
        l_a = rotation_loss(out["R_a"], tgt["R_a"])
        l_s = localizer_loss(out["masks"], out["heatmaps"], tgt["masks"], tgt["heatmaps"], 2.0, 0.25)
        expected = 0.5 * l_s + 2.0 * (1.5 * l_v + 0.1 * l_e + 0.7 * l_l) + 3.0 * l_a
        torch.testing.assert_close(res["loss"], expected.mean())
        torch.testing.assert_close(res["L_a"], l_a.mean())
        torch.testing.assert_close(res["L_s"], l_s.mean())
        torch.testing.assert_close(res["L_s"], 2.0 * res["L_m"] + 0.25 * res["L_c"])
        assert res["symmetry"].tolist() == [0, 0]

    def test_auxiliary_rotation_head(self):
        can, out, tgt = self._inputs()
        R_head = torch.stack([axis_angle([0, 1.0, 0], 0.7), axis_angle([1.0, 1, 0], 2.0)]).float()
        base = MeshPoseLoss(can, EDGES, 14.0)(out, tgt)
        assert base["L_r"].item() == 0.0  # no head output
        res = MeshPoseLoss(can, EDGES, 14.0, lambda_r=2.5)({**out, "R_head": R_head}, tgt)
        l_r = rotation_loss(R_head, tgt["R_a"])
        torch.testing.assert_close(res["L_r"], l_r.mean())
        torch.testing.assert_close(res["loss"], base["loss"] + 2.5 * l_r.mean())
        torch.testing.assert_close(res["L_a"], base["L_a"])
        # with a symmetry, L_r takes the nearer ground truth, as L_a does
        half = torch.eye(4, dtype=can.dtype)
        half[:2, :2] = -half[:2, :2]  # a half turn about z
        sym = MeshPoseLoss(can, EDGES, 14.0, symmetries=half[None], lambda_r=1.0)
        turned = tgt["R_a"] @ half[:3, :3]
        res = sym({**out, "R_head": turned}, tgt)
        assert res["L_r"].item() < 1e-3
        with pytest.raises(ValueError, match=r"outputs\['R_head'\]"):
            sym({**out, "R_head": turned[:1]}, tgt)

    def test_paper_defaults(self):
        can = self._inputs()[0]
        w = MeshPoseLoss(can, EDGES, 14.0).weights
        assert w == {
            "lambda_s": 1.0,
            "lambda_g": 1.0,
            "lambda_p": 5.0,
            "lambda_v": 1.0,
            "lambda_e": 1.0,
            "lambda_l": 1.0,
            "lambda_m": 1.0,
            "lambda_c": 1.0,
            "lambda_r": 0.0,
        }

    def test_bad_input(self):
        can, out, tgt = self._inputs()
        with pytest.raises(ValueError, match="diameter: expected > 0"):
            MeshPoseLoss(can, EDGES, 0.0)
        with pytest.raises(ValueError, match=r"edges: expected vertex indices in \[0, 4\)"):
            MeshPoseLoss(can, torch.tensor([[0, 9]]), 1.0)
        with pytest.raises(ValueError, match="heatmap_reduction"):
            MeshPoseLoss(can, EDGES, 1.0, heatmap_reduction="max")
        loss = MeshPoseLoss(can, EDGES, 1.0)
        with pytest.raises(ValueError, match=r"outputs\['mesh'\]: expected shape \(B, 4, 3\)"):
            loss(dict(out, mesh=torch.zeros(2, 5, 3)), tgt)
        with pytest.raises(ValueError, match=r"targets\['R_a'\]: expected shape \(2, 3, 3\)"):
            loss(out, dict(tgt, R_a=torch.zeros(1, 3, 3)))
