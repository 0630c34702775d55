"""IQM and the stratified bootstrap (carryjax.stats) against hand values and coverage."""

import numpy as np
import pytest

from carryjax import stats


def test_iqm__drops_a_quarter_at_each_end():
    # n = 8: drop 2 at each end, mean of 1, 2, 4, 8 (skewed, so dropping 1 or 3 differs).
    assert stats.iqm(np.array([32.0, 0, 8, 1, 16, 2, 0, 4])) == pytest.approx(3.75)
    # n = 10: drop 2 at each end.
    x = np.array([1000.0, 0, 1, 2, 4, 8, 16, 32, 64, 128])
    assert stats.iqm(x) == pytest.approx(np.mean([2, 4, 8, 16, 32, 64]))
    # n = 3: floor(3 / 4) = 0, nothing dropped (rliable's trim_mean).
    assert stats.iqm(np.array([1.0, 2, 9])) == pytest.approx(4.0)


def test_iqm__along_an_axis_and_with_missing_values():
    x = np.array([[1.0, 10], [2, np.nan], [3, 30], [100, np.nan]])
    # Column 0: n = 4, drop 1 each end -> mean(2, 3); column 1: n = 2 -> mean(10, 30).
    np.testing.assert_allclose(stats.iqm(x, axis=0), [2.5, 20.0])
    np.testing.assert_allclose(stats.iqm(x.T, axis=1), [2.5, 20.0])
    assert np.isnan(stats.iqm(np.array([np.nan, np.nan])))


def test_stratified_indices__keep_each_stratum_size():
    rng = np.random.default_rng(0)
    sizes = [3, 10, 1]
    idx = stats.stratified_indices(rng, sizes, reps=500)
    assert [i.shape for i in idx] == [(500, 3), (500, 10), (500, 1)]
    for i, n in zip(idx, sizes, strict=True):
        assert i.min() >= 0 and i.max() < n
    # With replacement: some resample of the 10-run stratum repeats a run.
    assert any(len(set(row)) < 10 for row in idx[1])


def test_bootstrap__resamples_strata_separately():
    # Stratum a holds only 0s and stratum b only 1s: a pooled resample always has
    # exactly 3 zeros and 5 ones, so its mean is 5/8 every time; a bootstrap that mixed
    # the strata would vary.
    a, b = np.zeros(3), np.ones(5)
    ci = stats.bootstrap_ci(
        [a, b], lambda xs: np.concatenate(xs, axis=1).mean(axis=1), reps=300, seed=1
    )
    assert ci.point == ci.lo == ci.hi == pytest.approx(5 / 8)


def test_bootstrap_ci__covers_the_true_iqm_about_95_percent():
    # Normal samples of 10 seeds: the population IQM of a symmetric law is its mean.
    # 1,000 trials put the coverage within about +-0.015 (two standard errors), enough
    # to tell the 95% interval (0.94 here) from a 90% one (0.90).
    rng = np.random.default_rng(2024)
    true = 3.0
    trials = 1_000
    covered = sum(
        bool(ci.lo <= true <= ci.hi)
        for ci in (
            stats.iqm_ci(rng.normal(true, 2.0, size=10), reps=1_000, seed=t) for t in range(trials)
        )
    )
    assert 0.92 <= covered / trials <= 0.97


def test_difference_ci__sign_and_relative():
    rng = np.random.default_rng(3)
    a = rng.normal(10.0, 1.0, size=10)
    b = rng.normal(5.0, 1.0, size=10)
    diff = stats.difference_ci(a, b)
    assert diff.point == pytest.approx(stats.iqm(a) - stats.iqm(b))
    assert 0 < diff.lo < diff.point < diff.hi
    rel = stats.difference_ci(a, b, relative=True)
    assert rel.point == pytest.approx(diff.point / abs(stats.iqm(b)))
    # Two strata per arm (e.g. two stages): the point is the IQM over pooled runs.
    pooled = stats.difference_ci([a, a + 1], [b, b])
    assert pooled.point == pytest.approx(
        stats.iqm(np.concatenate([a, a + 1])) - stats.iqm(np.concatenate([b, b]))
    )


def test_iqm_band__pointwise_interval_contains_the_curve():
    rng = np.random.default_rng(4)
    runs = np.linspace(0, 1, 700)[None] + rng.normal(0, 0.1, size=(8, 700))
    band = stats.iqm_band(runs, reps=300, block=128)  # several blocks
    assert band.point.shape == band.lo.shape == band.hi.shape == (700,)
    np.testing.assert_allclose(band.point, stats.iqm(runs, axis=0))
    assert np.all(band.lo <= band.point + 1e-12) and np.all(band.point <= band.hi + 1e-12)
    assert np.mean(band.hi - band.lo) > 0.01


def test_moving_average__trailing_window_and_warm_up():
    x = np.array([[1.0, 2, 3, 4, 5]])
    np.testing.assert_allclose(stats.moving_average(x, 2), [[1, 1.5, 2.5, 3.5, 4.5]])
    np.testing.assert_allclose(stats.moving_average(x, 1), x)


def test_first_reaching__full_windows_and_censoring():
    x = np.array(
        [
            [1.0, 0, 0, 1, 1, 1],  # first full window of 2 at >= 1: episodes 4-5 -> 5
            [0.0, 0, 0, 0, 0, 0],  # never: censored at the budget, 6
            [1.0, 1, 0, 0, 0, 0],  # the first full window already: 2
        ]
    )
    np.testing.assert_array_equal(stats.first_reaching(x, 1.0, window=2), [5, 6, 2])
