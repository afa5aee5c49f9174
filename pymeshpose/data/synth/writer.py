"""Writing a generator's images into a BOP split with a pool of worker processes, resumably."""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from pymeshpose.data.bop import (
    load_json,
    save_image,
    save_json,
    save_mask,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
)
from pymeshpose.data.synth.scenes import SynthImage

IMAGES_PER_SCENE = 1000
CONFIG_NAME = "synth_config.json"
SHARDS = "shards"

_WORKER: dict = {}


def image_key(index: int) -> tuple[int, int]:
    """(scene_id, im_id) of image ``index``: scene ``index // 1000``, image ``index % 1000``."""
    return index // IMAGES_PER_SCENE, index % IMAGES_PER_SCENE


def _shard_path(split_dir: Path, index: int) -> Path:
    scene_id, im_id = image_key(index)
    return split_dir / f"{scene_id:06d}" / SHARDS / f"{im_id:06d}.json"


def _write_image(split_dir: Path, index: int, sample: SynthImage, image_ext: str, jpg_quality: int) -> None:
    """Writes image ``index``: rgb, masks, then (last) its shard, each atomically.

    The shard (``<scene>/shards/<im_id>.json``: the image's scene_gt, scene_camera and scene_gt_info
    entries) is the completion record: it exists only once every file of the image is in place.
    """
    scene_id, im_id = image_key(index)
    d = split_dir / f"{scene_id:06d}"
    save_image(d / "rgb" / f"{im_id:06d}{image_ext}", sample.rgb, jpg_quality)
    for k, inst in enumerate(sample.instances):
        save_mask(d / "mask" / f"{im_id:06d}_{k:06d}.png", inst.mask)
        save_mask(d / "mask_visib" / f"{im_id:06d}_{k:06d}.png", inst.mask_visib)
    shard = {
        "scene_id": scene_id,
        "im_id": im_id,
        "cam_K": sample.K.reshape(-1).tolist(),
        "gts": [
            {
                "obj_id": inst.obj_id,
                "cam_R_m2c": np.asarray(inst.R).reshape(-1).tolist(),
                "cam_t_m2c": np.asarray(inst.t).reshape(-1).tolist(),
            }
            for inst in sample.instances
        ],
        "gt_info": [
            {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in inst.gt_info.items()}
            for inst in sample.instances
        ],
    }
    save_json(_shard_path(split_dir, index), shard)


def _load_shard(path: Path) -> dict | None:
    try:
        shard = load_json(path)
    except (FileNotFoundError, ValueError):
        return None
    return shard if isinstance(shard, dict) and {"scene_id", "im_id", "cam_K", "gts", "gt_info"} <= set(shard) else None


def _finished(split_dir: Path) -> dict[int, dict]:
    """index -> shard of every finished image (a shard that does not parse counts as unfinished)."""
    done = {}
    for scene_dir in sorted(p for p in split_dir.glob("[0-9]" * 6) if p.is_dir()):
        for path in sorted((scene_dir / SHARDS).glob("[0-9]" * 6 + ".json")):
            shard = _load_shard(path)
            if shard is not None:
                done[int(scene_dir.name) * IMAGES_PER_SCENE + int(path.stem)] = shard
    return done


def _init_worker(generator, split_dir, image_ext, jpg_quality, threads) -> None:
    from pymeshpose._runtime import set_num_threads

    # One thread per worker process: the pool already keeps every core busy.
    if threads is not None:
        set_num_threads(threads)
        cv2.setNumThreads(threads)
    _WORKER.update(generator=generator, split_dir=Path(split_dir), image_ext=image_ext, jpg_quality=jpg_quality)


def _work(index: int) -> int:
    w = _WORKER
    _write_image(w["split_dir"], index, w["generator"](index), w["image_ext"], w["jpg_quality"])
    return index


def _merge_shards(split_dir: Path, shards: dict[int, dict]) -> None:
    """Rebuilds every scene's scene_gt / scene_camera / scene_gt_info JSON from the shards."""
    scenes: dict[int, dict[str, dict]] = {}
    for index in sorted(shards):
        s = shards[index]
        scene = scenes.setdefault(int(s["scene_id"]), {"gt": {}, "camera": {}, "info": {}})
        im_id = int(s["im_id"])
        scene["gt"][im_id] = [
            {
                "obj_id": int(g["obj_id"]),
                "cam_R_m2c": np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3),
                "cam_t_m2c": np.asarray(g["cam_t_m2c"], np.float64),
            }
            for g in s["gts"]
        ]
        scene["camera"][im_id] = {"cam_K": np.asarray(s["cam_K"], np.float64).reshape(3, 3), "depth_scale": 1.0}
        scene["info"][im_id] = [
            {k: (np.asarray(v, np.int64) if k.startswith("bbox") else v) for k, v in i.items()} for i in s["gt_info"]
        ]
    for scene_id, scene in scenes.items():
        d = split_dir / f"{scene_id:06d}"
        save_scene_gt(d / "scene_gt.json", scene["gt"])
        save_scene_camera(d / "scene_camera.json", scene["camera"])
        save_scene_gt_info(d / "scene_gt_info.json", scene["info"])


