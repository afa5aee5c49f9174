"""Concurrency: four threads calling the kernels, metrics and the estimator at once get exactly the
results of sequential calls.

The kernels run with the GIL released, so the threads really overlap in the C++ core; each kernel
also opens its own OpenMP team. Equality is bitwise: the kernels promise results that do not depend
on the thread count or on what else runs, and share no mutable state.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

THREADS = 4
ROUNDS = 6


def _run_threads(work, n: int = THREADS) -> list:
    """Runs ``work(i)`` in ``n`` threads started together; returns their results (re-raises errors)."""
    barrier = threading.Barrier(n)
    results, errors = [None] * n, []

    def body(i):
        try:
            barrier.wait()
            results[i] = work(i)
        except BaseException as e:  # noqa: BLE001 - reported in the main thread
            errors.append(e)

    threads = [threading.Thread(target=body, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=600)
    assert not any(t.is_alive() for t in threads), "a thread hangs"
    if errors:
        raise errors[0]
    return results


def test_four_threads_calling_every_kernel_match_sequential_calls(workload_module):
    same_result = workload_module.same
    calls = [workload_module.kernel_workload(seed) for seed in range(THREADS)]
    names = list(calls[0])
    expected = [{name: call[name]() for name in names} for call in calls]

    def work(i):
        # thread i runs every kernel on every input set, in its own order, so that different kernels
        # and the same kernel on shared inputs overlap
        order = np.random.default_rng(i).permutation([(s, n) for s in range(THREADS) for n in range(len(names))])
        wrong = []
        for _ in range(ROUNDS):
            for seed, k in order:
                if not same_result(calls[seed][names[k]](), expected[seed][names[k]]):
                    wrong.append((names[k], int(seed)))
        return wrong

    wrong = sorted({w for result in _run_threads(work) for w in result})
    assert not wrong, f"results differ from sequential calls: {wrong}"


@pytest.mark.slow
def test_four_threads_predicting_with_one_estimator_match_sequential_calls(tiny_run):
    from pymeshpose import PoseEstimator
    from pymeshpose.data import BopDataset

    estimator = PoseEstimator.load(tiny_run.run / "last.pt", models_dir=tiny_run.models)
    ds = BopDataset(tiny_run.bop_root, "lmo", "train_synth")
    inputs = []
    for key in ds.image_keys[:THREADS]:
        img = ds.image(*key)
        boxes = [
            {"obj_id": inst.obj_id, "bbox": inst.bbox_visib.tolist()}
            for inst in img.instances
            if inst.obj_id == tiny_run.obj_id and inst.bbox_visib[2] > 0
        ]
        inputs.append((img.image, img.K, boxes))

    def predict(i):
        image, K, boxes = inputs[i % len(inputs)]
        return [(p.R, p.t, p.mask, p.mesh) for p in estimator.predict(image, K, boxes)]

    expected = [predict(i) for i in range(THREADS)]
    assert sum(len(e) for e in expected) > 0
    for _ in range(3):
        got = _run_threads(predict)
        for i in range(THREADS):
            assert len(got[i]) == len(expected[i])
            for a, b in zip(got[i], expected[i]):
                for x, y in zip(a, b):
                    np.testing.assert_array_equal(x, y)


def test_four_threads_predicting_several_objects_each_match_sequential_calls():
    # several objects per image: each predict hands its objects to the estimator's worker pool,
    # which the four callers share
    from pymeshpose import PoseEstimator
    from pymeshpose.data.demo_object import DEMO_CAMERA, make_demo_object
    from pymeshpose.train import TrainConfig

    obj = make_demo_object(subdivisions=2)
    estimator = PoseEstimator.from_config(
        TrainConfig(roi_size=32, mesh_vertices=100, seed=5), {1: obj, 2: obj, 3: obj}, detector=False
    )
    rng = np.random.default_rng(0)
    inputs = []
    for i in range(THREADS):
        image = rng.integers(0, 255, (DEMO_CAMERA["height"], DEMO_CAMERA["width"], 3), dtype=np.uint8)
        boxes = [{"obj_id": 1 + (i + k) % 3, "box": (40 + 30 * k, 50, 120 + 30 * k, 140)} for k in range(4)]
        inputs.append((image, DEMO_CAMERA["K"], boxes))

    def predict(i):
        image, K, boxes = inputs[i]
        return [(p.obj_id, p.R, p.t, p.mesh) for p in estimator.predict(image, K, boxes)]

    expected = [predict(i) for i in range(THREADS)]
    for _ in range(3):
        got = _run_threads(predict)
        for i in range(THREADS):
            assert len(got[i]) == len(expected[i]) == 4
            for a, b in zip(got[i], expected[i]):
                assert a[0] == b[0]
                for x, y in zip(a[1:], b[1:]):
                    np.testing.assert_array_equal(x, y)
