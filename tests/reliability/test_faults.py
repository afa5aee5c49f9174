"""Faults: training and data synthesis killed with SIGKILL at random moments, then resumed.

A kill is the worst interruption (no handler runs, no buffer is flushed): what is on disk at that
moment must be usable, and resuming must reach exactly the state of an uninterrupted run with the
same seed. The commands run as child processes in their own session; a kill goes to that process
group (the command and any worker it started). The kill times are random; the seed is printed in
every failure message and can be fixed with PYMESHPOSE_FAULT_SEED.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pymeshpose.data.bop import load_image, load_mask
from pymeshpose.train import load_checkpoint

SEED = int(os.environ.get("PYMESHPOSE_FAULT_SEED", time.time_ns() % 2**31))


def _kill_when(proc: subprocess.Popen, ready, delay: float, timeout: float = 300) -> bool:
    """Waits until ``ready()`` (the command is at work), then ``delay`` s more, then SIGKILLs its group.

    Returns whether the command was still running when killed (False: it had finished first).
    """
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() == 0:  # finished already (a resume of a run that a kill ended after its last write)
            proc.stderr.close()
            return False
        if proc.poll() is not None:
            raise AssertionError(
                f"the command ended before it started working ({proc.returncode}): "
                f"{proc.stderr.read().decode()[-3000:]}"
            )
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError("the command never started working")
        time.sleep(0.02)
    time.sleep(delay)
    running = proc.poll() is None
    if running:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    proc.stderr.close()
    return running


def _state_dicts_equal(a: dict, b: dict) -> list[str]:
    return [k for k in a if not torch.equal(a[k], b[k])] + sorted(set(b) - set(a))


@pytest.mark.slow
def test_training_killed_at_random_moments_resumes_to_the_uninterrupted_weights(tiny_run, tmp_path):
    rng = random.Random(SEED)
    run = tmp_path / "run"
    last = run / "last.pt"
    kills, delays, scale, attempt = 0, [], 1.0, 0
    while attempt < 3:
        args = (
            tiny_run.train_args(run)
            if attempt == 0
            else ["train", "--out", str(run), "--resume", "--threads", "1", "--no-progress"]
        )
        before = last.stat().st_mtime_ns if last.exists() else None
        proc = tiny_run.start(*args)
        delay = rng.uniform(0.0, 1.5) * scale
        delays.append(round(delay, 3))
        # at work: a checkpoint newer than the one this attempt resumed from
        killed = _kill_when(proc, lambda before=before: last.exists() and last.stat().st_mtime_ns != before, delay)
        kills += killed
        # nothing half-written: every checkpoint and log left on disk loads
        for path in run.glob("*.pt"):
            state = load_checkpoint(path, obj_id=tiny_run.obj_id)
            assert state["step"] >= 1, (path, SEED)
        for name in ("config.json", "log.json"):
            if (run / name).exists():
                json.loads((run / name).read_text())
        if not killed:
            if kills == 0 and scale > 1 / 64:
                # The first run finished within its delay (a fast moment of the machine): start over
                # from nothing, and kill sooner.
                shutil.rmtree(run)
                scale /= 4
                attempt = 0
                continue
            break
        attempt += 1
    assert kills >= 1, f"no attempt was still running when killed (seed {SEED}, delays {delays})"
    tiny_run.check_run("train", "--out", str(run), "--resume", "--threads", "1", "--no-progress")
    resumed = load_checkpoint(last, obj_id=tiny_run.obj_id)
    reference = load_checkpoint(tiny_run.run / "last.pt", obj_id=tiny_run.obj_id)
    assert (resumed["epoch"], resumed["step"]) == (reference["epoch"], reference["step"])
    differ = _state_dicts_equal(resumed["model"], reference["model"])
    assert not differ, (
        f"{len(differ)} tensors differ from the uninterrupted run, e.g. {differ[:3]} "
        f"(seed {SEED}, {kills} kills, delays {delays})"
    )
    assert [row["train_total"] for row in resumed["history"]] == [row["train_total"] for row in reference["history"]]
    leftovers = sorted(p.name for p in run.iterdir() if p.name.endswith(".tmp"))
    assert not leftovers, f"temporary files of killed writes left behind: {leftovers}"


def _split_files(root: Path) -> dict[str, Path]:
    split = root / "lmo" / "train_synth"
    return {str(p.relative_to(split)): p for p in split.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_synthesis_killed_and_restarted_equals_an_uninterrupted_run(tiny_run, tmp_path):
    rng = random.Random(SEED + 1)
    out = tmp_path / "synth"
    shards = out / "lmo" / "train_synth" / "000000" / "shards"
    args = tiny_run.synth_args(out)
    delay = rng.uniform(0.0, 1.0)
    delays = []
    for _ in range(4):
        delays.append(round(delay, 3))
        proc = tiny_run.start(*args)
        killed = _kill_when(proc, lambda: shards.is_dir() and any(shards.iterdir()), delay)
        if killed:
            break
        # It finished within the delay (the 7 images after the first shard take about a second, less
        # on a fast moment of the machine): start over from nothing, and kill sooner.
        shutil.rmtree(out)
        delay /= 4
    assert killed, f"synthesis finished before every kill (seed {SEED + 1}, delays {delays})"
    tiny_run.check_run(*args)

    got, want = _split_files(out), _split_files(tiny_run.bop_root)
    assert sorted(got) == sorted(want), f"files differ: {sorted(set(got) ^ set(want))[:10]}"
    scene_gt = json.loads(got["000000/scene_gt.json"].read_text())
    assert len(scene_gt) == 8 and all(len(v) >= 1 for v in scene_gt.values())
    for name, path in got.items():
        if name.endswith(".json"):
            assert json.loads(path.read_text()) == json.loads(want[name].read_text()), name
        elif "/rgb/" in name:
            np.testing.assert_array_equal(load_image(path), load_image(want[name]), err_msg=name)
        elif "/mask" in name:
            np.testing.assert_array_equal(load_mask(path), load_mask(want[name]), err_msg=name)


@pytest.mark.slow
def test_a_resume_removes_the_temporary_files_of_killed_writes(tiny_run, tmp_path):
    # A kill during torch.save leaves the atomic write's temporary file (~10 MB here) behind: a run
    # killed often would fill the disk. The user's own files in the folder stay.
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run.run, run)
    stale = [run / ".last.pt.k1ll3d.tmp", run / ".best.pt.x7.tmp", run / ".log.json.q.tmp"]
    for path in stale:
        path.write_bytes(b"PK\x03\x04 half a checkpoint")
    (run / "notes.tmp").write_text("mine")
    tiny_run.check_run("train", "--out", str(run), "--resume", "--threads", "1", "--no-progress")
    assert not [p for p in stale if p.exists()]
    assert (run / "notes.tmp").read_text() == "mine"


@pytest.mark.slow
def test_a_restarted_synthesis_removes_the_temporary_files_of_killed_writes(tiny_run, tmp_path):
    import shutil

    out = tmp_path / "synth"
    shutil.copytree(tiny_run.bop_root, out, symlinks=True)
    scene_dir = out / "lmo" / "train_synth" / "000000"
    stale = [
        scene_dir / "rgb" / ".000003.jpg.k1ll3d.tmp",
        scene_dir / ".scene_gt.json.x7.tmp",
        scene_dir / "shards" / ".000001.json.q.tmp",
    ]
    for path in stale:
        path.write_bytes(b"\xff\xd8 half an image")
    tiny_run.check_run(*tiny_run.synth_args(out))
    assert not [p for p in stale if p.exists()]
