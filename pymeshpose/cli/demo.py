"""``pymeshpose demo``: the whole pipeline on one object in a few minutes on a CPU.

    pymeshpose demo                                   # the built-in demo object, ~10 minutes on 2 cores
    pymeshpose demo --minutes 1 --out /tmp/demo       # shorter training
    pymeshpose demo --bop-root ../shared/data --dataset lmo --obj 1 --backgrounds ../shared/data/backgrounds

Steps (each printed with its time):

1. the object: the demo object made in code (:mod:`pymeshpose.data.demo_object`, written as a BOP
   dataset), or object ``--obj`` of the BOP dataset ``--bop-root/--dataset``;
2. synthetic data (:func:`pymeshpose.data.synth.synthesize`): a training split and, unless the
   dataset has real test images, a test split of other random poses; backgrounds are the package's
   procedural textures unless ``--backgrounds`` names a folder of photographs;
3. training (:func:`pymeshpose.train.task.train`) for about ``--minutes`` of wall-clock time: whole
   epochs are run (resuming the run) while the next one fits in the budget;
4. evaluation of the last checkpoint (``pymeshpose eval``'s :func:`evaluate_checkpoints`) on the
   test images (a dataset's real ``test`` split when it has one), with ROIs from the ground-truth
   boxes;
5. a report folder ``--out/report``: README.md (what was done, the tables, the pictures), metrics
   files, the BOP results CSV, the accuracy-threshold curve, the residual histogram, the training
   curve and pose pictures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pymeshpose.data.synth import PoseRanges
    from pymeshpose.train import TrainConfig

#: The mask loss weight of the demo's training. L_m is a per-pixel mean of the BCE while L_c is a
#: per-pixel sum (paper eqs. 2-3); with lambda_m = 1 the mask head gets ~1/S^2 of the heatmap's
#: gradient and a few minutes of training leave it soft (measured: mean probability 0.5 on the
#: object, the mask box ~1.6x too small, so the distance ~1.6x too far). Weighting the mean by
#: about the pixel count of a 32-64 px ROI balances the two.
DEMO_LAMBDA_M = 1000.0


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pymeshpose demo",
        description="Build (or pick) an object, synthesise training data, train for a few minutes, evaluate and "
        "write a report folder with tables and pictures.",
    )
    p.add_argument("--out", default="pymeshpose-demo", metavar="DIR", help="output folder (default ./pymeshpose-demo)")
    p.add_argument(
        "--minutes",
        type=float,
        default=6.0,
        metavar="M",
        help="training budget in minutes of wall-clock time (default 6; the whole demo takes ~10)",
    )
    p.add_argument("--bop-root", metavar="ROOT", help="use an object of this BOP root instead of the demo object")
    p.add_argument("--dataset", metavar="NAME", help="BOP dataset name with --bop-root, e.g. lmo")
    p.add_argument("--obj", type=int, default=1, metavar="ID", help="BOP object id with --bop-root (default 1)")
    p.add_argument(
        "--backgrounds", metavar="DIR", help="folder of background photographs (default: procedural textures)"
    )
    p.add_argument("--train-images", type=int, metavar="N", help="synthetic training images (default: from --minutes)")
    p.add_argument(
        "--test-images",
        type=int,
        default=60,
        metavar="N",
        help="synthetic test images when the dataset has no real test split (default 60)",
    )
    p.add_argument(
        "--roi-size",
        type=int,
        default=64,
        metavar="S",
        help="ROI side in pixels, a multiple of 32 (default 64: small, for a CPU)",
    )
    p.add_argument(
        "--mesh-vertices", type=int, default=500, metavar="V", help="vertices of the reconstructed mesh (default 500)"
    )
    p.add_argument("--workers", type=int, default=2, metavar="N", help="processes for data synthesis (default 2)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="a smoke test: 8 training and 4 test images, one epoch, 32-pixel ROIs, no worker processes",
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="torch and native-core threads (default: torch's, or 1 when the machine is already busy)",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bars")
    return p


def _fail(message: str) -> int:
    print(f"pymeshpose demo: error: {message}", file=sys.stderr)
    return 2


class _Clock:
    """Prints each step with its duration; keeps them for the report."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.steps: list[tuple[str, float]] = []
        self._t = self.start

    def step(self, name: str) -> None:
        print(f"[{time.perf_counter() - self.start:7.1f} s] {name} ...", flush=True)
        self._t = time.perf_counter()
        self.steps.append((name, math.nan))

    def done(self, detail: str = "") -> float:
        dt = time.perf_counter() - self._t
        self.steps[-1] = (self.steps[-1][0], dt)
        print(f"           done in {dt:.1f} s{(': ' + detail) if detail else ''}", flush=True)
        return dt

    @property
    def total(self) -> float:
        return time.perf_counter() - self.start


