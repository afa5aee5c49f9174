"""Training speed of the pose network: samples per second at batch 8 on a small synthetic LM-O set.

Usage: python bench/train.py [--threads 2] [--batch 8] [--images 24] [--roi-size 128] [--quick]
                             [--json bench/results/train.json]

A synthetic LM-O object-1 split is generated with pymeshpose.data.synth into a temporary folder
(or --data-root, kept between runs); then, with the real MeshPoseNet and MeshPoseLoss at the
TrainConfig defaults:

  data        one batch of ROI crops with every target, augmented (crop, masks, heatmaps, mesh)
  step        forward + backward + Adam on a batch already in memory
  end-to-end  fit()'s inner loop: loading in the training process (workers 0) + step
  val         the validation forward + pose lifting + metrics per batch (no gradient)

Rows give ms per batch and samples per second (median over the repetitions).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from _timing import machine, median_ms, print_table, write_json

import pymeshpose
from pymeshpose.train import TrainConfig
from pymeshpose.train.loop import make_optimizer
from pymeshpose.train.task import build_task

COLUMNS = ["case", "threads", "batch", "roi", "vertices", "ms_per_batch", "samples_per_s"]
LMO = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _synth(root: Path, images: int, source: Path) -> None:
    from pymeshpose.data.synth import synthesize

    if (root / "lmo" / "train_synth").is_dir():
        return
    synthesize(source, "lmo", [1], root, images, seed=0, workers=2, progress=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", default="2", help="comma-separated thread counts")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--images", type=int, default=24, help="synthetic images to generate")
    parser.add_argument("--roi-size", type=int, default=TrainConfig.roi_size)
    parser.add_argument("--source", default=str(LMO), help="BOP root holding lmo (models, camera)")
    parser.add_argument("--data-root", default=None, help="keep the synthetic set here (default: a temp dir)")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("--json", default="bench/results/train.json", help="where to write the JSON")
    args = parser.parse_args(argv)
    repeat = 3 if args.quick else 10

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.data_root or tmp)
        t0 = time.perf_counter()
        _synth(root, args.images, Path(args.source))
        print(f"synthetic set: {root / 'lmo' / 'train_synth'} ({time.perf_counter() - t0:.1f} s)")
        config = TrainConfig(
            bop_root=str(root),
            dataset="lmo",
            obj_id=1,
            batch_size=args.batch,
            roi_size=args.roi_size,
            val_fraction=0.2,
            progress=False,
        )
        task = build_task(config)
        model, losses = task.model, task.losses
        optimizer = make_optimizer(model, config)
        loader = torch.utils.data.DataLoader(
            task.train_set, batch_size=args.batch, shuffle=True, generator=torch.Generator().manual_seed(0)
        )
        val_loader = torch.utils.data.DataLoader(task.val_set, batch_size=args.batch)
        vertices = model.canonical.shape[0]
        rows = []
        for threads in (int(t) for t in args.threads.split(",")):
            pymeshpose.set_num_threads(threads)
            it = iter(loader)

            def next_batch():
                nonlocal it
                try:
                    return next(it)
                except StopIteration:
                    it = iter(loader)
                    return next(it)

            batch = next_batch()

            def step(b=None):
                model.train()
                out = losses(model, batch if b is None else b)
                optimizer.zero_grad(set_to_none=True)
                out["total"].backward()
                optimizer.step()

            def end_to_end():
                step(next_batch())

            val_batch = next(iter(val_loader))

            def val():
                model.eval()
                with torch.no_grad():
                    task.evaluate(model, val_batch)

            cases = [
                ("data", next_batch, args.batch),
                ("step", step, args.batch),
                ("end-to-end", end_to_end, args.batch),
                ("val", val, len(val_batch["image"])),
            ]
            for name, fn, n in cases:
                ms = median_ms(fn, repeat=repeat, warmup=2)
                rows.append(
                    {
                        "case": name,
                        "threads": threads,
                        "batch": n,
                        "roi": args.roi_size,
                        "vertices": vertices,
                        "ms_per_batch": ms,
                        "samples_per_s": n / ms * 1e3,
                    }
                )
    print_table(rows, COLUMNS)
    write_json(args.json, {"machine": machine(), "config": config.to_dict(), "rows": rows})
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
