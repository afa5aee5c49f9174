"""Pose-conditioned mesh reconstruction: CNN encoder -> latent vector -> hierarchical GraphCNN.

Paper section 3.2. The ROI image, the predicted mask and centroid heatmap (3 + 1 + 1 channels) are
encoded by strided convolutions into a latent vector z; a linear layer turns z into a signal
f in R^{V_{L-1} x D} on the coarsest level of the object's mesh hierarchy; Chebyshev graph
convolutions (:class:`pymeshpose.nn.ChebConv`, K = 3 by default) interleaved with up-sampling
x_l = U_l x_{l+1} (:func:`pymeshpose.ops.sparse_mm`) carry it to the output mesh (level 0), where a
last ChebConv gives the 3D position of every vertex:

    f_{L-1} = elu(W z + b)                           (V_{L-1}, D_0)
    h_l     = elu(ChebConv_l(f_l, L~_l)),    f_{l-1} = U_{l-1} h_l       for l = L-1 .. 0
    V^      = d * ChebConv_out(h_0, L~_0)            (V_0, 3), mm

The decoder's activations are ELUs (as in COMA, the convolutional mesh autoencoder) and the latent
vector z is linear: with ReLUs, training on LM-O's ape twice ended with every unit of a layer
negative for every input (the latent vector once; the finest level's hidden layer once, within
an epoch of the rotation loss's full weight), so that the network predicted one constant mesh, a
single point in the second case, and no gradient could bring it back. An ELU's gradient is never 0.

The network predicts vertices in units of the object's diameter d (V^ / d is what the layers see);
:class:`GraphCNN` returns millimetres, in the allocentric frame of
:mod:`pymeshpose.models.posenet` (the canonical mesh rotated by R_a, model origin at 0).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from pymeshpose._checks import check_tensor
from pymeshpose.geometry.rotations import rotation_6d_to_matrix
from pymeshpose.graph.laplacian import csr_arrays
from pymeshpose.models._blocks import conv_bn_relu, fuse_batchnorm
from pymeshpose.nn import ChebConv
from pymeshpose.ops import sparse_mm
from pymeshpose.ops.chebconv import _cheb_conv_trusted
from pymeshpose.ops.sparse_mm import _sparse_mm_trusted


class _CsrBuffer(nn.Module):
    """A constant sparse CSR matrix kept as three dense buffers, so that ``.to()``, ``.double()`` and
    the state dict handle it like any tensor; :meth:`matrix` rebuilds the CSR tensor (no copy)."""

    def __init__(self, matrix: torch.Tensor, name: str, dtype: torch.dtype):
        super().__init__()
        indptr, indices, values = csr_arrays(matrix, name)
        self.shape = tuple(matrix.shape)
        self.register_buffer("indptr", indptr)
        self.register_buffer("indices", indices)
        self.register_buffer("values", values.to(dtype))

    def matrix(self) -> torch.Tensor:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
            return torch.sparse_csr_tensor(
                self.indptr, self.indices, self.values, size=self.shape, check_invariants=False
            )


class MeshEncoder(nn.Module):
    """Strided 3x3 convolutions (BN, ReLU), flattened into a linear layer: (B, C, S, S) -> (B, latent).

    Args:
        in_channels: input channels (5: RGB, mask, heatmap).
        in_size: input side S, a multiple of 2^len(widths).
        widths: channels of the stride-2 stages; the last map is (S / 2^len(widths))^2 x widths[-1].
        latent: size of the output vector.
    """

    def __init__(
        self,
        in_channels: int = 5,
        in_size: int = 128,
        widths: Sequence[int] = (16, 32, 64, 128, 256),
        latent: int = 256,
    ):
        super().__init__()
        n = len(widths)
        if n < 1 or int(in_size) <= 0 or int(in_size) % 2**n:
            raise ValueError(f"in_size: expected a positive multiple of 2^len(widths) = {2**n}, got {in_size}")
        self.in_size = int(in_size)
        chans = [in_channels, *widths]
        self.convs = nn.Sequential(*(conv_bn_relu(chans[i], chans[i + 1], 3, 2) for i in range(n)))
        side = self.in_size // 2**n
        self.fc = nn.Linear(widths[-1] * side * side, latent)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, S, S) float -> (B, latent) float.

        The latent vector is linear (no ReLU; module docstring): as a ReLU it died in training on
        LM-O's ape, 96% of its units negative for every input.
        """
        return self.fc(self.convs(x).flatten(1))


