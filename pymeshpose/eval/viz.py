"""Pictures: poses drawn on images, the localizer's outputs, reconstructed meshes, curves and histograms.

Everything is drawn with OpenCV into (H, W, 3) uint8 RGB numpy arrays (no plotting library);
:func:`save_png` writes one. Pixel convention (OpenCV / BOP): the pixel in row i, column j has its
centre at (u, v) = (j, i). Poses map model to camera, x_cam = R @ x_model + t, in millimetres.

Colours follow the paper's figures: the estimate in blue, the ground truth in green.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from pymeshpose.render import RenderObject, render

__all__ = [
    "BLUE",
    "GREEN",
    "draw_box3d",
    "draw_pose_contours",
    "overlay_localization",
    "plot_bars",
    "plot_curves",
    "render_mesh",
    "save_png",
    "silhouette",
    "tile",
    "zoom",
]

BLUE = (40, 110, 255)
GREEN = (40, 220, 60)
RED = (235, 50, 40)
_PALETTE = (BLUE, (255, 140, 0), GREEN, RED, (150, 80, 220), (120, 120, 120))
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _check_rgb(image, name: str = "image") -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"{name}: expected an (H, W, 3) numpy array, got {getattr(image, 'shape', type(image).__name__)}"
        )
    if image.dtype != np.uint8:
        raise TypeError(f"{name}: expected dtype uint8, got {image.dtype}")
    return image


def save_png(path, image: np.ndarray) -> Path:
    """Writes an (H, W, 3) uint8 RGB image as PNG (creating the folder); returns the path."""
    from pymeshpose.data.bop import save_image

    _check_rgb(image)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_image(path, image)
    return path


def silhouette(vertices, faces, R, t, K, height: int, width: int) -> np.ndarray:
    """(H, W) bool, the pixels the posed mesh covers (rendered with :func:`pymeshpose.render.render`)."""
    ids = render(RenderObject(vertices, faces, R, t), K, height, width, outputs=("ids",)).ids
    return ids >= 0


def draw_pose_contours(image: np.ndarray, vertices, faces, K, poses: Sequence[tuple], thickness: int = 2) -> np.ndarray:
    """Draws the outline of the mesh's silhouette in each pose on a copy of the image.

    Args:
        image: (H, W, 3) uint8 RGB.
        vertices: (V, 3) float, mm, model frame; faces: (F, 3) int64.
        K: (3, 3) intrinsics of the image.
        poses: ``(R, t, color)`` tuples: R (3, 3), t (3,) mm, color an RGB triple (e.g. :data:`BLUE`
            for the estimate, :data:`GREEN` for the ground truth); drawn in order.
        thickness: line width, pixels.

    Returns:
        (H, W, 3) uint8 RGB, a new image.
    """
    out = _check_rgb(image).copy()
    h, w = out.shape[:2]
    for R, t, color in poses:
        mask = silhouette(vertices, faces, R, t, K, h, w).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, tuple(int(c) for c in color), thickness, cv2.LINE_AA)
    return out


def draw_box3d(image: np.ndarray, bbox_min, bbox_size, K, R, t, color=BLUE, thickness: int = 2) -> np.ndarray:
    """Draws the model's 3D bounding box (12 edges) in pose (R, t) on a copy of the image.

    Args:
        image: (H, W, 3) uint8 RGB. bbox_min, bbox_size: (3,) mm, model frame (``ObjectModel.bbox_*``).
        K: (3, 3) intrinsics; R (3, 3), t (3,) mm; color: RGB.

    Returns:
        (H, W, 3) uint8 RGB, a new image (edges with a corner behind the camera are skipped).
    """
    out = _check_rgb(image).copy()
    lo, size = np.asarray(bbox_min, np.float64), np.asarray(bbox_size, np.float64)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64) * size + lo
    cam = corners @ np.asarray(R, np.float64).T + np.asarray(t, np.float64)
    uvw = cam @ np.asarray(K, np.float64).T
    front = cam[:, 2] > 1e-6
    uv = uvw[:, :2] / np.where(front, uvw[:, 2], 1.0)[:, None]
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") == 1 and front[a] and front[b]:
                pa = tuple(int(round(x * 16)) for x in uv[a])
                pb = tuple(int(round(x * 16)) for x in uv[b])
                cv2.line(out, pa, pb, tuple(int(c) for c in color), thickness, cv2.LINE_AA, shift=4)
    return out


def _jet(values: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1] -> (H, W, 3) uint8 RGB with OpenCV's JET colour map."""
    gray = np.round(255 * np.clip(values, 0, 1)).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(gray, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)