def _busy_machine_threads() -> int | None:
    """1 when other processes already keep every core busy, else None (torch's default).

    OpenMP threads that wait for each other on oversubscribed cores make small convolutions ~5-10x
    slower than one thread (measured on 2 busy cores), so the demo then runs on one.
    """
    import os

    try:
        load = os.getloadavg()[0]
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    except OSError:
        return None
    if cores > 1 and load >= cores:
        print(f"machine busy (load {load:.1f} on {cores} cores): using 1 thread (set --threads to override)")
        return 1
    return None


def _train_for(config, run_dir: Path, seconds: float, progress: bool) -> dict:
    """Trains whole epochs (resuming the run) while the next one is expected to fit in ``seconds``."""
    from pymeshpose.train.task import train

    start = time.perf_counter()
    epochs = 0
    durations: list[float] = []
    while True:
        t0 = time.perf_counter()
        train(config.replace(epochs=epochs + 1, progress=progress), run_dir, resume=epochs > 0)
        durations.append(time.perf_counter() - t0)
        epochs += 1
        elapsed = time.perf_counter() - start
        if elapsed + max(durations[-2:]) > seconds:
            break
    return {"epochs": epochs, "seconds": time.perf_counter() - start, "epoch_seconds": durations}


def _training_curve(run_dir: Path, folder: Path) -> Path | None:
    from pymeshpose.eval.viz import plot_curves, save_png

    log = run_dir / "log.json"
    if not log.is_file():
        return None
    rows = json.loads(log.read_text()).get("epochs", [])
    if not rows:
        return None
    epochs = [r.get("epoch", k + 1) for k, r in enumerate(rows)]
    curves = {
        k: (epochs, [r[k] for r in rows])
        for k in ("train_total", "train_L_s", "train_L_g", "train_L_a")
        if all(k in r and r[k] is not None for r in rows)
    }
    if not curves:
        return None
    image = plot_curves(curves, "epoch", "loss", "Training losses")
    return save_png(folder / "training.png", image)


def run_demo(
    out,
    *,
    bop_root=None,
    dataset: str | None = None,
    obj_id: int = 1,
    minutes: float = 6.0,
    backgrounds=None,
    train_images: int | None = None,
    test_images: int = 60,
    roi_size: int = 64,
    mesh_vertices: int = 500,
    workers: int = 2,
    seed: int = 0,
    progress: bool = True,
    quick: bool = False,
) -> dict:
    """Runs the demo (module docstring) and returns a summary dict (also written to report/summary.json)."""
    out = Path(out)
    data = out / "data"
    report = out / "report"
    clock = _Clock()
    if quick:
        train_images, test_images, roi_size, minutes, mesh_vertices, workers = 8, 4, 32, min(minutes, 0.02), 100, 1
    if train_images is None:
        # ~1.5 training images per second of budget: a few epochs of a few hundred crops on 2 cores
        train_images = max(40, int(90 * minutes))

    clock.step("1. object")
    obj = _demo_object(data, bop_root, dataset, obj_id)
    clock.done(obj.detail)

    clock.step(f"2. synthesising {train_images} training images")
    test = _synthesize_data(obj, data, bop_root, train_images, test_images, seed, backgrounds, workers, progress)
    which = f"the real {test.root / obj.dataset / 'test'}" if test.real else f"{test_images} synthetic"
    clock.done(f"test images: {which}")

    budget = 60.0 * minutes
    clock.step(f"3. training for ~{budget / 60:.1f} min")
    run_dir = out / "run"
    config = _demo_config(data, obj, roi_size, mesh_vertices, seed, progress)
    if (run_dir / "last.pt").exists():
        raise FileExistsError(f"{run_dir}: holds a previous demo run; remove {out} or choose another --out")
    training = _train_for(config, run_dir, budget, progress)
    clock.done(f"{training['epochs']} epochs")

    clock.step(f"4. evaluating on {test.root / obj.dataset / test.split}")
    # no validation split (the test split is the evaluation): the last checkpoint is the most trained
    checkpoint = run_dir / "last.pt"
    result = _evaluate_demo(checkpoint, data, obj, test, report, named=bop_root is None, progress=progress)
    evaluation = result["evaluation"]
    clock.done()

    clock.step("5. report")
    curve = _training_curve(run_dir, report)
    summary = _demo_summary(obj, train_images, test, roi_size, mesh_vertices, training, checkpoint, result, clock)
    _write_report(report, summary, evaluation, result["files"], curve, clock)
    clock.done(str(report / "README.md"))
    _print_outcome(evaluation, obj.obj_id, clock, report)
    return summary


