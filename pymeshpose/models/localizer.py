"""Fine object localization in the ROI: the object's mask and the heatmap of its projected centroid.

Paper section 3.1. An encoder-decoder predicts, at 3 scales (index i = 0, 1, 2 for the ROI size S,
S/2, S/4), a mask logit and a centroid heatmap; scale 0 is used at inference. The target heatmap is
a 2D Gaussian of peak 1 centred on the centroid's projection, sigma = 5 px at scale 0 and
sigma / 2^i at scale i.

ROI pixel coordinates follow OpenCV/BOP: u right, v down, the pixel in row i, column j has its
centre at (u, v) = (j, i). Scale i samples the same ROI with pixels 2^i times larger, so a point
(u, v) at scale 0 is at

    u_i = (u + 0.5) / 2^i - 0.5,    v_i = (v + 0.5) / 2^i - 0.5

at scale i (the geometry of 2^i x 2^i average pooling).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pymeshpose import _core
from pymeshpose._checks import batched, check_tensor
from pymeshpose.data.targets import NUM_SCALES, gaussian_heatmap, localizer_targets  # noqa: F401  (re-exported)
from pymeshpose.models._blocks import conv_bn_relu, fuse_batchnorm, separable_block

_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class Localizer(nn.Module):
    """Small U-Net: mask logits and centroid heatmaps at the ROI size, 1/2 and 1/4.

    Encoder: a full-resolution 3x3 conv, then strides 2, 4, 8, 16 (a plain 3x3 conv at stride 2,
    depthwise-separable blocks below). Decoder: at each finer level, a 1x1 projection of the coarser
    map is upsampled (bilinear) and added to the encoder's map of that level (a U-Net skip), then
    refined by one block; 1x1 heads at strides 4, 2, 1 give (mask logit, heatmap) per pixel.

    Args:
        in_size: ROI side S in pixels, a multiple of 16.
        widths: channels at strides 1, 2, 4, 8, 16.
    """

    def __init__(self, in_size: int = 128, widths: tuple[int, int, int, int, int] = (8, 16, 32, 64, 96)):
        super().__init__()
        if int(in_size) <= 0 or int(in_size) % 16:
            raise ValueError(f"in_size: expected a positive multiple of 16, got {in_size}")
        if len(widths) != 5:
            raise ValueError(f"widths: expected 5 channel counts (strides 1..16), got {widths}")
        self.in_size = int(in_size)
        self.register_buffer("mean", torch.tensor(_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).reshape(1, 3, 1, 1), persistent=False)
        w1, w2, w4, w8, w16 = widths
        self.enc1 = conv_bn_relu(3, w1)
        self.enc2 = nn.Sequential(conv_bn_relu(w1, w2, 3, 2), separable_block(w2, w2))
        self.enc4 = nn.Sequential(separable_block(w2, w4, 2), separable_block(w4, w4))
        self.enc8 = nn.Sequential(separable_block(w4, w8, 2), separable_block(w8, w8))
        self.enc16 = nn.Sequential(separable_block(w8, w16, 2), separable_block(w16, w16), separable_block(w16, w16))
        self.proj8 = nn.Conv2d(w16, w8, 1)
        self.proj4 = nn.Conv2d(w8, w4, 1)
        self.proj2 = nn.Conv2d(w4, w2, 1)
        self.proj1 = nn.Conv2d(w2, w1, 1)
        self.dec8 = separable_block(w8, w8)
        self.dec4 = separable_block(w4, w4)
        self.dec2 = separable_block(w2, w2)
        self.dec1 = conv_bn_relu(w1, w1)
        self.head4 = nn.Conv2d(w4, 2, 1)
        self.head2 = nn.Conv2d(w2, 2, 1)
        self.head1 = nn.Conv2d(w1, 2, 1)

    @staticmethod
    def _up_add(coarse: torch.Tensor, fine: torch.Tensor) -> torch.Tensor:
        return fine + F.interpolate(coarse, size=fine.shape[-2:], mode="bilinear", align_corners=False)

    def forward(self, images: torch.Tensor) -> dict[str, list[torch.Tensor]]:
        """Mask logits and centroid heatmaps at 3 scales.

        Args:
            images: (B, 3, S, S) float RGB in [0, 1], the ROI crops.

        Returns:
            dict with "masks" (mask logits) and "heatmaps", each a list of 3 tensors
            (B, 1, S / 2^i, S / 2^i), i = 0, 1, 2 (index 0: full resolution, used at inference).
        """
        check_tensor(images, "images", shape=("B", 3, self.in_size, self.in_size))
        x = (images - self.mean) / self.std
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e4 = self.enc4(e2)
        e8 = self.enc8(e4)
        e16 = self.enc16(e8)
        d8 = self.dec8(self._up_add(self.proj8(e16), e8))
        d4 = self.dec4(self._up_add(self.proj4(d8), e4))
        d2 = self.dec2(self._up_add(self.proj2(d4), e2))
        d1 = self.dec1(self._up_add(self.proj1(d2), e1))
        outs = [self.head1(d1), self.head2(d2), self.head4(d4)]
        return {"masks": [o[:, :1] for o in outs], "heatmaps": [o[:, 1:] for o in outs]}

    def fuse_batchnorm(self) -> Localizer:
        """Folds BatchNorm into the convolutions for inference (in place; the result is not trainable)."""
        self.eval()
        fuse_batchnorm(self)
        return self


def decode_centroid(heatmap: torch.Tensor, radius: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Sub-pixel peak of a centroid heatmap: argmax, then a weighted Gaussian fit around it.

    In the (2 radius + 1)^2 window centred on the argmax (pixels inside the map with a positive
    value), ln h(u, v) is fitted by a + b u + c v + d u^2 + e v^2 in the least-squares sense with
    weights h^2 (Guo's weighting, which evens out the noise of the logarithm); the peak is
    (-b / 2d, -c / 2e). The fit is exact on a sampled isotropic Gaussian and uses ~80 pixels, so it
    is robust to noise. Where the fit is not a maximum (d or e >= 0) or the window holds fewer than
    5 usable pixels, the argmax itself is returned; the offset from the argmax is clamped to
    [-radius, radius].

    Args:
        heatmap: (B, 1, H, W) float (or (1, H, W)).
        radius: the window's half side, pixels (about sigma of the target Gaussian).

    Returns:
        ``(uv, peak)``: (B, 2) (u, v) in pixels of ``heatmap`` (pixel centres at integers) and (B,)
        the heatmap's maximum (a confidence).

    CPU tensors without a gradient to compute run one C++ pass (cpp/models/centroid.cpp, the fit in
    double); otherwise PyTorch ops in the heatmap's dtype (differentiable). The two agree to the
    rounding of that dtype.
    """
    heatmap, squeeze = batched(heatmap, 4)
    check_tensor(heatmap, "heatmap", shape=("B", 1, "H", "W"))
    if not isinstance(radius, int) or radius < 1:
        raise ValueError(f"radius: expected an integer >= 1, got {radius!r}")
    b, _, h, w = heatmap.shape
    if h * w == 0:
        raise ValueError(f"heatmap: expected a non-empty map, got {h}x{w}")
    if heatmap.device.type == "cpu" and not (torch.is_grad_enabled() and heatmap.requires_grad):
        uv = torch.empty(b, 2, dtype=heatmap.dtype)
        peak = torch.empty(b, dtype=heatmap.dtype)
        _core.decode_centroid_forward(heatmap.detach()[:, 0].contiguous().numpy(), radius, uv.numpy(), peak.numpy())
    else:
        uv, peak = _decode_centroid_torch(heatmap, radius)
    if squeeze:
        return uv[0], peak[0]
    return uv, peak


