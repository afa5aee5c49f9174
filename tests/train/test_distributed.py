import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from pymeshpose.train import fit, load_checkpoint

WORKER = Path(__file__).with_name("ddp_worker.py")


def _torchrun(nproc: int, run_dir: Path, epochs: int) -> None:
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc_per_node={nproc}",
        str(WORKER),
        str(run_dir),
        str(epochs),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]


@pytest.mark.slow
def test_two_processes_train_like_one_with_the_combined_batch(tmp_path, tiny_task, tiny_cfg):
    # 2 processes x batch 4 against 1 process x batch 8. The tiny network normalises with
    # GroupNorm (per-sample statistics), so splitting a batch changes nothing but the order of
    # floating-point sums; with BatchNorm the two would differ by design.
    _torchrun(2, tmp_path / "ddp", epochs=1)
    single = fit(tiny_task(n_train=32), tiny_cfg(epochs=1, batch_size=8), tmp_path / "single")
    ddp = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert ddp["step"] == 4 and len(ddp["rng"]) == 2
    _assert_close(ddp["model"], single.model.state_dict())
    assert not torch.equal(ddp["model"]["body.0.weight"], tiny_task(n_train=32).model.state_dict()["body.0.weight"])
    (a,), (b,) = ddp["history"], single.history
    assert a["val_err"] == pytest.approx(b["val_err"], rel=1e-5)
    assert a["train_total"] == pytest.approx(b["train_total"], rel=1e-5)
    assert sorted(p.name for p in (tmp_path / "ddp").iterdir()) == [
        "best.pt",
        "config.json",
        "last.pt",
        "log.csv",
        "log.json",
    ]

    # The 2-process run, resumed by one process for a second epoch, equals a 2-epoch run.
    resumed = fit(tiny_task(n_train=32), tiny_cfg(epochs=2, batch_size=8), tmp_path / "ddp", resume=True)
    full = fit(tiny_task(n_train=32), tiny_cfg(epochs=2, batch_size=8), tmp_path / "full")
    _assert_close(resumed.model.state_dict(), full.model.state_dict())


def _assert_close(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
