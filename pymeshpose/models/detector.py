"""A light CenterNet-style 2D object detector, trained from scratch, fast on a CPU.

The detector finds every known object in a full image and returns axis-aligned boxes. It is separate
from the pose network: the estimator accepts boxes from any detector.

Geometry. An input image of W x H pixels is resized (bilinear, half-pixel aligned) to the network's
``input_size`` (w_in, h_in); the feature map has stride 8 there, so one feature cell spans
``stride = (W / (w_in / 8), H / (h_in / 8))`` image pixels. Pixel coordinates follow OpenCV/BOP: u
right, v down, the pixel in row i, column j has its centre at (u, v) = (j, i). A point (u, v) has the
feature coordinates

    f_x = (u + 0.5) / stride_x - 0.5,    f_y = (v + 0.5) / stride_y - 0.5

(cell centres at integer f). A box (x0, y0, x1, y1) is given in the same continuous pixel
coordinates; its centre ((x0 + x1) / 2, (y0 + y1) / 2) is encoded by the heatmap peak at the nearest
cell plus a sub-cell offset, its size (x1 - x0, y1 - y0) by log(size / stride).

Heads, per feature cell: one centre heatmap logit per object class, 2 log-sizes, 2 offsets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from pymeshpose._checks import check_tensor
from pymeshpose.models._blocks import conv_bn_relu, fuse_batchnorm, separable_block

# ImageNet statistics; BatchNorm after the stem would absorb any fixed choice
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)
#: the default architecture: channels at strides 2..32, and of the fused stride-8 map and heads
DEFAULT_WIDTHS = (16, 32, 64, 96, 128)
DEFAULT_HEAD_CHANNELS = 64
# TTFNet's elliptical Gaussian: sigma = alpha * box size / 6 (in feature cells)
_GAUSSIAN_ALPHA = 0.54


class Detections(NamedTuple):
    """Detections in one image.

    Attributes:
        boxes: (N, 4) float, pixels of the input image, (x0, y0, x1, y1) continuous coordinates
            (pixel centres at integers; see the module docstring).
        scores: (N,) float in [0, 1], the heatmap peak, sorted in decreasing order.
        obj_ids: (N,) int64, the object id (e.g. the BOP obj_id) of each box.
    """

    boxes: torch.Tensor
    scores: torch.Tensor
    obj_ids: torch.Tensor


class CenterNetDetector(nn.Module):
    """CenterNet-style detector: depthwise-separable backbone, top-down fusion to stride 8, 3 heads.

    Backbone strides 2, 4, 8, 16, 32 with ``widths`` channels; the stride-32 and stride-16 features
    are added top-down (1x1 projections, nearest upsampling) into the stride-8 map, which feeds the
    heads. The heatmap bias starts at logit(0.1) as in CenterNet, so the focal loss starts stable.

    Args:
        object_ids: the ids of the C object classes (e.g. BOP obj_ids); output channel c is
            ``object_ids[c]``.
        input_size: (width, height) the images are resized to, each a multiple of 8.
        widths: channels at strides 2, 4, 8, 16, 32.
        head_channels: channels of the fused stride-8 map and of the heads' hidden layer.
    """

    stride = 8

    def __init__(
        self,
        object_ids: Sequence[int],
        input_size: tuple[int, int] = (320, 240),
        widths: tuple[int, int, int, int, int] = DEFAULT_WIDTHS,
        head_channels: int = DEFAULT_HEAD_CHANNELS,
    ):
        super().__init__()
        ids = [int(i) for i in object_ids]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"object_ids: expected distinct ids, at least one, got {list(object_ids)}")
        if len(input_size) != 2 or any(int(s) <= 0 or int(s) % self.stride for s in input_size):
            raise ValueError(f"input_size: expected (width, height), multiples of {self.stride}, got {input_size}")
        if len(widths) != 5:
            raise ValueError(f"widths: expected 5 channel counts (strides 2..32), got {widths}")
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.register_buffer("object_ids", torch.tensor(ids, dtype=torch.int64), persistent=True)
        self.register_buffer("mean", torch.tensor(_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).reshape(1, 3, 1, 1), persistent=False)
        w2, w4, w8, w16, w32 = widths
        self.stage2 = conv_bn_relu(3, w2, 3, 2)
        self.stage4 = nn.Sequential(separable_block(w2, w4, 2), separable_block(w4, w4))
        self.stage8 = nn.Sequential(separable_block(w4, w8, 2), separable_block(w8, w8))
        self.stage16 = nn.Sequential(separable_block(w8, w16, 2), separable_block(w16, w16), separable_block(w16, w16))
        self.stage32 = nn.Sequential(separable_block(w16, w32, 2), separable_block(w32, w32))
        self.lateral8 = nn.Conv2d(w8, head_channels, 1)
        self.lateral16 = nn.Conv2d(w16, head_channels, 1)
        self.lateral32 = nn.Conv2d(w32, head_channels, 1)
        self.fuse = separable_block(head_channels, head_channels)
        self.head = separable_block(head_channels, head_channels)
        self.heatmap = nn.Conv2d(head_channels, len(ids), 1)
        self.size = nn.Conv2d(head_channels, 2, 1)
        self.offset = nn.Conv2d(head_channels, 2, 1)
        nn.init.constant_(self.heatmap.bias, -math.log((1 - 0.1) / 0.1))

    @property
    def num_classes(self) -> int:
        return int(self.object_ids.numel())

    def feature_geometry(self, image_size: tuple[int, int]) -> tuple[tuple[int, int], tuple[float, float]]:
        """Feature map size and stride for images of ``image_size``.

        Args:
            image_size: (width, height) of the full images, pixels.

        Returns:
            ``((h, w), (stride_x, stride_y))``: the feature map's rows and columns, and the image
            pixels per feature cell along u and v (the ``stride`` of :func:`detector_targets`).
        """
        w = self.input_size[0] // self.stride
        h = self.input_size[1] // self.stride
        return (h, w), (image_size[0] / w, image_size[1] / h)

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        """Raw head outputs.

        Args:
            images: (B, 3, h_in, w_in) float RGB in [0, 1], already at ``input_size``
                (use :meth:`detect` for images of any size).

        Returns:
            dict with "heatmap" (B, C, h, w) logits, "size" (B, 2, h, w) log(box size / stride)
            along (u, v), "offset" (B, 2, h, w) sub-cell centre offsets (f - cell) along (u, v);
            h = h_in / 8, w = w_in / 8.
        """
        x = (images - self.mean) / self.std
        c8 = self.stage8(self.stage4(self.stage2(x)))
        c16 = self.stage16(c8)
        c32 = self.stage32(c16)
        p16 = self.lateral16(c16) + F.interpolate(self.lateral32(c32), size=c16.shape[-2:], mode="nearest")
        p8 = self.lateral8(c8) + F.interpolate(p16, size=c8.shape[-2:], mode="nearest")
        y = self.head(self.fuse(p8))
        return {"heatmap": self.heatmap(y), "size": self.size(y), "offset": self.offset(y)}

    @torch.no_grad()
    def detect(
        self,
        images: torch.Tensor,
        k: int = 20,
        score_threshold: float = 0.3,
        obj_ids: Sequence[int] | None = None,
        k_per_class: int | None = None,
    ) -> list[Detections]:
        """Detects objects in full images of any size.

        Args:
            images: (B, 3, H, W) float RGB in [0, 1] (or (3, H, W)).
            k: at most this many detections per image.
            score_threshold: keep peaks with a score (sigmoid of the heatmap) >= this.
            obj_ids: detect only these objects (the others' heatmaps are left out before the top-k);
                None: all of ``object_ids``.
            k_per_class: at most this many detections of each object (:func:`decode_detections`).

        Returns:
            one :class:`Detections` per image, boxes in pixels of ``images``, clipped to the image.
        """
        if isinstance(images, torch.Tensor) and images.dim() == 3:
            images = images.unsqueeze(0)
        check_tensor(images, "images", shape=("B", 3, "H", "W"))
        height, width = images.shape[-2:]
        x = images
        if (width, height) != self.input_size:
            x = F.interpolate(images, size=self.input_size[::-1], mode="bilinear", align_corners=False)
        _, stride = self.feature_geometry((width, height))
        channels = None
        if obj_ids is not None:
            known = self.object_ids.tolist()
            wanted = [int(i) for i in obj_ids]
            unknown = sorted(set(wanted) - set(known))
            if unknown or not wanted:
                raise ValueError(f"obj_ids: expected a non-empty subset of {known}, got {wanted}")
            channels = [known.index(i) for i in sorted(set(wanted))]
        # oneDNN runs these small depthwise convolutions ~25% faster in NHWC
        out = self(x.contiguous(memory_format=torch.channels_last))
        heatmap, ids = out["heatmap"], self.object_ids
        if channels is not None:
            heatmap, ids = heatmap[:, channels], ids[channels]
        return decode_detections(
            heatmap, out["size"], out["offset"], ids, stride, k, score_threshold, (width, height), k_per_class
        )

    def fuse_batchnorm(self) -> CenterNetDetector:
        """Folds BatchNorm into the convolutions for inference (in place; see :func:`fuse_batchnorm`)."""
        self.eval()
        fuse_batchnorm(self)
        return self


def detector_targets(
    boxes: torch.Tensor,
    obj_ids: torch.Tensor,
    object_ids: Sequence[int] | torch.Tensor,
    feature_size: tuple[int, int],
    stride: tuple[float, float],
) -> dict[str, torch.Tensor]:
    """Training targets of one image for :class:`CenterNetDetector`.

    For every box whose centre falls inside the feature map: an elliptical Gaussian
    exp(-(dx^2 / (2 s_x^2) + dy^2 / (2 s_y^2))) with peak 1 at the centre's nearest cell,
    s = 0.54 * (box size in cells) / 6 (TTFNet), max-combined per class; the log-size and the offset
    of the centre from that cell, written at that cell (when two boxes share a cell the later wins).

    Args:
        boxes: (N, 4) float, (x0, y0, x1, y1) pixels of the full image (module docstring).
        obj_ids: (N,) int64, the object id of each box; must be in ``object_ids``.
        object_ids: the C class ids, in the detector's channel order.
        feature_size: (h, w) of the feature map (from :meth:`CenterNetDetector.feature_geometry`).
        stride: (stride_x, stride_y) image pixels per feature cell.

    Returns:
        dict with "heatmap" (C, h, w), "size" (2, h, w), "offset" (2, h, w) and "mask" (1, h, w)
        (1 at the cells that carry a size and an offset), all in the dtype of ``boxes``.
    """
    check_tensor(boxes, "boxes", shape=("N", 4), finite=True)
    check_tensor(obj_ids, "obj_ids", shape=(boxes.shape[0],), dtypes=(torch.int64,))
    ids = torch.as_tensor(object_ids, dtype=torch.int64).to(obj_ids.device)
    unknown = ~torch.isin(obj_ids, ids)
    if bool(unknown.any()):
        raise ValueError(f"obj_ids: expected ids among {ids.tolist()}, got {obj_ids[unknown].tolist()}")
    if bool(((boxes[:, 2:] - boxes[:, :2]) <= 0).any()):
        raise ValueError("boxes: expected x1 > x0 and y1 > y0 for every box")
    h, w = feature_size
    dtype, device = boxes.dtype, boxes.device
    heatmap = torch.zeros(ids.numel(), h, w, dtype=dtype, device=device)
    size = torch.zeros(2, h, w, dtype=dtype, device=device)
    offset = torch.zeros(2, h, w, dtype=dtype, device=device)
    mask = torch.zeros(1, h, w, dtype=dtype, device=device)
    s = torch.tensor(stride, dtype=dtype, device=device)
    centre = ((boxes[:, :2] + boxes[:, 2:]) / 2 + 0.5) / s - 0.5
    extent = (boxes[:, 2:] - boxes[:, :2]) / s
    cell = torch.floor(centre + 0.5).long()
    labels = (obj_ids.reshape(-1, 1) == ids.reshape(1, -1)).to(torch.int64).argmax(dim=1)
    ys = torch.arange(h, dtype=dtype, device=device).reshape(h, 1)
    xs = torch.arange(w, dtype=dtype, device=device).reshape(1, w)
    for n in range(boxes.shape[0]):
        cx, cy = int(cell[n, 0]), int(cell[n, 1])
        if not (0 <= cx < w and 0 <= cy < h):
            continue
        sig = torch.clamp(_GAUSSIAN_ALPHA * extent[n] / 6, min=0.25)
        g = torch.exp(-((xs - cx) ** 2) / (2 * sig[0] ** 2) - ((ys - cy) ** 2) / (2 * sig[1] ** 2))
        heatmap[labels[n]] = torch.maximum(heatmap[labels[n]], g)
        size[:, cy, cx] = torch.log(extent[n])
        offset[:, cy, cx] = centre[n] - cell[n].to(dtype)
        mask[0, cy, cx] = 1
    return {"heatmap": heatmap, "size": size, "offset": offset, "mask": mask}


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel-wise focal loss, summed and divided by the number of peaks.

    With p = sigmoid(logits) and y the target heatmap (peaks exactly 1):
    loss = -1/N sum( y == 1: (1 - p)^alpha log p;  else: (1 - y)^beta p^alpha log(1 - p) ),
    N = max(1, number of peaks).

    Args:
        logits: (B, C, h, w) float, heatmap logits.
        target: (B, C, h, w) float in [0, 1], same dtype.

    Returns:
        () float, the loss.
    """
    pos = target.eq(1)
    log_p = F.logsigmoid(logits)
    log_not_p = F.logsigmoid(-logits)
    p = torch.exp(log_p)
    pos_term = ((1 - p) ** alpha * log_p)[pos].sum()
    neg_term = ((1 - target) ** beta * p**alpha * log_not_p)[~pos].sum()
    return -(pos_term + neg_term) / pos.sum().clamp(min=1)


def detector_loss(
    outputs: dict[str, torch.Tensor],
    targets: dict[str, torch.Tensor],
    size_weight: float = 1.0,
    offset_weight: float = 1.0,
) -> dict[str, torch.Tensor]:
    """Detector training loss: focal loss on the heatmap, L1 on log-sizes and offsets at the peaks.

    loss = focal + size_weight * L1(size) + offset_weight * L1(offset), the L1 terms summed over the
    2 components and averaged over the cells of ``targets["mask"]``.

    Args:
        outputs: :meth:`CenterNetDetector.forward`'s dict.
        targets: :func:`detector_targets`' dicts stacked along a batch dimension.

    Returns:
        dict with "loss", "heatmap", "size", "offset", each a () tensor.
    """
    mask = targets["mask"]
    n = mask.sum().clamp(min=1)
    heat = focal_loss(outputs["heatmap"], targets["heatmap"])
    size = (torch.abs(outputs["size"] - targets["size"]) * mask).sum() / n
    offset = (torch.abs(outputs["offset"] - targets["offset"]) * mask).sum() / n
    return {"loss": heat + size_weight * size + offset_weight * offset, "heatmap": heat, "size": size, "offset": offset}


def decode_detections(
    heatmap: torch.Tensor,
    size: torch.Tensor,
    offset: torch.Tensor,
    object_ids: torch.Tensor,
    stride: tuple[float, float],
    k: int = 20,
    score_threshold: float = 0.3,
    image_size: tuple[int, int] | None = None,
    k_per_class: int | None = None,
) -> list[Detections]:
    """Boxes from the head outputs: 3x3 max-pool peak suppression, top-k, score threshold.

    A cell is a peak when its score equals the maximum of its 3x3 neighbourhood in the same class.
    With ``k_per_class``, each class keeps its own best ``k_per_class`` peaks before the top-k of
    all (so a class with many strong peaks cannot crowd out another's).

    Args:
        heatmap: (B, C, h, w) float logits.
        size: (B, 2, h, w) float, log(box size / stride) along (u, v).
        offset: (B, 2, h, w) float, centre offset from the cell in cells along (u, v).
        object_ids: (C,) int64, the id of each class channel.
        stride: (stride_x, stride_y) image pixels per feature cell.
        k: at most this many detections per image.
        score_threshold: keep peaks whose score sigmoid(logit) >= this.
        image_size: (W, H); when given, boxes are clipped to [-0.5, W - 0.5] x [-0.5, H - 0.5].
        k_per_class: at most this many detections of each class (None: no such cap).

    Returns:
        one :class:`Detections` per image, sorted by decreasing score.
    """
    check_tensor(heatmap, "heatmap", shape=("B", "C", "h", "w"))
    b, c, h, w = heatmap.shape
    check_tensor(size, "size", shape=(b, 2, h, w))
    check_tensor(offset, "offset", shape=(b, 2, h, w))
    check_tensor(object_ids, "object_ids", shape=(c,), dtypes=(torch.int64,))
    if k < 1:
        raise ValueError(f"k: expected >= 1, got {k}")
    if k_per_class is not None and k_per_class < 1:
        raise ValueError(f"k_per_class: expected None or >= 1, got {k_per_class}")
    scores = torch.sigmoid(heatmap)
    peaks = scores * (F.max_pool2d(scores, 3, 1, 1) == scores)
    if k_per_class is None:
        top, index = torch.topk(peaks.reshape(b, -1), min(k, c * h * w))
    else:
        per, at = torch.topk(peaks.reshape(b, c, h * w), min(k_per_class, h * w), dim=2)
        at = at + (torch.arange(c, device=at.device) * (h * w))[None, :, None]
        top, order = torch.sort(per.reshape(b, -1), dim=1, descending=True)
        top, index = top[:, :k], torch.gather(at.reshape(b, -1), 1, order)[:, :k]
    label = index // (h * w)
    cell = index % (h * w)
    cy, cx = cell // w, cell % w
    s = torch.tensor(stride, dtype=size.dtype, device=size.device)
    result = []
    for i in range(b):
        keep = top[i] >= score_threshold
        ci, ri, cl = cx[i][keep], cy[i][keep], cell[i][keep]
        off = offset[i].reshape(2, -1)[:, cl].T
        ext = torch.exp(size[i].reshape(2, -1)[:, cl].T) * s
        f = torch.stack([ci, ri], dim=1).to(size.dtype) + off
        centre = (f + 0.5) * s - 0.5
        boxes = torch.cat([centre - ext / 2, centre + ext / 2], dim=1)
        if image_size is not None:
            boxes[:, 0::2] = boxes[:, 0::2].clamp(-0.5, image_size[0] - 0.5)
            boxes[:, 1::2] = boxes[:, 1::2].clamp(-0.5, image_size[1] - 0.5)
        result.append(Detections(boxes, top[i][keep], object_ids[label[i][keep]]))
    return result