def run_generator(
    generator,
    split_dir,
    num_images: int,
    *,
    config: dict | None = None,
    workers: int = 2,
    image_ext: str = ".jpg",
    jpg_quality: int = 95,
    progress: bool = True,
) -> list[int]:
    """Makes images ``0 .. num_images - 1`` of ``generator`` into a BOP split folder, resuming.

    Images are written by a pool of ``workers`` processes, each making whole images (``workers=1``
    works in this process). Each image's files are written atomically and then its shard (the
    completion record, see :func:`_write_image`); images with a shard are skipped, so an interrupted
    run resumes where it stopped and never rewrites a finished image, and a half-written one (no
    shard) is made again. Finally the scene JSON files are rebuilt from all the shards. The image
    content depends only on the generator and the index (:func:`image_rng`), not on ``workers``.

    Args:
        generator: a callable index -> :class:`SynthImage` (:class:`RenderedScenes`,
            :class:`PastedScenes`); with ``workers > 1`` it is pickled to each worker once.
        split_dir: ``<root>/<dataset>/<split>``.
        num_images: how many images the split should hold.
        config: JSON-serialisable description of the generator; saved in ``synth_config.json`` on the
            first run and compared on a resume (a different one raises ValueError, since the images
            would then mix two settings).
        workers: number of processes, >= 1.
        image_ext: ".jpg" (BOP's PBR convention, ~10x smaller) or ".png" (lossless).
        jpg_quality: JPEG quality.
        progress: show a tqdm progress bar (on stderr).

    Returns:
        The indices made by this call (the others were already finished).
    """

    if not isinstance(num_images, (int, np.integer)) or num_images < 0:
        raise ValueError(f"num_images: expected an integer >= 0, got {num_images!r}")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if image_ext not in (".jpg", ".png"):
        raise ValueError(f"image_ext: expected '.jpg' or '.png', got {image_ext!r}")
    split_dir = Path(split_dir)
    split_dir.mkdir(parents=True, exist_ok=True)
    if config is not None:
        config = {**config, "image_ext": image_ext, "jpg_quality": int(jpg_quality)}
        config = json.loads(json.dumps(config))  # normalise tuples to lists, as they come back from disk
        path = split_dir / CONFIG_NAME
        if path.is_file():
            old = load_json(path)
            if old != config:
                diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
                raise ValueError(
                    f"{split_dir}: already holds images made with other settings ({', '.join(diff)} "
                    f"differ, see {path}); use another output folder or split to change them"
                )
        else:
            save_json(path, config)
    # the temporary files of atomic writes that a kill interrupted (readers skip them; they only pile up)
    for stale in split_dir.rglob(".*.tmp"):
        stale.unlink(missing_ok=True)
    done = _finished(split_dir)
    todo = [i for i in range(int(num_images)) if i not in done]
    pool = None
    if workers > 1 and len(todo) > 1:
        # Not fork: a child forked from a process whose OpenMP pool (torch's, the renderer's) has run
        # can hang in its first parallel region. The forkserver forks clean, preloaded processes; like
        # spawn, it imports the caller's __main__ (scripts need the `if __name__ == "__main__"` guard).
        if "forkserver" in mp.get_all_start_methods():
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(["pymeshpose.data.synth"])
        else:
            ctx = mp.get_context("spawn")
        pool = ProcessPoolExecutor(
            min(workers, len(todo)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(generator, str(split_dir), image_ext, jpg_quality, 1),
        )
    bar = tqdm(
        total=int(num_images),
        initial=int(num_images) - len(todo),
        desc=f"synth {split_dir.name}",
        unit="img",
        disable=not progress or not todo,
        dynamic_ncols=True,
    )
    try:
        if pool is None:
            _init_worker(generator, split_dir, image_ext, jpg_quality, None)
            for i in todo:
                _work(i)
                bar.update()
        else:
            futures = [pool.submit(_work, i) for i in todo]
            for f in as_completed(futures):
                f.result()
                bar.update()
    except (BrokenProcessPool, BrokenPipeError) as e:
        raise RuntimeError(
            "a synthesis worker process died; a script that calls this must guard its top level "
            "with `if __name__ == '__main__':` (the workers import it), or use workers=1"
        ) from e
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
        _WORKER.clear()
    _merge_shards(split_dir, _finished(split_dir))
    return todo