class MeshDecoder(nn.Module):
    """Latent vector -> vertex positions (in diameters) on the output mesh, by a hierarchical GraphCNN.

    Args:
        laplacians: per level, finest first, the scaled Laplacian L~_l, sparse CSR (V_l, V_l)
            (:attr:`MeshHierarchy.laplacians`).
        upsample: per level l < L - 1, U_l, sparse CSR (V_l, V_{l+1}) (:attr:`MeshHierarchy.upsample`).
        latent: size of the input vector.
        hidden: feature channels per level, coarsest first (one entry per level).
        K: Chebyshev order of every graph convolution.
        dtype: dtype of the parameters and operators.
    """

    def __init__(
        self,
        laplacians: Sequence[torch.Tensor],
        upsample: Sequence[torch.Tensor],
        latent: int = 256,
        hidden: Sequence[int] = (64, 64, 32),
        K: int = 3,
        dtype: torch.dtype = torch.float32,
    ):
        super().__init__()
        levels = len(laplacians)
        if levels < 1 or len(upsample) != levels - 1:
            raise ValueError(
                f"upsample: expected {max(levels - 1, 0)} matrices for {levels} Laplacians, got {len(upsample)}"
            )
        if len(hidden) != levels:
            raise ValueError(f"hidden: expected one channel count per level ({levels}), got {tuple(hidden)}")
        sizes = [int(lap.shape[0]) for lap in laplacians]
        for l, u in enumerate(upsample):
            if tuple(u.shape) != (sizes[l], sizes[l + 1]):
                raise ValueError(f"upsample[{l}]: expected shape ({sizes[l]}, {sizes[l + 1]}), got {tuple(u.shape)}")
        self.num_vertices = tuple(sizes)
        self.laplacians = nn.ModuleList(_CsrBuffer(lap, f"laplacians[{l}]", dtype) for l, lap in enumerate(laplacians))
        self.upsample = nn.ModuleList(_CsrBuffer(u, f"upsample[{l}]", dtype) for l, u in enumerate(upsample))
        self.hidden = tuple(int(h) for h in hidden)
        self.fc = nn.Linear(latent, sizes[-1] * self.hidden[0], dtype=dtype)
        # convs[j] works on level L-1-j
        chans = [self.hidden[0], *self.hidden]
        self.convs = nn.ModuleList(ChebConv(chans[j], chans[j + 1], K).to(dtype) for j in range(levels))
        self.out = ChebConv(self.hidden[-1], 3, K).to(dtype)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) float -> (B, V_0, 3) float, vertex positions in units of the object's diameter."""
        if not torch.is_grad_enabled() and z.device.type == "cpu" and z.dtype == self.fc.weight.dtype:
            return self._forward_inference(z)
        levels = len(self.num_vertices)
        f = F.elu(self.fc(z)).reshape(z.shape[0], self.num_vertices[-1], self.hidden[0])
        for j, conv in enumerate(self.convs):
            l = levels - 1 - j
            f = F.elu(conv(f, self.laplacians[l].matrix()))
            if l > 0:
                f = sparse_mm(self.upsample[l - 1].matrix(), f)
        return self.out(f, self.laplacians[0].matrix())

    def _forward_inference(self, z: torch.Tensor) -> torch.Tensor:
        # The same computation straight on the C++ kernels: the operators and parameters are this
        # module's own, valid by construction, so the per-call checks of the public ops (a NaN test
        # of every constant operand) and the sparse-tensor wrapping are skipped. That overhead was
        # half of the decoder's time at batch 1 (3.9 -> 1.9 ms, 1 thread, loaded machine).
        levels = len(self.num_vertices)
        f = F.elu(self.fc(z)).reshape(z.shape[0], self.num_vertices[-1], self.hidden[0])
        for j, conv in enumerate(self.convs):
            l = levels - 1 - j
            lap = self.laplacians[l]
            f = F.elu(_cheb_conv_trusted(lap.indptr, lap.indices, lap.values, f, conv.weight, conv.bias), inplace=True)
            if l > 0:
                up = self.upsample[l - 1]
                f = _sparse_mm_trusted(up.indptr, up.indices, up.values, up.shape[0], f)
        lap = self.laplacians[0]
        return _cheb_conv_trusted(lap.indptr, lap.indices, lap.values, f, self.out.weight, self.out.bias)


