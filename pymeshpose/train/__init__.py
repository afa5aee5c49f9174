"""Training: the configuration, checkpoints, the resumable (distributed) loop and the pose task.

``pymeshpose train`` (pymeshpose.cli.train) is the command-line front end of :func:`fit`.
"""

from pymeshpose.train.checkpoint import FORMAT_VERSION, CheckpointError, load_checkpoint, save_checkpoint
from pymeshpose.train.config import TrainConfig, load_config, save_config
from pymeshpose.train.distributed import DistContext, init_distributed, shutdown
from pymeshpose.train.loop import FitResult, TrainTask, fit
from pymeshpose.train.task import DatasetError, build_task, train

__all__ = [
    "TrainConfig",
    "load_config",
    "save_config",
    "save_checkpoint",
    "load_checkpoint",
    "CheckpointError",
    "FORMAT_VERSION",
    "DistContext",
    "init_distributed",
    "shutdown",
    "TrainTask",
    "FitResult",
    "fit",
    "train",
    "build_task",
    "DatasetError",
]
