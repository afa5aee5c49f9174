import subprocess
import sys

import pytest

from pymeshpose.cli import train as cli


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for flag in ("--bop-root", "--dataset", "--obj", "--out", "--split", "--val-split", "--epochs", "--batch-size",
                 "--lr", "--resume", "--seed", "--device", "--workers"):
        assert flag in out


def test_dispatcher_help():
    out = subprocess.run([sys.executable, "-m", "pymeshpose.cli.main", "train", "--help"], capture_output=True,
                         text=True, timeout=120)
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
    assert cli.main(["--bop-root", str(tmp_path), "--dataset", "ds", "--split", "test", "--obj", "7",
                     "--out", str(tmp_path / "run")]) == 2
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


def test_resume_without_a_run(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path / "run"), "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
