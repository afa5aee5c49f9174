"""Training losses of the pose network (paper sections 3.1-3.3).

    L   = lambda_s L_s + lambda_g L_g + lambda_p L_a (+ lambda_r L_r)
    L_s = sum_i (lambda_m L_m^(i) + lambda_c L_c^(i)) / 2^i           (localizer, 3 scales)
    L_g = lambda_v L_v + lambda_e L_e + lambda_l L_l                   (mesh)
    L_a = arcsin(||R^_a - R_a||_F / (2 sqrt 2))                        (allocentric rotation)
    L_r = the same of the GraphCNN's auxiliary rotation head, where it has one (not in the paper)

Mesh losses are the paper's formulas (eqs. 4-6) averaged instead of summed and made unitless, so
that their size depends neither on the object's size nor on the mesh's resolution, and so that the
paper's weights lambda_v = lambda_e = lambda_l = 1 balance them: L_v and L_l are divided by V d^2
(d the object's diameter, the network's internal unit: a squared position error in diameters);
L_e by E d^2 l^2, with l^2 the mean squared ground-truth edge length, so that for small errors
L_e ~ 4 (delta l / d)^2, on the scale of L_v (dividing by d^4 instead would make it ~(l / d)^2 ~
1/1000 times smaller, i.e. inert). Every function returns one value per sample, shape (B,);
:class:`MeshPoseLoss` averages over the batch.

Symmetric objects: for a symmetry x -> S_r x + t_s of the model (model frame, mm), the ground truth
(V, R_a) has the equivalent ground truth V_s = (V_can S_r^T + t_s) R_a^T, R_a,s = R_a S_r (with t_s
= 0 this is V @ (R_a S_r)^T). L_v and L_a take the minimum over the symmetry set (the identity is
always included); L_l uses the ground truth that minimises L_v; L_e does not depend on the choice.
Gradients flow through the minimum (to the chosen ground truth). The L_v minimum is found in closed
form (:func:`closest_symmetry`), so that hundreds of symmetries (a discretised continuous one) cost
little.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from pymeshpose._checks import check_same, check_tensor

# arcsin'(1) is infinite: the argument is clamped just below 1 (rotation errors above ~179.8 degrees
# then get no gradient, which only matters on a set of measure zero)
_ARCSIN_MAX = 1.0 - 1e-6


def mask_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_m: binary cross-entropy of the mask logits, averaged over the pixels of each sample.

    Args:
        logits: (B, 1, H, W) float, mask logits (the mask probability is sigmoid(logits)).
        target: (B, 1, H, W) float in [0, 1] (soft targets allowed), same dtype.

    Returns:
        (B,) float.
    """
    return F.binary_cross_entropy_with_logits(logits, target, reduction="none").flatten(1).mean(1)


def heatmap_loss(pred: torch.Tensor, target: torch.Tensor, reduction: str = "sum") -> torch.Tensor:
    """L_c: squared error of the centroid heatmap, summed ("sum", the paper's equation) or averaged
    ("mean") over the pixels of each sample.

    Args:
        pred: (B, 1, H, W) float.
        target: (B, 1, H, W) float, same dtype.
        reduction: "sum" or "mean" over pixels.

    Returns:
        (B,) float.
    """
    sq = ((pred - target) ** 2).flatten(1)
    if reduction == "sum":
        return sq.sum(1)
    if reduction == "mean":
        return sq.mean(1)
    raise ValueError(f"reduction: expected 'sum' or 'mean', got {reduction!r}")


