"""Success and failure rates over seeds: exact intervals and exact tests, from scipy.

A claim judged on a yes/no outcome per run (converged or not, reached the goal or not)
is a count ``k`` of successes out of ``n`` runs. Its rate ``k / n`` gets the exact
Clopper-Pearson interval (the ``alpha / 2`` and ``1 - alpha / 2`` quantiles of the beta
distributions that invert the binomial test; ``scipy.stats.beta``). Two arms are
compared by an exact test:

* arms that share seeds (arm A's seed ``i`` and arm B's seed ``i`` start alike): the
  exact McNemar test, an exact binomial test (``scipy.stats.binomtest``, ``p = 1/2``) on
  the discordant seeds, those where exactly one arm succeeded; the concordant seeds say
  nothing about which arm succeeds more;
* arms that share none: Fisher's exact test on the 2x2 table of successes and failures
  (``scipy.stats.fisher_exact``).

    interval = rates.clopper_pearson(k, n)                  # stats.Interval
    test = rates.compare_rates(a, b, paired=True)           # a, b: [n] bool by seed

``alternative`` is read from arm A's side throughout: ``"greater"``, A succeeds more
often than B; ``"less"``, less often; ``"two-sided"``, either.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.stats

from carryjax.analysis import stats

ALTERNATIVES = ("two-sided", "greater", "less")


class RateTest(NamedTuple):
    """Two arms' success rates, their exact intervals and the exact test between them."""

    a: stats.Interval  # arm A: point = k_a / n_a, Clopper-Pearson ends
    b: stats.Interval  # arm B
    p: float  # p-value of ``alternative`` (A's rate against B's)
    test: str  # "mcnemar_exact" (paired by seed) or "fisher_exact" (unpaired)
    alternative: str  # "two-sided" | "greater" (A succeeds more) | "less"


def _check_alpha(alpha: float) -> None:
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must be in (0, 1)")


def _check_alternative(alternative: str) -> None:
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative={alternative!r} must be one of {ALTERNATIVES}")


def _check_count(k: int, n: int, name: str = "") -> None:
    if int(n) != n or int(k) != k:
        raise ValueError(f"counts must be integers, got k{name}={k}, n{name}={n}")
    if n < 1:
        raise ValueError(f"n{name}={n} must be >= 1")
    if not 0 <= k <= n:
        raise ValueError(f"k{name}={k} must be in [0, n{name}={n}]")


def _outcomes(x: np.ndarray, name: str) -> np.ndarray:
    """`[n]` per-seed outcomes (bool, or 0/1) as bool; ValueError otherwise."""
    x = np.asarray(x)
    if x.ndim != 1 or x.shape[0] < 1:
        raise ValueError(f"{name} must be [n] per-seed outcomes with n >= 1, got shape {x.shape}")
    if x.dtype != bool:
        if not np.all(np.isin(x, (0, 1))):
            raise ValueError(f"{name} must hold booleans (or 0/1), got {np.unique(x)}")
        x = x.astype(bool)
    return x


def clopper_pearson(k: int, n: int, alpha: float = stats.ALPHA) -> stats.Interval:
    """Exact (Clopper-Pearson) ``1 - alpha`` interval of a binomial rate.

    The lower end is the ``alpha / 2`` quantile of ``Beta(k, n - k + 1)`` (0 when
    ``k = 0``), the upper the ``1 - alpha / 2`` quantile of ``Beta(k + 1, n - k)`` (1
    when ``k = n``): the rates a one-sided binomial test at ``alpha / 2`` would not reject.

    Args:
      k: successes, ``0 <= k <= n``.
      n: runs, ``n >= 1``.
      alpha: the interval covers at least ``1 - alpha``, in (0, 1).

    Returns:
      ``stats.Interval`` of float64 scalars: ``k / n`` and the two ends.
    """
    _check_count(k, n)
    _check_alpha(alpha)
    k, n = int(k), int(n)
    lo = 0.0 if k == 0 else scipy.stats.beta.ppf(alpha / 2, k, n - k + 1)
    hi = 1.0 if k == n else scipy.stats.beta.ppf(1 - alpha / 2, k + 1, n - k)
    return stats.Interval(np.float64(k / n), np.float64(lo), np.float64(hi))


