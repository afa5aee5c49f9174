"""The generators of synthetic images: rendered scenes and cut-and-pasted real instances."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from pymeshpose._checks import check_pair as _check_pair
from pymeshpose.data.bop import (
    gt_info_from_masks,
)
from pymeshpose.data.distractors import Distractors, distractor_mesh
from pymeshpose.data.synth.poses import PoseRanges, look_at_rotation, sample_pose
from pymeshpose.data.synth.textures import Backgrounds, procedural_texture, random_shape_mask
from pymeshpose.geometry import lift_pose, ray_rotation
from pymeshpose.render import RenderObject, render, render_masks


def _check_count(value, name: str) -> tuple[int, int]:
    lo, hi = _check_pair(value, name, 0)
    if lo != int(lo) or hi != int(hi):
        raise ValueError(f"{name}: expected a (min, max) pair of integers, got {value!r}")
    return int(lo), int(hi)


@dataclass(frozen=True)
class Occlusion:
    """Occluders placed in front of the targets, as in LINEMOD-OCCLUSION: other objects and 2D shapes.

    Each occluder picks a target (uniformly) and overlaps it partly: with r_t and r_o the projected
    radii of the target's and the occluder's bounding circles, the occluder's centre lands at
    ``uv_target + o (r_t + r_o) (cos phi, sin phi)`` (phi uniform, o from the offset range; o = 1:
    the circles touch, o = 0: concentric). Occluding objects are other objects of the dataset (each
    at most once per image, never a target), uniformly rotated, at ``f * d_target`` (f from
    ``object_distance``; at least their radius + 50 mm from the camera); they are annotated like any
    other instance. Shapes (:func:`random_shape_mask`, filled with a random colour, a procedural
    texture or a crop of a background photograph) are drawn on top of everything, are not
    annotated, and are removed from every visible mask.

    Attributes:
        objects: (min, max) number of occluding objects per image (uniform integer; capped by the
            number of non-target objects given).
        object_distance: (min, max) of f, the occluder's distance over its target's, in [0.05, 1].
        object_offset: (min, max) of o for occluding objects.
        shapes: (min, max) number of random 2D shapes per image.
        shape_size: (min, max) shape diameter in units of the target's projected diameter 2 r_t.
        shape_offset: (min, max) of o for shapes (r_o: half the shape's diameter).
    """

    objects: tuple[int, int] = (0, 2)
    object_distance: tuple[float, float] = (0.5, 0.85)
    object_offset: tuple[float, float] = (0.55, 1.0)
    shapes: tuple[int, int] = (0, 2)
    shape_size: tuple[float, float] = (0.3, 0.7)
    shape_offset: tuple[float, float] = (0.4, 1.0)

    def __post_init__(self):
        object.__setattr__(self, "objects", _check_count(self.objects, "objects"))
        object.__setattr__(self, "shapes", _check_count(self.shapes, "shapes"))
        object.__setattr__(self, "object_distance", _check_pair(self.object_distance, "object_distance", 0.05, 1.0))
        for name in ("object_offset", "shape_size", "shape_offset"):
            object.__setattr__(self, name, _check_pair(getattr(self, name), name, 0.0))


@dataclass(frozen=True)
class Lighting:
    """Lighting jitter at render time (the renderer's ``shade = ambient + diffuse * |n . l|``).

    The defaults keep the models' colours nearly as they are (a surface facing the light gets 0.7 to
    1.4 of its colour, one at grazing light 0.5 to 0.9): scanned models such as LINEMOD's carry the
    light of the scan in their vertex colours already (docs/usage.md has the measurement).

    Per image: ambient and diffuse uniform in their ranges; the direction towards the light makes an
    angle ``theta ~ U[0, cone_deg]`` with the direction back to the camera (0, 0, -1), at a uniform
    azimuth about it.

    Attributes:
        ambient: (min, max) ambient weight, >= 0.
        diffuse: (min, max) diffuse weight, >= 0.
        cone_deg: largest angle between the light and the camera direction, in [0, 90] degrees.
    """

    ambient: tuple[float, float] = (0.5, 0.9)
    diffuse: tuple[float, float] = (0.2, 0.5)
    cone_deg: float = 60.0

    def __post_init__(self):
        object.__setattr__(self, "ambient", _check_pair(self.ambient, "ambient", 0.0))
        object.__setattr__(self, "diffuse", _check_pair(self.diffuse, "diffuse", 0.0))
        if not (0.0 <= self.cone_deg <= 90.0):
            raise ValueError(f"cone_deg: expected an angle in [0, 90] degrees, got {self.cone_deg}")

    def sample(self, rng: np.random.Generator) -> dict:
        """Keyword arguments ``light``, ``ambient``, ``diffuse`` of :func:`pymeshpose.render.render`."""
        theta = np.radians(rng.uniform(0.0, self.cone_deg))
        phi = rng.uniform(0.0, 2 * np.pi)
        light = (np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta))
        return {"light": light, "ambient": rng.uniform(*self.ambient), "diffuse": rng.uniform(*self.diffuse)}


@dataclass(frozen=True, eq=False)
class SynthInstance:
    """One annotated object instance of a synthetic image.

    Attributes:
        obj_id: the object.
        R: (3, 3) float64, model to camera. t: (3,) float64, mm; ``x_cam = R @ x_model + t``.
        mask: (H, W) bool, full silhouette inside the image (occluded parts included).
        mask_visib: (H, W) bool, visible part (other objects and 2D shapes removed).
        gt_info: its BOP ``scene_gt_info`` entry (bbox_obj and px_count_all over BOP's enlarged
            canvas, as :class:`pymeshpose.render.Masks`; bbox_visib, px_count_visib, visib_fract
            from ``mask_visib``; px_count_valid = full-mask pixels inside the image, no depth).
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    mask: np.ndarray
    mask_visib: np.ndarray
    gt_info: dict


@dataclass(frozen=True, eq=False)
class SynthImage:
    """A synthetic image with its annotations: rgb (H, W, 3) uint8 RGB, K (3, 3) float64, instances."""

    rgb: np.ndarray
    K: np.ndarray
    instances: tuple[SynthInstance, ...]


def image_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of image ``index`` of a run seeded ``seed``: independent streams per image, so an
    image does not depend on the others, on the order they are made in, or on the number of workers."""
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(int(index),)))


class _Mesh:
    """An object's arrays in the renderer's layout, converted once."""

    def __init__(self, obj):
        self.obj_id = int(obj.obj_id)
        self.vertices = np.ascontiguousarray(obj.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(obj.faces, dtype=np.int64)
        self.colors = None if obj.colors is None else np.ascontiguousarray(obj.colors)
        self.normals = None if obj.normals is None else np.ascontiguousarray(obj.normals, dtype=np.float32)
        #: mm, radius of the bounding sphere about the model origin
        self.radius = float(np.linalg.norm(np.asarray(obj.vertices, dtype=np.float64), axis=1).max())

    def posed(self, R: np.ndarray, t: np.ndarray):
        return RenderObject(self.vertices, self.faces, R, t, colors=self.colors, normals=self.normals)


def _project(K: np.ndarray, t: np.ndarray) -> np.ndarray:
    p = K @ t
    return p[:2] / p[2]


def _shape_fill(rng: np.random.Generator, backgrounds: Backgrounds, width: int, height: int) -> np.ndarray:
    """A fill for an occluding shape: a random colour, a procedural texture or a background crop."""
    kind = int(rng.integers(3))
    if kind == 0:
        return np.broadcast_to(rng.integers(0, 256, 3, dtype=np.uint8), (height, width, 3))
    if kind == 1 or not len(backgrounds):
        return procedural_texture(rng, width, height)
    return backgrounds.sample(rng, (width, height))


def _soften_edges(image: np.ndarray, labels: np.ndarray, sigma: float = 0.7) -> np.ndarray:
    """Blurs the image on the 1-pixel band around label boundaries (hides the aliased paste edges).

    Args:
        image: (H, W, 3) uint8. labels: (H, W) integer layer of each pixel (-1 background).
    """
    edge = np.zeros(labels.shape, bool)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    rows, cols = np.flatnonzero(edge.any(axis=1)), np.flatnonzero(edge.any(axis=0))
    if rows.size == 0:
        return image
    # Work on the edges' bounding box (plus the band and the 5x5 kernel's reach): objects are small.
    r0, r1 = max(0, rows[0] - 3), min(labels.shape[0], rows[-1] + 4)
    c0, c1 = max(0, cols[0] - 3), min(labels.shape[1], cols[-1] + 4)
    band = cv2.dilate(edge[r0:r1, c0:c1].astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    blurred = cv2.GaussianBlur(image[r0:r1, c0:c1], (5, 5), sigmaX=sigma, sigmaY=sigma)
    out = image.copy()
    out[r0:r1, c0:c1][band] = blurred[band]
    return out


def _finish(
    image: np.ndarray,
    K: np.ndarray,
    meshes: list[_Mesh],
    poses: list[tuple[np.ndarray, np.ndarray]],
    ids: np.ndarray,
    visible: list[np.ndarray],
    targets: list[int],
    occlusion: Occlusion,
    backgrounds: Backgrounds,
    rng: np.random.Generator,
) -> SynthImage:
    """Draws the occluding shapes over ``image`` and builds the annotations of every instance.

    ``ids`` (H, W) int: the instance drawn at each pixel (-1 background); ``visible`` its visible mask
    per instance (before shapes); ``targets``: indices of the instances the shapes may cover.
    """
    height, width = image.shape[:2]
    labels = ids.astype(np.int32, copy=True)
    shapes = np.zeros((height, width), bool)
    n_shapes = int(rng.integers(occlusion.shapes[0], occlusion.shapes[1] + 1)) if targets else 0
    for s in range(n_shapes):
        k = targets[int(rng.integers(len(targets)))]
        R, t = poses[k]
        r_px = float(K[0, 0]) * meshes[k].radius / float(np.linalg.norm(t))
        size = rng.uniform(*occlusion.shape_size) * 2 * r_px
        phi = rng.uniform(0, 2 * np.pi)
        offset = rng.uniform(*occlusion.shape_offset) * (r_px + 0.5 * size)
        centre = _project(K, t) + offset * np.array([np.cos(phi), np.sin(phi)])
        m = random_shape_mask(rng, width, height, centre, size)
        rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
        if rows.size:
            box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            fill = _shape_fill(rng, backgrounds, int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
            image[box][m[box]] = fill[m[box]]
        labels[m] = len(meshes) + s
        shapes |= m
    image = _soften_edges(image, labels)
    full = render_masks([m.posed(R, t) for m, (R, t) in zip(meshes, poses)], K, height, width)
    instances = []
    for k, (mesh, (R, t)) in enumerate(zip(meshes, poses)):
        vis = visible[k] & full.full[k] & ~shapes
        info = gt_info_from_masks(full.full[k], vis)
        info["bbox_obj"] = full.bbox_obj[k].copy()
        info["px_count_all"] = int(full.px_count_all[k])
        info["visib_fract"] = info["px_count_visib"] / info["px_count_all"] if info["px_count_all"] else 0.0
        instances.append(SynthInstance(mesh.obj_id, R, t, full.full[k], vis, info))
    return SynthImage(image, np.asarray(K, dtype=np.float64), tuple(instances))


# Layer labels of distractors in the edge blur's map start this far above the instances'.
_DISTRACTOR_LAYERS = 10_000


class RenderedScenes:
    """Images of rendered objects on random backgrounds, with occluders (the ``render`` mode).

    Image ``index`` (a pure function of ``seed`` and ``index``, see :func:`image_rng`): a background
    (:class:`Backgrounds`); every target object once, in a pose from :func:`sample_pose` or, with
    ``source_poses``, the targets' poses in a randomly chosen source image; occluding objects and
    shapes (:class:`Occlusion`); one render of all objects with random lighting (:class:`Lighting`)
    composited over the background (exact masks from the renderer's instance map); edges softened.

    Args:
        objects: obj_id -> object model (``pymeshpose.data.objects.ObjectModel`` or anything with
            obj_id, vertices (V, 3) mm, faces (F, 3), colors (V, 3) uint8 or None, normals (V, 3) or
            None): the targets and the candidate occluders.
        targets: obj_ids rendered in every image (each once).
        K: (3, 3) intrinsics. width, height: image size in pixels.
        backgrounds: the background source (its size must be width x height).
        poses: :class:`PoseRanges` of the random target poses.
        occlusion: :class:`Occlusion`. lighting: :class:`Lighting`.
        distractors: :class:`pymeshpose.data.distractors.Distractors`: random shapes rendered with
            the objects (placed after the occluders, drawn from the same generator), never annotated.
        source_poses: None, or a sequence of source images, each a sequence of (obj_id, R (3, 3),
            t (3,) mm) of target objects (e.g. a BOP split's GT); each image then uses one of them.
        seed: the run's seed.
    """

    def __init__(
        self,
        objects,
        targets,
        K,
        width: int,
        height: int,
        backgrounds: Backgrounds,
        *,
        poses: PoseRanges = PoseRanges(),
        occlusion: Occlusion = Occlusion(),
        lighting: Lighting = Lighting(),
        distractors: Distractors = Distractors(),
        source_poses=None,
        seed: int = 0,
    ):
        self.targets = [int(o) for o in targets]
        if not self.targets:
            raise ValueError("targets: expected at least one obj_id, got none")
        if len(set(self.targets)) != len(self.targets):
            raise ValueError(f"targets: expected distinct obj_ids, got {self.targets}")
        missing = [o for o in self.targets if o not in objects]
        if missing:
            raise ValueError(f"targets: obj_ids {missing} are not among the objects given ({sorted(objects)})")
        self.meshes = {int(o): _Mesh(m) for o, m in objects.items()}
        self.occluders = [o for o in sorted(self.meshes) if o not in self.targets]
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = int(width), int(height)
        if (backgrounds.width, backgrounds.height) != (self.width, self.height):
            raise ValueError(
                f"backgrounds: expected size {self.width}x{self.height}, got {backgrounds.width}x{backgrounds.height}"
            )
        self.backgrounds = backgrounds
        self.poses, self.occlusion, self.lighting = poses, occlusion, lighting
        if not isinstance(distractors, Distractors):
            raise TypeError(f"distractors: expected a Distractors, got {type(distractors).__name__}")
        self.distractors = distractors
        self.source_poses = None
        if source_poses is not None:
            kept = [
                [
                    (int(o), np.asarray(R, np.float64), np.asarray(t, np.float64))
                    for o, R, t in img
                    if int(o) in self.targets
                ]
                for img in source_poses
            ]
            self.source_poses = [img for img in kept if img]
            if not self.source_poses:
                raise ValueError(f"source_poses: no source image holds any of the targets {self.targets}")
        self.seed = int(seed)

    def __call__(self, index: int) -> SynthImage:
        rng = image_rng(self.seed, index)
        image = self.backgrounds.sample(rng)
        meshes, poses = [], []
        if self.source_poses is not None:
            for obj_id, R, t in self.source_poses[int(rng.integers(len(self.source_poses)))]:
                meshes.append(self.meshes[obj_id])
                poses.append((R, t))
        else:
            for obj_id in self.targets:
                meshes.append(self.meshes[obj_id])
                poses.append(sample_pose(rng, self.K, self.width, self.height, meshes[-1].radius, self.poses))
        targets = list(range(len(meshes)))
        n_occ = min(len(self.occluders), int(rng.integers(self.occlusion.objects[0], self.occlusion.objects[1] + 1)))
        for obj_id in rng.choice(self.occluders, size=n_occ, replace=False) if n_occ else ():
            k = targets[int(rng.integers(len(targets)))]
            occ = self.meshes[int(obj_id)]
            d_t = float(np.linalg.norm(poses[k][1]))
            d = max(d_t * rng.uniform(*self.occlusion.object_distance), occ.radius + 50.0)
            reach = float(self.K[0, 0]) * (meshes[k].radius / d_t + occ.radius / d)
            phi = rng.uniform(0, 2 * np.pi)
            uv = _project(self.K, poses[k][1]) + rng.uniform(*self.occlusion.object_offset) * reach * np.array(
                [np.cos(phi), np.sin(phi)]
            )
            R_a = look_at_rotation(rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1)), rng.uniform(0, 2 * np.pi))
            R, t = lift_pose(
                torch.from_numpy(R_a),
                torch.from_numpy(uv),
                torch.tensor(d, dtype=torch.float64),
                torch.from_numpy(self.K),
            )
            meshes.append(occ)
            poses.append((R.numpy(), t.numpy()))
        extra = self._distractors(rng, meshes, poses, targets) if self.distractors.enabled else []
        light = self.lighting.sample(rng)
        r = render(
            [m.posed(R, t) for m, (R, t) in zip(meshes, poses)] + [m.posed(R, t) for m, R, t in extra],
            self.K,
            self.height,
            self.width,
            outputs=("rgb", "ids"),
            **light,
        )
        drawn = r.ids >= 0
        image[drawn] = r.rgb[drawn]
        visible = [r.ids == k for k in range(len(meshes))]
        ids = r.ids
        if extra:
            # distractors are background for every instance; keep their own layers for the edge blur
            ids = np.where(ids >= len(meshes), ids + _DISTRACTOR_LAYERS, ids)
        return _finish(image, self.K, meshes, poses, ids, visible, targets, self.occlusion, self.backgrounds, rng)

    def _distractors(self, rng: np.random.Generator, meshes, poses, targets) -> list:
        """Random shapes placed as :class:`pymeshpose.data.distractors.Distractors` says: (mesh, R, t)."""
        cfg = self.distractors
        out = []
        for _ in range(int(rng.integers(cfg.count[0], cfg.count[1] + 1))):
            texture = None if rng.random() < 1 / 3 else np.ascontiguousarray(_shape_fill(rng, self.backgrounds, 64, 64))
            mesh = _Mesh(distractor_mesh(rng, rng.uniform(*cfg.diameter), texture))
            if targets and rng.random() < cfg.near:
                k = targets[int(rng.integers(len(targets)))]
                d_t = float(np.linalg.norm(poses[k][1]))
                d = max(d_t * rng.uniform(*cfg.distance), mesh.radius + 50.0)
                reach = float(self.K[0, 0]) * (meshes[k].radius / d_t + mesh.radius / d)
                phi = rng.uniform(0, 2 * np.pi)
                uv = _project(self.K, poses[k][1]) + rng.uniform(*cfg.offset) * reach * np.array(
                    [np.cos(phi), np.sin(phi)]
                )
            else:
                d = max(rng.uniform(*self.poses.distance), mesh.radius + 50.0)
                uv = rng.uniform((0.0, 0.0), (self.width - 1.0, self.height - 1.0))
            R_a = look_at_rotation(rng.uniform(0, 2 * np.pi), np.arcsin(rng.uniform(-1, 1)), rng.uniform(0, 2 * np.pi))
            R, t = lift_pose(
                torch.from_numpy(R_a),
                torch.from_numpy(np.asarray(uv, np.float64)),
                torch.tensor(d, dtype=torch.float64),
                torch.from_numpy(self.K),
            )
            out.append((mesh, R.numpy(), t.numpy()))
        return out


class PastedScenes:
    """Real object instances cut out by their masks and pasted onto random backgrounds (the ``paste`` mode).

    This is the paper's training data for LINEMOD ("Cut and Paste", Dwibedi et al. 2017): the
    source is a BOP split with ``mask_visib`` (e.g. LINEMOD's real images, restricted to the
    training part of :func:`pymeshpose.data.splits.split_sequence`). Image ``index``: a source image
    (uniform among those holding a target instance with a visible mask and ``visib_fract >=
    min_visib``), a background, then every such target instance of it, farthest first, pasted by
    its visible mask:

    * ``reposition=False`` (default): at its own pixels. The pose is the source's, exactly: only the
      background changes.
    * ``reposition=True``: moved so that its centroid lands at a random pixel (drawn as in
      :func:`sample_pose`, with ``inside``), by the image of a camera rotation about its centre:
      ``R_d = R_c(uv') R_c(uv)^T`` (R_c: :func:`pymeshpose.geometry.ray_rotation`), pixels warped by
      the homography ``H = K R_d K^-1``, pose ``R' = R_d R``, ``t' = R_d t``. That is exact for a
      pinhole camera (it is what a rotated camera sees), so the pose stays valid; the distance,
      hence the scale, is kept (scaling a cut-out is not the image of any rigid motion).

    Then occluding shapes (:class:`Occlusion`; occluding objects are not pasted). The full masks
    (and bbox_obj, px_count_all) are rendered from the models in the (new) poses; a visible mask is
    the pasted mask within the full one, minus nearer pastes and shapes. Parts the source had
    occluded stay missing (they show the new background), which visib_fract reflects.

    Args:
        source: a ``pymeshpose.data.bop.BopDataset`` with mask_visib files.
        objects: obj_id -> object model, for every target.
        targets: obj_ids to paste.
        backgrounds: the background source (its size must be the source images' size).
        images: None (every source image), or the (scene_id, im_id) pairs to draw from.
        reposition: see above. inside: as :attr:`PoseRanges.inside`.
        occlusion: :class:`Occlusion` (only ``shapes``, ``shape_size``, ``shape_offset`` are used).
        min_visib: smallest visib_fract of a pasted instance (instances without scene_gt_info pass).
        seed: the run's seed.
    """

    def __init__(
        self,
        source,
        objects,
        targets,
        backgrounds: Backgrounds,
        *,
        images=None,
        reposition: bool = False,
        inside: float = 0.8,
        occlusion: Occlusion = Occlusion(objects=(0, 0)),
        min_visib: float = 0.1,
        seed: int = 0,
    ):
        self.targets = [int(o) for o in targets]
        missing = [o for o in self.targets if o not in objects]
        if not self.targets or missing:
            raise ValueError(
                f"targets: expected obj_ids among the objects given ({sorted(objects)}), got {self.targets}"
            )
        if not (0.0 <= inside <= 1.0):
            raise ValueError(f"inside: expected 0 <= inside <= 1, got {inside}")
        self.meshes = {o: _Mesh(objects[o]) for o in self.targets}
        self.source, self.backgrounds = source, backgrounds
        self.reposition, self.inside, self.occlusion, self.seed = (
            bool(reposition),
            float(inside),
            occlusion,
            int(seed),
        )
        allowed = None if images is None else {(int(s), int(i)) for s, i in images}
        self.items: list[tuple[tuple[int, int], list[int]]] = []
        for key in source.image_keys:
            if allowed is not None and key not in allowed:
                continue
            img = source.image(*key)
            chosen = [
                inst.inst_id
                for inst in img.instances
                if inst.obj_id in self.meshes
                and inst.mask_visib_path is not None
                and (inst.visib_fract is None or inst.visib_fract >= min_visib)
            ]
            if chosen:
                self.items.append((key, chosen))
        if not self.items:
            raise ValueError(
                f"source: no image of {source.split_dir} holds an instance of {self.targets} with a "
                f"mask_visib file and visib_fract >= {min_visib}"
                + ("" if allowed is None else f" among the {len(allowed)} images given")
            )

    def __call__(self, index: int) -> SynthImage:
        rng = image_rng(self.seed, index)
        key, inst_ids = self.items[int(rng.integers(len(self.items)))]
        img = self.source.image(*key)
        rgb = img.image
        height, width = rgb.shape[:2]
        image = self.backgrounds.sample(rng, (width, height))
        K = img.K
        Kt = torch.from_numpy(K)
        insts = sorted((img.instances[i] for i in inst_ids), key=lambda inst: -float(np.linalg.norm(inst.t)))
        meshes, poses, visible = [], [], []
        ids = np.full((height, width), -1, np.int32)
        for k, inst in enumerate(insts):
            mesh = self.meshes[inst.obj_id]
            R, t, pixels, mask = inst.R, inst.t, rgb, inst.mask_visib
            if self.reposition:
                margin = self.inside * float(K[0, 0]) * mesh.radius / float(np.linalg.norm(t))
                uv_new = [
                    rng.uniform(margin, n - 1 - margin) if margin < n - 1 - margin else 0.5 * (n - 1)
                    for n in (width, height)
                ]
                R_old = ray_rotation(torch.from_numpy(_project(K, t)), Kt)
                R_new = ray_rotation(torch.tensor(uv_new, dtype=torch.float64), Kt)
                R_d = (R_new @ R_old.mT).numpy()
                H = K @ R_d @ np.linalg.inv(K)
                pixels = cv2.warpPerspective(rgb, H, (width, height), flags=cv2.INTER_LINEAR)
                mask = cv2.warpPerspective(mask.astype(np.float32), H, (width, height), flags=cv2.INTER_LINEAR) >= 0.5
                R, t = R_d @ R, R_d @ t
            image[mask] = pixels[mask]
            for v in visible:
                v &= ~mask
            ids[mask] = k
            meshes.append(mesh)
            poses.append((R, t))
            visible.append(mask.copy())
        return _finish(
            image, K, meshes, poses, ids, visible, list(range(len(meshes))), self.occlusion, self.backgrounds, rng
        )


# ----------------------------------------------------------------------------------------------
# Writing a dataset: worker pool, per-image shards, resume
# ----------------------------------------------------------------------------------------------

#: images per scene folder (as BOP's PBR training sets)
