"""IQM and the stratified bootstrap (carryjax.analysis.stats) against hand values and coverage."""

import numpy as np
import pytest

from carryjax.analysis import stats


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


# ------------------------------------------------------------------ paired and unpaired


def test_paired_difference__keeps_the_pairs_and_a_runs_stages_together():
    # B is A shifted by 1, run by run and stage by stage: a draw that pairs seed k of A with
    # seed k of B (and keeps each run's two stages) gives exactly -1 every time.
    rng = np.random.default_rng(5)
    a = rng.normal(0.0, 10.0, size=(10, 2))
    boot = stats.paired_difference(a, a + 1.0, reps=500)
    assert boot.values.shape == (500,)
    np.testing.assert_allclose([boot.interval.point, boot.interval.lo, boot.interval.hi], -1.0)
    # Resampled independently, the same arms give a wide interval.
    wide = stats.independent_difference(a, a + 1.0, reps=500).interval
    assert wide.hi - wide.lo > 5.0
    with pytest.raises(ValueError, match="same runs"):
        stats.paired_difference(a, a[:5])


def test_independent_difference__resamples_a_runs_stages_together():
    # Each run's two stages are x and -x: a resample of whole runs is symmetric about 0, so
    # its pooled IQM is 0; resampling the stages as separate strata would not be.
    x = np.arange(1.0, 11.0)
    runs = np.stack([x, -x], axis=1)
    boot = stats.independent_difference(runs, None, reps=300)
    np.testing.assert_allclose(boot.values, 0.0, atol=1e-12)
    split = stats.pooled_iqm_ci([runs[:, 0], runs[:, 1]], reps=300)
    assert split.hi - split.lo > 1.0
    # Against a reference value, relative: (IQM - 2) / 2.
    rel = stats.independent_difference(np.full(5, 3.0), None, reference=2.0, relative=True)
    assert rel.interval.point == pytest.approx(0.5)


def test_correlation__pearson_over_seeds_of_the_runs_means():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    assert stats.correlation(a, 2 * a + 1) == pytest.approx(1.0)
    assert stats.correlation(a, -a) == pytest.approx(-1.0)
    assert np.isnan(stats.correlation(a, np.ones(4)))
    assert np.isnan(stats.correlation(a[:2], a[:2]))
    runs = np.stack([a, a + 10], axis=1)  # [S, stage]: each run's mean
    assert stats.correlation(runs, a) == pytest.approx(1.0)


def test_tail_fraction__share_at_or_beyond_and_nan_ignored():
    values = np.array([0.0, 1.0, 2.0, 3.0, np.nan])
    assert stats.tail_fraction(values, 2.0, above=True) == pytest.approx(0.5)
    assert stats.tail_fraction(values, 0.0, above=False) == pytest.approx(0.25)
    assert np.isnan(stats.tail_fraction(np.array([np.nan]), 0.0, above=True))


def test_holm__step_down_adjusted_p_values():
    # Sorted 0.005, 0.01, 0.03, 0.04 (m = 4): 4 x 0.005, 3 x 0.01, 2 x 0.03, 1 x 0.04,
    # each at least the one before.
    adjusted = stats.holm([0.01, 0.04, 0.03, np.nan, 0.005])
    np.testing.assert_allclose(adjusted, [0.03, 0.06, 0.06, np.nan, 0.02])
    np.testing.assert_allclose(stats.holm([0.9, 0.01]), [0.9, 0.02])
    assert stats.holm([0.6, 0.7]).max() <= 1.0


def test_centred_average_and_detrended__remove_a_linear_trend():
    x = np.arange(20.0)
    np.testing.assert_allclose(stats.centred_average(x, 3)[[0, 1, 10, 19]], [0.5, 1.0, 10.0, 18.5])
    trend = 3.0 * x + np.where(np.arange(20) % 2 == 0, 1.0, -1.0)  # a trend plus +-1
    residual = stats.detrended(trend, 3)
    # Away from the ends a centred window of 3 takes the trend out exactly and averages the
    # +-1 to -+1/3: each residual is +-4/3.
    np.testing.assert_allclose(np.abs(residual[1:-1]), np.full(18, 4 / 3))
    with pytest.raises(ValueError, match="window"):
        stats.centred_average(x, 0)


def _coverage(rho: float, trials: int = 600, n: int = 10) -> dict[str, float]:
    """Coverage of the true difference (1) and mean widths, paired and independent, for
    normal arms whose seeds correlate by ``rho`` (population IQM = mean, symmetric law)."""
    rng = np.random.default_rng(11)
    hits = {"paired": 0, "independent": 0}
    width = {"paired": 0.0, "independent": 0.0}
    for t in range(trials):
        shared = rng.normal(size=n)
        a = 1.0 + np.sqrt(rho) * shared + np.sqrt(1 - rho) * rng.normal(size=n)
        b = np.sqrt(rho) * shared + np.sqrt(1 - rho) * rng.normal(size=n)
        for name, fn in (
            ("paired", stats.paired_difference),
            ("independent", stats.independent_difference),
        ):
            ci = fn(a, b, reps=1_000, seed=t).interval
            hits[name] += bool(ci.lo <= 1.0 <= ci.hi)
            width[name] += float(ci.hi - ci.lo) / trials
    return {
        **{k: v / trials for k, v in hits.items()},
        **{f"{k}_width": v for k, v in width.items()},
    }