def discordant(a: np.ndarray, b: np.ndarray) -> tuple[int, int]:
    """The seeds where exactly one arm succeeded: ``(A only, B only)`` counts.

    Args:
      a, b: `[n]` per-seed outcomes (bool or 0/1), row ``i`` the same seed in both.

    Returns:
      ``(#{a & ~b}, #{~a & b})``.
    """
    a, b = _outcomes(a, "a"), _outcomes(b, "b")
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes need the same seeds, got {a.shape[0]} and {b.shape[0]}")
    return int(np.sum(a & ~b)), int(np.sum(~a & b))


def mcnemar_exact(a: np.ndarray, b: np.ndarray, alternative: str = "two-sided") -> float:
    """Exact McNemar test of two arms' success rates over shared seeds.

    Under the null (the arms succeed equally often), each discordant seed is A's success
    with probability 1/2, so the count of "A only" seeds among the ``d`` discordant ones
    is ``Binomial(d, 1/2)``; the p-value is ``scipy.stats.binomtest``'s on it. With no
    discordant seed the data cannot tell the arms apart and ``p = 1``.

    Args:
      a, b: `[n]` per-seed outcomes (bool or 0/1) of arms A and B, row ``i`` the same seed.
      alternative: "two-sided", "greater" (A succeeds more often) or "less".

    Returns:
      The p-value, a float in [0, 1].
    """
    _check_alternative(alternative)
    only_a, only_b = discordant(a, b)
    if only_a + only_b == 0:
        return 1.0
    return float(scipy.stats.binomtest(only_a, only_a + only_b, 0.5, alternative).pvalue)


def fisher_exact(k_a: int, n_a: int, k_b: int, n_b: int, alternative: str = "two-sided") -> float:
    """Fisher's exact test of two arms' success rates, for arms that share no seeds.

    The table is ``[[k_a, n_a - k_a], [k_b, n_b - k_b]]``; ``scipy.stats.fisher_exact``
    conditions on its margins (a hypergeometric count of A's successes).

    Args:
      k_a, n_a: arm A's successes and runs (``0 <= k_a <= n_a``, ``n_a >= 1``).
      k_b, n_b: arm B's.
      alternative: "two-sided", "greater" (A succeeds more often: odds ratio > 1) or "less".

    Returns:
      The p-value, a float in [0, 1].
    """
    _check_count(k_a, n_a, "_a")
    _check_count(k_b, n_b, "_b")
    _check_alternative(alternative)
    table = np.array([[k_a, n_a - k_a], [k_b, n_b - k_b]], dtype=np.int64)
    return float(scipy.stats.fisher_exact(table, alternative=alternative).pvalue)


def compare_rates(
    a: np.ndarray,
    b: np.ndarray,
    *,
    paired: bool,
    alternative: str = "two-sided",
    alpha: float = stats.ALPHA,
) -> RateTest:
    """Both arms' rates with their Clopper-Pearson intervals, and the exact test.

    Args:
      a, b: `[n_a]`, `[n_b]` per-seed outcomes (bool or 0/1); when ``paired``, the same
        seeds in the same order (``n_a = n_b``).
      paired: the arms share seeds: McNemar's exact test; otherwise Fisher's.
      alternative: "two-sided", "greater" (A succeeds more often) or "less".
      alpha: the intervals cover ``1 - alpha``.

    Returns:
      ``RateTest``.
    """
    a, b = _outcomes(a, "a"), _outcomes(b, "b")
    _check_alternative(alternative)
    if paired:
        p, test = mcnemar_exact(a, b, alternative), "mcnemar_exact"
    else:
        k_a, k_b = int(a.sum()), int(b.sum())
        p, test = fisher_exact(k_a, len(a), k_b, len(b), alternative), "fisher_exact"
    return RateTest(
        clopper_pearson(int(a.sum()), len(a), alpha),
        clopper_pearson(int(b.sum()), len(b), alpha),
        p,
        test,
        alternative,
    )
