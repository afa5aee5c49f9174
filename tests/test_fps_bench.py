"""Smoke test of bench/fps.py: a few frames end to end, the report and the JSON it writes (no timing thresholds)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "fps.py"
STAGES = {"detection", "mask_centroid", "graphcnn", "procrustes_lifting", "other"}
PARTS = {"detect", "crop", "localizer", "centroid", "graphcnn", "procrustes", "lift", "other"}


def _run(tmp_path, *args):
    out = tmp_path / "fps.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(BENCH),
            "--frames",
            "3",
            "--warmup",
            "1",
            "--leak-frames",
            "4",
            "--threads",
            "1",
            "--agreement-images",
            "2",
            "--peer-frames",
            "1",
            "--json",
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), proc.stdout


def _check_result(result, stdout):
    assert result["fps"] > 0 and result["median_ms"] > 0 and result["p90_ms"] >= result["median_ms"]
    assert result["threads"] == 1
    assert set(result["stages_ms"]) == STAGES and set(result["parts_ms"]) == PARTS
    assert all(v >= 0 for v in result["stages_ms"].values())
    # the hooks time the networks' parts (a module called other than through __call__ would read 0)
    assert result["parts_ms"]["localizer"] > 0 and result["parts_ms"]["graphcnn"] > 0
    assert result["paper_ms"]["total"] == 59.0
    cases = {c["case"]: c for c in result["cases"]}
    assert set(cases) == {"one", "all", "all_sequential", "track"}
    assert cases["one"]["objects_per_frame"] == 1.0 and cases["all"]["objects_per_frame"] > 1.0
    assert cases["all_sequential"]["objects_per_frame"] == cases["all"]["objects_per_frame"]
    assert all(c["frames"] == 3 and c["cpu_ms"] > 0 for c in cases.values())
    # fresh weights: each tracked frame restarts from the true pose, so only the first one detects
    assert cases["track"]["detected_frames"] == 1
    # every case as a ratio to the peer network timed in the same run at the same thread count
    peer = {p["threads"]: p["median_ms"] for p in result["peer"]}
    assert set(peer) == {1} and peer[1] > 0
    for c in cases.values():
        assert c["peer_ratio"] == pytest.approx(c["median_ms"] / peer[c["threads"]])
    assert result["peer_ratio"] == cases["one"]["peer_ratio"]
    assert result["cpu"] and "CPU: " in stdout and "peer: PVNet" in stdout
    assert len(result["targets"]) == 6 and all(isinstance(t["met"], bool) for t in result["targets"])
    memory = result["memory"]
    assert memory["peak_rss_mb"] > 0 and memory["leak"]["frames"] == 4
    assert memory["leak"]["rss_after_mb"] > 0
    post = result["agreement"]["postprocess"]
    # float rounding of the reference paths (float32 centroid fit), far below a pixel and a degree
    assert post["poses"] > 0 and post["max_abs_duv_px"] < 0.1 and post["max_abs_dR"] < 1e-3
    par = result["agreement"]["objects_in_parallel"]
    # objects in parallel run on other thread counts: float rounding only (fresh weights: meshes of ~0.1 m)
    assert par["poses"] > 0 and par["max_abs_dR"] < 1e-2 and par["max_abs_dmesh_mm"] < 1e-1
    net = result["agreement"]["network"]
    outputs = {"mask", "heatmap", "mesh_mm", "R_a", "residual_mm"}
    assert net["poses"] > 0
    assert set(net["channels_last_vs_nchw"]) == set(net["two_vs_one_thread"]) == outputs
    assert net["channels_last_vs_nchw"]["mask"] < 1e-4
    for line in ("stages (median ms per frame) beside the paper", "targets", "peak RSS", "agreement"):
        assert line in stdout


@pytest.mark.slow
def test_synthetic_images(tmp_path):
    result, stdout = _run(tmp_path, "--data", str(tmp_path / "no_dataset"))
    assert result["images"].startswith("synthetic")
    _check_result(result, stdout)


@pytest.mark.slow
def test_real_lmo_images(shared_data, tmp_path):
    result, stdout = _run(tmp_path, "--data", str(shared_data / "lmo"))
    assert result["images"].startswith("LM-O")
    _check_result(result, stdout)


def test_bad_arguments(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--frames", "0"], capture_output=True, text=True, timeout=120, check=False
    )
    assert proc.returncode == 2 and "--frames, --agreement-images and --peer-frames must be >= 1" in proc.stderr


def test_peer_is_pvnets_resnet18_trunk():
    import importlib.util

    import torch

    sys.path.insert(0, str(BENCH.parent))
    try:
        spec = importlib.util.spec_from_file_location("fps_bench", BENCH)
        fps = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(fps)
    finally:
        sys.path.remove(str(BENCH.parent))
    net = fps.peer_network()
    # torchvision's resnet18 holds 11,689,512 parameters, of which the classifier (512 x 1000 + 1000) 513,000
    assert sum(p.numel() for p in net.parameters()) == 11_689_512 - 513_000
    with torch.inference_mode():
        out = net(torch.rand(1, 3, 96, 128))
    assert out.shape == (1, 512, 12, 16)  # output stride 8, as PVNet's