def _marker(image: np.ndarray, uv, color, size: int = 6) -> None:
    if uv is None or not np.isfinite(np.asarray(uv, np.float64)).all():
        return
    p = tuple(int(round(float(x) * 16)) for x in uv)
    cv2.drawMarker(image, (p[0] >> 4, p[1] >> 4), (0, 0, 0), cv2.MARKER_CROSS, size * 2 + 3, 4, cv2.LINE_AA)
    cv2.drawMarker(
        image, (p[0] >> 4, p[1] >> 4), tuple(int(c) for c in color), cv2.MARKER_CROSS, size * 2, 2, cv2.LINE_AA
    )


def overlay_localization(
    roi_image: np.ndarray, mask, heatmap=None, centroid=None, gt_centroid=None, scale: int = 2
) -> np.ndarray:
    """The ROI with the predicted mask and centroid heatmap blended on it (the paper's Fig. 3 (a)).

    The mask probability tints the ROI magenta (alpha 0.5 p), the heatmap (clipped to [0, 1]) is laid
    over in the JET colour map where it exceeds 0.05; the decoded centroid is a blue cross, the
    ground-truth one a green cross.

    Args:
        roi_image: (S, S, 3) uint8 RGB, the ROI crop.
        mask: (S, S) float mask probabilities in [0, 1] (or bool).
        heatmap: optional (S, S) float centroid heatmap.
        centroid, gt_centroid: optional (2,) (u, v) ROI pixels.
        scale: integer magnification of the output (nearest-neighbour), >= 1.

    Returns:
        (scale S, scale S, 3) uint8 RGB.
    """
    roi = _check_rgb(roi_image, "roi_image").astype(np.float32)
    m = np.asarray(mask, np.float32)
    if m.shape != roi.shape[:2]:
        raise ValueError(f"mask: expected shape {roi.shape[:2]}, got {m.shape}")
    alpha = 0.5 * np.clip(m, 0, 1)[..., None]
    out = (1 - alpha) * roi + alpha * np.array([255, 0, 255], np.float32)
    if heatmap is not None:
        hm = np.clip(np.asarray(heatmap, np.float32), 0, 1)
        if hm.shape != roi.shape[:2]:
            raise ValueError(f"heatmap: expected shape {roi.shape[:2]}, got {hm.shape}")
        a = np.where(hm > 0.05, 0.35 + 0.5 * hm, 0.0)[..., None]
        out = (1 - a) * out + a * _jet(hm).astype(np.float32)
    out = np.round(out).clip(0, 255).astype(np.uint8)
    if not (isinstance(scale, int) and scale >= 1):
        raise ValueError(f"scale: expected an integer >= 1, got {scale!r}")
    out = cv2.resize(out, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def scaled(uv):
        return None if uv is None else (np.asarray(uv, np.float64) + 0.5) * scale - 0.5

    _marker(out, scaled(gt_centroid), GREEN)
    _marker(out, scaled(centroid), BLUE)
    return out


def render_mesh(
    vertices, faces, R=None, size: int = 256, colors=None, background=(255, 255, 255), radius: float | None = None
) -> np.ndarray:
    """A shaded rendering of a mesh seen along +z from a camera looking at its centroid.

    The mesh (rotated by R about its centroid, if given) is placed so that a sphere of ``radius``
    around the centroid fills ~70% of the view; pass the same radius (e.g. half the diameter) to
    render several meshes at the same scale.

    Args:
        vertices: (V, 3) float, mm (any frame, e.g. the reconstructed mesh in the allocentric frame).
        faces: (F, 3) int64, or None to draw the vertices as dots.
        R: optional (3, 3) rotation applied about the centroid.
        size: output side, pixels.
        colors: optional (V, 3) uint8 vertex colours (default light grey).
        background: RGB of empty pixels.
        radius: mm; default the largest distance of a vertex from the centroid.

    Returns:
        (size, size, 3) uint8 RGB.
    """
    v = np.asarray(vertices, np.float64)
    centre = v.mean(axis=0) if len(v) else np.zeros(3)
    v = v - centre
    if R is not None:
        v = v @ np.asarray(R, np.float64).T
    r = float(radius) if radius is not None else float(np.linalg.norm(v, axis=1).max(initial=1.0))
    f = float(size)
    # with f = size, a sphere of radius r at 2.8 r projects to a disc of radius ~0.36 size
    distance = 2.8 * r if r > 0 else 1.0
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    c = np.full((len(v), 3), 200, np.uint8) if colors is None else np.asarray(colors)
    if faces is None:
        out = np.full((size, size, 3), background, np.uint8)
        z = v[:, 2] + distance
        uv = v[:, :2] * (f / z)[:, None] + (size - 1) / 2
        for k in np.argsort(-z):  # far first, so near dots stay on top
            cv2.circle(out, (int(round(uv[k, 0])), int(round(uv[k, 1]))), 2, tuple(int(x) for x in c[k] // 2), -1)
        return out
    return render(
        RenderObject(v, np.asarray(faces, np.int64), np.eye(3), np.array([0, 0, distance]), colors=c),
        K,
        size,
        size,
        outputs=("rgb",),
        background=background,
        light=(0.3, -0.4, -1.0),
    ).rgb


def tile(
    images: Sequence[np.ndarray],
    height: int | None = None,
    gap: int = 4,
    labels: Sequence[str] | None = None,
    background=(255, 255, 255),
) -> np.ndarray:
    """Places images side by side, each resized to ``height`` (default the first's), with optional captions.

    Returns:
        (H', W', 3) uint8 RGB.
    """
    if not images:
        raise ValueError("images: expected at least one image, got none")
    height = int(height or images[0].shape[0])
    cols = []
    for k, im in enumerate(images):
        im = _check_rgb(im, f"images[{k}]")
        w = max(1, round(im.shape[1] * height / im.shape[0]))
        im = cv2.resize(im, (w, height), interpolation=cv2.INTER_AREA if im.shape[0] > height else cv2.INTER_LINEAR)
        if labels is not None:
            band = np.full((22, w, 3), background, np.uint8)
            cv2.putText(band, str(labels[k]), (4, 16), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
            im = np.concatenate([band, im], axis=0)
        cols.append(im)
        cols.append(np.full((im.shape[0], gap, 3), background, np.uint8))
    return np.concatenate(cols[:-1], axis=1)


def zoom(image: np.ndarray, roi, size: int = 256) -> np.ndarray:
    """The square window ``roi`` = (x0, y0, x1, y1) (image pixels) of an image, resampled to size x size.

    Returns:
        (size, size, 3) uint8 RGB (zeros outside the image).
    """
    from pymeshpose.data.crops import crop_roi

    return crop_roi(_check_rgb(image), roi, int(size))


def _nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    span = hi - lo if hi > lo else 1.0
    raw = span / count
    step = 10 ** np.floor(np.log10(raw))
    for m in (1, 2, 2.5, 5, 10):
        if m * step >= raw:
            step = m * step
            break
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9 * span, step)


def _fmt(x: float) -> str:
    return f"{x:g}" if abs(x) >= 0.01 or x == 0 else f"{x:.2e}"


class _Axes:
    """A plot frame on a white canvas: data (x, y) -> pixel mapping, ticks, labels, title."""

    def __init__(self, xlim, ylim, xlabel: str, ylabel: str, title: str, size=(640, 420)):
        self.w, self.h = size
        self.img = np.full((self.h, self.w, 3), 255, np.uint8)
        self.left, self.right, self.top, self.bottom = 64, 16, 34, 46
        self.x0, self.x1 = xlim
        self.y0, self.y1 = ylim
        if self.x1 <= self.x0:
            self.x1 = self.x0 + 1
        if self.y1 <= self.y0:
            self.y1 = self.y0 + 1
        pw, ph = self.w - self.left - self.right, self.h - self.top - self.bottom
        self.pw, self.ph = pw, ph
        black = (0, 0, 0)
        for x in _nice_ticks(self.x0, self.x1):
            u = self.u(x)
            cv2.line(self.img, (u, self.top), (u, self.top + ph), (230, 230, 230), 1)
            cv2.line(self.img, (u, self.top + ph), (u, self.top + ph + 4), black, 1)
            text = _fmt(x)
            tw = cv2.getTextSize(text, _FONT, 0.4, 1)[0][0]
            cv2.putText(self.img, text, (u - tw // 2, self.top + ph + 17), _FONT, 0.4, black, 1, cv2.LINE_AA)
        for y in _nice_ticks(self.y0, self.y1):
            v = self.v(y)
            cv2.line(self.img, (self.left, v), (self.left + pw, v), (230, 230, 230), 1)
            cv2.line(self.img, (self.left - 4, v), (self.left, v), black, 1)
            text = _fmt(y)
            tw = cv2.getTextSize(text, _FONT, 0.4, 1)[0][0]
            cv2.putText(self.img, text, (self.left - 8 - tw, v + 4), _FONT, 0.4, black, 1, cv2.LINE_AA)
        cv2.rectangle(self.img, (self.left, self.top), (self.left + pw, self.top + ph), black, 1)
        tw = cv2.getTextSize(xlabel, _FONT, 0.45, 1)[0][0]
        cv2.putText(self.img, xlabel, (self.left + (pw - tw) // 2, self.h - 10), _FONT, 0.45, black, 1, cv2.LINE_AA)
        cv2.putText(self.img, title, (self.left, 22), _FONT, 0.55, black, 1, cv2.LINE_AA)
        label = np.full((20, ph, 3), 255, np.uint8)
        tw = cv2.getTextSize(ylabel, _FONT, 0.45, 1)[0][0]
        cv2.putText(label, ylabel, (max(0, (ph - tw) // 2), 14), _FONT, 0.45, black, 1, cv2.LINE_AA)
        self.img[self.top : self.top + ph, 2:22] = np.rot90(label)

    def u(self, x: float) -> int:
        return int(round(self.left + (x - self.x0) / (self.x1 - self.x0) * self.pw))

    def v(self, y: float) -> int:
        return int(round(self.top + self.ph - (y - self.y0) / (self.y1 - self.y0) * self.ph))

    def legend(self, entries: Sequence[tuple[str, tuple]], lower: bool = False) -> None:
        x, y = self.left + self.pw - 10, self.top + 16
        if lower:
            y = self.top + self.ph - 10 - 18 * (len(entries) - 1)
        widths = [cv2.getTextSize(t, _FONT, 0.42, 1)[0][0] for t, _ in entries]
        x0 = x - max(widths, default=0) - 30
        for (text, color), _ in zip(entries, widths):
            cv2.line(self.img, (x0, y - 4), (x0 + 20, y - 4), color, 2, cv2.LINE_AA)
            cv2.putText(self.img, text, (x0 + 26, y), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
            y += 18


def plot_curves(
    curves: Mapping[str, tuple],
    xlabel: str,
    ylabel: str,
    title: str = "",
    ylim=None,
    size=(640, 420),
    legend_lower: bool = False,
) -> np.ndarray:
    """Line plot of one or more curves (e.g. the accuracy-threshold curve of ADD(-S)).

    Args:
        curves: {label: (x, y)}, x and y 1-D arrays of one length each.
        xlabel, ylabel, title: texts.
        ylim: (low, high); default from the data.
        size: (width, height) pixels.
        legend_lower: put the legend in the lower right corner (for rising curves) instead of the upper.

    Returns:
        (height, width, 3) uint8 RGB.
    """
    if not curves:
        raise ValueError("curves: expected at least one curve, got none")
    xs = np.concatenate([np.asarray(x, np.float64).ravel() for x, _ in curves.values()])
    ys = np.concatenate([np.asarray(y, np.float64).ravel() for _, y in curves.values()])
    finite_y = ys[np.isfinite(ys)]
    lo_y, hi_y = ylim if ylim is not None else (min(0.0, finite_y.min(initial=0.0)), finite_y.max(initial=1.0))
    ax = _Axes((float(np.nanmin(xs)), float(np.nanmax(xs))), (lo_y, hi_y), xlabel, ylabel, title, size)
    entries = []
    for k, (label, (x, y)) in enumerate(curves.items()):
        color = _PALETTE[k % len(_PALETTE)]
        pts = np.array(
            [
                (ax.u(a) * 16, ax.v(b) * 16)
                for a, b in zip(np.asarray(x, float), np.asarray(y, float))
                if np.isfinite(a) and np.isfinite(b)
            ],
            np.int32,
        )
        if len(pts) >= 2:
            cv2.polylines(ax.img, [pts.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA, shift=4)
        entries.append((label, color))
    ax.legend(entries, lower=legend_lower)
    return ax.img


def plot_bars(
    labels: Sequence[str],
    values: Sequence[float],
    xlabel: str,
    ylabel: str,
    title: str = "",
    annotations: Sequence[str] | None = None,
    size=(640, 420),
) -> np.ndarray:
    """Bar chart (e.g. the mean rotation error per band of standardised reconstruction residual).

    Args:
        labels: one category label per bar (drawn under it).
        values: bar heights (NaN: no bar).
        xlabel, ylabel, title: texts.
        annotations: optional text above each bar (e.g. the sample count).
        size: (width, height) pixels.

    Returns:
        (height, width, 3) uint8 RGB.
    """
    vals = np.asarray(values, np.float64)
    if len(labels) != len(vals) or len(vals) == 0:
        raise ValueError(f"labels, values: expected one label per value (>= 1), got {len(labels)} and {len(vals)}")
    top = float(np.nanmax(vals)) * 1.15 if np.isfinite(vals).any() and np.nanmax(vals) > 0 else 1.0
    ax = _Axes((0.0, float(len(vals))), (0.0, top), xlabel, ylabel, title, size)
    # the x "ticks" of _Axes are meaningless here: paint over them with the category labels
    ax.img[ax.top + ax.ph + 1 : ax.h - 24, ax.left - 6 :] = 255
    for k, v in enumerate(vals):
        u0, u1 = ax.u(k + 0.15), ax.u(k + 0.85)
        if np.isfinite(v):
            cv2.rectangle(ax.img, (u0, ax.v(v)), (u1, ax.v(0)), BLUE, -1)
            if annotations is not None:
                text = str(annotations[k])
                tw = cv2.getTextSize(text, _FONT, 0.38, 1)[0][0]
                cv2.putText(ax.img, text, ((u0 + u1 - tw) // 2, ax.v(v) - 4), _FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
        text = str(labels[k])
        tw = cv2.getTextSize(text, _FONT, 0.38, 1)[0][0]
        cv2.putText(ax.img, text, ((u0 + u1 - tw) // 2, ax.top + ax.ph + 16), _FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return ax.img
