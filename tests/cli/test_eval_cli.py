import json

import numpy as np
import pytest

from pymeshpose.cli import eval as eval_cli
from pymeshpose.data.bop import load_bop_results


def _args(root, ckpt, out, *extra):
    return [
        "--checkpoint",
        str(ckpt),
        "--bop-root",
        str(root),
        "--dataset",
        "demo",
        "--split",
        "test_synth",
        "--out",
        str(out),
        "--no-progress",
        "--pictures",
        "2",
        *extra,
    ]


def test_eval_writes_tables_results_and_pictures(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    out = tmp_path / "ev"
    assert eval_cli.main(_args(tiny_dataset, tiny_checkpoint, out)) == 0
    assert "ADD(-S)" in capfd.readouterr().out
    for name in (
        "metrics.md",
        "metrics.csv",
        "results.json",
        "timing.json",
        "accuracy_curve.png",
        "residual_hist.png",
        "pymeshpose_demo-test_synth.csv",
    ):
        assert (out / name).is_file(), name
    assert len(list((out / "pictures").glob("*.png"))) == 2
    results = json.loads((out / "results.json").read_text())
    assert results["per_object"]["1"]["count"] == 4
    rows = load_bop_results(out / "pymeshpose_demo-test_synth.csv")
    assert len(rows) == 4
    for row in rows:
        assert abs(np.linalg.det(row["R"]) - 1) < 1e-6 and np.isfinite(row["t"]).all()
        assert 0 < row["score"] <= 1 and row["time"] > 0
    # the BOP CSV round-trips exactly
    from pymeshpose.data.bop import save_bop_results

    save_bop_results(tmp_path / "again.csv", rows)
    again = load_bop_results(tmp_path / "again.csv")
    for a, b in zip(rows, again):
        assert a["scene_id"] == b["scene_id"] and a["score"] == b["score"]
        np.testing.assert_array_equal(a["R"], b["R"])
        np.testing.assert_array_equal(a["t"], b["t"])


def test_eval_with_ground_truth_priors(tiny_dataset, tiny_checkpoint, tmp_path):
    out = tmp_path / "priors"
    assert (
        eval_cli.main(
            _args(
                tiny_dataset, tiny_checkpoint, out, "--gt-mask", "--gt-centroid", "--pictures", "0", "--max-images", "2"
            )
        )
        == 0
    )
    rows = json.loads((out / "results.json").read_text())["instances"]
    assert len(rows) == 2
    md = (out / "metrics.md").read_text()
    assert "priors: GT mask, GT centroid" in md
    # with the ground-truth centroid the 2D projection of the origin is exact: t points along its ray
    from pymeshpose.data.bop import BopDataset

    ds = BopDataset(tiny_dataset, "demo", "test_synth")
    est = load_bop_results(out / "pymeshpose_demo-test_synth.csv")
    for row in est:
        gt = ds.image(row["scene_id"], row["im_id"]).instances[0]
        np.testing.assert_allclose(row["t"] / np.linalg.norm(row["t"]), gt.t / np.linalg.norm(gt.t), atol=1e-3)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"--dataset": "nope"}, "no such dataset folder"),
        ({"--split": "nope"}, "--split: .*no such split folder"),
        ({"--checkpoint": "missing.pt"}, "missing.pt: no such checkpoint file"),
        ({"--targets": "missing.json"}, "--targets: missing.json: no such file"),
        ({"--boxes": "detector"}, "hold no detector"),
        ({"--detector-threshold": "1.5"}, r"--detector-threshold: expected a score in \[0, 1\], got 1.5"),
        ({"--max-per-object": "0"}, "--max-per-object: expected None or an integer >= 1, got 0"),
        ({"--roi-scales": "0"}, "--roi-scales: expected a non-empty sequence of finite factors > 0"),
    ],
)
def test_bad_input_exits_2(tiny_dataset, tiny_checkpoint, tmp_path, capfd, change, match):
    import re

    args = _args(tiny_dataset, tiny_checkpoint, tmp_path / "x")
    for key, value in change.items():
        if key in args:
            args[args.index(key) + 1] = value
        else:
            args += [key, value]
    assert eval_cli.main(args) == 2
    err = capfd.readouterr().err
    assert re.search(match, err), err
    assert "Traceback" not in err


def test_priors_need_gt_boxes(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    assert eval_cli.main(_args(tiny_dataset, tiny_checkpoint, tmp_path / "x", "--gt-mask", "--boxes", "detector")) == 2
    assert "--gt-mask/--gt-centroid" in capfd.readouterr().err


def test_eval_reports_bop19_scores_from_the_same_code(tiny_dataset, tiny_checkpoint, tmp_path, capfd):
    from pymeshpose.data.bop import BopDataset, save_targets
    from pymeshpose.eval.bop19 import score_estimates

    ds = BopDataset(tiny_dataset, "demo", "test_synth")
    targets = tmp_path / "targets.json"
    save_targets(targets, [{"scene_id": i.scene_id, "im_id": i.im_id, "obj_id": i.obj_id, "inst_count": 1} for i in ds])
    out = tmp_path / "ev"
    assert eval_cli.main(_args(tiny_dataset, tiny_checkpoint, out, "--targets", str(targets))) == 0
    assert "AR_MSSD" in capfd.readouterr().out
    scores = json.loads((out / "scores_bop19.json").read_text())
    rows = load_bop_results(out / "pymeshpose_demo-test_synth.csv")
    direct = score_estimates(rows, tiny_dataset, "demo", "test_synth", targets)
    for key in ("ar_mssd", "ar_mspd", "add_s_recall", "proj_recall"):
        assert scores[key] == direct[key]
    assert scores["targets"] == 4 and scores["ar_vsd"] is None
    # one estimate per target (ground-truth boxes): the eval's own recalls are BOP's
    results = json.loads((out / "results.json").read_text())
    assert scores["add_s_recall"] == pytest.approx(results["per_object"]["1"]["add_recall"])
    assert scores["proj_recall"] == pytest.approx(results["per_object"]["1"]["proj_recall"])
