from pathlib import Path

import pytest
import torch


def fresh_checkpoint(path: Path, bop_root: Path, dataset: str, obj_id: int, roi_size: int = 32,
                     mesh_vertices: int = 100) -> Path:
    """A checkpoint as ``pymeshpose train`` writes it, of a freshly initialised network (no training)."""
    from pymeshpose.data.objects import ObjectModel
    from pymeshpose.geometry.hierarchy import build_mesh_hierarchy
    from pymeshpose.models.posenet import MeshPoseNet
    from pymeshpose.train import TrainConfig, save_checkpoint

    config = TrainConfig(bop_root=str(bop_root), dataset=dataset, obj_id=obj_id, roi_size=roi_size,
                         mesh_vertices=mesh_vertices)
    model = ObjectModel.from_bop(Path(bop_root) / dataset / "models", obj_id)
    hierarchy = build_mesh_hierarchy(model.vertices, model.faces, config.mesh_vertices, config.mesh_levels,
                                     config.mesh_factor)
    torch.manual_seed(0)
    net = MeshPoseNet.from_hierarchy(hierarchy, model.diameter, roi_size=roi_size)
    save_checkpoint(path, {"obj_id": obj_id, "fingerprint": hierarchy.key, "config": config.to_dict(), "epoch": 0,
                           "epoch_step": 0, "step": 0, "model": net.state_dict(), "optimizer": {}, "rng": [],
                           "history": [], "best": None, "epoch_sums": {}})
    return path


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A BOP root holding the demo object and a 4-image synthetic test split (``demo/test_synth``)."""
    from pymeshpose.data.demo_object import write_demo_dataset
    from pymeshpose.data.synth import PoseRanges, synthesize

    root = tmp_path_factory.mktemp("tiny")
    write_demo_dataset(root)
    synthesize(root, "demo", [1], root, 4, split="test_synth", workers=1, poses=PoseRanges(distance=(350.0, 700.0)),
               progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset, tmp_path_factory) -> Path:
    return fresh_checkpoint(tmp_path_factory.mktemp("ckpt") / "fresh.pt", tiny_dataset, "demo", 1)
