import numpy as np
import pytest
import torch

from pymeshpose.metrics import auc, recall, recall_at_diameter


def vocap_reference(errors_m, max_distance=0.1):
    """The YCB_Video_toolbox evaluation, transcribed literally (errors in metres, T = 0.1 m)."""
    D = np.array(errors_m, dtype=np.float64)
    D[D > max_distance] = np.inf
    d = np.sort(D)
    n = len(d)
    accuracy = np.cumsum(np.ones(n)) / n
    index = np.isfinite(d)
    rec, prec = d[index], accuracy[index]
    if len(rec) == 0:
        return 0.0
    mrec = np.concatenate([[0.0], rec, [0.1]])
    mpre = np.concatenate([[0.0], prec, [prec[-1]]])
    for i in range(1, len(mpre)):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.flatnonzero(mrec[1:] != mrec[:-1]) + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) * 10)


def test_recall_hand_examples():
    errors = np.array([1.0, 2.0, 3.0, np.inf])
    assert recall(errors, 2.5) == 0.5
    assert recall(errors, 2.0) == 0.25  # strict: an error equal to the threshold fails
    assert recall(errors, 0.0) == 0.0
    assert recall(errors, 1e300) == 0.75  # a missed instance (inf) never counts
    np.testing.assert_array_equal(recall(errors, np.array([0.5, 1.5, 10.0])), [0.0, 0.25, 0.75])
    assert recall([4, 6], 5) == 0.5  # plain sequences and integers are fine
    assert recall(torch.tensor([1.0, 9.0]), 5.0) == 0.5


def test_recall_at_diameter():
    errors = np.array([5.0, 9.9, 10.0, 25.0])
    assert recall_at_diameter(errors, 100.0) == 0.5
    assert recall_at_diameter(errors, 100.0, fraction=0.3) == 1.0
    # One diameter per error when the errors mix objects.
    assert recall_at_diameter(errors, np.array([100.0, 50.0, 200.0, 300.0])) == 0.75


def test_auc_of_evenly_spread_errors():
    # Errors k T / n, k = 1..n: the VOCap sum gives (1/n) sum_k k/n * T/n ... = (n + 1) / (2 n).
    for n in (1, 4, 10, 1000):
        errors = np.arange(1, n + 1) * 100.0 / n
        assert auc(errors) == pytest.approx((n + 1) / (2 * n), rel=1e-12)


def test_auc_hand_examples():
    assert auc(np.zeros(5)) == 1.0
    assert auc(np.array([np.inf, 150.0])) == 0.0
    # One perfect and one missed instance: half the curve at accuracy 1/2.
    assert auc(np.array([0.0, np.inf])) == pytest.approx(0.5, rel=1e-15)
    # A single error of 40 mm: accuracy 1 from 0 on in the right-endpoint sum.
    assert auc(np.array([40.0])) == pytest.approx(1.0, rel=1e-15)
    # Two errors 20 and 60 mm: 20/100 * 1/2 + 40/100 * 1 + 40/100 * 1 = 0.9.
    assert auc(np.array([60.0, 20.0])) == pytest.approx(0.9, rel=1e-14)
    # Error exactly at the maximum threshold is kept (the toolbox drops errors > T only).
    assert auc(np.array([100.0, np.inf])) == pytest.approx(0.5, rel=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_auc_matches_the_ycb_video_toolbox(seed):
    rng = np.random.default_rng(seed)
    errors = np.concatenate(
        [rng.exponential(30.0, 200), np.full(7, np.inf), np.zeros(3), np.full(5, 42.0), [100.0, 250.0]]
    )
    rng.shuffle(errors)
    assert auc(errors) == pytest.approx(vocap_reference(errors / 1000.0), rel=1e-12)
    # Closed form of the module docstring.
    d = np.sort(errors[errors <= 100.0])
    closed = ((100.0 - d).sum() + d[-1]) / (len(errors) * 100.0)
    assert auc(errors) == pytest.approx(closed, rel=1e-12)


def test_auc_other_threshold_and_monotonicity():
    rng = np.random.default_rng(3)
    errors = rng.uniform(0, 30, 100)
    assert auc(errors, max_threshold=20.0) == pytest.approx(vocap_reference(errors / 200.0), rel=1e-12)
    assert auc(errors * 0.5) >= auc(errors)


@pytest.mark.parametrize(
    "call, error, match",
    [
        (lambda: recall(np.array([1.0, np.nan]), 1.0), ValueError, "errors: expected no NaN"),
        (lambda: recall(np.array([-1.0]), 1.0), ValueError, "errors: expected values >= 0, got -1"),
        (lambda: recall(np.zeros((2, 2)), 1.0), ValueError, r"errors: expected shape \(M,\), got \(2, 2\)"),
        (lambda: recall(np.zeros(0), 1.0), ValueError, r"errors: expected at least one error, got shape \(0,\)"),
        (lambda: recall(np.array(["a"]), 1.0), TypeError, "errors: expected real numbers"),
        (lambda: recall(np.ones(2), -1.0), ValueError, "threshold: expected values >= 0"),
        (lambda: recall(np.ones(2), np.ones((2, 2))), ValueError, r"threshold: expected a number or shape \(T,\)"),
        (lambda: recall_at_diameter(np.ones(2), 0.0), ValueError, "diameter: expected finite values > 0"),
        (
            lambda: recall_at_diameter(np.ones(2), np.ones(3)),
            ValueError,
            r"diameter: expected a number or shape \(2,\)",
        ),
        (
            lambda: recall_at_diameter(np.ones(2), 10.0, fraction=0),
            ValueError,
            "fraction: expected a number > 0, got 0",
        ),
        (lambda: auc(np.ones(2), max_threshold=0.0), ValueError, "max_threshold: expected a finite number > 0"),
        (lambda: auc(np.ones(2), max_threshold=np.inf), ValueError, "max_threshold: expected a finite number > 0"),
        (lambda: auc(np.array([np.nan])), ValueError, "errors: expected no NaN"),
    ],
)
def test_bad_input(call, error, match):
    with pytest.raises(error, match=match):
        call()
