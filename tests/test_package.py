import pytest

import pymeshpose


def test_threads_round_trip():
    before = pymeshpose.get_num_threads()
    pymeshpose.set_num_threads(1)
    assert pymeshpose.get_num_threads() == 1
    pymeshpose.set_num_threads(before)
    assert pymeshpose.get_num_threads() == before


@pytest.mark.parametrize("bad", [0, -3, 1.5, "2", True])
def test_threads_bad_input(bad):
    with pytest.raises(ValueError, match="n: expected an integer >= 1"):
        pymeshpose.set_num_threads(bad)


def test_core_rejects_bad_threads_directly():
    with pytest.raises(ValueError, match="num_threads"):
        pymeshpose._core.set_num_threads(0)


def test_a_source_tree_without_the_core_says_so(tmp_path):
    # Running Python inside a clean checkout imports its pymeshpose/ (no _core*.so) instead of the
    # installed package: the error names that, not a "partially initialized module".
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    package = tmp_path / "pymeshpose"
    package.mkdir()
    shutil.copy(Path(pymeshpose.__file__), package / "__init__.py")
    run = subprocess.run([sys.executable, "-c", "import pymeshpose"], cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode != 0
    assert "native core is not built in" in run.stderr and "shadows the installed package" in run.stderr