@dataclass(frozen=True)
class _DemoObject:
    """The demo's object: where it lives, the poses to synthesise it in and how the report names it.

    Attributes:
        dataset: BOP dataset name. obj_id: BOP object id. src_root: the BOP root holding ``dataset``.
        poses: the random poses of the synthetic images. detail: its description in the report.
    """

    dataset: str
    obj_id: int
    src_root: Path
    poses: PoseRanges
    detail: str


def _demo_object(data: Path, bop_root, dataset: str | None, obj_id: int) -> _DemoObject:
    """The built-in demo object (written as a BOP dataset into ``data``), or ``obj_id`` of ``bop_root/dataset``.

    Raises:
        ValueError: ``bop_root`` without ``dataset``.
        FileNotFoundError: the dataset has no model of ``obj_id``.
    """
    from pymeshpose.data.demo_object import DEMO_DATASET, DEMO_OBJ_ID, write_demo_dataset
    from pymeshpose.data.synth import PoseRanges

    if bop_root is None:
        write_demo_dataset(data, DEMO_DATASET)
        return _DemoObject(
            DEMO_DATASET, DEMO_OBJ_ID, data, PoseRanges(distance=(350.0, 700.0)), "the built-in demo object"
        )
    if dataset is None:
        raise ValueError("--dataset: expected a BOP dataset name with --bop-root")
    src_root = Path(bop_root)
    source = src_root / dataset
    if not (source / "models" / f"obj_{obj_id:06d}.ply").is_file():
        raise FileNotFoundError(f"--obj: {source / 'models' / f'obj_{obj_id:06d}.ply'}: no such object model")
    return _DemoObject(dataset, obj_id, src_root, PoseRanges(), f"object {obj_id} of {source}")


@dataclass(frozen=True)
class _TestImages:
    """The demo's test images: a BOP root and split, and whether they are a dataset's real test split."""

    root: Path
    split: str
    real: bool


def _synthesize_data(
    obj: _DemoObject,
    data: Path,
    bop_root,
    train_images: int,
    test_images: int,
    seed: int,
    backgrounds,
    workers: int,
    progress: bool,
) -> _TestImages:
    """Synthesises the training split into ``data`` and, unless the dataset has a real test split, a test split."""
    synth = dict(backgrounds=backgrounds, workers=workers, progress=progress)
    _synthesize_split(obj, data, "train_synth", train_images, seed, **synth)
    if bop_root is not None and (Path(bop_root) / obj.dataset / "test").is_dir():
        return _TestImages(Path(bop_root), "test", True)
    _synthesize_split(obj, data, "test_synth", test_images, seed + 1_000_003, **synth)
    return _TestImages(data, "test_synth", False)


