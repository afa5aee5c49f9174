from pymeshpose.cli import bench
from pymeshpose.cli.main import main as dispatch


def _bench_dir(tmp_path):
    folder = tmp_path / "bench"
    folder.mkdir()
    (folder / "speed.py").write_text("import sys\nprint('speed ran', sys.argv[1:])\n")
    (folder / "broken.py").write_text("raise SystemExit(3)\n")
    (folder / "_helpers.py").write_text("")
    return folder


def test_lists_and_runs_scripts(tmp_path, capfd):
    folder = _bench_dir(tmp_path)
    assert bench.main(["--bench-dir", str(folder), "--list"]) == 0
    assert capfd.readouterr().out.split() == ["broken", "speed"]
    assert bench.main(["speed", "--bench-dir", str(folder), "--", "--quick"]) == 0
    assert "speed ran ['--quick']" in capfd.readouterr().out
    assert bench.main(["--bench-dir", str(folder)]) == 3  # a failing script's exit code
    assert "broken.py exited with 3" in capfd.readouterr().err


def test_missing_script_or_folder(tmp_path, capfd):
    folder = _bench_dir(tmp_path)
    assert bench.main(["fps", "--bench-dir", str(folder)]) == 2
    err = capfd.readouterr().err
    assert "fps.py not found" in err and "Traceback" not in err
    assert bench.main(["--bench-dir", str(tmp_path / "nope")]) == 2
    assert "no bench folder" in capfd.readouterr().err


def test_help(capfd):
    assert dispatch(["bench", "--help"]) == 0
    assert "usage: pymeshpose bench" in capfd.readouterr().out