def _decode_centroid_torch(heatmap: torch.Tensor, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The PyTorch path of :func:`decode_centroid` on a (B, 1, H, W) heatmap (any device, differentiable)."""
    b, _, h, w = heatmap.shape
    dtype, device = heatmap.dtype, heatmap.device
    peak, index = heatmap.reshape(b, -1).max(dim=1)
    row, col = index // w, index % w
    steps = torch.arange(-radius, radius + 1, device=device)
    dv, du = torch.meshgrid(steps, steps, indexing="ij")
    du, dv = du.reshape(1, -1), dv.reshape(1, -1)
    rows, cols = row.reshape(-1, 1) + dv, col.reshape(-1, 1) + du
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    values = heatmap.reshape(b, -1).gather(1, (rows.clamp(0, h - 1) * w + cols.clamp(0, w - 1)))
    usable = inside & (values > 0)
    weight = torch.where(usable, values, torch.zeros_like(values)) ** 2
    logs = torch.log(torch.where(usable, values, torch.ones_like(values)))
    x, y = du.to(dtype).expand(b, -1), dv.to(dtype).expand(b, -1)
    basis = torch.stack([torch.ones_like(x), x, y, x * x, y * y], dim=2)  # (B, P, 5)
    normal = basis.mT @ (weight.unsqueeze(2) * basis)
    rhs = basis.mT @ (weight * logs).unsqueeze(2)
    # a tiny ridge keeps degenerate windows solvable; they are rejected below
    ridge = 1e-9 * normal.diagonal(dim1=1, dim2=2).amax(1).clamp(min=1e-30)
    coef = torch.linalg.solve(normal + ridge.reshape(-1, 1, 1) * torch.eye(5, dtype=dtype, device=device), rhs)[..., 0]
    d, e = coef[:, 3], coef[:, 4]
    ok = (d < 0) & (e < 0) & (usable.sum(1) >= 5)
    safe_d = torch.where(ok, d, -torch.ones_like(d))
    safe_e = torch.where(ok, e, -torch.ones_like(e))
    offset = torch.stack([-coef[:, 1] / (2 * safe_d), -coef[:, 2] / (2 * safe_e)], dim=1)
    offset = torch.where(ok.unsqueeze(1), offset, torch.zeros_like(offset)).clamp(-radius, radius)
    uv = torch.stack([col, row], dim=1).to(dtype) + offset
    return uv, peak
