"""Censored times to a threshold (carryjax.analysis.survival) against values worked by hand."""

import numpy as np
import pytest
import scipy.stats

from carryjax.analysis import stats, survival

# Five runs: events at 1, 2 and 3; one censored at 2 (still at risk at 2) and one at 5.
TIMES = np.array([1.0, 2, 2, 3, 5])
OBSERVED = np.array([True, True, False, True, False])


def test_kaplan_meier__product_limit_by_hand():
    t, s = survival.kaplan_meier(TIMES, OBSERVED)
    # t=1: 5 at risk, 1 event -> 4/5; t=2: 4 at risk (the censored run counts), 1 event
    # -> 0.8 * 3/4; t=3: 2 at risk, 1 event -> 0.6 * 1/2; t=5: censored, no change.
    np.testing.assert_allclose(t, [1, 2, 3, 5])
    np.testing.assert_allclose(s, [0.8, 0.6, 0.3, 0.3])


def test_kaplan_meier__without_censoring_is_one_minus_the_ecdf():
    times = np.array([4.0, 1, 3, 3, 2, 6])
    t, s = survival.kaplan_meier(times, np.ones(6, bool))
    np.testing.assert_allclose(t, [1, 2, 3, 4, 6])
    np.testing.assert_allclose(s, [5 / 6, 4 / 6, 2 / 6, 1 / 6, 0])


def test_rmst__area_under_the_curve_by_hand():
    # S = 1 on [0, 1), 0.8 on [1, 2), 0.6 on [2, 3), 0.3 from 3 on.
    assert survival.rmst(TIMES, OBSERVED, tau=2.5) == pytest.approx(1 + 0.8 + 0.5 * 0.6)
    assert survival.rmst(TIMES, OBSERVED, tau=4) == pytest.approx(2.7)
    assert survival.rmst(TIMES, OBSERVED, tau=5) == pytest.approx(3.0)
    assert survival.rmst(TIMES, OBSERVED, tau=0.5) == pytest.approx(0.5)
    # Past the largest time the curve is held at its last value (0.3).
    assert survival.rmst(TIMES, OBSERVED, tau=7) == pytest.approx(3.0 + 2 * 0.3)


def test_rmst__uncensored_is_the_mean_of_times_capped_at_tau():
    times = np.random.default_rng(0).exponential(10.0, size=37)
    for tau in (3.0, 10.0, 100.0):
        expected = np.mean(np.minimum(times, tau))
        assert survival.rmst(times, np.ones(37, bool), tau) == pytest.approx(expected)


def test_censoring_at_the_budget__survival_stays_and_rmst_is_the_capped_mean():
    # Two runs never converge within the budget of 10 episodes: censored at 10.
    budget = 10.0
    times = np.array([3.0, 5, budget, budget])
    observed = np.array([True, True, False, False])
    t, s = survival.kaplan_meier(times, observed)
    np.testing.assert_allclose(t, [3, 5, 10])
    np.testing.assert_allclose(s, [0.75, 0.5, 0.5])  # half never converge, not "at 10"
    # Read as if they converged at the budget, the curve would drop to 0 there.
    assert survival.kaplan_meier(times, np.ones(4, bool)).survival[-1] == 0.0
    # Up to the budget, RMST = 3 + 0.75 * 2 + 0.5 * 5 = mean(min(t, budget)).
    assert survival.rmst(times, observed, tau=budget) == pytest.approx(7.0)
    assert survival.rmst(times, observed, tau=budget) == pytest.approx(np.mean(times))
    # The logrank test tells the censored arm from one whose runs all converge early.
    fast = np.array([1.0, 2, 2, 3])
    p = survival.logrank(fast, np.ones(4, bool), times, observed, "greater")
    assert p < 0.05


def test_rmst_rows__numpy_product_limit_equals_the_scipy_curve():
    rng = np.random.default_rng(1)
    times = rng.integers(0, 8, size=(50, 12)).astype(float)  # many ties
    observed = rng.random((50, 12)) < 0.6
    rows = survival.rmst_rows(times, observed, 6.5)
    expected = [survival.rmst(t, o, 6.5) for t, o in zip(times, observed, strict=True)]
    np.testing.assert_allclose(rows, expected, rtol=1e-12)
    np.testing.assert_allclose(survival.rmst_rows(TIMES[None], OBSERVED[None], 4.0), [2.7])


