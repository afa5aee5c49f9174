"""One process of the distributed-training test; run it with torchrun:

    torchrun --standalone --nproc_per_node 2 tests/train/ddp_worker.py RUN_DIR EPOCHS

It trains the tiny task of conftest.py (its folder is this script's sys.path[0], so the module
imports as ``conftest``) with the combined batch size 8 over all processes.
"""

import sys

from conftest import make_tiny_task, tiny_config

from pymeshpose.train import fit, init_distributed, shutdown


def main(argv: list[str]) -> int:
    run_dir, epochs = argv[0], int(argv[1])
    ctx = init_distributed("cpu")
    try:
        fit(make_tiny_task(n_train=32), tiny_config(epochs=epochs, batch_size=8), run_dir, ctx=ctx)
    finally:
        shutdown(ctx)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
