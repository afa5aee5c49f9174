import json

import numpy as np
import pytest

from pymeshpose.cli import demo
from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object, write_demo_dataset


def test_demo_object_is_a_closed_asymmetric_coloured_mesh():
    obj = make_demo_object()
    assert 2000 <= obj.num_faces <= 6000 and obj.colors is not None
    assert 100 <= obj.diameter <= 150
    assert not obj.is_symmetric
    mesh = obj.to_trimesh()
    assert mesh.is_watertight and mesh.euler_number == 2
    # no rotation maps the shape onto itself: the principal axes have distinct spreads
    spread = np.linalg.eigvalsh(np.cov(obj.vertices.T))
    assert np.min(np.diff(spread)) > 0.1 * spread.max()
    # nor a mirror of it about the principal planes (the bumps sit off-centre)
    centred = obj.vertices - obj.vertices.mean(0)
    axes = np.linalg.eigh(np.cov(centred.T))[1]
    skew = np.abs(((centred @ axes) ** 3).mean(0)) / (((centred @ axes) ** 2).mean(0) ** 1.5)
    assert (skew > 0.05).sum() >= 2
    assert len(np.unique(obj.colors // 32, axis=0)) > 20
    with pytest.raises(ValueError, match="subdivisions"):
        make_demo_object(0)


def test_demo_dataset_reads_back(tmp_path):
    from pymeshpose.data.bop import load_camera
    from pymeshpose.data.objects import ObjectModel

    folder = write_demo_dataset(tmp_path)
    back = ObjectModel.from_bop(folder / "models", 1)
    obj = make_demo_object()
    np.testing.assert_allclose(back.vertices, obj.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.colors, obj.colors)
    assert back.diameter == pytest.approx(obj.diameter)
    np.testing.assert_array_equal(load_camera(folder / "camera.json")["K"], DEMO_CAMERA["K"])


def test_quick_demo_runs_every_step(tmp_path, capfd):
    out = tmp_path / "demo"
    assert demo.main(["--quick", "--out", str(out), "--no-progress"]) == 0
    printed = capfd.readouterr().out
    for step in ("1. object", "2. synthesising", "3. training", "4. evaluating", "5. report"):
        assert step in printed
    report = out / "report"
    for name in ("README.md", "metrics.md", "metrics.csv", "results.json", "summary.json", "accuracy_curve.png",
                 "residual_hist.png", "pymeshpose_demo-test_synth.csv"):
        assert (report / name).is_file(), name
    assert list((report / "pictures").glob("pose_*.png"))
    summary = json.loads((report / "summary.json").read_text())
    assert summary["training"]["epochs"] >= 1 and summary["metrics"]["count"] == 4
    readme = (report / "README.md").read_text()
    assert "| demo object |" in readme and "![accuracy-threshold curve](accuracy_curve.png)" in readme
    # running again into the same folder is refused, with a one-line message
    assert demo.main(["--quick", "--out", str(out), "--no-progress"]) == 2
    assert "previous demo run" in capfd.readouterr().err


@pytest.mark.parametrize("args, match", [
    (["--minutes", "0"], "--minutes"),
    (["--roi-size", "48"], "--roi-size"),
    (["--bop-root", "/nonexistent/x", "--dataset", "lmo"], "--bop-root"),
    (["--bop-root", "."], "--dataset"),
    (["--backgrounds", "/nonexistent/bg"], "--backgrounds"),
])
def test_bad_arguments_exit_2(tmp_path, capfd, args, match):
    assert demo.main(args + ["--out", str(tmp_path / "d")]) == 2
    err = capfd.readouterr().err
    assert match in err and "Traceback" not in err
