from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the repository (BOP LM-O and background photographs)."""
    if not (SHARED_DATA / "lmo").is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(params=[True, False], ids=["simd", "baseline"])
def simd(request):
    """Runs a test with the native core's AVX2/FMA float kernels allowed, and once more with them
    forbidden (the baseline x86-64 code every CPU runs)."""
    from pymeshpose import _core

    active = _core._allow_simd(request.param)
    if request.param and not active:
        pytest.skip("this CPU has no AVX2 + FMA")
    yield request.param
    _core._allow_simd(True)


def pytest_collection_modifyitems(config, items):
    if not torch.cuda.is_available():
        skip = pytest.mark.skip(reason="needs a CUDA device")
        for item in items:
            if "gpu" in item.keywords:
                item.add_marker(skip)


def _write_fresh_checkpoint(
    path: Path, bop_root: Path, dataset: str, obj_id: int, roi_size: int = 32, mesh_vertices: int = 100, **config
) -> Path:
    """A checkpoint as ``pymeshpose train`` writes it, of a freshly initialised network (no training)."""
    from pymeshpose.data.objects import ObjectModel
    from pymeshpose.models.factory import build_network
    from pymeshpose.train import TrainConfig, save_checkpoint

    config = TrainConfig(
        bop_root=str(bop_root),
        dataset=dataset,
        obj_id=obj_id,
        roi_size=roi_size,
        mesh_vertices=mesh_vertices,
        **config,
    )
    model = ObjectModel.from_bop(Path(bop_root) / dataset / "models", obj_id)
    torch.manual_seed(0)
    net, hierarchy = build_network(model, config)
    save_checkpoint(
        path,
        {
            "obj_id": obj_id,
            "fingerprint": hierarchy.key,
            "config": config.to_dict(),
            "epoch": 0,
            "epoch_step": 0,
            "step": 0,
            "model": net.state_dict(),
            "optimizer": {},
            "rng": [],
            "history": [],
            "best": None,
            "epoch_sums": {},
        },
    )
    return path


@pytest.fixture(scope="session")
def fresh_checkpoint():
    """``fresh_checkpoint(path, bop_root, dataset, obj_id, roi_size=32, mesh_vertices=100, **config) -> path``:
    writes a checkpoint as ``pymeshpose train`` does, of a freshly initialised network (``config``:
    more TrainConfig fields)."""
    return _write_fresh_checkpoint


def _write_small_demo(root: Path, width: int, height: int) -> tuple[Path, dict]:
    """The demo object as a BOP dataset under ``root`` whose camera is scaled to width x height
    (principal point at the centre). Returns the dataset folder and its camera.json content."""
    import json

    from pymeshpose.data.demo_object import write_demo_dataset

    dataset_dir = write_demo_dataset(root)
    cam = json.loads((dataset_dir / "camera.json").read_text())
    scale = width / cam["width"]
    cam.update(
        width=width, height=height, fx=cam["fx"] * scale, fy=cam["fy"] * scale, cx=(width - 1) / 2, cy=(height - 1) / 2
    )
    (dataset_dir / "camera.json").write_text(json.dumps(cam))
    return dataset_dir, cam


@pytest.fixture(scope="session")
def small_demo():
    """``small_demo(root, width, height)``: writes the demo dataset with a camera of that size
    under ``root``; returns (dataset folder, camera.json content)."""
    return _write_small_demo
