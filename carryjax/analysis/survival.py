"""Times to a threshold as censored data: Kaplan-Meier, the logrank test and the RMST.

A run's time to a threshold (episodes until it converges, say) is *observed* when the
run reached the threshold and *censored* at its budget when it never did: all we know is
that its time exceeds the budget. Treating the budget as the time would bias an arm with
many such runs; these estimators use the censoring.

* ``kaplan_meier``: the product-limit estimate of ``S(t) = P(time > t)``, from
  ``scipy.stats.ecdf`` on ``scipy.stats.CensoredData`` (at tied times, events come before
  censorings: a run censored at ``t`` is still at risk at ``t``).
* ``logrank``: ``scipy.stats.logrank``, whether two arms' times differ.
* ``rmst``: the restricted mean time, ``∫_0^tau S(t) dt``, the mean of ``min(time,
  tau)``, well defined under censoring at or beyond ``tau`` (e.g. ``tau`` = the budget);
  from the scipy curve. ``rmst_difference`` bootstraps ``RMST(A) - RMST(B)``; its
  resamples use a vectorised numpy product-limit (``rmst_rows``; scipy's ``ecdf`` takes
  one sample at a time), which equals the scipy curve's area.

Beyond the largest time of a sample the curve is held at its last value (0 if the
largest time is an event). With censoring at a common budget and ``tau`` at most that
budget, nothing is extrapolated.

    t, s = survival.kaplan_meier(times, observed)          # times: [n], observed: [n] bool
    survival.rmst_difference(ta, oa, tb, ob, tau=budget, paired=True)  # stats.Interval
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.stats

from carryjax.analysis import stats

ALTERNATIVES = ("two-sided", "greater", "less")


class Curve(NamedTuple):
    """A Kaplan-Meier curve: ``S(t) = survival[j]`` for ``t[j] <= t < t[j + 1]``, 1 before
    ``t[0]``."""

    t: np.ndarray  # [m] the sample's distinct times (events and censorings), ascending
    survival: np.ndarray  # [m] the estimate of P(time > t) just after each time


def _censored(times: np.ndarray, observed: np.ndarray, name: str = "") -> tuple[np.ndarray, ...]:
    """`[n]` float64 times (finite, >= 0) and `[n]` bool observed flags; ValueError otherwise."""
    times = np.asarray(times, np.float64)
    observed = np.asarray(observed)
    if times.ndim != 1 or times.shape[0] < 1:
        raise ValueError(f"times{name} must be [n] with n >= 1, got shape {times.shape}")
    if observed.shape != times.shape:
        raise ValueError(
            f"observed{name} must match times{name}: shapes {observed.shape} and {times.shape}"
        )
    if observed.dtype != bool:
        if not np.all(np.isin(observed, (0, 1))):
            raise ValueError(f"observed{name} must hold booleans (or 0/1)")
        observed = observed.astype(bool)
    if not np.all(np.isfinite(times)) or np.any(times < 0):
        raise ValueError(f"times{name} must be finite and >= 0")
    return times, observed


def _check_tau(tau: float) -> float:
    tau = float(tau)
    if not (np.isfinite(tau) and tau > 0):
        raise ValueError(f"tau={tau} must be finite and > 0")
    return tau


def censored_data(times: np.ndarray, observed: np.ndarray) -> scipy.stats.CensoredData:
    """The sample as ``scipy.stats.CensoredData``: observed times uncensored, the rest
    right-censored.

    Args:
      times: `[n]` times (finite, >= 0): the time of the event, or of the censoring.
      observed: `[n]` bool, True where the event (reaching the threshold) was seen.
    """
    times, observed = _censored(times, observed)
    return scipy.stats.CensoredData(uncensored=times[observed], right=times[~observed])


def kaplan_meier(times: np.ndarray, observed: np.ndarray) -> Curve:
    """The Kaplan-Meier (product-limit) estimate of the survival function.

    ``S(t) = prod_{t_j <= t} (1 - d_j / n_j)``, ``d_j`` events among the ``n_j`` runs at
    risk at the distinct time ``t_j`` (``scipy.stats.ecdf``).

    Args:
      times: `[n]` times (finite, >= 0).
      observed: `[n]` bool, True where the event was seen, False where censored.

    Returns:
      ``Curve(t, survival)``, `[m]` each, ``m`` the distinct times.
    """
    sf = scipy.stats.ecdf(censored_data(times, observed)).sf
    return Curve(np.asarray(sf.quantiles, np.float64), np.asarray(sf.probabilities, np.float64))


def logrank(
    times_a: np.ndarray,
    observed_a: np.ndarray,
    times_b: np.ndarray,
    observed_b: np.ndarray,
    alternative: str = "two-sided",
) -> float:
    """The logrank test of two arms' times (``scipy.stats.logrank``, A as its ``x``).

    Args:
      times_a, observed_a: `[n_a]` arm A's times and event flags.
      times_b, observed_b: `[n_b]` arm B's.
      alternative: scipy's: "two-sided"; "greater", A's event rate (hazard) is the
        higher, so A tends to reach the threshold *sooner*; "less", A reaches it later.

    Returns:
      The p-value in [0, 1]; NaN if neither arm has an event (nothing to compare).
    """
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative={alternative!r} must be one of {ALTERNATIVES}")
    a = censored_data(times_a, observed_a)
    b = censored_data(times_b, observed_b)
    if a.num_censored() == len(a) and b.num_censored() == len(b):
        return float("nan")
    return float(scipy.stats.logrank(a, b, alternative=alternative).pvalue)


def area_under(curve: Curve, tau: float) -> float:
    """``∫_0^tau S(t) dt`` of a step curve (1 before its first time, its last value after
    its last).

    Args:
      curve: ``Curve`` with `[m]` ascending times.
      tau: the upper limit, > 0.
    """
    tau = _check_tau(tau)
    edges = np.minimum(np.concatenate([[0.0], curve.t, [tau]]), tau)  # [m + 2]
    heights = np.concatenate([[1.0], curve.survival])  # [m + 1]: S on [edge_j, edge_j+1)
    return float(np.sum(heights * np.diff(edges)))


def rmst(times: np.ndarray, observed: np.ndarray, tau: float) -> float:
    """Restricted mean time up to ``tau``: the area under the Kaplan-Meier curve on
    ``[0, tau]``, the estimated mean of ``min(time, tau)``.

    Args:
      times: `[n]` times (finite, >= 0).
      observed: `[n]` bool event flags.
      tau: the restriction, > 0 (e.g. the budget the runs are censored at).

    Returns:
      The RMST, in the times' units, in ``[0, tau]``.
    """
    return area_under(kaplan_meier(times, observed), tau)


def rmst_rows(times: np.ndarray, observed: np.ndarray, tau: float) -> np.ndarray:
    """RMST of each row's sample, numpy product-limit: `[r, n]`, `[r, n]` -> `[r]`.

    Rows are sorted by time with events before censorings at a tie; the ``i``-th sorted
    run (0-based) has ``n - i`` at risk, so ``S`` after it is the running product of
    ``1 - event_i / (n - i)``. Tied events telescope to ``1 - d / n_at_risk``, so this is
    the product-limit estimate of ``kaplan_meier``.
    """
    n = times.shape[1]
    by_event = np.argsort(~observed, axis=1, kind="stable")  # events first ...
    times = np.take_along_axis(times, by_event, axis=1)
    observed = np.take_along_axis(observed, by_event, axis=1)
    by_time = np.argsort(times, axis=1, kind="stable")  # ... within each tied time
    times = np.take_along_axis(times, by_time, axis=1)
    observed = np.take_along_axis(observed, by_time, axis=1)
    s = np.cumprod(1.0 - observed / np.arange(n, 0, -1), axis=1)  # [r, n]
    r = times.shape[0]
    edges = np.minimum(np.concatenate([np.zeros((r, 1)), times, np.full((r, 1), tau)], 1), tau)
    heights = np.concatenate([np.ones((r, 1)), s], axis=1)
    return np.sum(heights * np.diff(edges, axis=1), axis=1)


def rmst_difference(
    times_a: np.ndarray,
    observed_a: np.ndarray,
    times_b: np.ndarray,
    observed_b: np.ndarray,
    *,
    tau: float,
    paired: bool = False,
    reps: int = stats.REPS,
    alpha: float = stats.ALPHA,
    seed: int = 0,
) -> stats.Interval:
    """``RMST(A) - RMST(B)`` up to ``tau`` and its percentile bootstrap interval.

    Negative: A reaches the threshold sooner on average (within ``tau``). Each resample
    draws runs with replacement, a run's time and flag together: when ``paired`` (row
    ``i`` of A and of B is the same seed) one set of seed indices for both arms, keeping
    the pairs (as ``stats.paired_difference``); otherwise each arm's runs on their own.

    Args:
      times_a, observed_a: `[n_a]` arm A's times and event flags.
      times_b, observed_b: `[n_b]` arm B's (``n_b = n_a`` when ``paired``).
      tau: the restriction, > 0.
      paired: resample seed indices jointly.
      reps: number of resamples, >= 1.
      alpha: the interval covers ``1 - alpha``, in (0, 1).
      seed: seed of the resampling generator.

    Returns:
      ``stats.Interval`` of float64 scalars.
    """
    ta, oa = _censored(times_a, observed_a, "_a")
    tb, ob = _censored(times_b, observed_b, "_b")
    tau = _check_tau(tau)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must be in (0, 1)")
    rng = np.random.default_rng(seed)
    ia, ib = stats.arm_indices(rng, len(ta), len(tb), reps, paired=paired, unit="seeds")
    point = rmst(ta, oa, tau) - rmst(tb, ob, tau)
    values = rmst_rows(ta[ia], oa[ia], tau) - rmst_rows(tb[ib], ob[ib], tau)
    return stats.percentile_interval(point, values, alpha)
