import random

import numpy as np
import pytest
import torch

from pymeshpose.train import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from pymeshpose.train.checkpoint import rng_state, set_rng_state


def _state(**changes):
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    state = {
        "obj_id": 1,
        "fingerprint": "abc",
        "config": {"lr": 1e-3, "mesh_vertices": [4, 8]},
        "epoch": 2,
        "epoch_step": 0,
        "step": 10,
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "rng": [rng_state()],
        "history": [{"epoch": 1, "train_total": 0.5}],
        "best": None,
        "epoch_sums": {},
    }
    state.update(changes)
    return state


def test_round_trip(tmp_path):
    state = _state()
    save_checkpoint(tmp_path / "last.pt", state)
    back = load_checkpoint(tmp_path / "last.pt", obj_id=1, fingerprint="abc")
    assert back["format_version"] == FORMAT_VERSION
    assert back["config"] == state["config"] and back["history"] == state["history"]
    for k, v in state["model"].items():
        assert torch.equal(back["model"][k], v)
    assert back["optimizer"]["param_groups"] == state["optimizer"]["param_groups"]
    assert not list(tmp_path.glob(".*tmp"))


def test_is_plain_torch_weights_only_file(tmp_path):
    save_checkpoint(tmp_path / "c.pt", _state())
    assert torch.load(tmp_path / "c.pt", weights_only=True)["step"] == 10


def test_crash_during_save_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, _state(step=1))
    before = path.read_bytes()
    real_save = torch.save

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a checkpoint")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="simulated"):
        save_checkpoint(path, _state(step=2))
    monkeypatch.setattr(torch, "save", real_save)
    assert path.read_bytes() == before
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_interrupt_during_save_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, _state(step=1))

    def interrupted(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, _state(step=2))
    monkeypatch.undo()
    assert load_checkpoint(path)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_truncated_file_raises_naming_it(tmp_path):
    path = tmp_path / "last.pt"
    save_checkpoint(path, _state())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"last\.pt: truncated or corrupt"):
        load_checkpoint(path)
    path.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"last\.pt: truncated or corrupt"):
        load_checkpoint(path)


class _Payload:
    """Unpickling this object touches a file: a stand-in for arbitrary code in a checkpoint."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (type(self.marker).touch, (self.marker,))


def test_pickled_object_is_refused_not_executed(tmp_path):
    marker = tmp_path / "executed"
    path = tmp_path / "evil.pt"
    torch.save({"format_version": FORMAT_VERSION, "model": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match=r"evil\.pt: refused, the file holds pickled objects"):
        load_checkpoint(path)
    assert not marker.exists()


def test_save_refuses_objects(tmp_path):
    with pytest.raises(TypeError, match=r"state\['best'\]: expected tensors.*got ndarray"):
        save_checkpoint(tmp_path / "c.pt", _state(best=np.zeros(3)))
    assert not list(tmp_path.iterdir())


def test_other_version_object_fingerprint_raise(tmp_path):
    path = tmp_path / "c.pt"
    torch.save({**_state(), "format_version": FORMAT_VERSION + 1}, path)
    with pytest.raises(CheckpointError, match=rf"c\.pt: checkpoint format version {FORMAT_VERSION + 1}"):
        load_checkpoint(path)
    save_checkpoint(path, _state())
    with pytest.raises(CheckpointError, match=r"c\.pt: checkpoint is for object 1, expected object 5"):
        load_checkpoint(path, obj_id=5)
    with pytest.raises(CheckpointError, match=r"c\.pt: checkpoint was trained on mesh hierarchy 'abc'"):
        load_checkpoint(path, fingerprint="xyz")
    torch.save({"format_version": FORMAT_VERSION, "model": {}}, path)
    with pytest.raises(CheckpointError, match=r"c\.pt: checkpoint lacks obj_id"):
        load_checkpoint(path)
    torch.save([1, 2], path)
    with pytest.raises(CheckpointError, match="not a pymeshpose checkpoint"):
        load_checkpoint(path)


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match=r"nope\.pt: no such checkpoint file"):
        load_checkpoint(tmp_path / "nope.pt")


def test_rng_state_round_trip_through_a_file(tmp_path):
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    np.random.normal()  # leaves a cached Gaussian in numpy's state
    saved = rng_state()
    expected = (torch.rand(4), np.random.normal(size=3), random.random())
    save_checkpoint(tmp_path / "c.pt", _state(rng=[saved]))
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    set_rng_state(load_checkpoint(tmp_path / "c.pt")["rng"][0])
    got = (torch.rand(4), np.random.normal(size=3), random.random())
    assert torch.equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])
    assert got[2] == expected[2]
