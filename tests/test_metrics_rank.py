"""metrics: 3D PCK and its AUC, average ranks, Spearman, the certain / uncertain tenth and
the split of per-joint values by a mask."""

import numpy as np
import pytest

from egohmr_jax import metrics


def test_pck_at_zero_huge_and_a_hand_checked_threshold():
    errors = np.array([[10.0, 20.0, 30.0, 40.0], [0.0, 0.0, 0.0, 0.0]])
    # Strictly below the threshold: even perfect joints are not within 0.
    np.testing.assert_allclose(metrics.pck(errors, 0.0), [0.0, 0.0])
    np.testing.assert_allclose(metrics.pck(errors, 1e9), [100.0, 100.0])
    # 10 and 20 are below 25; 30 is not below 30.
    np.testing.assert_allclose(metrics.pck(errors, 25.0), [50.0, 100.0])
    np.testing.assert_allclose(metrics.pck(errors, 30.0), [50.0, 100.0])
    np.testing.assert_allclose(metrics.pck(errors, 30.5), [75.0, 100.0])


def test_pck_auc_is_the_mean_of_the_curve():
    errors = np.array([10.0, 20.0, 30.0, 40.0])
    # PCK at 0, 15, 35, 50: 0, 25, 75, 100 percent.
    assert float(metrics.pck_auc(errors, [0.0, 15.0, 35.0, 50.0])) == pytest.approx(50.0)
    thresholds = np.arange(0, 151, 5.0)
    curve = [float(metrics.pck(errors, t)) for t in thresholds]
    assert float(metrics.pck_auc(errors, thresholds)) == pytest.approx(np.mean(curve), rel=1e-6)


def test_average_ranks_share_ties():
    np.testing.assert_allclose(metrics.average_ranks([3.0, 1.0, 2.0, 2.0, 5.0]),
                               [4.0, 1.0, 2.5, 2.5, 5.0])
    np.testing.assert_allclose(metrics.average_ranks([7.0, 7.0, 7.0]), [2.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="1-D"):
        metrics.average_ranks(np.zeros((2, 2)))


def test_spearman_known_cases():
    x = np.arange(10.0)
    assert metrics.spearman(x, np.exp(x)) == pytest.approx(1.0)      # monotone, not linear
    assert metrics.spearman(x, -x ** 3) == pytest.approx(-1.0)
    # Ties by hand: ranks (1, 2.5, 2.5, 4) and (1, 2, 3, 4), centred (-1.5, 0, 0, 1.5) and
    # (-1.5, -0.5, 0.5, 1.5): 4.5 / sqrt(4.5 * 5).
    assert metrics.spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(4.5 / np.sqrt(22.5))
    # Undefined: a constant array (the spread of K = 1 samples) or a single value.
    assert metrics.spearman(np.zeros(5), x[:5]) is None
    assert metrics.spearman([1.0], [2.0]) is None
    with pytest.raises(ValueError, match="equal-length"):
        metrics.spearman(x, x[:3])


def test_spearman_matches_scipy_with_ties():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.integers(0, 6, size=40).astype(float)   # many ties
        y = x + rng.integers(-3, 4, size=40)
        expected = stats.spearmanr(x, y).statistic
        assert metrics.spearman(x, y) == pytest.approx(expected, abs=1e-12)
        np.testing.assert_allclose(metrics.average_ranks(x), stats.rankdata(x))


def test_certainty_tenths_on_a_constructed_case():
    spread = np.array([5.0, 1.0, 9.0, 3.0, 8.0, 2.0, 7.0, 4.0, 6.0, 0.0,
                       15.0, 11.0, 19.0, 13.0, 18.0, 12.0, 17.0, 14.0, 16.0, 10.0])
    error = 100.0 + np.arange(20.0)
    out = metrics.certainty_tenths(spread, error)
    # 20 frames: two per tenth; smallest spread 0 and 1 (frames 9 and 1), largest 19 and 18
    # (frames 12 and 14).
    assert out == {"count": 2, "certain": pytest.approx((109 + 101) / 2),
                   "uncertain": pytest.approx((112 + 114) / 2)}
    assert metrics.certainty_tenths([3.0, 1.0], [30.0, 10.0]) == {
        "count": 1, "certain": 10.0, "uncertain": 30.0}
    assert metrics.certainty_tenths([], []) == {"count": 0, "certain": None, "uncertain": None}


def test_split_per_joint_means_and_counts():
    values = np.array([[1.0, 10.0], [3.0, 20.0], [5.0, 30.0]])
    mask = np.array([[True, True], [False, True], [True, True]])
    out = metrics.split_per_joint(values, mask, ["a", "b"])
    assert out["a"] == {"true": {"count": 2, "mean": 3.0}, "false": {"count": 1, "mean": 3.0}}
    assert out["b"] == {"true": {"count": 3, "mean": 20.0}, "false": {"count": 0, "mean": None}}
    with pytest.raises(ValueError, match="mask"):
        metrics.split_per_joint(values, mask[:2], ["a", "b"])
