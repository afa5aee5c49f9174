"""A tiny task for the training-loop tests: a small regression network and dataset.

The network uses GroupNorm (per-sample statistics) so that a batch split over processes computes
exactly what one process computes on the whole batch; ``dropout`` > 0 makes training consume
torch's global generator (so resuming must restore it). The dataset augments with the generator
the loop hands it, so the data depends on (seed, epoch, index).

ddp_worker.py, run as a script, imports this module as ``conftest``.
"""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.utils.data import Dataset

from pymeshpose.train import TrainConfig, TrainTask


class TinyData(Dataset):
    """n samples x (8,) -> y = tanh(x A) (2,), one fixed A; ``sample`` adds input noise."""

    def __init__(self, n: int, noise: float = 0.05, seed: int = 123) -> None:
        a = torch.randn(8, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64).float()
        self.x = torch.randn(n, 8, generator=torch.Generator().manual_seed(seed), dtype=torch.float64).float()
        self.y = torch.tanh(self.x @ a)
        self.noise = noise

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        return {"x": self.x[i], "y": self.y[i]}

    def sample(self, i: int, rng) -> dict:
        jitter = torch.from_numpy(rng.normal(0.0, self.noise, size=8)).float()
        return {"x": self.x[i] + jitter, "y": self.y[i]}


class TinyNet(nn.Module):
    def __init__(self, dropout: float = 0.0) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(8, 16), nn.GroupNorm(4, 16), nn.ReLU(), nn.Dropout(dropout), nn.Linear(16, 2)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


def tiny_losses(model: nn.Module, batch: dict) -> dict:
    err = model(batch["x"]) - batch["y"]
    mse = err.pow(2).mean()
    l1 = err.abs().mean()
    return {"total": mse + 0.1 * l1, "mse": mse, "l1": l1}


def tiny_evaluate(model: nn.Module, batch: dict) -> dict:
    err = (model(batch["x"]) - batch["y"]).norm(dim=1)
    return {"err": err, "add_recall": (err < 0.3).double()}


def make_tiny_task(n_train: int = 24, n_val: int = 8, dropout: float = 0.0, seed: int = 0) -> TrainTask:
    torch.manual_seed(seed)
    return TrainTask(
        model=TinyNet(dropout),
        train_set=TinyData(n_train),
        losses=tiny_losses,
        val_set=TinyData(n_val, seed=7),
        evaluate=tiny_evaluate,
        obj_id=1,
        fingerprint="tiny-v1",
    )


def tiny_config(**changes) -> TrainConfig:
    base = dict(epochs=2, batch_size=8, lr=1e-2, seed=0, progress=False)
    base.update(changes)
    return TrainConfig(**base)


@pytest.fixture
def tiny_task():
    return make_tiny_task


@pytest.fixture
def tiny_cfg():
    return tiny_config
