"""Interquartile mean and rliable's stratified bootstrap, in numpy.

The interquartile mean (IQM) is the mean of the middle half of the runs:
``scipy.stats.trim_mean(x, 0.25)``, which drops ``floor(n / 4)`` runs at each end, as
rliable computes it (Agarwal et al., 2021, "Deep RL at the edge of the statistical
precipice"). With fewer than four runs nothing is dropped and the IQM is the mean.

A confidence interval is rliable's stratified percentile bootstrap: the runs of each
stratum (an arm, or an arm on one task) are resampled with replacement, separately and
keeping each stratum's size; the statistic is recomputed on every resample, and the
interval is the ``alpha / 2`` and ``1 - alpha / 2`` percentiles of those values.

    point, lo, hi = stats.iqm_ci(returns)              # returns: [seed, ...]
    point, lo, hi = stats.difference_ci(a, b)           # IQM(a) - IQM(b), a and b: [seed]

Where two arms share their seeds (arm A's seed k and arm B's seed k start from the same
initialisation and random stream), ``paired_difference`` resamples seed indices jointly,
so each resample keeps the pairs; a run's several values (one per stage, `[seed, stage]`)
are resampled together with the run. ``independent_difference`` resamples each arm's runs
on its own (rows still kept whole), for arms that share no seeds. Both return the
resampled statistic too (a ``Bootstrap``), from which ``tail_fraction`` gives the
one-sided bootstrap p-values the claims' verdicts use.

    boot = stats.paired_difference(a, b)                 # a, b: [seed] or [seed, stage]
    boot.interval, stats.correlation(a, b)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

REPS = 2_000  # bootstrap resamples, rliable's default
ALPHA = 0.05  # 95% intervals


class Interval(NamedTuple):
    point: np.ndarray  # the statistic on the data as observed
    lo: np.ndarray  # lower end of the (1 - alpha) percentile interval
    hi: np.ndarray  # upper end


def iqm(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Interquartile mean along ``axis``: the 25% trimmed mean; NaNs count as missing.

    Along each slice with ``n`` finite values, the ``floor(n / 4)`` smallest and largest
    are dropped and the rest averaged; a slice with no finite value gives NaN.

    Args:
      x: `[..., n, ...]` values, ``n`` runs along ``axis``.

    Returns:
      ``x`` with ``axis`` removed, float64.
    """
    x = np.moveaxis(np.asarray(x, np.float64), axis, -1)
    n = np.sum(np.isfinite(x), axis=-1, keepdims=True)
    ordered = np.sort(np.where(np.isfinite(x), x, np.inf), axis=-1)  # missing sort last
    rank = np.arange(x.shape[-1])
    cut = n // 4
    keep = (rank >= cut) & (rank < n - cut)
    total = np.sum(np.where(keep, ordered, 0.0), axis=-1)
    count = np.sum(keep, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def stratified_indices(
    rng: np.random.Generator, sizes: Sequence[int], reps: int
) -> list[np.ndarray]:
    """Resampling indices for each stratum: `[reps, n_i]` ints in ``[0, n_i)``.

    Each stratum is resampled with replacement on its own, so every resample keeps the
    strata's sizes (rliable's ``StratifiedBootstrap``).
    """
    if reps < 1:
        raise ValueError(f"reps={reps} must be >= 1")
    for n in sizes:
        if n < 1:
            raise ValueError(f"every stratum needs at least one run, got sizes {list(sizes)}")
    return [rng.integers(0, n, size=(reps, n)) for n in sizes]


def arm_indices(
    rng: np.random.Generator, n_a: int, n_b: int, reps: int, *, paired: bool, unit: str = "runs"
) -> tuple[np.ndarray, np.ndarray]:
    """Resampling indices `[reps, n_a]`, `[reps, n_b]` of two arms: one draw for both when
    ``paired`` (row ``i`` of each arm is the same seed; ``n_a = n_b``, else ValueError
    naming the ``unit``), else each arm's own (``stratified_indices``)."""
    if not paired:
        ia, ib = stratified_indices(rng, [n_a, n_b], reps)
        return ia, ib
    if n_a != n_b:
        raise ValueError(f"paired arms need the same {unit}, got {n_a} and {n_b}")
    (ia,) = stratified_indices(rng, [n_a], reps)
    return ia, ia


def bootstrap_ci(
    strata: Sequence[np.ndarray],
    statistic: Callable[[list[np.ndarray]], np.ndarray],
    *,
    reps: int = REPS,
    alpha: float = ALPHA,
    seed: int = 0,
) -> Interval:
    """Stratified percentile bootstrap interval of ``statistic``.

    Args:
      strata: one array `[n_i, ...]` per stratum, runs along the first axis.
      statistic: maps a list of arrays `[r, n_i, ...]` (``r`` resamples of each stratum,
        in ``strata`` order) to `[r, ...]`; it is also applied to the data itself (r = 1).
      reps: number of resamples.
      alpha: the interval covers ``1 - alpha``.
      seed: seed of the resampling generator (the interval is reproducible).

    Returns:
      ``Interval`` of arrays `[...]`. Resamples whose statistic is NaN are ignored.
    """
    strata = [np.asarray(s, np.float64) for s in strata]
    point = np.asarray(statistic([s[None] for s in strata]))[0]
    rng = np.random.default_rng(seed)
    idx = stratified_indices(rng, [len(s) for s in strata], reps)
    values = np.asarray(statistic([s[i] for s, i in zip(strata, idx, strict=True)]))
    with np.errstate(invalid="ignore"):
        lo, hi = np.nanpercentile(values, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    return Interval(point, lo, hi)


def iqm_ci(x: np.ndarray, **kwargs) -> Interval:
    """IQM over runs of ``x`` `[n, ...]` and its interval, elementwise over `[...]`."""
    return bootstrap_ci([x], lambda xs: iqm(xs[0], axis=1), **kwargs)


def pooled_iqm_ci(strata: Sequence[np.ndarray], **kwargs) -> Interval:
    """IQM over all runs of all strata (e.g. one arm's seeds on two tasks), each stratum
    `[n_i]` resampled on its own (rliable's aggregate IQM)."""
    pooled = lambda xs: iqm(np.concatenate(xs, axis=1), axis=1)
    return bootstrap_ci(strata, pooled, **kwargs)


def difference_ci(
    a: Sequence[np.ndarray] | np.ndarray,
    b: Sequence[np.ndarray] | np.ndarray,
    *,
    relative: bool = False,
    **kwargs,
) -> Interval:
    """``IQM(a) - IQM(b)`` (over ``|IQM(b)|`` if ``relative``) and its interval.

    Args:
      a, b: the two arms' per-run values `[n]`, or a list of strata `[n_i]` each (e.g.
        one per task); every stratum of either arm is resampled on its own.
    """
    a_strata = [a] if isinstance(a, np.ndarray) else list(a)
    b_strata = [b] if isinstance(b, np.ndarray) else list(b)
    k = len(a_strata)

    def diff(xs: list[np.ndarray]) -> np.ndarray:
        ia = iqm(np.concatenate(xs[:k], axis=1), axis=1)
        ib = iqm(np.concatenate(xs[k:], axis=1), axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return (ia - ib) / np.abs(ib) if relative else ia - ib

    return bootstrap_ci(a_strata + b_strata, diff, **kwargs)


def iqm_band(x: np.ndarray, *, reps: int = 1_000, seed: int = 0, block: int = 256) -> Interval:
    """IQM curve over runs of ``x`` `[n, T]` with a pointwise 95% band, `[T]` each.

    The same resampled runs are used at every ``t`` (a resample is a set of whole
    curves); ``T`` is processed in blocks to bound memory (``reps * n * block`` floats).
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must be [runs, T], got shape {x.shape}")
    rng = np.random.default_rng(seed)
    (idx,) = stratified_indices(rng, [x.shape[0]], reps)
    point = iqm(x, axis=0)
    lo = np.empty(x.shape[1])
    hi = np.empty(x.shape[1])
    for start in range(0, x.shape[1], block):
        part = x[:, start : start + block][idx]  # (reps, n, block)
        values = iqm(part, axis=1)
        with np.errstate(invalid="ignore"):
            q = np.nanpercentile(values, [100 * ALPHA / 2, 100 * (1 - ALPHA / 2)], axis=0)
        lo[start : start + block], hi[start : start + block] = q
    return Interval(point, lo, hi)


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average along the last axis, `[..., T]` -> `[..., T]`.

    Entry ``t`` averages ``x[..., max(0, t - window + 1) : t + 1]`` (the first
    ``window - 1`` entries average what there is so far); NaNs are skipped.
    """
    if window < 1:
        raise ValueError(f"window={window} must be >= 1")
    x = np.asarray(x, np.float64)
    finite = np.isfinite(x)
    csum = np.cumsum(np.where(finite, x, 0.0), axis=-1)
    ccount = np.cumsum(finite, axis=-1)
    pad = [(0, 0)] * (x.ndim - 1) + [(window, 0)]
    csum = np.pad(csum, pad)
    ccount = np.pad(ccount, pad)
    total = csum[..., window:] - csum[..., :-window]
    count = ccount[..., window:] - ccount[..., :-window]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def first_reaching(x: np.ndarray, threshold: float, window: int) -> np.ndarray:
    """Episodes until the trailing ``window``-episode mean of ``x`` first reaches
    ``threshold``, per run: `[n, T]` -> `[n]` float; only full windows count, and a run
    that never reaches it gets ``T`` (censored at its budget).

    The count is 1-based: a run whose first ``window`` episodes already average
    ``threshold`` gives ``window``.
    """
    x = np.asarray(x, np.float64)
    n_runs, n_episodes = x.shape
    window = min(window, n_episodes)
    full = moving_average(x, window)[:, window - 1 :]
    hit = full >= threshold
    first = np.where(hit.any(axis=1), np.argmax(hit, axis=1) + window, n_episodes)
    return first.astype(np.float64)


# ------------------------------------------------------------------ paired and unpaired


class Bootstrap(NamedTuple):
    interval: Interval  # point estimate and percentile interval
    values: np.ndarray  # [reps] the statistic on each resample (NaN where undefined)


def as_runs(x: np.ndarray) -> np.ndarray:
    """`[n]` or `[n, k]` per-run values as `[n, k]` float64 rows (one row a run)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1:
        raise ValueError(f"per-run values must be [runs] or [runs, k], got shape {x.shape}")
    return x


def _pooled_difference(xa: np.ndarray, xb: np.ndarray | None, reference: float, relative: bool):
    """IQM over the pooled values of `[r, n, k]` resamples, minus B's (or ``reference``)."""
    ia = iqm(xa.reshape(xa.shape[0], -1), axis=1)
    ib = np.full_like(ia, reference) if xb is None else iqm(xb.reshape(xb.shape[0], -1), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ia - ib) / np.abs(ib) if relative else ia - ib


def percentile_interval(point: float, values: np.ndarray, alpha: float = ALPHA) -> Interval:
    """The ``alpha / 2`` and ``1 - alpha / 2`` percentiles of ``values`` `[reps]` (NaNs
    ignored) around ``point``; NaN ends if every value is NaN."""
    values = np.asarray(values, np.float64)
    if not np.any(np.isfinite(values)):
        return Interval(np.float64(point), np.float64(np.nan), np.float64(np.nan))
    lo, hi = np.nanpercentile(values, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return Interval(np.float64(point), np.float64(lo), np.float64(hi))


def paired_difference(
    a: np.ndarray,
    b: np.ndarray,
    *,
    relative: bool = False,
    reps: int = REPS,
    alpha: float = ALPHA,
    seed: int = 0,
) -> Bootstrap:
    """``IQM(a) - IQM(b)`` (over ``|IQM(b)|`` if ``relative``) for arms that share seeds.

    Row ``i`` of ``a`` and of ``b`` is the same seed; every resample draws one set of
    ``n`` row indices with replacement and applies it to both arms, so the pairing and a
    run's stages stay together. The IQM is over all values of the resampled rows.

    Args:
      a, b: `[n]` or `[n, k]` per-run values (``k`` per run, e.g. one per stage), the
        same ``n`` for both.
    """
    a, b = as_runs(a), as_runs(b)
    rng = np.random.default_rng(seed)
    idx, _ = arm_indices(rng, a.shape[0], b.shape[0], reps, paired=True)
    point = _pooled_difference(a[None], b[None], 0.0, relative)[0]
    values = _pooled_difference(a[idx], b[idx], 0.0, relative)
    return Bootstrap(percentile_interval(point, values, alpha), values)


def independent_difference(
    a: np.ndarray,
    b: np.ndarray | None,
    *,
    reference: float = 0.0,
    relative: bool = False,
    reps: int = REPS,
    alpha: float = ALPHA,
    seed: int = 0,
) -> Bootstrap:
    """``IQM(a) - IQM(b)`` for arms whose seeds do not pair: each arm's rows resampled on
    their own (a run's stages together); with ``b=None``, ``IQM(a) - reference``.

    Args:
      a, b: `[n_a]` or `[n_a, k]`, `[n_b]` or `[n_b, k']` per-run values.
    """
    a = as_runs(a)
    rng = np.random.default_rng(seed)
    if b is None:
        (ia,) = stratified_indices(rng, [a.shape[0]], reps)
        point = _pooled_difference(a[None], None, reference, relative)[0]
        values = _pooled_difference(a[ia], None, reference, relative)
    else:
        b = as_runs(b)
        ia, ib = arm_indices(rng, a.shape[0], b.shape[0], reps, paired=False)
        point = _pooled_difference(a[None], b[None], 0.0, relative)[0]
        values = _pooled_difference(a[ia], b[ib], 0.0, relative)
    return Bootstrap(percentile_interval(point, values, alpha), values)


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation across seeds of two arms' per-run values (each run's mean over
    its `[k]` values); NaN if either has no spread or fewer than 3 runs."""
    a, b = as_runs(a).mean(axis=1), as_runs(b).mean(axis=1)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def tail_fraction(values: np.ndarray, threshold: float, above: bool) -> float:
    """Share of the finite resampled ``values`` at or beyond ``threshold`` (``>=`` if
    ``above``, else ``<=``): a one-sided bootstrap p-value; NaN if none is finite."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return float("nan")
    return float(np.mean(values >= threshold if above else values <= threshold))


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values, `[m]` in the input order; NaN stays NaN and is
    not counted in the family."""
    p = np.asarray(p_values, np.float64)
    out = np.full(p.shape, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    m = len(finite)
    order = finite[np.argsort(p[finite], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def holm_within(p_values: np.ndarray, families: Sequence | None = None) -> np.ndarray:
    """``holm`` within each family, over the last axis: `[..., m]` p-values (a family
    of ``m`` tests in each row), ``families[j]`` the family of test ``j`` (any hashable;
    None: one family). NaN stays NaN and is counted in no family."""
    p = np.asarray(p_values, np.float64)
    m = p.shape[-1]
    names = [None] * m if families is None else list(families)
    if len(names) != m:
        raise ValueError(f"families names {len(names)} tests, the p-values hold {m}")
    out = np.full(p.shape, np.nan)
    rows = p.reshape(-1, m)
    flat = out.reshape(-1, m)
    for name in dict.fromkeys(names):
        cols = [j for j, x in enumerate(names) if x == name]
        flat[:, cols] = np.stack([holm(row) for row in rows[:, cols]])
    return flat.reshape(p.shape)


def centred_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along the last axis, `[..., T]` -> `[..., T]`: entry ``t``
    averages ``x[..., t - window // 2 : t - window // 2 + window]``, clipped to the
    array (near the ends it averages what there is); NaNs are skipped."""
    if window < 1:
        raise ValueError(f"window={window} must be >= 1")
    x = np.asarray(x, np.float64)
    n = x.shape[-1]
    finite = np.isfinite(x)
    pad = [(0, 0)] * (x.ndim - 1) + [(1, 0)]
    csum = np.pad(np.cumsum(np.where(finite, x, 0.0), axis=-1), pad)
    ccount = np.pad(np.cumsum(finite, axis=-1), pad)
    start = np.clip(np.arange(n) - window // 2, 0, n)
    stop = np.clip(np.arange(n) - window // 2 + window, 0, n)
    total = csum[..., stop] - csum[..., start]
    count = ccount[..., stop] - ccount[..., start]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def detrended(x: np.ndarray, window: int) -> np.ndarray:
    """``x`` minus its centred ``window`` moving average (``centred_average``), `[..., T]`:
    the fluctuation left once the learning trend is taken out."""
    return np.asarray(x, np.float64) - centred_average(x, window)


# ------------------------------------------- probability of improvement, performance profiles
# Following rliable's definitions (Agarwal et al., 2021, "Deep RL at the edge of the
# statistical precipice", NeurIPS; rliable's ``metrics.probability_of_improvement`` and
# ``plot_utils``' performance profiles), in a few lines of numpy rather than rliable and
# its dependencies.


def _tasks(x: np.ndarray, name: str) -> np.ndarray:
    """`[n]` or `[n, k]` finite per-run values as `[n, k]` float64 (``k`` tasks)."""
    x = np.asarray(x, np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"{name} must be [runs] or [runs, tasks], got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite")
    return x


def _improvement(xa: np.ndarray, xb: np.ndarray, block: int = 4_000_000) -> np.ndarray:
    """P(A > B) + P(A = B) / 2 over all pairs, averaged over tasks: `[r, n_a, k]`,
    `[r, n_b, k]` -> `[r]`; resamples in blocks of about ``block`` comparisons."""
    r, n_a, k = xa.shape
    step = max(1, block // (n_a * xb.shape[1] * k))
    out = np.empty(r)
    for start in range(0, r, step):
        a = xa[start : start + step, :, None, :]  # [s, n_a, 1, k]
        b = xb[start : start + step, None, :, :]  # [s, 1, n_b, k]
        wins = (a > b).mean(axis=(1, 2)) + 0.5 * (a == b).mean(axis=(1, 2))  # [s, k]
        out[start : start + step] = wins.mean(axis=-1)
    return out


def probability_of_improvement(
    a: np.ndarray,
    b: np.ndarray,
    *,
    paired: bool = False,
    reps: int = REPS,
    alpha: float = ALPHA,
    seed: int = 0,
) -> Interval:
    """P(A > B): the chance a random run of A beats a random run of B, and its interval.

    rliable's definition (Agarwal et al., 2021): on each task, ``P(A > B) + P(A = B) / 2``
    over all ``n_a * n_b`` pairs of runs (the Mann-Whitney ``U / (n_a n_b)``), averaged
    over tasks; 0.5 is no difference. The percentile bootstrap resamples runs with
    replacement (a run's tasks together): each arm on its own (rliable's independent
    bootstrap) or, when ``paired`` (row ``i`` of A and B is the same seed), one set of
    seed indices for both arms. The statistic is the all-pairs one either way; pairing
    only changes the resampling. Numpy comparisons, in blocks of resamples.

    Args:
      a, b: `[n_a]` or `[n_a, k]`, `[n_b]` or `[n_b, k]` finite per-run values (``k``
        tasks, the same for both; ``n_a = n_b`` when ``paired``).
      paired: resample seed indices jointly.
      reps: number of resamples, >= 1.
      alpha: the interval covers ``1 - alpha``, in (0, 1).
      seed: seed of the resampling generator.

    Returns:
      ``Interval`` of float64 scalars in [0, 1].
    """
    a, b = _tasks(a, "a"), _tasks(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b need the same tasks, got {a.shape[1]} and {b.shape[1]}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must be in (0, 1)")
    rng = np.random.default_rng(seed)
    ia, ib = arm_indices(rng, a.shape[0], b.shape[0], reps, paired=paired)
    point = _improvement(a[None], b[None])[0]
    return percentile_interval(point, _improvement(a[ia], b[ib]), alpha)


def _profile_taus(taus: np.ndarray) -> np.ndarray:
    taus = np.asarray(taus, np.float64)
    if taus.ndim != 1 or taus.shape[0] < 1 or not np.all(np.isfinite(taus)):
        raise ValueError(f"taus must be [T] finite thresholds with T >= 1, got shape {taus.shape}")
    return taus


def performance_profile(
    values: np.ndarray, taus: np.ndarray, *, strict: bool = False
) -> np.ndarray:
    """Run-score distribution: the fraction of runs scoring at least each ``tau``.

    The performance profile of Agarwal et al. (2021): on each task the fraction
    of runs with value ``>= tau`` (``> tau`` if ``strict``, as rliable counts), averaged
    over tasks.

    Args:
      values: `[n]` or `[n, k]` finite per-run values (``k`` tasks).
      taus: `[T]` thresholds.
      strict: count ``value > tau`` rather than ``>=``.

    Returns:
      `[T]` fractions in [0, 1], non-increasing in ``tau``.
    """
    x = _tasks(values, "values")
    taus = _profile_taus(taus)
    above = x[:, :, None] > taus if strict else x[:, :, None] >= taus  # [n, k, T]
    return above.mean(axis=(0, 1))


def performance_profile_band(
    values: np.ndarray,
    taus: np.ndarray,
    *,
    reps: int = REPS,
    alpha: float = ALPHA,
    seed: int = 0,
    strict: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise percentile bootstrap band of ``performance_profile``.

    Each resample draws ``n`` runs with replacement (a run's tasks together), the same
    resample at every ``tau``; a resample's profile is its multiplicities times the
    runs' indicators, `[reps, n] @ [n, T]`.

    Args:
      values: `[n]` or `[n, k]` finite per-run values.
      taus: `[T]` thresholds.
      reps: number of resamples, >= 1.
      alpha: the band covers ``1 - alpha`` at each ``tau``, in (0, 1).
      seed: seed of the resampling generator.
      strict: as in ``performance_profile``.

    Returns:
      ``(lo, hi)``, `[T]` each.
    """
    x = _tasks(values, "values")
    taus = _profile_taus(taus)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must be in (0, 1)")
    n = x.shape[0]
    (idx,) = stratified_indices(np.random.default_rng(seed), [n], reps)
    counts = np.bincount((idx + n * np.arange(reps)[:, None]).ravel(), minlength=reps * n)
    counts = counts.reshape(reps, n).astype(np.float64)  # [reps, n] multiplicities
    above = x[:, :, None] > taus if strict else x[:, :, None] >= taus  # [n, k, T]
    profiles = counts @ above.mean(axis=1) / n  # [reps, T]
    lo, hi = np.percentile(profiles, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    return lo, hi
