"""Synthetic training data in the BOP format: rendered or cut-and-pasted objects on random backgrounds.

Two generators make one image from (seed, index) alone (:func:`image_rng`):

* :class:`RenderedScenes` (mode "render"): the target objects in random poses (:class:`PoseRanges`)
  or in the GT poses of a BOP split, other objects of the dataset and random 2D shapes in front of
  them (:class:`Occlusion`, as in LINEMOD-OCCLUSION), rendered by :mod:`pymeshpose.render` with
  random lighting (:class:`Lighting`) over a background (:class:`Backgrounds`: crops of
  photographs, or :func:`procedural_texture`). Visible masks come from the renderer's instance map
  minus the shapes.
* :class:`PastedScenes` (mode "paste"): the paper's "Cut and Paste" of real instances, cut out by
  their masks, onto random backgrounds, at their own pixels or moved by an exact camera-rotation
  homography.

:func:`run_generator` writes a generator's images into a BOP split with a pool of worker processes,
resumably; :func:`synthesize` (the ``pymeshpose synth`` command) sets the whole run up from a BOP
dataset. Online augmentation at load time is :mod:`pymeshpose.data.augment`.

Images here are (H, W, 3) uint8 RGB numpy arrays (OpenCV's BGR only at file boundaries), masks are
(H, W) bool; pixel (row i, column j) is centred at (u, v) = (j, i). Every random draw comes from the
``np.random.Generator`` passed in.

Random poses are built allocentrically: a virtual camera on a sphere around the object looks at
its model-frame origin (the centroid: BOP models are centred near it), with the model's +z axis up
in the image, then rolls about its optical axis; the object is then moved to a random pixel along
its ray, ``R = R_c R_a``, ``t = d r`` (:func:`pymeshpose.geometry.lift_pose`), which keeps its
distance and its appearance from the centroid's ray.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from pymeshpose._io import atomic_write_bytes
from pymeshpose.data.bop import load_camera, load_models_info
from pymeshpose.data.distractors import Distractors
from pymeshpose.data.synth.poses import PoseRanges, look_at_rotation, sample_pose
from pymeshpose.data.synth.scenes import (
    Lighting,
    Occlusion,
    PastedScenes,
    RenderedScenes,
    SynthImage,
    SynthInstance,
    image_rng,
)
from pymeshpose.data.synth.textures import (
    IMAGE_SUFFIXES,
    Backgrounds,
    list_images,
    procedural_texture,
    random_shape_mask,
)
from pymeshpose.data.synth.writer import CONFIG_NAME, IMAGES_PER_SCENE, SHARDS, image_key, run_generator

__all__ = [
    "CONFIG_NAME",
    "IMAGES_PER_SCENE",
    "IMAGE_SUFFIXES",
    "SHARDS",
    "Backgrounds",
    "Lighting",
    "Occlusion",
    "PastedScenes",
    "PoseRanges",
    "RenderedScenes",
    "SynthImage",
    "SynthInstance",
    "image_key",
    "image_rng",
    "list_images",
    "look_at_rotation",
    "procedural_texture",
    "random_shape_mask",
    "run_generator",
    "sample_pose",
    "synthesize",
]


def _copy_if_changed(src: Path, dst: Path) -> None:
    if dst.exists() and (src.resolve() == dst.resolve() or dst.stat().st_size == src.stat().st_size):
        return
    atomic_write_bytes(dst, src.read_bytes())


def synthesize(
    bop_root,
    dataset: str,
    obj_ids,
    out,
    num_images: int,
    *,
    split: str = "train_synth",
    mode: str = "render",
    backgrounds=None,
    seed: int = 0,
    workers: int = 2,
    source_split: str | None = None,
    source_images=None,
    poses: PoseRanges = PoseRanges(),
    occlusion: Occlusion = Occlusion(),
    lighting: Lighting = Lighting(),
    distractors: Distractors = Distractors(),
    occluder_ids=None,
    reposition: bool = False,
    min_visib: float = 0.1,
    image_ext: str = ".jpg",
    progress: bool = True,
) -> Path:
    """Synthesises a BOP-format training split (the Python API of ``pymeshpose synth``).

    Output layout (itself a BOP dataset; read it with ``BopDataset(out, dataset, split)``, or
    ``--bop-root OUT --dataset DATASET --split SPLIT`` on the command line)::

        OUT/DATASET/camera.json                      copied from the source dataset
        OUT/DATASET/models/, models_eval/            copied (models_info.json and the meshes)
        OUT/DATASET/SPLIT/synth_config.json          the settings (a resume must use the same)
        OUT/DATASET/SPLIT/SSSSSS/rgb/IIIIII.jpg      image index = 1000 * S + I (1000 per scene)
        OUT/DATASET/SPLIT/SSSSSS/mask/IIIIII_KKKKKK.png, mask_visib/...   per instance K
        OUT/DATASET/SPLIT/SSSSSS/scene_gt.json, scene_camera.json, scene_gt_info.json
        OUT/DATASET/SPLIT/SSSSSS/shards/IIIIII.json  per-image completion records (see run_generator)

    Modes: ``"render"`` (:class:`RenderedScenes`: rendered objects with occluders on backgrounds;
    with ``source_split``, the targets take the GT poses of that split's images) and ``"paste"``
    (:class:`PastedScenes`: cut-and-paste of the real instances of ``source_split``, which needs
    mask_visib files). The camera (K, image size) is the source dataset's camera.json (in paste
    mode, each source image's). Running again with a larger ``num_images`` (or after an
    interruption) adds the missing images only; see :func:`run_generator`.

    Args:
        bop_root: folder holding the source dataset (``bop_root/dataset``).
        dataset: dataset name, e.g. "lmo".
        obj_ids: the target objects (each appears once per image in render mode).
        out: output root (may be ``bop_root`` itself: the split is then added to the source dataset).
        num_images: number of images.
        split: output split name.
        mode: "render" or "paste".
        backgrounds: folder of background photographs, or None for procedural textures.
        seed: the run's seed; image i is a function of (seed, i) only.
        workers: worker processes (each makes whole images).
        source_split: split of the source dataset giving poses (render) or instances (paste).
        source_images: None, or (scene_id, im_id) pairs of source_split to use.
        poses, occlusion, lighting: :class:`PoseRanges`, :class:`Occlusion`, :class:`Lighting`.
        distractors: :class:`pymeshpose.data.distractors.Distractors` (render mode; the paste mode
            refuses any).
        occluder_ids: objects that may occlude (render mode); None = every non-target object of the
            dataset when ``occlusion.objects`` allows any.
        reposition: paste mode, see :class:`PastedScenes`. min_visib: paste mode, see there.
        image_ext: ".jpg" or ".png". progress: show a progress bar.

    Returns:
        The split folder ``out/dataset/split``.
    """
    from pymeshpose.data.objects import ObjectModel

    src = Path(bop_root) / dataset
    _check_mode(mode, distractors, source_split)
    camera = load_camera(src / "camera.json")
    models_dir = src / "models"
    targets, occluders = _object_ids(models_dir, dataset, obj_ids, occluder_ids, mode, occlusion)
    objects = {o: ObjectModel.from_bop(models_dir, o) for o in targets + occluders}
    if source_images is not None:
        source_images = sorted({(int(s), int(i)) for s, i in source_images})
    options = _SynthOptions(
        mode, seed, source_split, source_images, poses, occlusion, lighting, distractors, reposition, min_visib
    )
    bg = Backgrounds(camera["width"], camera["height"], backgrounds)
    generator = _make_generator(options, bop_root, dataset, objects, targets, camera, bg)
    out_dir = Path(out) / dataset
    _copy_source_files(src, out_dir)
    config = _synth_config(options, src, targets, occluders, backgrounds, bg, camera)
    split_dir = out_dir / split
    run_generator(
        generator, split_dir, num_images, config=config, workers=workers, image_ext=image_ext, progress=progress
    )
    return split_dir


@dataclass(frozen=True)
class _SynthOptions:
    """How :func:`synthesize` makes the images: its arguments of the same names (``source_images`` sorted)."""

    mode: str
    seed: int
    source_split: str | None
    source_images: list[tuple[int, int]] | None
    poses: PoseRanges
    occlusion: Occlusion
    lighting: Lighting
    distractors: Distractors
    reposition: bool
    min_visib: float


def _check_mode(mode: str, distractors: Distractors, source_split: str | None) -> None:
    """Checks that ``mode`` is known and that the paste mode has a source split and no distractors.

    Raises:
        ValueError: an unknown mode, or the paste mode with distractors or without a source split.
    """
    if mode not in ("render", "paste"):
        raise ValueError(f"mode: expected 'render' or 'paste', got {mode!r}")
    if mode == "paste" and distractors.enabled:
        raise ValueError(f"distractors: the paste mode takes none, got count {distractors.count}")
    if mode == "paste" and source_split is None:
        raise ValueError("source_split: the paste mode needs a source split with mask_visib files, got None")


def _object_ids(
    models_dir: Path, dataset: str, obj_ids, occluder_ids, mode: str, occlusion: Occlusion
) -> tuple[list[int], list[int]]:
    """The target objects and the objects that may occlude them, checked against ``models_dir/models_info.json``.

    Occluders exist in render mode only, and only when ``occlusion.objects`` allows any.

    Raises:
        ValueError: no target, a target that is no object of the dataset, or an occluder that is
            a target or no object of the dataset.
    """
    available = sorted(load_models_info(models_dir / "models_info.json"))
    targets = [int(o) for o in obj_ids]
    unknown = [o for o in targets if o not in available]
    if not targets or unknown:
        raise ValueError(f"obj_ids: expected objects of {dataset} ({available}), got {targets}")
    if mode == "render" and occlusion.objects[1] > 0:
        occluders = (
            [o for o in available if o not in targets] if occluder_ids is None else [int(o) for o in occluder_ids]
        )
        bad = [o for o in occluders if o not in available or o in targets]
        if bad:
            raise ValueError(f"occluder_ids: expected non-target objects of {dataset}, got {bad}")
    else:
        occluders = []
    return targets, occluders


def _make_generator(
    options: _SynthOptions, bop_root, dataset: str, objects: dict, targets: list[int], camera: dict, bg: Backgrounds
) -> RenderedScenes | PastedScenes:
    """The image generator of ``options.mode``: :class:`RenderedScenes` or :class:`PastedScenes`."""
    from pymeshpose.data.bop import BopDataset

    if options.mode == "render":
        source_poses = None
        if options.source_split is not None:
            source_poses = _source_poses(bop_root, dataset, options.source_split, options.source_images, targets)
        return RenderedScenes(
            objects,
            targets,
            camera["K"],
            camera["width"],
            camera["height"],
            bg,
            poses=options.poses,
            occlusion=options.occlusion,
            lighting=options.lighting,
            distractors=options.distractors,
            source_poses=source_poses,
            seed=options.seed,
        )
    ds = BopDataset(bop_root, dataset, options.source_split)
    return PastedScenes(
        ds,
        objects,
        targets,
        bg,
        images=options.source_images,
        reposition=options.reposition,
        inside=options.poses.inside,
        occlusion=options.occlusion,
        min_visib=options.min_visib,
        seed=options.seed,
    )


def _source_poses(bop_root, dataset: str, split: str, images, targets: list[int]) -> list[list[tuple]]:
    """The GT poses ``(obj_id, R, t)`` of the targets in each image of ``split`` (or of ``images``, if given)."""
    from pymeshpose.data.bop import BopDataset

    ds = BopDataset(bop_root, dataset, split, obj_ids=targets)
    keys = ds.image_keys if images is None else [k for k in ds.image_keys if k in set(images)]
    return [[(i.obj_id, i.R, i.t) for i in ds.image(*k).instances if i.obj_id in targets] for k in keys]


def _copy_source_files(src: Path, out_dir: Path) -> None:
    """Copies camera.json and the files of models/ and models_eval/ of the dataset ``src`` into ``out_dir``."""
    _copy_if_changed(src / "camera.json", out_dir / "camera.json")
    for folder in ("models", "models_eval"):
        if (src / folder).is_dir():
            for f in sorted((src / folder).iterdir()):
                if f.is_file():
                    _copy_if_changed(f, out_dir / folder / f.name)


def _synth_config(
    options: _SynthOptions,
    src: Path,
    targets: list[int],
    occluders: list[int],
    backgrounds,
    bg: Backgrounds,
    camera: dict,
) -> dict:
    """The settings written to synth_config.json, which a resume must repeat."""
    from pymeshpose._runtime import __version__

    return {
        "pymeshpose": __version__,
        "mode": options.mode,
        "source": str(src.resolve()),
        "obj_ids": targets,
        "occluder_ids": occluders,
        "seed": int(options.seed),
        "backgrounds": None if backgrounds is None else [p.name for p in bg.files],
        "source_split": options.source_split,
        "source_images": options.source_images,
        "poses": asdict(options.poses),
        "occlusion": asdict(options.occlusion),
        "lighting": asdict(options.lighting),
        "reposition": bool(options.reposition),
        # only when used, so that splits made before distractors existed still resume
        **(
            {"distractors": asdict(options.distractors)}
            if options.distractors.enabled and options.mode == "render"
            else {}
        ),
        "min_visib": float(options.min_visib),
        "K": np.asarray(camera["K"]).reshape(-1).tolist(),
        "width": camera["width"],
        "height": camera["height"],
    }