def test_paired_and_independent__cover_about_95_percent_when_seeds_do_not_correlate():
    # 600 trials: about +-0.018 (two standard errors) around the true coverage.
    cov = _coverage(rho=0.0)
    assert 0.91 <= cov["paired"] <= 0.98
    assert 0.91 <= cov["independent"] <= 0.98
    assert cov["paired_width"] == pytest.approx(cov["independent_width"], rel=0.1)


def test_paired__covers_about_95_percent_and_independent_is_too_wide_when_seeds_correlate():
    cov = _coverage(rho=0.8)
    assert 0.91 <= cov["paired"] <= 0.98
    assert cov["independent"] >= 0.99  # far wider than it needs to be
    # Var(a - b) falls by 1 - rho: the paired interval is about sqrt(0.2) = 0.45 as wide.
    assert cov["paired_width"] < 0.6 * cov["independent_width"]


def test_stages_resampled_with_their_run__cover_and_as_strata_do_not():
    # One arm, two stages per run correlated by 0.8, true pooled IQM 0: resampling whole
    # runs covers about 95%; resampling the stages as independent strata under-covers.
    rng = np.random.default_rng(12)
    trials, n, rho = 600, 10, 0.8
    together = strata = 0
    for t in range(trials):
        shared = rng.normal(size=(n, 1))
        runs = np.sqrt(rho) * shared + np.sqrt(1 - rho) * rng.normal(size=(n, 2))
        ci = stats.independent_difference(runs, None, reps=1_000, seed=t).interval
        together += bool(ci.lo <= 0.0 <= ci.hi)
        ci = stats.pooled_iqm_ci([runs[:, 0], runs[:, 1]], reps=1_000, seed=t)
        strata += bool(ci.lo <= 0.0 <= ci.hi)
    assert 0.89 <= together / trials <= 0.98
    assert strata / trials < 0.88


# ------------------------------------------- probability of improvement, performance profiles


def test_probability_of_improvement__all_pairs_by_hand():
    # a = [3, 4], b = [1, 2, 3]: 3 beats 1 and 2 and ties 3 (2.5); 4 beats all (3): 5.5 / 6.
    p = stats.probability_of_improvement(np.array([3.0, 4]), np.array([1.0, 2, 3]), reps=100)
    assert p.point == pytest.approx(5.5 / 6)
    # a = [1, 2, 3], b = [2, 2]: 1 loses twice, 2 ties twice (0.5 + 0.5), 3 wins twice: 3 / 6.
    p = stats.probability_of_improvement(np.array([1.0, 2, 3]), np.array([2.0, 2]), reps=100)
    assert p.point == pytest.approx(0.5)
    # Two tasks: averaged over tasks, 1.0 on the first and 0.0 on the second.
    a, b = np.array([[5.0, 0], [6, 1]]), np.array([[1.0, 7], [2, 8], [3, 9]])
    assert stats.probability_of_improvement(a, b, reps=100).point == pytest.approx(0.5)


def test_probability_of_improvement__equals_a_double_loop_and_its_interval_covers_it():
    rng = np.random.default_rng(5)
    a, b = rng.integers(0, 5, size=9).astype(float), rng.integers(0, 5, size=7).astype(float)
    loop = sum((x > y) + 0.5 * (x == y) for x in a for y in b) / (len(a) * len(b))
    p = stats.probability_of_improvement(a, b, reps=500, seed=1)
    assert p.point == pytest.approx(loop)
    assert 0.0 <= p.lo <= p.point <= p.hi <= 1.0
    assert p == stats.probability_of_improvement(a, b, reps=500, seed=1)  # reproducible
    # Blocks of resamples give the same values as one block.
    idx = stats.stratified_indices(np.random.default_rng(0), [9, 7], 300)
    blocked = stats._improvement(a[:, None][idx[0]], b[:, None][idx[1]], block=100)
    whole = stats._improvement(a[:, None][idx[0]], b[:, None][idx[1]])
    np.testing.assert_array_equal(blocked, whole)


def test_probability_of_improvement__paired_resamples_seeds_jointly():
    x = np.random.default_rng(6).normal(size=10)
    # A = B seed by seed: a paired resample holds the same runs in both arms, P = 0.5 always.
    same = stats.probability_of_improvement(x, x, paired=True, reps=300)
    assert (same.point, same.lo, same.hi) == (0.5, 0.5, 0.5)
    apart = stats.probability_of_improvement(x, x, paired=False, reps=300)
    assert apart.point == 0.5 and apart.lo < 0.4 and apart.hi > 0.6
    # A above B everywhere: 1 on the data and on every resample.
    assert tuple(stats.probability_of_improvement(x + 10, x, reps=50)) == (1.0, 1.0, 1.0)