def _localizer_terms(
    mask_logits: list[torch.Tensor],
    heatmaps: list[torch.Tensor],
    gt_masks: list[torch.Tensor],
    gt_heatmaps: list[torch.Tensor],
    heatmap_reduction: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    # (sum_i L_m^(i) / 2^i, sum_i L_c^(i) / 2^i), each (B,)
    lists = {"mask_logits": mask_logits, "heatmaps": heatmaps, "gt_masks": gt_masks, "gt_heatmaps": gt_heatmaps}
    n = len(mask_logits) if isinstance(mask_logits, (list, tuple)) else 0
    for name, value in lists.items():
        if not isinstance(value, (list, tuple)) or len(value) != n or n == 0:
            got = f"{len(value)} items" if isinstance(value, (list, tuple)) else type(value).__name__
            raise ValueError(f"{name}: expected a non-empty list with one tensor per scale ({n}), got {got}")
    l_m, l_c = 0, 0
    for i in range(n):
        check_tensor(mask_logits[i], f"mask_logits[{i}]", shape=("B", 1, "H", "W"))
        shape = tuple(mask_logits[i].shape)
        for name in ("heatmaps", "gt_masks", "gt_heatmaps"):
            check_tensor(lists[name][i], f"{name}[{i}]", shape=shape)
        l_m = l_m + mask_loss(mask_logits[i], gt_masks[i]) / 2**i
        l_c = l_c + heatmap_loss(heatmaps[i], gt_heatmaps[i], heatmap_reduction) / 2**i
    return l_m, l_c


def localizer_loss(
    mask_logits: list[torch.Tensor],
    heatmaps: list[torch.Tensor],
    gt_masks: list[torch.Tensor],
    gt_heatmaps: list[torch.Tensor],
    lambda_m: float = 1.0,
    lambda_c: float = 1.0,
    heatmap_reduction: str = "sum",
) -> torch.Tensor:
    """L_s = sum_i (lambda_m L_m^(i) + lambda_c L_c^(i)) / 2^i over the scales i (paper eq. 1).

    Args:
        mask_logits, heatmaps: lists of (B, 1, S / 2^i, S / 2^i) float predictions, scale 0 first.
        gt_masks, gt_heatmaps: the targets, same shapes (see
            :func:`pymeshpose.models.localizer.localizer_targets`).
        lambda_m, lambda_c: the weights of the mask and heatmap terms.
        heatmap_reduction: see :func:`heatmap_loss`.

    Returns:
        (B,) float.
    """
    l_m, l_c = _localizer_terms(mask_logits, heatmaps, gt_masks, gt_heatmaps, heatmap_reduction)
    return lambda_m * l_m + lambda_c * l_c


def _diameter(diameter, ref: torch.Tensor) -> torch.Tensor:
    d = torch.as_tensor(diameter, dtype=ref.dtype, device=ref.device)
    if d.dim() > 1 or (d.dim() == 1 and d.shape[0] != ref.shape[0]) or not bool((d > 0).all()):
        raise ValueError(f"diameter: expected a positive scalar or (B,) tensor, got {diameter!r}")
    return d.reshape(-1, 1, 1) if d.dim() == 1 else d


def _check_meshes(pred: torch.Tensor, gt: torch.Tensor) -> None:
    check_tensor(pred, "pred", shape=("B", "V", 3))
    check_tensor(gt, "gt", shape=tuple(pred.shape))
    check_same(pred, "pred", gt=gt)


def _check_edges(edges: torch.Tensor, num_vertices: int) -> None:
    check_tensor(edges, "edges", shape=("E", 2), dtypes=(torch.int64,))
    if edges.numel() and (int(edges.min()) < 0 or int(edges.max()) >= num_vertices):
        raise ValueError(
            f"edges: expected vertex indices in [0, {num_vertices}), got [{int(edges.min())}, {int(edges.max())}]"
        )


def vertex_loss(pred: torch.Tensor, gt: torch.Tensor, diameter) -> torch.Tensor:
    """L_v = 1/V sum_i ||V^_i - V_i||^2 / d^2.

    Args:
        pred: (B, V, 3) float, predicted vertices, mm.
        gt: (B, V, 3) float, ground-truth vertices, mm, same frame.
        diameter: d, the object's diameter, mm: a float, () or (B,) tensor.

    Returns:
        (B,) float.
    """
    _check_meshes(pred, gt)
    d = _diameter(diameter, pred)
    return (((pred - gt) / d) ** 2).sum(-1).mean(-1)


def edge_loss(pred: torch.Tensor, gt: torch.Tensor, edges: torch.Tensor, diameter) -> torch.Tensor:
    """L_e = 1/E sum_{(i, k) in edges} (||V^_i - V^_k||^2 - ||V_i - V_k||^2)^2 / (d^2 l^2),
    l^2 = 1/E sum_{(i, k) in edges} ||V_i - V_k||^2 (module docstring).

    The paper sums over every vertex and its neighbours, i.e. twice over each undirected edge; the
    mean over directed edges equals the mean over undirected ones.

    Args:
        pred, gt: (B, V, 3) float, mm.
        edges: (E, 2) int64, the undirected edges, each once.
        diameter: d, mm (float, () or (B,)).

    Returns:
        (B,) float (0 when there are no edges).
    """
    _check_meshes(pred, gt)
    _check_edges(edges, pred.shape[1])
    d = _diameter(diameter, pred)
    p, g = pred / d, gt / d
    if edges.shape[0] == 0:
        return pred.new_zeros(pred.shape[0])
    lp = ((p[:, edges[:, 0]] - p[:, edges[:, 1]]) ** 2).sum(-1)
    lg = ((g[:, edges[:, 0]] - g[:, edges[:, 1]]) ** 2).sum(-1)
    # in diameter units (lp - lg)^2 / mean(lg) is the formula above
    return ((lp - lg) ** 2).mean(-1) / lg.mean(-1).clamp(min=torch.finfo(lg.dtype).tiny)


def laplacian_loss(pred: torch.Tensor, gt: torch.Tensor, edges: torch.Tensor, diameter) -> torch.Tensor:
    """L_l = 1/V sum_i ||D_i - 1/|N(i)| sum_{k in N(i)} D_k||^2 / d^2,  D = V^ - V (paper eq. 6).

    N(i) are the neighbours of vertex i along ``edges``; a vertex without neighbours contributes
    ||D_i||^2.

    Args:
        pred, gt: (B, V, 3) float, mm.
        edges: (E, 2) int64, the undirected edges, each once.
        diameter: d, mm (float, () or (B,)).

    Returns:
        (B,) float.
    """
    _check_meshes(pred, gt)
    _check_edges(edges, pred.shape[1])
    d = _diameter(diameter, pred)
    diff = (pred - gt) / d
    i, k = edges[:, 0], edges[:, 1]
    total = torch.zeros_like(diff).index_add_(1, i, diff[:, k]).index_add_(1, k, diff[:, i])
    degree = torch.zeros(pred.shape[1], dtype=pred.dtype, device=pred.device)
    degree.index_add_(0, i, torch.ones_like(i, dtype=pred.dtype)).index_add_(0, k, torch.ones_like(k, dtype=pred.dtype))
    lap = diff - total / degree.clamp(min=1).reshape(1, -1, 1)
    return (lap**2).sum(-1).mean(-1)


def rotation_loss(R_pred: torch.Tensor, R_gt: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """L_a = arcsin(||R^ - R||_F / (2 sqrt 2)), = theta / 2 for a rotation error of angle theta.

    The Frobenius norm is computed as x / sqrt(x + eps), x = sum (R^ - R)^2: a smooth norm whose
    gradient with respect to R^ has norm <= 1.1 everywhere and is 0 at zero error (the plain norm's
    is 0 / 0 there), and which is off the exact norm by less than eps / (2 sqrt x) elsewhere.
    The arcsin argument is clamped to [0, 1 - 1e-6] so that the gradient is finite at 180 degrees.

    Args:
        R_pred: (B, 3, 3) float, predicted rotation matrices.
        R_gt: (B, 3, 3) float, ground-truth rotation matrices, same dtype.
        eps: the smoothing of the norm, squared units of R (its effect is below sqrt(eps)).

    Returns:
        (B,) float, radians / 2 (in [0, pi / 2]).
    """
    check_tensor(R_pred, "R_pred", shape=("B", 3, 3))
    check_tensor(R_gt, "R_gt", shape=tuple(R_pred.shape))
    check_same(R_pred, "R_pred", R_gt=R_gt)
    x = ((R_pred - R_gt) ** 2).sum((-2, -1))
    norm = x / torch.sqrt(x + eps)
    return torch.asin((norm / (2 * math.sqrt(2))).clamp(0.0, _ARCSIN_MAX))


def symmetric_ground_truth(
    canonical: torch.Tensor, R_a: torch.Tensor, symmetries: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ground truth equivalent under the object's symmetries, the identity first.

    V_s = (V_can S_r^T + t_s) R_a^T and R_a,s = R_a S_r for each symmetry [S_r t_s; 0 1].

    Args:
        canonical: (V, 3) float, the canonical (model-frame) vertices V_can, mm.
        R_a: (B, 3, 3) float, the ground-truth allocentric rotations.
        symmetries: (S, 4, 4) float, model-frame symmetry transformations (mm), or None; an identity
            among them is harmless (it is counted twice).

    Returns:
        ``(vertices, rotations)``: (B, S + 1, V, 3) mm and (B, S + 1, 3, 3).
    """
    check_tensor(canonical, "canonical", shape=("V", 3))
    check_tensor(R_a, "R_a", shape=("B", 3, 3))
    check_same(canonical, "canonical", R_a=R_a)
    eye = torch.eye(4, dtype=canonical.dtype, device=canonical.device).unsqueeze(0)
    if symmetries is None:
        sym = eye
    else:
        check_tensor(symmetries, "symmetries", shape=("S", 4, 4))
        check_same(canonical, "canonical", symmetries=symmetries)
        sym = torch.cat([eye, symmetries], 0)
    sr, ts = sym[:, :3, :3], sym[:, :3, 3]
    moved = canonical.unsqueeze(0) @ sr.mT + ts.unsqueeze(1)  # (S, V, 3), model frame
    vertices = moved.unsqueeze(0) @ R_a.mT.unsqueeze(1)
    rotations = R_a.unsqueeze(1) @ sr.unsqueeze(0)
    return vertices, rotations


@torch.no_grad()
def closest_symmetry(
    mesh: torch.Tensor, canonical: torch.Tensor, R_a: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """For each sample, the transform s whose ground truth V_s = (V_can S_r^T + t_s) R_a^T is nearest
    to ``mesh`` (smallest sum of squared vertex distances, i.e. smallest L_v).

    Costs O(B V + B S) instead of the O(B S V) of comparing every V_s: with q_i = R_a^T p_i,
    A = sum_i q_i c_i^T and m = sum_i q_i,

        sum_i ||p_i - R_a (S_r c_i + t_s)||^2 = const - 2 <S_r, A> - 2 m . t_s
                                                + 2 t_s . S_r sum_i c_i + V ||t_s||^2,

    evaluated in float64. Not differentiable (a selection).

    Args:
        mesh: (B, V, 3) float, predicted vertices p_i, mm.
        canonical: (V, 3) float, V_can, mm.
        R_a: (B, 3, 3) float, ground-truth allocentric rotations.
        transforms: (S, 4, 4) float, the candidate model-frame transforms (include the identity).

    Returns:
        (B,) int64 indices into ``transforms``.
    """
    p, c, r, t4 = (x.detach().to(torch.float64) for x in (mesh, canonical, R_a, transforms))
    sr, ts = t4[:, :3, :3], t4[:, :3, 3]
    q = p @ r  # rows q_i = R_a^T p_i
    a = q.mT @ c  # (B, 3, 3) = sum_i q_i c_i^T
    m = q.sum(1)  # (B, 3)
    csum = c.sum(0)  # (3,)
    cost = (
        -2 * torch.einsum("sjk,bjk->bs", sr, a)
        - 2 * m @ ts.T
        + (2 * (ts * (sr @ csum)).sum(-1) + c.shape[0] * (ts**2).sum(-1)).unsqueeze(0)
    )
    return cost.argmin(dim=1)


def _nearest_rotation_loss(R_pred: torch.Tensor, gt_rotations: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3) predictions, (B, S, 3, 3) equivalent ground truths -> (B,) the smallest rotation_loss."""
    b, n = gt_rotations.shape[:2]
    per = rotation_loss(
        R_pred.unsqueeze(1).expand(b, n, 3, 3).reshape(b * n, 3, 3),
        gt_rotations.to(R_pred.dtype).reshape(b * n, 3, 3),
    )
    return per.reshape(b, n).min(dim=1).values


class MeshPoseLoss(nn.Module):
    """The total training loss L of :class:`pymeshpose.models.posenet.MeshPoseNet` (paper eq. 9).

    Default weights are the paper's (section 4): lambda_s = lambda_g = 1 and the pose weight 5.0,
    which the paper's implementation details call "lambda_l = 5.0"; as lambda_l already names the
    Laplacian weight (1.0, section 3.2), we read it as lambda_p, the weight of L_a in eq. 9.

    Args:
        canonical: (V, 3) float, the canonical output-mesh vertices V_can (model frame, mm).
        edges: (E, 2) int64, the output mesh's undirected edges, each once.
        diameter: the object's diameter d, mm.
        symmetries: (S, 4, 4) float model-frame symmetries of the object (mm), or None.
        lambda_s, lambda_g, lambda_p: weights of L_s, L_g and L_a.
        lambda_v, lambda_e, lambda_l: weights of L_v, L_e and L_l inside L_g.
        lambda_m, lambda_c: weights of L_m and L_c inside L_s.
        heatmap_reduction: "sum" (paper) or "mean" over the pixels in L_c.
        lambda_r: weight of L_r, the rotation loss of the outputs' "R_head" (the auxiliary head of
            :class:`pymeshpose.models.graphcnn.GraphCNN`), minimum over the symmetry set like L_a;
            L_r is 0 where the outputs have no "R_head".
    """

    def __init__(
        self,
        canonical: torch.Tensor,
        edges: torch.Tensor,
        diameter: float,
        symmetries: torch.Tensor | None = None,
        lambda_s: float = 1.0,
        lambda_g: float = 1.0,
        lambda_p: float = 5.0,
        lambda_v: float = 1.0,
        lambda_e: float = 1.0,
        lambda_l: float = 1.0,
        lambda_m: float = 1.0,
        lambda_c: float = 1.0,
        heatmap_reduction: str = "sum",
        lambda_r: float = 0.0,
    ):
        super().__init__()
        check_tensor(canonical, "canonical", shape=("V", 3), finite=True)
        _check_edges(edges, canonical.shape[0])
        if not float(diameter) > 0:
            raise ValueError(f"diameter: expected > 0, got {diameter}")
        if heatmap_reduction not in ("sum", "mean"):
            raise ValueError(f"heatmap_reduction: expected 'sum' or 'mean', got {heatmap_reduction!r}")
        self.register_buffer("canonical", canonical.clone())
        self.register_buffer("edges", edges.clone())
        if symmetries is not None:
            check_tensor(symmetries, "symmetries", shape=("S", 4, 4), finite=True)
            symmetries = symmetries.to(canonical.dtype).clone()
        self.register_buffer("symmetries", symmetries)
        self.diameter = float(diameter)
        self.weights = {
            "lambda_s": lambda_s,
            "lambda_g": lambda_g,
            "lambda_p": lambda_p,
            "lambda_v": lambda_v,
            "lambda_e": lambda_e,
            "lambda_l": lambda_l,
            "lambda_m": lambda_m,
            "lambda_c": lambda_c,
            "lambda_r": lambda_r,
        }
        self.heatmap_reduction = heatmap_reduction

    def _symmetry_set(self) -> torch.Tensor:
        eye = torch.eye(4, dtype=self.canonical.dtype, device=self.canonical.device).unsqueeze(0)
        return eye if self.symmetries is None else torch.cat([eye, self.symmetries], 0)

    def forward(self, outputs: dict, targets: dict) -> dict[str, torch.Tensor]:
        """Computes L and its parts.

        Args:
            outputs: :meth:`MeshPoseNet.forward`'s dict: "masks", "heatmaps" (lists of 3 tensors
                (B, 1, S / 2^i, S / 2^i)), "mesh" (B, V, 3) mm allocentric, "R_a" (B, 3, 3),
                optionally "R_head" (B, 3, 3).
            targets: "masks", "heatmaps" (same shapes, from
                :func:`~pymeshpose.models.localizer.localizer_targets`) and "R_a" (B, 3, 3), the
                ground-truth allocentric rotation R_c^T R.

        Returns:
            dict of () tensors, batch means: "loss" (L), "L_s", "L_m", "L_c", "L_g", "L_v", "L_e",
            "L_l", "L_a", "L_r"; and "symmetry" (B,) int64, the index of the ground truth L_v chose
            (0 = the annotated one, s = ``symmetries[s - 1]``). L_m and L_c are the scale-weighted
            sums sum_i L^(i) / 2^i, without lambda_m / lambda_c.
        """
        w = self.weights
        mesh, R_a = outputs["mesh"], outputs["R_a"]
        R_gt = targets["R_a"]
        check_tensor(mesh, "outputs['mesh']", shape=("B", self.canonical.shape[0], 3))
        check_tensor(R_gt, "targets['R_a']", shape=(mesh.shape[0], 3, 3))
        sym = self._symmetry_set()
        choice = closest_symmetry(mesh, self.canonical, R_gt, sym)
        sr, ts = sym[choice, :3, :3], sym[choice, :3, 3]  # (B, 3, 3), (B, 3)
        chosen = ((self.canonical.unsqueeze(0) @ sr.mT + ts.unsqueeze(1)) @ R_gt.to(sym.dtype).mT).to(mesh.dtype)
        l_v = vertex_loss(mesh, chosen, self.diameter)
        l_e = edge_loss(mesh, chosen, self.edges, self.diameter)
        l_l = laplacian_loss(mesh, chosen, self.edges, self.diameter)
        gt_rotations = R_gt.to(sym.dtype).unsqueeze(1) @ sym[:, :3, :3].unsqueeze(0)  # (B, S + 1, 3, 3)
        l_a = _nearest_rotation_loss(R_a, gt_rotations)
        if "R_head" in outputs:
            check_tensor(outputs["R_head"], "outputs['R_head']", shape=(R_a.shape[0], 3, 3))
            l_r = _nearest_rotation_loss(outputs["R_head"], gt_rotations)
        else:
            l_r = torch.zeros_like(l_a)
        l_m, l_c = _localizer_terms(
            outputs["masks"], outputs["heatmaps"], targets["masks"], targets["heatmaps"], self.heatmap_reduction
        )
        l_s = w["lambda_m"] * l_m + w["lambda_c"] * l_c
        l_g = w["lambda_v"] * l_v + w["lambda_e"] * l_e + w["lambda_l"] * l_l
        loss = w["lambda_s"] * l_s + w["lambda_g"] * l_g + w["lambda_p"] * l_a + w["lambda_r"] * l_r
        parts = {
            "L_s": l_s,
            "L_m": l_m,
            "L_c": l_c,
            "L_g": l_g,
            "L_v": l_v,
            "L_e": l_e,
            "L_l": l_l,
            "L_a": l_a,
            "L_r": l_r,
        }
        result = {"loss": loss.mean()}
        result.update({k: t.mean() for k, t in parts.items()})
        result["symmetry"] = choice
        return result