class GraphCNN(nn.Module):
    """The mesh-reconstruction stage: (ROI image, mask, heatmap) -> allocentric mesh in mm.

    Args:
        laplacians, upsample: the mesh hierarchy's operators (see :class:`MeshDecoder`).
        diameter: the object's diameter d, mm (the network's internal unit).
        in_size: ROI side S.
        encoder_widths: channels of the encoder's stride-2 stages.
        latent: size of the latent vector.
        hidden: GraphCNN channels per level, coarsest first.
        K: Chebyshev order.
        rotation_head: add :attr:`rotation_head`, a linear map from the latent vector to a 6D
            rotation (:func:`pymeshpose.geometry.rotation_6d_to_matrix`), for an auxiliary loss in
            training (:class:`pymeshpose.models.losses.MeshPoseLoss`'s ``lambda_r``), a direct
            rotation signal to the encoder meant to help the network leave the mean shape (its
            share on the duck was not separated from the learning rate's; docs/usage.md). The pose
            still comes from the mesh by Procrustes.
    """

    def __init__(
        self,
        laplacians: Sequence[torch.Tensor],
        upsample: Sequence[torch.Tensor],
        diameter: float,
        in_size: int = 128,
        encoder_widths: Sequence[int] = (16, 32, 64, 128, 256),
        latent: int = 256,
        hidden: Sequence[int] = (64, 64, 32),
        K: int = 3,
        rotation_head: bool = False,
    ):
        super().__init__()
        if not float(diameter) > 0:
            raise ValueError(f"diameter: expected > 0, got {diameter}")
        self.encoder = MeshEncoder(5, in_size, encoder_widths, latent)
        self.decoder = MeshDecoder(laplacians, upsample, latent, hidden, K)
        self.rotation_head = nn.Linear(latent, 6) if rotation_head else None
        self.register_buffer("diameter", torch.tensor(float(diameter)))

    @property
    def num_vertices(self) -> int:
        return self.decoder.num_vertices[0]

    def forward(self, images: torch.Tensor, masks: torch.Tensor, heatmaps: torch.Tensor) -> torch.Tensor:
        """Reconstructs the mesh.

        Args:
            images: (B, 3, S, S) float RGB in [0, 1], the ROI crops.
            masks: (B, 1, S, S) float in [0, 1], mask probabilities.
            heatmaps: (B, 1, S, S) float, centroid heatmaps.

        Returns:
            (B, V_0, 3) float, mm, the reconstructed vertices in the allocentric frame.
        """
        return self.decode(self.encode(images, masks, heatmaps))

    def encode(self, images: torch.Tensor, masks: torch.Tensor, heatmaps: torch.Tensor) -> torch.Tensor:
        """The latent vector z, (B, latent), of :meth:`forward`'s inputs."""
        s = self.encoder.in_size
        check_tensor(images, "images", shape=("B", 3, s, s))
        check_tensor(masks, "masks", shape=(images.shape[0], 1, s, s))
        check_tensor(heatmaps, "heatmaps", shape=(images.shape[0], 1, s, s))
        return self.encoder(torch.cat([images, masks, heatmaps], dim=1))

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, V_0, 3) mm, the allocentric mesh."""
        return self.decoder(z) * self.diameter

    def head_rotation(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, 3, 3), the auxiliary head's allocentric rotation (needs ``rotation_head``)."""
        if self.rotation_head is None:
            raise RuntimeError("head_rotation: this GraphCNN was built without rotation_head")
        return rotation_6d_to_matrix(self.rotation_head(z))

    def fuse_batchnorm(self) -> GraphCNN:
        """Folds the encoder's BatchNorm into its convolutions for inference (in place)."""
        self.eval()
        fuse_batchnorm(self)
        return self