def test_performance_profile__fraction_at_or_above_tau_by_hand():
    values = np.array([0.0, 1, 2, 3])
    taus = np.array([0.0, 1.5, 3, 4])
    np.testing.assert_allclose(stats.performance_profile(values, taus), [1, 0.5, 0.25, 0])
    np.testing.assert_allclose(
        stats.performance_profile(values, taus, strict=True), [0.75, 0.5, 0, 0]
    )
    # Two tasks: the fraction on each task, averaged: (2/2 + 0/2) / 2 at tau = 2.
    two = np.array([[2.0, 0], [3, 1]])
    np.testing.assert_allclose(stats.performance_profile(two, np.array([2.0])), [0.5])


def test_performance_profile_band__brackets_the_profile_and_is_reproducible():
    values = np.random.default_rng(7).normal(size=20)
    taus = np.linspace(-2, 2, 9)
    profile = stats.performance_profile(values, taus)
    lo, hi = stats.performance_profile_band(values, taus, reps=1_000, seed=3)
    assert lo.shape == hi.shape == (9,)
    assert np.all(lo <= profile) and np.all(profile <= hi)
    assert np.all(np.diff(lo) <= 0) and np.all(np.diff(hi) <= 0)  # non-increasing in tau
    mid = np.argmin(np.abs(taus))  # tau = 0: about half the runs, a binomial spread
    assert hi[mid] - lo[mid] > 0.2
    lo2, hi2 = stats.performance_profile_band(values, taus, reps=1_000, seed=3)
    np.testing.assert_array_equal(lo, lo2)
    np.testing.assert_array_equal(hi, hi2)
    # Multiplicities times indicators equal the profiles of the resamples themselves.
    (idx,) = stats.stratified_indices(np.random.default_rng(3), [20], 1_000)
    direct = np.stack([stats.performance_profile(values[i], taus) for i in idx])
    q = np.percentile(direct, [2.5, 97.5], axis=0)
    np.testing.assert_allclose(lo, q[0])
    np.testing.assert_allclose(hi, q[1])
    # Runs all equal: no spread at any tau.
    lo, hi = stats.performance_profile_band(np.ones(5), np.array([0.0, 1, 2]), reps=100)
    np.testing.assert_array_equal(lo, [1, 1, 0])
    np.testing.assert_array_equal(hi, [1, 1, 0])


def test_improvement_and_profiles__reject_bad_input():
    with pytest.raises(ValueError, match="same runs"):
        stats.probability_of_improvement(np.ones(3), np.ones(4), paired=True)
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement(np.ones((3, 2)), np.ones((3, 1)))
    with pytest.raises(ValueError, match="finite"):
        stats.probability_of_improvement(np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="alpha"):
        stats.probability_of_improvement(np.ones(2), np.ones(2), alpha=0.0)
    with pytest.raises(ValueError, match="reps"):
        stats.probability_of_improvement(np.ones(2), np.ones(2), reps=0)
    with pytest.raises(ValueError, match="runs"):
        stats.performance_profile(np.ones(0), np.array([1.0]))
    with pytest.raises(ValueError, match="taus"):
        stats.performance_profile(np.ones(3), np.array([]))
    with pytest.raises(ValueError, match="alpha"):
        stats.performance_profile_band(np.ones(3), np.array([1.0]), alpha=1.5)


def test_holm_within__each_family_its_own_holm_and_one_family_by_default():
    p = np.array([[0.01, 0.04, 0.03, np.nan], [0.2, 0.01, 0.5, 0.02]])
    families = ["f", "g", "f", "g"]
    got = stats.holm_within(p, families)
    for r in range(2):
        for name in ("f", "g"):
            cols = [j for j, x in enumerate(families) if x == name]
            np.testing.assert_array_equal(got[r, cols], stats.holm(p[r, cols]))
    np.testing.assert_array_equal(stats.holm_within(p[0]), stats.holm(p[0]))
    with pytest.raises(ValueError, match="families names 2 tests"):
        stats.holm_within(p, ["f", "g"])


def test_arm_indices__one_draw_for_paired_arms_and_their_own_for_unpaired():
    ia, ib = stats.arm_indices(np.random.default_rng(0), 5, 5, 7, paired=True)
    assert ia.shape == (7, 5) and ia is ib
    ua, ub = stats.arm_indices(np.random.default_rng(0), 5, 3, 7, paired=False)
    want = stats.stratified_indices(np.random.default_rng(0), [5, 3], 7)
    np.testing.assert_array_equal(ua, want[0])
    np.testing.assert_array_equal(ub, want[1])
    with pytest.raises(ValueError, match="paired arms need the same seeds, got 5 and 3"):
        stats.arm_indices(np.random.default_rng(0), 5, 3, 7, paired=True, unit="seeds")
