import csv
import json

import pytest
import torch

from pymeshpose.train import CheckpointError, fit, load_checkpoint
from pymeshpose.train.loop import EpochSeeded, _is_better, epoch_indices, epoch_lr


def _assert_same_weights(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_losses_go_down_and_run_dir_layout(tmp_path, tiny_task, tiny_cfg):
    result = fit(tiny_task(n_train=64), tiny_cfg(epochs=4), tmp_path / "run")
    run = tmp_path / "run"
    assert sorted(p.name for p in run.iterdir()) == ["best.pt", "config.json", "last.pt", "log.csv", "log.json"]
    first, last = result.history[0], result.history[-1]
    for name in ("train_total", "train_mse", "train_l1", "val_err"):
        assert last[name] < first[name], name
    rows = list(csv.DictReader((run / "log.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4]
    assert float(rows[-1]["train_total"]) == pytest.approx(last["train_total"])
    log = json.loads((run / "log.json").read_text())
    assert log["epochs"] == result.history and log["config"]["epochs"] == 4
    state = load_checkpoint(run / "last.pt", obj_id=1, fingerprint="tiny-v1")
    assert (state["epoch"], state["step"], state["epoch_step"]) == (4, 32, 0)
    assert state["config"] == tiny_cfg(epochs=4).to_dict()
    best = max(result.history, key=lambda r: (r["val_add_recall"], -r["epoch"]))
    assert result.best == best == load_checkpoint(run / "best.pt")["history"][-1]


def test_resume_equals_uninterrupted(tmp_path, tiny_task, tiny_cfg):
    # Dropout and the augmentation noise both draw random numbers: resuming must restore them.
    full = fit(tiny_task(dropout=0.3), tiny_cfg(epochs=2), tmp_path / "full")
    fit(tiny_task(dropout=0.3), tiny_cfg(epochs=1), tmp_path / "cut")
    resumed = fit(tiny_task(dropout=0.3, seed=99), tiny_cfg(epochs=2), tmp_path / "cut", resume=True)
    _assert_same_weights(full.model.state_dict(), resumed.model.state_dict())
    a = load_checkpoint(tmp_path / "full" / "last.pt")
    b = load_checkpoint(tmp_path / "cut" / "last.pt")
    _assert_same_weights(a["model"], b["model"])
    assert [r["train_total"] for r in a["history"]] == [r["train_total"] for r in b["history"]]
    assert len(b["history"]) == 2


def test_resume_mid_epoch_equals_uninterrupted(tmp_path, tiny_task, tiny_cfg, monkeypatch):
    full = fit(tiny_task(dropout=0.3), tiny_cfg(epochs=2, checkpoint_every=2), tmp_path / "full")

    # Interrupt the run at its 5th step (epoch 2, after the step-4 checkpoint) like a crash would.
    task = tiny_task(dropout=0.3)
    calls = {"n": 0}
    losses = task.losses

    def crashing(model, batch):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return losses(model, batch)

    task.losses = crashing
    with pytest.raises(KeyboardInterrupt):
        fit(task, tiny_cfg(epochs=2, checkpoint_every=2), tmp_path / "cut")
    state = load_checkpoint(tmp_path / "cut" / "last.pt")
    assert (state["epoch"], state["epoch_step"], state["step"]) == (1, 1, 4)
    resumed = fit(tiny_task(dropout=0.3), tiny_cfg(epochs=2, checkpoint_every=2), tmp_path / "cut", resume=True)
    _assert_same_weights(full.model.state_dict(), resumed.model.state_dict())
    assert [r["train_total"] for r in full.history] == pytest.approx([r["train_total"] for r in resumed.history])


def test_loader_workers_do_not_change_the_result(tmp_path, tiny_task, tiny_cfg):
    a = fit(tiny_task(), tiny_cfg(epochs=1, workers=0), tmp_path / "a")
    b = fit(tiny_task(), tiny_cfg(epochs=1, workers=2), tmp_path / "b")
    _assert_same_weights(a.model.state_dict(), b.model.state_dict())


def test_existing_run_needs_resume(tmp_path, tiny_task, tiny_cfg):
    fit(tiny_task(), tiny_cfg(epochs=1), tmp_path / "run")
    with pytest.raises(FileExistsError, match="already holds a run"):
        fit(tiny_task(), tiny_cfg(epochs=1), tmp_path / "run")


def test_resume_with_another_config_or_object_raises(tmp_path, tiny_task, tiny_cfg):
    fit(tiny_task(), tiny_cfg(epochs=1), tmp_path / "run")
    with pytest.raises(
        CheckpointError,
        match=r"last\.pt: the run was trained with another configuration "
        r"\(lr: saved 0.01, now 0.5\)",
    ):
        fit(tiny_task(), tiny_cfg(epochs=2, lr=0.5), tmp_path / "run", resume=True)
    other = tiny_task()
    other.obj_id = 3
    with pytest.raises(CheckpointError, match="checkpoint is for object 1, expected object 3"):
        fit(other, tiny_cfg(epochs=2), tmp_path / "run", resume=True)
    with pytest.raises(CheckpointError, match=r"empty[/\\]last\.pt: no such checkpoint"):
        fit(tiny_task(), tiny_cfg(epochs=2), tmp_path / "empty", resume=True)


def test_resume_of_a_finished_run_does_nothing(tmp_path, tiny_task, tiny_cfg):
    done = fit(tiny_task(), tiny_cfg(epochs=1), tmp_path / "run")
    again = fit(tiny_task(), tiny_cfg(epochs=1), tmp_path / "run", resume=True)
    assert again.history == done.history
    _assert_same_weights(done.model.state_dict(), again.model.state_dict())


def test_batch_must_split_over_processes(tmp_path, tiny_task, tiny_cfg):
    from pymeshpose.train.distributed import DistContext

    with pytest.raises(ValueError, match="batch_size: expected a multiple of the 3 processes, got 8"):
        fit(tiny_task(), tiny_cfg(), tmp_path, ctx=DistContext(rank=0, world_size=3))


def test_epoch_indices_shard_the_single_process_order():
    one = epoch_indices(20, epoch=3, seed=5)
    assert sorted(one) == list(range(20))
    assert one != epoch_indices(20, epoch=4, seed=5) and one == epoch_indices(20, epoch=3, seed=5)
    r0, r1 = epoch_indices(20, 3, 5, 0, 2), epoch_indices(20, 3, 5, 1, 2)
    assert r0 == one[0::2] and r1 == one[1::2]
    # batch 4 on each of 2 ranks holds, step by step, the samples of batch 8 on one rank
    for s in range(3):
        assert sorted(r0[4 * s : 4 * s + 4] + r1[4 * s : 4 * s + 4]) == sorted(one[8 * s : 8 * s + 8])


def test_epoch_seeded_depends_on_seed_epoch_index_only(tiny_task):
    data = tiny_task().train_set
    ds = EpochSeeded(data, seed=1)
    a = ds[3]["x"]
    torch.rand(10)
    assert torch.equal(ds[3]["x"], a)
    before = torch.get_rng_state()
    ds[5]
    assert torch.equal(torch.get_rng_state(), before)
    ds.set_epoch(1)
    assert not torch.equal(ds[3]["x"], a)
    assert not torch.equal(EpochSeeded(data, seed=2)[3]["x"], a)


def test_epoch_lr(tiny_cfg):
    assert epoch_lr(tiny_cfg(lr=0.1), 7) == 0.1
    cfg = tiny_cfg(lr=0.1, lr_step=2, lr_gamma=0.5)
    assert [epoch_lr(cfg, e) for e in range(5)] == [0.1, 0.1, 0.05, 0.05, 0.025]


def test_val_every_and_best_among_validated_epochs(tmp_path, tiny_task, tiny_cfg):
    result = fit(tiny_task(), tiny_cfg(epochs=3, val_every=2), tmp_path / "run")
    assert ["val_err" in r for r in result.history] == [False, True, True]
    validated = [r for r in result.history if "val_add_recall" in r]
    assert result.best == max(validated, key=lambda r: (r["val_add_recall"], -r["epoch"]))


def test_best_tiebreak_decides_between_equal_recalls(tiny_task):
    task = tiny_task()
    task.best_tiebreak = (("val_proj_recall", True), ("val_rot_err_deg", False))
    best = {"epoch": 24, "val_add_recall": 0.025, "val_proj_recall": 0.11, "val_rot_err_deg": 57.0}
    later = {"epoch": 30, "val_add_recall": 0.025, "val_proj_recall": 0.22, "val_rot_err_deg": 48.0}
    assert _is_better(later, best, task) and not _is_better(best, later, task)
    # the first tie-break ties too: the second decides
    same_proj = dict(later, val_proj_recall=0.11)
    assert _is_better(same_proj, best, task)
    assert not _is_better(dict(same_proj, val_rot_err_deg=60.0), best, task)
    # the primary key still comes first; a tie on every key keeps the earlier epoch
    assert not _is_better(dict(later, val_add_recall=0.02), best, task)
    assert not _is_better(dict(best, epoch=26), best, task)
    # a missing or non-finite tie-break column is skipped, not taken as better
    assert not _is_better(dict(best, val_proj_recall=float("nan"), epoch=26), best, task)
    task.best_tiebreak = ()
    assert not _is_better(later, best, task)


def test_without_validation_best_is_lowest_training_loss(tmp_path, tiny_task, tiny_cfg):
    task = tiny_task()
    task.val_set = None
    result = fit(task, tiny_cfg(epochs=3), tmp_path / "run")
    assert result.best == min(result.history, key=lambda r: r["train_total"])
    assert not any(k.startswith("val_") for r in result.history for k in r)


@pytest.mark.gpu
def test_cuda_run_resumes_like_an_uninterrupted_one(tmp_path, tiny_task, tiny_cfg):
    full = fit(tiny_task(dropout=0.3), tiny_cfg(epochs=2, device="cuda"), tmp_path / "full")
    assert next(full.model.parameters()).is_cuda
    fit(tiny_task(dropout=0.3), tiny_cfg(epochs=1, device="cuda"), tmp_path / "cut")
    resumed = fit(tiny_task(dropout=0.3), tiny_cfg(epochs=2, device="cuda"), tmp_path / "cut", resume=True)
    _assert_same_weights(full.model.state_dict(), resumed.model.state_dict())
    assert not load_checkpoint(tmp_path / "cut" / "last.pt")["model"]["body.0.weight"].is_cuda


def test_non_finite_loss_stops_with_a_clear_error(tmp_path, tiny_task, tiny_cfg):
    task = tiny_task()
    losses, calls = task.losses, {"n": 0}

    def diverging(model, batch):
        calls["n"] += 1
        out = dict(losses(model, batch))
        if calls["n"] == 5:
            out["total"] = out["total"] * float("nan")
        return out

    task.losses = diverging
    with pytest.raises(FloatingPointError, match=r"step 5: the training loss is not finite \(on this process: total\)"):
        fit(task, tiny_cfg(epochs=2), tmp_path / "run")
    assert load_checkpoint(tmp_path / "run" / "last.pt")["step"] == 3  # the epoch-1 checkpoint, intact


def test_losses_are_told_the_training_progress_in_epochs(tmp_path, tiny_task, tiny_cfg):
    # 24 samples, batch 8: 3 steps per epoch; a resumed run goes on from where it stopped.
    class Recording:
        def __init__(self, losses):
            self.losses, self.seen = losses, []

        def set_progress(self, epochs):
            self.seen.append(epochs)

        def __call__(self, model, batch):
            return self.losses(model, batch)

    task = tiny_task()
    task.losses = Recording(task.losses)
    fit(task, tiny_cfg(epochs=1), tmp_path / "run")
    assert task.losses.seen == pytest.approx([0.0, 1 / 3, 2 / 3])
    again = tiny_task()
    again.losses = Recording(again.losses)
    fit(again, tiny_cfg(epochs=2), tmp_path / "run", resume=True)
    assert again.losses.seen == pytest.approx([1.0, 4 / 3, 5 / 3])