def test_logrank__matches_scipy_on_the_glioma_example():
    # Bland and Altman (2004), scipy.stats.logrank's example: statistic -2.73799, p 0.00618.
    astro_t = [6, 13, 21, 30, 37, 38, 49, 50, 63, 79, 86, 98, 202, 219, 31, 47, 80, 82, 82, 149]
    astro_o = [True] * 14 + [False] * 6
    gbm_t = [10, 10, 12, 13, 14, 15, 16, 17, 18, 20, 24, 24, 25, 28, 30, 33, 35, 37, 40, 40]
    gbm_t += [46, 48, 76, 81, 82, 91, 112, 181, 34, 40, 70]
    gbm_o = [True] * 28 + [False] * 3
    x = scipy.stats.CensoredData(uncensored=astro_t[:14], right=astro_t[14:])
    y = scipy.stats.CensoredData(uncensored=gbm_t[:28], right=gbm_t[28:])
    for alternative in ("two-sided", "less", "greater"):
        expected = scipy.stats.logrank(x, y, alternative=alternative).pvalue
        p = survival.logrank(astro_t, astro_o, gbm_t, gbm_o, alternative)
        assert p == pytest.approx(expected)
    assert survival.logrank(astro_t, astro_o, gbm_t, gbm_o) == pytest.approx(0.00618, abs=1e-5)
    # The astrocytoma arm has the lower hazard: "less" (A's events later) is the one-sided side.
    less = survival.logrank(astro_t, astro_o, gbm_t, gbm_o, "less")
    assert less == pytest.approx(0.00618 / 2, abs=1e-5)
    # No event in either arm: nothing to test.
    assert np.isnan(survival.logrank([5, 5], [False, False], [5], [False]))


def test_rmst_difference__paired_resampling_keeps_the_pairs():
    rng = np.random.default_rng(2)
    times = np.minimum(rng.exponential(6.0, size=12), 10.0)
    observed = times < 10.0
    # Identical arms: a paired resample has the same runs in both, so every difference is 0.
    same = survival.rmst_difference(times, observed, times, observed, tau=10, paired=True)
    assert (same.point, same.lo, same.hi) == (0.0, 0.0, 0.0)
    apart = survival.rmst_difference(times, observed, times, observed, tau=10, paired=False)
    assert apart.point == 0.0 and apart.lo < -0.5 and apart.hi > 0.5
    assert isinstance(apart, stats.Interval)


def test_rmst_difference__sign_and_reproducible():
    rng = np.random.default_rng(3)
    fast = np.minimum(rng.exponential(2.0, size=15), 10.0)
    slow = np.minimum(rng.exponential(20.0, size=15), 10.0)
    kw = dict(tau=10.0, reps=500, seed=4)
    diff = survival.rmst_difference(fast, fast < 10, slow, slow < 10, **kw)
    assert diff.point == pytest.approx(
        survival.rmst(fast, fast < 10, 10) - survival.rmst(slow, slow < 10, 10)
    )
    assert diff.lo <= diff.point <= diff.hi < 0  # A (fast) reaches sooner
    assert diff == survival.rmst_difference(fast, fast < 10, slow, slow < 10, **kw)


def test_survival__rejects_bad_input():
    with pytest.raises(ValueError, match="must match"):
        survival.kaplan_meier([1.0, 2.0], [True])
    with pytest.raises(ValueError, match=">= 0"):
        survival.kaplan_meier([-1.0, 2.0], [True, True])
    with pytest.raises(ValueError, match="n >= 1"):
        survival.rmst([], [], tau=1.0)
    with pytest.raises(ValueError, match="tau"):
        survival.rmst(TIMES, OBSERVED, tau=0.0)
    with pytest.raises(ValueError, match="booleans"):
        survival.rmst(TIMES, np.full(5, 2), tau=1.0)
    with pytest.raises(ValueError, match="alternative"):
        survival.logrank(TIMES, OBSERVED, TIMES, OBSERVED, "sooner")
    with pytest.raises(ValueError, match="same seeds"):
        survival.rmst_difference(TIMES, OBSERVED, TIMES[:3], OBSERVED[:3], tau=4, paired=True)
    with pytest.raises(ValueError, match="reps"):
        survival.rmst_difference(TIMES, OBSERVED, TIMES, OBSERVED, tau=4, reps=0)