def _synthesize_split(
    obj: _DemoObject, data: Path, split: str, num_images: int, seed: int, *, backgrounds, workers: int, progress: bool
) -> None:
    """Synthesises ``num_images`` images of ``obj`` into the split ``data/<dataset>/<split>``."""
    from pymeshpose.data.synth import synthesize

    synthesize(
        obj.src_root,
        obj.dataset,
        [obj.obj_id],
        data,
        num_images,
        split=split,
        backgrounds=backgrounds,
        seed=seed,
        workers=workers,
        poses=obj.poses,
        occluder_ids=None,
        progress=progress,
    )


def _demo_config(
    data: Path, obj: _DemoObject, roi_size: int, mesh_vertices: int, seed: int, progress: bool
) -> TrainConfig:
    """The demo's TrainConfig: one epoch (the budget adds more), on the ``train_synth`` split of ``data``."""
    from pymeshpose.train import TrainConfig

    return TrainConfig(
        bop_root=str(data),
        dataset=obj.dataset,
        obj_id=obj.obj_id,
        split="train_synth",
        epochs=1,
        batch_size=8,
        roi_size=roi_size,
        mesh_vertices=mesh_vertices,
        val_fraction=0.0,
        lambda_m=DEMO_LAMBDA_M,
        # A few minutes of training: the settings its figures were measured with (a constant rate of
        # 1e-3, the paper's lambda_p, no rotation head or teacher forcing).
        lambda_p=5.0,
        lr=1e-3,
        lr_step=0,
        lambda_r=0.0,
        teacher_forcing=0.0,
        seed=seed,
        workers=0,
        progress=progress,
    )


def _evaluate_demo(
    checkpoint: Path, data: Path, obj: _DemoObject, test: _TestImages, report: Path, *, named: bool, progress: bool
) -> dict:
    """Evaluates ``checkpoint`` on the test images into ``report`` (:func:`evaluate_checkpoints`' result).

    A real test split is scored on its BOP19 targets; ``named``: the object is the built-in one,
    called "demo object" in the tables.
    """
    from pymeshpose.cli.eval import evaluate_checkpoints
    from pymeshpose.inference import PoseEstimator

    estimator = PoseEstimator.load(checkpoint, models_dir=data / obj.dataset / "models")
    return evaluate_checkpoints(
        estimator,
        test.root,
        obj.dataset,
        report,
        split=test.split,
        targets="bop19" if test.real else None,
        obj_ids=[obj.obj_id],
        progress=progress,
        title=f"pymeshpose demo: {obj.detail}",
        names={obj.obj_id: "demo object"} if named else None,
    )


def _demo_summary(
    obj: _DemoObject,
    train_images: int,
    test: _TestImages,
    roi_size: int,
    mesh_vertices: int,
    training: dict,
    checkpoint: Path,
    result: dict,
    clock: _Clock,
) -> dict:
    """The demo's summary: what was done, the object's metrics and the times so far."""
    evaluation = result["evaluation"]
    return {
        "object": obj.detail,
        "dataset": obj.dataset,
        "obj_id": obj.obj_id,
        "train_images": train_images,
        "test": f"{test.root / obj.dataset / test.split}",
        "roi_size": roi_size,
        "mesh_vertices": mesh_vertices,
        "training": training,
        "checkpoint": str(checkpoint),
        "metrics": evaluation.per_object[obj.obj_id],
        "self_validation": {k: evaluation.self_validation[k] for k in ("spearman_score_rot", "spearman_residual_rot")},
        "timing": result["timing"],
        "steps_s": dict(clock.steps),
        "total_s": clock.total,
    }


def _write_report(report: Path, summary: dict, evaluation, files: dict, curve: Path | None, clock: _Clock) -> None:
    """Writes report/summary.json and report/README.md."""
    from pymeshpose.eval import metrics_table
    from pymeshpose.eval.evaluate import _jsonable

    (report / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1) + "\n")
    _write_readme(report, summary, metrics_table(evaluation), files, curve, clock)


def _print_outcome(evaluation, obj_id: int, clock: _Clock, report: Path) -> None:
    """Prints the metrics table and a one-line summary of the demo."""
    from pymeshpose.eval import metrics_table

    m = evaluation.per_object[obj_id]
    print(f"\n{metrics_table(evaluation)}")
    print(
        f"ADD(-S) recall {100 * m['add_recall']:.1f}%, 2D projection recall {100 * m['proj_recall']:.1f}%, "
        f"mean rotation error {m['mean_rot_deg']:.1f} deg, in {clock.total / 60:.1f} min; report: {report}"
    )


