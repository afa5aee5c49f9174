import os
import subprocess
import sys

import pytest
import torch

from pymeshpose.cli import train as cli


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in (
        "--bop-root",
        "--dataset",
        "--obj",
        "--out",
        "--split",
        "--val-split",
        "--epochs",
        "--batch-size",
        "--lr",
        "--resume",
        "--seed",
        "--device",
        "--workers",
    ):
        assert flag in out


def test_dispatcher_help(tmp_path):
    # Run outside the source tree, so `-m` imports the installed package (a relative PYTHONPATH of a
    # developer build is made absolute first).
    path = os.pathsep.join(os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p)
    out = subprocess.run(
        [sys.executable, "-m", "pymeshpose.cli.main", "train", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": path},
    )
    assert out.returncode == 0 and "--bop-root" in out.stdout


def test_missing_dataset_is_a_clear_error(tmp_path, capsys):
    code = cli.main(["--bop-root", str(tmp_path), "--dataset", "nope", "--obj", "1", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    assert f"dataset not found: {tmp_path / 'nope'}" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_missing_split_and_object_name_the_path(tmp_path, capsys):
    (tmp_path / "ds" / "models").mkdir(parents=True)
    (tmp_path / "ds" / "test").mkdir()
    assert cli.main(["--bop-root", str(tmp_path), "--dataset", "ds", "--out", str(tmp_path / "run")]) == 2
    assert f"split not found: {tmp_path / 'ds' / 'train_synth'}" in capsys.readouterr().err
    assert (
        cli.main(
            [
                "--bop-root",
                str(tmp_path),
                "--dataset",
                "ds",
                "--split",
                "test",
                "--obj",
                "7",
                "--out",
                str(tmp_path / "run"),
            ]
        )
        == 2
    )
    assert f"object model not found: {tmp_path / 'ds' / 'models' / 'obj_000007.ply'}" in capsys.readouterr().err


def test_bad_values_exit_2(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path), "--lr", "-1"]) == 2
    assert "lr: expected a value > 0, got -1.0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["--out", str(tmp_path), "--epochs", "two"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        cli.main(["--bop-root", str(tmp_path)])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_a_gpu_is_a_clear_error(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path / "run"), "--device", "cuda"]) == 2
    assert "--device cuda: torch sees no CUDA device" in capsys.readouterr().err


def test_resume_without_a_run(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path / "run"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


@pytest.mark.slow
def test_one_epoch_run_then_resume(tmp_path, shared_data, monkeypatch):
    import csv

    import pymeshpose
    from pymeshpose.data.synth import synthesize
    from pymeshpose.train import load_checkpoint

    monkeypatch.setenv("PYMESHPOSE_CACHE_DIR", str(tmp_path / "cache"))
    threads = pymeshpose.get_num_threads(), torch.get_num_threads()
    synthesize(shared_data, "lmo", [1], tmp_path / "bop", 6, seed=1, workers=1, progress=False)
    run = tmp_path / "run"

    def args_for(out):
        return [
            "--bop-root",
            str(tmp_path / "bop"),
            "--dataset",
            "lmo",
            "--obj",
            "1",
            "--out",
            str(out),
            "--roi-size",
            "64",
            "--mesh-vertices",
            "100",
            "--mesh-levels",
            "2",
            "--batch-size",
            "4",
            "--val-fraction",
            "0.34",
            "--threads",
            "1",
            "--no-progress",
        ]

    args = args_for(run)
    assert cli.main(args + ["--epochs", "1"]) == 0
    assert sorted(p.name for p in run.iterdir()) == ["best.pt", "config.json", "last.pt", "log.csv", "log.json"]
    rows = list(csv.DictReader((run / "log.csv").open()))
    assert len(rows) == 1
    for column in ("train_total", "train_L_a", "val_add_recall", "val_proj_recall", "val_rot_err_deg"):
        assert column in rows[0]
    # a second run in the same folder must be asked to resume
    assert cli.main(args + ["--epochs", "1"]) == 2
    assert cli.main(["--out", str(run), "--resume", "--epochs", "2", "--threads", "1", "--no-progress"]) == 0
    assert len(list(csv.DictReader((run / "log.csv").open()))) == 2
    state = load_checkpoint(run / "last.pt", obj_id=1)
    assert state["epoch"] == 2 and state["config"]["epochs"] == 2 and state["config"]["roi_size"] == 64
    # the interrupted-and-resumed run ends with the weights of an uninterrupted one
    assert cli.main(args_for(tmp_path / "full") + ["--epochs", "2"]) == 0
    full = load_checkpoint(tmp_path / "full" / "last.pt", obj_id=1)
    for k, v in full["model"].items():
        assert torch.equal(state["model"][k], v), k
    # resuming with another training setting is refused
    assert cli.main(["--out", str(run), "--resume", "--epochs", "3", "--lr", "0.5"]) == 2
    torch.set_num_threads(threads[1])
    pymeshpose._core.set_num_threads(threads[0])
