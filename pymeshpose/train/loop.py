"""The resumable, seeded, optionally distributed training loop.

:func:`fit` trains any :class:`TrainTask` (a model, its datasets, a loss and a per-sample evaluation)
and owns everything a run needs besides the model: the Adam optimiser, the data order, the
checkpoints, the logs and the process group.

Reproducibility. With the same seed a run is a function of its config alone:

* the data order of epoch e is ``DistributedSampler(seed=seed).set_epoch(e)``'s permutation; rank r
  of W takes the entries r, r + W, ... of it, so W processes with batch B / W see, step by step,
  the same samples as one process with batch B;
* sample i of epoch e is drawn with ``numpy.random.default_rng([seed, e, i])`` and a torch generator
  seeded from it (see :class:`EpochSeeded`), independent of the number of loader workers;
* the global torch / numpy / Python generators (dropout, ...) are seeded once and their states are
  saved in every checkpoint, so ``resume`` continues exactly where the run stopped.

Run directory (written by rank 0 only, every file atomically: temporary file + rename):

    RUN_DIR/config.json   the TrainConfig
    RUN_DIR/last.pt       the latest checkpoint (each epoch, and every ``checkpoint_every`` steps)
    RUN_DIR/best.pt       the checkpoint of the best epoch (``TrainTask.best_metric``)
    RUN_DIR/log.csv       one row per epoch: epoch, step, lr, train_<loss>..., val_<metric>..., time_s
    RUN_DIR/log.json      {"config": ..., "epochs": [rows], "best": row}
"""

from __future__ import annotations

import csv
import io
import json
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler
from tqdm.auto import tqdm

