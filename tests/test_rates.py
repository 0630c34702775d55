"""Exact rates and tests (carryjax.analysis.rates) against values worked by hand."""

from math import comb

import numpy as np
import pytest
import scipy.stats

from carryjax.analysis import rates, stats


def _outcomes(only_a: int, only_b: int, both: int, neither: int) -> tuple[np.ndarray, np.ndarray]:
    """Paired per-seed outcomes with the given counts of each kind of seed."""
    a = [True] * only_a + [False] * only_b + [True] * both + [False] * neither
    b = [False] * only_a + [True] * only_b + [True] * both + [False] * neither
    return np.array(a), np.array(b)


def test_clopper_pearson__closed_forms_at_the_ends():
    # k = 0: the upper end solves (1 - p)^n = alpha / 2; k = n: the lower solves p^n = alpha / 2.
    n, alpha = 10, 0.05
    point, lo, hi = rates.clopper_pearson(0, n, alpha)
    assert (point, lo) == (0.0, 0.0)
    assert hi == pytest.approx(1 - (alpha / 2) ** (1 / n))  # 0.3085
    point, lo, hi = rates.clopper_pearson(n, n, alpha)
    assert (point, hi) == (1.0, 1.0)
    assert lo == pytest.approx((alpha / 2) ** (1 / n))  # 0.6915
    # alpha = 0.1, n = 5: (0.05)^(1/5).
    assert rates.clopper_pearson(5, 5, 0.1).lo == pytest.approx(0.05**0.2)


@pytest.mark.parametrize(
    ("k", "n", "alpha"), [(0, 7, 0.05), (3, 10, 0.05), (7, 7, 0.05), (13, 40, 0.1)]
)
def test_clopper_pearson__matches_scipy_binomtest_exact(k, n, alpha):
    interval = rates.clopper_pearson(k, n, alpha)
    ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=1 - alpha, method="exact")
    assert isinstance(interval, stats.Interval)
    assert interval.point == pytest.approx(k / n)
    assert interval.lo == pytest.approx(ci.low, abs=1e-12)
    assert interval.hi == pytest.approx(ci.high, abs=1e-12)


def test_clopper_pearson__middle_value_by_hand():
    # k = 3 of 10: the ends are where the binomial tails equal 0.025:
    # P(X >= 3 | lo) = 0.025 and P(X <= 3 | hi) = 0.025.
    _, lo, hi = rates.clopper_pearson(3, 10)
    upper_tail = sum(comb(10, j) * lo**j * (1 - lo) ** (10 - j) for j in range(3, 11))
    lower_tail = sum(comb(10, j) * hi**j * (1 - hi) ** (10 - j) for j in range(0, 4))
    assert upper_tail == pytest.approx(0.025)
    assert lower_tail == pytest.approx(0.025)
    assert (lo, hi) == pytest.approx((0.0667, 0.6525), abs=1e-4)


def test_mcnemar_exact__binomial_on_the_discordant_seeds_by_hand():
    # 8 seeds where only A succeeds, 1 where only B does: X ~ Binomial(9, 1/2) under the null.
    a, b = _outcomes(only_a=8, only_b=1, both=5, neither=6)
    greater = (comb(9, 8) + comb(9, 9)) / 2**9  # P(X >= 8) = 10 / 512
    assert rates.mcnemar_exact(a, b, "greater") == pytest.approx(greater)
    assert rates.mcnemar_exact(a, b, "two-sided") == pytest.approx(2 * greater)  # 20 / 512
    assert rates.mcnemar_exact(a, b, "less") == pytest.approx(1 - 1 / 2**9)  # P(X <= 8)
    # Swapping the arms swaps the one-sided alternatives.
    assert rates.mcnemar_exact(b, a, "less") == pytest.approx(greater)


def test_mcnemar_exact__concordant_seeds_do_not_count():
    few = _outcomes(only_a=8, only_b=1, both=0, neither=0)
    many = _outcomes(only_a=8, only_b=1, both=30, neither=30)
    assert rates.mcnemar_exact(*few) == rates.mcnemar_exact(*many)
    # No discordant seed: nothing tells the arms apart.
    assert rates.mcnemar_exact(*_outcomes(0, 0, 4, 3), "greater") == 1.0
    # 0/1 ints are read as booleans.
    a, b = few
    assert rates.mcnemar_exact(a.astype(int), b.astype(int)) == rates.mcnemar_exact(a, b)


def test_fisher_exact__hypergeometric_tails_by_hand():
    # [[3, 1], [1, 3]]: 4 successes among 8 runs; A's count X is hypergeometric with
    # P(X = x) = C(4, x) C(4, 4 - x) / C(8, 4): 1, 16, 36, 16, 1 over 70.
    assert rates.fisher_exact(3, 4, 1, 4, "greater") == pytest.approx(17 / 70)
    assert rates.fisher_exact(3, 4, 1, 4, "less") == pytest.approx(69 / 70)
    assert rates.fisher_exact(3, 4, 1, 4, "two-sided") == pytest.approx(34 / 70)
    assert rates.fisher_exact(1, 4, 3, 4, "less") == pytest.approx(17 / 70)


def test_compare_rates__picks_the_test_by_pairing():
    a, b = _outcomes(only_a=8, only_b=1, both=5, neither=6)
    paired = rates.compare_rates(a, b, paired=True, alternative="greater")
    assert paired.test == "mcnemar_exact" and paired.alternative == "greater"
    assert paired.p == pytest.approx(10 / 512)
    assert paired.a.point == pytest.approx(13 / 20) and paired.b.point == pytest.approx(6 / 20)
    assert paired.a == rates.clopper_pearson(13, 20)
    unpaired = rates.compare_rates(a, b[:15], paired=False, alternative="greater")
    assert unpaired.test == "fisher_exact"
    assert unpaired.p == pytest.approx(rates.fisher_exact(13, 20, int(b[:15].sum()), 15, "greater"))


def test_rates__reject_bad_input():
    with pytest.raises(ValueError, match="n=0"):
        rates.clopper_pearson(0, 0)
    with pytest.raises(ValueError, match="k=5"):
        rates.clopper_pearson(5, 4)
    with pytest.raises(ValueError, match="alpha"):
        rates.clopper_pearson(1, 4, alpha=1.0)
    with pytest.raises(ValueError, match="same seeds"):
        rates.mcnemar_exact(np.ones(3, bool), np.ones(4, bool))
    with pytest.raises(ValueError, match="booleans"):
        rates.mcnemar_exact(np.array([0.5, 1.0]), np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="alternative"):
        rates.mcnemar_exact(np.ones(3, bool), np.ones(3, bool), "bigger")
    with pytest.raises(ValueError, match="n_b"):
        rates.fisher_exact(1, 3, 0, 0)
    with pytest.raises(ValueError, match="n >= 1"):
        rates.compare_rates(np.ones(0, bool), np.ones(3, bool), paired=False)