def _write_readme(report: Path, summary: dict, table: str, files: dict, curve: Path | None, clock: _Clock) -> None:
    t = summary["training"]
    timing = summary["timing"]
    lines = [
        "# pymeshpose demo report",
        "",
        f"Object: {summary['object']}. Training: {summary['train_images']} synthetic images, "
        f"{t['epochs']} epochs in {t['seconds'] / 60:.1f} min (ROI {summary['roi_size']} px, "
        f"{summary['mesh_vertices']}-vertex mesh). Test images: `{summary['test']}`, ROIs from the ground-truth "
        "visible boxes.",
        "",
        "A few minutes of CPU training gives a rough model: these numbers show the pipeline working, not the "
        "accuracy of a full training (the paper trains 20 epochs on a GPU).",
        "",
        "## Metrics",
        "",
        table,
        "",
        f"Estimation: {1000 * timing['mean_image_s']:.1f} ms per image; per estimate "
        + ", ".join(f"{k} {1e3 * v:.2f} ms" for k, v in timing["per_estimate_s"].items() if v > 0)
        + ".",
        "",
        f"Self-validation: Spearman correlation of the score with the rotation error "
        f"{summary['self_validation']['spearman_score_rot']:.3f} (negative is useful).",
        "",
        "Details: [metrics.md](metrics.md), [metrics.csv](metrics.csv), [results.json](results.json); BOP results: "
        f"[{files['bop_csv'].name}]({files['bop_csv'].name}).",
        "",
        "## Pictures",
        "",
        "![accuracy-threshold curve](accuracy_curve.png)",
        "",
        "![pose error per residual band](residual_hist.png)",
        "",
    ]
    if curve is not None:
        lines += ["![training losses](training.png)", ""]
    for p in files.get("pictures", []):
        lines += [f"![{p.stem}](pictures/{p.name})", ""]
    lines += ["## Steps", "", "| step | seconds |", "|---|---:|"]
    lines += [f"| {name} | {dt:.1f} |" for name, dt in clock.steps if math.isfinite(dt)]
    lines += [f"| total | {clock.total:.1f} |", ""]
    (report / "README.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    if not args.minutes > 0:
        return _fail(f"--minutes: expected a duration > 0, got {args.minutes}")
    if args.roi_size < 32 or args.roi_size % 32:
        return _fail(f"--roi-size: expected a multiple of 32, got {args.roi_size}")
    if args.bop_root is not None and not Path(args.bop_root).is_dir():
        return _fail(f"--bop-root: {args.bop_root}: no such folder")
    if args.bop_root is not None and args.dataset is None:
        return _fail("--dataset: expected a BOP dataset name with --bop-root")
    if args.bop_root is not None and not (Path(args.bop_root) / args.dataset).is_dir():
        return _fail(f"--dataset: {Path(args.bop_root) / args.dataset}: no such dataset folder")
    if args.backgrounds is not None and not Path(args.backgrounds).is_dir():
        return _fail(f"--backgrounds: {args.backgrounds}: no such folder")
    import pymeshpose
    from pymeshpose.train.checkpoint import CheckpointError
    from pymeshpose.train.task import DatasetError

    threads = args.threads if args.threads is not None else _busy_machine_threads()
    if threads is not None:
        pymeshpose.set_num_threads(threads)
    try:
        run_demo(
            args.out,
            bop_root=args.bop_root,
            dataset=args.dataset,
            obj_id=args.obj,
            minutes=args.minutes,
            backgrounds=args.backgrounds,
            train_images=args.train_images,
            test_images=args.test_images,
            roi_size=args.roi_size,
            mesh_vertices=args.mesh_vertices,
            workers=args.workers,
            seed=args.seed,
            progress=args.progress,
            quick=args.quick,
        )
    except (FileNotFoundError, FileExistsError, ValueError, DatasetError, CheckpointError) as e:
        return _fail(str(e))
    except KeyboardInterrupt:
        print("pymeshpose demo: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
