from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A BOP root holding the demo object and a 4-image synthetic test split (``demo/test_synth``)."""
    from pymeshpose.data.demo_object import write_demo_dataset
    from pymeshpose.data.synth import PoseRanges, synthesize

    root = tmp_path_factory.mktemp("tiny")
    write_demo_dataset(root)
    synthesize(
        root,
        "demo",
        [1],
        root,
        4,
        split="test_synth",
        workers=1,
        poses=PoseRanges(distance=(350.0, 700.0)),
        progress=False,
    )
    return root


@pytest.fixture(scope="session")
def tiny_checkpoint(tiny_dataset, tmp_path_factory, fresh_checkpoint) -> Path:
    return fresh_checkpoint(tmp_path_factory.mktemp("ckpt") / "fresh.pt", tiny_dataset, "demo", 1)