from pymeshpose._io import atomic_write_text
from pymeshpose.train import distributed as D
from pymeshpose.train.checkpoint import (
    CheckpointError,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from pymeshpose.train.config import TrainConfig, save_config

LossFn = Callable[[nn.Module, Any], Mapping[str, torch.Tensor]]
EvalFn = Callable[[nn.Module, Any], Mapping[str, torch.Tensor]]


@dataclass
class TrainTask:
    """What :func:`fit` trains.

    Attributes:
        model: the network, built (and initialised) by the caller; :func:`fit` moves it to the device.
        train_set: training samples. A dataset with a method ``set_epoch(epoch)`` is told the
            epoch before each pass (and must draw its randomness from (its seed, epoch, index));
            one with a method ``sample(index, rng)`` gets a ``numpy.random.Generator`` per sample
            and epoch; otherwise ``train_set[index]`` is used.
        losses: ``losses(model, batch) -> {name: scalar tensor}`` with a ``"total"`` entry to
            minimise; ``model`` may be a DDP wrapper, so call it (``model(...)``) for the forward pass.
            Each entry is a mean over the batch. An ``nn.Module`` is moved to the device. If it has
            a method ``set_progress(epochs)``, it is told before every step how far training is, in
            epochs (a float, e.g. 2.5 halfway through the third epoch), for loss schedules that
            resume exactly.
        val_set: validation samples (``val_set[index]``), or None.
        evaluate: ``evaluate(model, batch) -> {name: (B,) tensor}`` per-sample values (e.g. 0/1
            correctness, errors) whose means over the validation set are logged as ``val_<name>``;
            runs under ``torch.no_grad()`` with the model in eval mode.
        collate: the DataLoader's ``collate_fn`` (None: torch's default).
        obj_id: BOP object id, stored in checkpoints and checked on resume.
        fingerprint: fingerprint of the model's mesh hierarchy, stored and checked likewise.
        best_metric: log column that selects best.pt among the validated epochs, e.g.
            ``"val_add_recall"``; without validation (no val_set), ``"train_total"``, lower being better.
        best_higher: whether a larger ``best_metric`` is better.
        best_tiebreak: further ``(column, higher)`` pairs compared in order when two epochs tie on
            ``best_metric`` (recalls over a few hundred samples tie often), e.g.
            ``(("val_rot_err_deg", False),)``; an epoch that ties on every key does not replace
            the earlier one.
        summarize: optional ``summarize(row) -> {name: value}``, columns derived from a validated
            epoch's log row and added to it (e.g. recall and precision from mean counts).
    """

    model: nn.Module
    train_set: Dataset
    losses: LossFn
    val_set: Dataset | None = None
    evaluate: EvalFn | None = None
    collate: Callable[[list], Any] | None = None
    obj_id: int = 0
    fingerprint: str = ""
    best_metric: str = "val_add_recall"
    best_higher: bool = True
    best_tiebreak: tuple[tuple[str, bool], ...] = ()
    summarize: Callable[[dict[str, Any]], dict[str, Any]] | None = None


@dataclass
class FitResult:
    """What a finished :func:`fit` returns (on every rank).

    Attributes:
        history: one log row per completed epoch.
        best: the best row (or None when no epoch ran).
        run_dir: the run folder.
        model: the trained model (unwrapped, on the training device).
    """

    history: list[dict[str, Any]]
    best: dict[str, Any] | None
    run_dir: Path
    model: nn.Module = field(repr=False)


class EpochSeeded(Dataset):
    """Wraps a dataset so that sample i of epoch e is drawn with its own generators.

    ``dataset.sample(i, rng)`` receives ``rng = numpy.random.default_rng([seed, epoch, i])``; a
    dataset with ``set_epoch`` is told the epoch and seeds itself. Either way loading runs with
    torch's global generator seeded from (seed, epoch, i) (and restored afterwards), so any
    randomness in loading depends on (seed, epoch, i) only: not on the worker that loads it, the
    number of workers, or the order in which workers run; and loading never moves the training
    process's own generator.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset = dataset
        self.seed = seed
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        seq = np.random.SeedSequence([self.seed, self.epoch, int(index)])
        rng = np.random.default_rng(seq)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1)))
            if hasattr(self.dataset, "sample") and not hasattr(self.dataset, "set_epoch"):
                return self.dataset.sample(index, rng)
            return self.dataset[index]


class _ListSampler(Sampler[int]):
    def __init__(self, indices: Sequence[int]) -> None:
        self.indices = list(indices)

    def __iter__(self) -> Iterator[int]:
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def epoch_indices(n: int, epoch: int, seed: int, rank: int = 0, world_size: int = 1) -> list[int]:
    """The sample indices rank ``rank`` of ``world_size`` visits in epoch ``epoch``, in order.

    DistributedSampler's shuffled permutation of range(n) for (seed, epoch), padded by wrapping
    around to a multiple of ``world_size``, every ``world_size``-th entry from ``rank``.
    """
    sampler = DistributedSampler(range(n), num_replicas=world_size, rank=rank, shuffle=True, seed=seed)
    sampler.set_epoch(epoch)
    return list(sampler)


def make_optimizer(model: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam over the model's parameters, the fused implementation where torch has one for the device.

    The fused update (one kernel over all parameters; CPU since torch 2.4) is faster than the
    per-tensor loop for the pose network on a CPU, and deterministic as well.
    """
    kwargs = dict(lr=config.lr, weight_decay=config.weight_decay)
    try:
        return torch.optim.Adam(model.parameters(), fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(model.parameters(), **kwargs)


def epoch_lr(config: TrainConfig, epoch: int) -> float:
    """Learning rate of epoch ``epoch`` (from 0): lr * lr_gamma ** (epoch // lr_step), or lr if lr_step = 0."""
    if config.lr_step == 0:
        return config.lr
    return config.lr * config.lr_gamma ** (epoch // config.lr_step)


def fit(
    task: TrainTask,
    config: TrainConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    ctx: D.DistContext | None = None,
) -> FitResult:
    """Trains ``task.model`` for ``config.epochs`` epochs, writing checkpoints and logs to ``run_dir``.

    Args:
        task: the model, data, loss and evaluation.
        config: the run's configuration (optimiser, batch size, epochs, seed, ...).
        run_dir: output folder (created). A folder that already holds last.pt is only accepted
            with ``resume``.
        resume: continue from ``run_dir/last.pt``: model, optimiser, data position and generator
            states are restored, so the result equals that of an uninterrupted run. ``config`` may
            differ from the saved one only in runtime fields (epochs, device, workers, ...).
        ctx: the process's place in a distributed run (:func:`distributed.init_distributed`);
            None: one process on ``config.device``.

    Returns:
        The log rows, the best row and the trained model.

    Raises:
        CheckpointError: resuming from a missing, corrupt or incompatible checkpoint.
        FileExistsError: ``run_dir`` holds a run and ``resume`` is False.
        ValueError: ``batch_size`` not divisible by the number of processes, an empty training set.
        FloatingPointError: the loss became NaN or infinite (on any process); last.pt is left as it
            was before that step.
    """
    ctx = ctx or D.init_distributed(config.device, rank=0, world_size=1, local_rank=0)
    run_dir = Path(run_dir)
    if config.batch_size % ctx.world_size:
        raise ValueError(f"batch_size: expected a multiple of the {ctx.world_size} processes, got {config.batch_size}")
    if len(task.train_set) == 0:
        raise ValueError("train_set: expected at least one sample, got an empty dataset")

    model = task.model.to(ctx.device)
    if isinstance(task.losses, nn.Module):
        task.losses.to(ctx.device)
    optimizer = make_optimizer(model, config)
    progress = _initial_progress(task, config, ctx, model, optimizer, run_dir, resume)
    if ctx.is_main:
        _prepare_run_dir(run_dir, config)
    D.barrier(ctx)

    ddp_model = D.wrap_model(model, ctx)
    train_set = EpochSeeded(task.train_set, config.seed)
    run = _Run(
        task=task,
        config=config,
        ctx=ctx,
        run_dir=run_dir,
        model=model,
        ddp_model=ddp_model,
        optimizer=optimizer,
        train_set=train_set,
        n_train=len(train_set),
        per_rank=config.batch_size // ctx.world_size,
    )
    for epoch in range(progress.start_epoch, config.epochs):
        t0 = time.perf_counter()
        lr = epoch_lr(config, epoch)
        for group in optimizer.param_groups:
            group["lr"] = lr
        _train_epoch(run, progress, epoch)
        row = _epoch_row(run, progress, epoch, lr, t0)
        _finish_epoch(run, progress, epoch, row)

    if ctx.is_main and not progress.history:
        write_logs(run_dir, config, progress.history, progress.best)
    return FitResult(history=progress.history, best=progress.best, run_dir=run_dir, model=model)


@dataclass(frozen=True)
class _Run:
    """What one :func:`fit` call trains with; fixed for the whole call."""

    task: TrainTask
    config: TrainConfig
    ctx: D.DistContext
    run_dir: Path
    model: nn.Module
    ddp_model: nn.Module
    optimizer: torch.optim.Optimizer
    train_set: EpochSeeded
    n_train: int
    per_rank: int

    @property
    def last_path(self) -> Path:
        return self.run_dir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.run_dir / "best.pt"


@dataclass
class _Progress:
    """Where a run stands: the data position, the logged epochs and the current epoch's loss sums.

    Attributes:
        start_epoch: the first epoch this :func:`fit` call runs.
        epoch_step: steps done in the current epoch.
        step: steps done in the whole run.
        history: one log row per completed epoch.
        best: the best row so far, or None.
        epoch_sums: the current epoch's sums of each loss, and its step count as ``"_steps"``.
    """

    start_epoch: int = 0
    epoch_step: int = 0
    step: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)
    best: dict[str, Any] | None = None
    epoch_sums: dict[str, float] = field(default_factory=dict)


def _initial_progress(
    task: TrainTask,
    config: TrainConfig,
    ctx: D.DistContext,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    run_dir: Path,
    resume: bool,
) -> _Progress:
    """Restores the run from ``run_dir/last.pt`` (``resume``) or checks it is new; seeds the generators.

    Raises:
        CheckpointError: resuming from a missing, corrupt or incompatible checkpoint.
        FileExistsError: ``run_dir`` holds a run and ``resume`` is False.
    """
    last_path = run_dir / "last.pt"
    if not resume:
        if D.broadcast_object(ctx.is_main and last_path.exists(), ctx):
            raise FileExistsError(f"{run_dir}: already holds a run (last.pt); resume it or choose another folder")
        _seed_all(config.seed + ctx.rank)
        return _Progress()
    state = _load_for_resume(last_path, task, config, ctx)
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    progress = _Progress(
        start_epoch=state["epoch"],
        epoch_step=state["epoch_step"],
        step=state["step"],
        history=list(state["history"]),
        best=state["best"],
        epoch_sums=dict(state["epoch_sums"]),
    )
    if len(state["rng"]) == ctx.world_size:
        set_rng_state(state["rng"][ctx.rank])
    else:
        # Another process count than the interrupted run: the weights and the data order carry
        # over exactly, the dropout streams cannot; derive fresh ones deterministically.
        _seed_all(config.seed * 1_000_003 + progress.start_epoch * 1009 + ctx.rank)
    return progress


def _prepare_run_dir(run_dir: Path, config: TrainConfig) -> None:
    """Removes from ``run_dir`` the temporary files of writes that a kill interrupted, and writes config.json."""
    # nothing else can remove them
    for name in ("last.pt", "best.pt", "config.json", "log.csv", "log.json"):
        for stale in run_dir.glob(f".{name}.*.tmp"):
            stale.unlink(missing_ok=True)
    save_config(config, run_dir / "config.json")


def _checkpoint_state(run: _Run, progress: _Progress, epoch: int) -> dict[str, Any]:
    """The checkpoint of the run at ``progress``, ``epoch`` being the epoch to continue with.

    Collective: every process calls it (the generator states are gathered from all of them).
    """
    rngs = D.gather_objects(rng_state(), run.ctx)
    return {
        "obj_id": run.task.obj_id,
        "fingerprint": run.task.fingerprint,
        "config": run.config.to_dict(),
        "epoch": epoch,
        "epoch_step": progress.epoch_step,
        "step": progress.step,
        "model": run.model.state_dict(),
        "optimizer": run.optimizer.state_dict(),
        "rng": rngs,
        "history": progress.history,
        "best": progress.best,
        "epoch_sums": dict(progress.epoch_sums),
    }


def _epoch_loader(run: _Run, epoch: int, indices: Sequence[int]) -> DataLoader:
    """The training DataLoader of epoch ``epoch`` over ``indices``, in that order."""
    return DataLoader(
        run.train_set,
        batch_size=run.per_rank,
        sampler=_ListSampler(indices),
        num_workers=run.config.workers,
        collate_fn=run.task.collate,
        pin_memory=run.ctx.device.type == "cuda",
        generator=torch.Generator().manual_seed(run.config.seed * 7919 + epoch),
    )


def _train_epoch(run: _Run, progress: _Progress, epoch: int) -> None:
    """Runs the remaining steps of epoch ``epoch``, adding their losses to ``progress.epoch_sums``.

    Writes last.pt every ``checkpoint_every`` steps (but not after the epoch's last step).
    """
    config, ctx = run.config, run.ctx
    indices = epoch_indices(run.n_train, epoch, config.seed, ctx.rank, ctx.world_size)
    steps_per_epoch = math.ceil(len(indices) / run.per_rank)
    run.train_set.set_epoch(epoch)
    loader = _epoch_loader(run, epoch, indices[progress.epoch_step * run.per_rank :])
    run.model.train()
    bar = tqdm(
        total=steps_per_epoch,
        initial=progress.epoch_step,
        desc=f"epoch {epoch + 1}/{config.epochs}",
        disable=not (config.progress and ctx.is_main),
        dynamic_ncols=True,
        leave=True,
    )
    if progress.epoch_step == 0:
        progress.epoch_sums = {}
    for batch in loader:
        losses = _train_step(run, batch, epoch + progress.epoch_step / steps_per_epoch, progress.step)
        progress.step += 1
        progress.epoch_step += 1
        sums = progress.epoch_sums
        for name, value in losses.items():
            sums[name] = sums.get(name, 0.0) + float(value.detach())
        sums["_steps"] = sums.get("_steps", 0.0) + 1.0
        bar.update(1)
        bar.set_postfix({k: f"{v / sums['_steps']:.4g}" for k, v in sums.items() if k != "_steps"}, refresh=False)
        due = config.checkpoint_every and progress.step % config.checkpoint_every == 0
        if due and progress.epoch_step < steps_per_epoch:
            state = _checkpoint_state(run, progress, epoch)
            if ctx.is_main:
                save_checkpoint(run.last_path, state)
    bar.close()


def _train_step(run: _Run, batch: Any, epochs_done: float, step: int) -> Mapping[str, torch.Tensor]:
    """One optimiser step on ``batch``, ``epochs_done`` epochs into training; returns its losses.

    Raises:
        KeyError: the losses have no ``"total"`` entry.
        FloatingPointError: the total loss is not finite (on any process).
    """
    task = run.task
    batch = _to_device(batch, run.ctx.device)
    if hasattr(task.losses, "set_progress"):
        task.losses.set_progress(epochs_done)
    losses = task.losses(run.ddp_model, batch)
    if "total" not in losses:
        raise KeyError(f"losses: expected a 'total' entry, got {sorted(losses)}")
    if not _all_finite(losses["total"], run.ctx):
        bad = sorted(k for k, v in losses.items() if not bool(torch.isfinite(v.detach()).all()))
        raise FloatingPointError(
            f"step {step + 1}: the training loss is not finite (on this process: {', '.join(bad) or 'none'}); "
            f"{run.last_path} holds the last checkpoint before it (try a lower lr or check the data)"
        )
    run.optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    if run.config.grad_clip > 0:
        nn.utils.clip_grad_norm_(run.model.parameters(), run.config.grad_clip)
    run.optimizer.step()
    return losses


def _epoch_row(run: _Run, progress: _Progress, epoch: int, lr: float, t0: float) -> dict[str, Any]:
    """The log row of epoch ``epoch``: mean losses, and validation where due; ``t0`` its start time."""
    task, config = run.task, run.config
    row: dict[str, Any] = {"epoch": epoch + 1, "step": progress.step, "lr": lr}
    row.update(_mean_losses(progress.epoch_sums, run.ctx))
    if _has_validation(task) and ((epoch + 1) % config.val_every == 0 or epoch + 1 == config.epochs):
        row.update(validate(task, run.model, run.ctx, run.per_rank, config.workers))
        if task.summarize is not None:
            row.update(task.summarize(row))
    row["time_s"] = time.perf_counter() - t0
    return row


def _finish_epoch(run: _Run, progress: _Progress, epoch: int, row: dict[str, Any]) -> None:
    """Logs ``row``, updates the best row and writes last.pt, best.pt (if best) and the logs."""
    progress.history.append(row)
    is_best = _is_better(row, progress.best, run.task)
    if is_best:
        progress.best = row
    progress.epoch_step = 0
    progress.epoch_sums = {}
    state = _checkpoint_state(run, progress, epoch + 1)
    if run.ctx.is_main:
        save_checkpoint(run.last_path, state)
        if is_best:
            save_checkpoint(run.best_path, state)
        write_logs(run.run_dir, run.config, progress.history, progress.best)
        if run.config.progress:
            tqdm.write(_summary(row))
    D.barrier(run.ctx)


@torch.no_grad()
def validate(
    task: TrainTask, model: nn.Module, ctx: D.DistContext, batch_size: int, workers: int = 0
) -> dict[str, float]:
    """Means of ``task.evaluate``'s per-sample values over ``task.val_set``, as ``val_<name>``.

    Each process evaluates the samples rank, rank + W, ... (no padding, so no sample counts twice);
    the sums are added over processes.
    """
    if task.val_set is None or task.evaluate is None:
        raise ValueError("task: validation needs both val_set and evaluate")
    was_training = model.training
    model.eval()
    indices = list(range(ctx.rank, len(task.val_set), ctx.world_size))
    loader = DataLoader(
        task.val_set, batch_size=batch_size, sampler=_ListSampler(indices), num_workers=workers, collate_fn=task.collate
    )
    sums: dict[str, float] = {}
    for batch in loader:
        values = task.evaluate(model, _to_device(batch, ctx.device))
        for name, v in values.items():
            sums[name] = sums.get(name, 0.0) + float(v.detach().double().sum())
    names = sorted(D.gather_objects(sorted(sums), ctx)[0])
    totals = D.all_reduce_sum(
        torch.tensor([sums.get(k, 0.0) for k in names] + [float(len(indices))], dtype=torch.float64), ctx
    )
    model.train(was_training)
    count = float(totals[-1])
    return {f"val_{k}": float(totals[i]) / count for i, k in enumerate(names)}


def write_logs(
    run_dir: str | Path, config: TrainConfig, history: list[dict[str, Any]], best: dict[str, Any] | None
) -> None:
    """Rewrites RUN_DIR/log.csv and RUN_DIR/log.json from the full history (atomically each)."""
    run_dir = Path(run_dir)
    columns: list[str] = []
    for row in history:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(run_dir / "log.csv", buf.getvalue())
    atomic_write_text(
        run_dir / "log.json", json.dumps({"config": config.to_dict(), "epochs": history, "best": best}, indent=1) + "\n"
    )


def _load_for_resume(path: Path, task: TrainTask, config: TrainConfig, ctx: D.DistContext) -> dict[str, Any]:
    # Rank 0 reads the file (on several machines only it may have the run folder) and sends it on.
    state, error = None, None
    if ctx.is_main:
        try:
            state = load_checkpoint(path, obj_id=task.obj_id, fingerprint=task.fingerprint, map_location="cpu")
            try:
                saved = type(config).from_dict(state["config"])
            except (TypeError, ValueError) as e:
                raise CheckpointError(f"{path}: not a run of this kind ({e})") from None
            diffs = config.training_differences(saved)
            if diffs:
                detail = ", ".join(f"{k}: saved {getattr(saved, k)!r}, now {getattr(config, k)!r}" for k in diffs)
                raise CheckpointError(f"{path}: the run was trained with another configuration ({detail})")
        except CheckpointError as e:
            error = str(e)
    state, error = D.broadcast_object((state, error), ctx)
    if error is not None:
        raise CheckpointError(error)
    return state


def _mean_losses(sums: dict[str, float], ctx: D.DistContext) -> dict[str, float]:
    names = sorted(k for k in sums if k != "_steps")
    totals = D.all_reduce_sum(
        torch.tensor([sums[k] for k in names] + [sums.get("_steps", 0.0)], dtype=torch.float64), ctx
    )
    steps = max(float(totals[-1]), 1.0)
    return {f"train_{k}": float(totals[i]) / steps for i, k in enumerate(names)}


def _all_finite(loss: torch.Tensor, ctx: D.DistContext) -> bool:
    # Every process must take the same decision, else the others wait forever in backward.
    bad = torch.tensor([0.0 if bool(torch.isfinite(loss.detach())) else 1.0], dtype=torch.float64)
    return float(D.all_reduce_sum(bad, ctx)) == 0.0


def _has_validation(task: TrainTask) -> bool:
    return task.val_set is not None and task.evaluate is not None and len(task.val_set) > 0


def _is_better(row: dict[str, Any], best: dict[str, Any] | None, task: TrainTask) -> bool:
    # Validated epochs compete on the validation metric, then its tie-breaks; a run without
    # validation on its training loss.
    if _has_validation(task):
        keys = [(task.best_metric, task.best_higher), *task.best_tiebreak]
    else:
        keys = [("train_total", False)]
    primary = keys[0][0]
    if primary not in row or not math.isfinite(row[primary]):
        return False
    if best is None or primary not in best:
        return True
    for key, higher in keys:
        new, old = row.get(key, math.nan), best.get(key, math.nan)
        if not (math.isfinite(new) and math.isfinite(old)) or new == old:
            continue
        return new > old if higher else new < old
    return False


def _summary(row: dict[str, Any]) -> str:
    parts = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()]
    return " ".join(parts)


def _seed_all(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, Mapping):
        return {k: _to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, tuple) and hasattr(batch, "_fields"):  # a NamedTuple
        return type(batch)(*(_to_device(v, device) for v in batch))
    if isinstance(batch, (list, tuple)):
        return type(batch)(_to_device(v, device) for v in batch)
    return batch
