"""Power and stability of a family of claims, by resampling per-seed values (numpy).

Generic over a *judge*, so the claims module can plug its verdict in: a judge maps
per-seed values of every claim to the p-value of each claim's target outcome,

    judge(samples, target) -> {claim_id: p}

``samples`` is ``{claim_id: values}`` in the pilot's shapes; ``target`` is passed through
untouched (e.g. ``{claim_id: "reproduced"}``, the outcome whose p-value the judge
returns; None if the judge needs none). A claim's values are one array of rows (`[n]`
one value per seed, `[n, 2]` a paired seed's two arms, `[n, k]` generally), resampled
row by row so a seed's values stay together, or a tuple of arrays (unpaired arms, `[n_a]`
and `[n_b]`), each resampled on its own. A p-value of NaN (no test) never rejects and is
outside Holm's family (``stats.holm``).

* ``power_at``: draw ``n`` rows with replacement from each claim's pilot rows, judge,
  apply Holm across the family, and count how often each claim's adjusted p is below
  ``alpha``; ``power_curve``: ``power_at`` over a grid of ``n``; ``smallest_n`` and
  ``n_for_power``: the smallest ``n`` of a grid reaching a target power.
* ``stability``: draw seed subsets of size ``n_subset`` without replacement from the
  full sample and count how often each claim's adjusted verdict (rejected or not)
  matches the full sample's.

Seeds across claims (``shared_seeds``): by default every claim, and every unpaired arm,
is resampled on its own, independently of the others. With ``shared_seeds=True`` the
pilot has one seed axis: row ``i`` of every array is seed ``i`` (all arrays have the same
number of rows, else ValueError), and each resample draws one set of seed indices used
for every claim and arm. Claims that share an arm (A vs B and A vs C) then see the same
resampled runs of A, so the family keeps its correlation, as Holm is applied to it.

A judge is called once per resample with ``samples`` as above, or, with ``batched=True``,
once for all resamples with a leading `[reps]` axis on every array (`[reps, n, ...]`),
returning `[reps]` p-values per claim: vectorised judges then run 1,000 resamples of 20
claims in well under a second. Both modes draw the same resamples.

    power.power_at(pilot, judge, target, n=20, reps=1_000)        # {claim_id: power}
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from carryjax.analysis import stats

Values = np.ndarray | tuple[np.ndarray, ...]  # one array of rows, or unpaired arms
Judge = Callable[[dict[str, Values], Any], Mapping[str, Any]]


def _claims(values_by_claim: Mapping[str, Any]) -> dict[str, tuple[tuple[np.ndarray, ...], bool]]:
    """Each claim's arrays, `[m_j, ...]` each, and whether they were given as a tuple."""
    if len(values_by_claim) == 0:
        raise ValueError("no claims: the family is empty")
    out = {}
    for claim, value in values_by_claim.items():
        arms = isinstance(value, tuple)
        arrays = tuple(np.asarray(x) for x in value) if arms else (np.asarray(value),)
        if len(arrays) == 0:
            raise ValueError(f"claim {claim!r}: no arms")
        for x in arrays:
            if x.ndim < 1 or x.shape[0] < 1:
                raise ValueError(f"claim {claim!r}: values need >= 1 row, got shape {x.shape}")
        out[claim] = (arrays, arms)
    return out


def _check(reps: int, alpha: float) -> None:
    if int(reps) != reps or reps < 1:
        raise ValueError(f"reps={reps} must be an integer >= 1")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must be in (0, 1)")


def _sizes(claims, size: int | Mapping[str, int], what: str) -> dict[str, int]:
    """Each claim's rows per draw: ``size`` for all, or ``size[claim]`` (every claim's)."""
    if isinstance(size, Mapping):
        missing = [c for c in claims if c not in size]
        if missing:
            raise ValueError(f"{what}: no size for claim {missing[0]!r}")
        sizes = {c: size[c] for c in claims}
    else:
        sizes = dict.fromkeys(claims, size)
    for claim, k in sizes.items():
        if int(k) != k or k < 1:
            raise ValueError(f"{what}={k} (claim {claim!r}) must be an integer >= 1")
    return {c: int(k) for c, k in sizes.items()}


def _indices(
    claims: dict[str, tuple[tuple[np.ndarray, ...], bool]],
    size: dict[str, int],
    reps: int,
    rng: np.random.Generator,
    *,
    replace: bool,
    shared: bool,
) -> dict[str, list[np.ndarray]]:
    """Row indices `[reps, size[claim]]` for every array of every claim (one draw for all
    of them if ``shared``); with replacement, or distinct rows of each draw if not
    ``replace``."""
    rows = {claim: [x.shape[0] for x in arrays] for claim, (arrays, _) in claims.items()}
    if not replace:
        for claim, ms in rows.items():
            if size[claim] > min(ms):
                raise ValueError(f"claim {claim!r}: subsets of {size[claim]} from {min(ms)} rows")

    def draw(m: int, k: int) -> np.ndarray:
        if replace:
            return rng.integers(0, m, size=(reps, k))
        return np.argsort(rng.random((reps, m)), axis=1)[:, :k]

    if shared:
        sizes = {m for ms in rows.values() for m in ms}
        if len(sizes) != 1 or len(set(size.values())) != 1:
            raise ValueError(f"shared_seeds needs one seed axis, got row counts {rows}")
        idx = draw(sizes.pop(), next(iter(size.values())))
        return {claim: [idx] * len(ms) for claim, ms in rows.items()}
    return {claim: [draw(m, size[claim]) for m in ms] for claim, ms in rows.items()}


def _resampled(claims, idx) -> dict[str, Values]:
    """``{claim: [reps, size, ...] array or tuple of them}`` from the row indices."""
    out = {}
    for claim, (arrays, arms) in claims.items():
        parts = tuple(x[i] for x, i in zip(arrays, idx[claim], strict=True))
        out[claim] = parts if arms else parts[0]
    return out


def _one(samples: dict[str, Values], r: int) -> dict[str, Values]:
    """Resample ``r`` of every claim (the leading axis dropped)."""
    return {c: tuple(x[r] for x in v) if isinstance(v, tuple) else v[r] for c, v in samples.items()}


def _p_values(judge: Judge, samples, target, order: list[str], reps: int, batched: bool):
    """`[reps, m]` p-values, claims in ``order``, from the judge (checked)."""

    def table(out: Mapping[str, Any], shape: tuple[int, ...]) -> np.ndarray:
        if set(out) != set(order):
            raise ValueError(
                f"the judge must return a p-value for each claim {sorted(order)}, got {sorted(out)}"
            )
        p = [np.asarray(out[c], np.float64) for c in order]
        if any(x.shape != shape for x in p):
            raise ValueError(f"the judge's p-values must have shape {shape}")
        return np.stack(p, axis=-1)

    if batched:
        return table(judge(samples, target), (reps,))
    return np.stack([table(judge(_one(samples, r), target), ()) for r in range(reps)])


def _rejected(
    p: np.ndarray, alpha: float, holm: bool, order: list[str], families: Mapping[str, str] | None
) -> np.ndarray:
    """`[reps, m]` bool: (Holm-adjusted within each row and family, if ``holm``) p <
    ``alpha``; ``families`` maps a claim to its family (None: one family)."""
    names = None if families is None else [families[c] for c in order]
    adjusted = stats.holm_within(p, names) if holm else p
    with np.errstate(invalid="ignore"):
        return adjusted < alpha  # NaN: not rejected


def _resampled_rejections(
    claims, judge: Judge, target, sizes: dict[str, int], reps: int, seed: int, draw: dict, *,
    alpha: float, holm: bool, batched: bool, families: Mapping[str, str] | None,
) -> np.ndarray:  # fmt: skip
    """`[reps, m]` bool, claims in order: each resample's rows drawn (``draw``: ``replace``
    and ``shared`` of ``_indices``) with the generator of ``seed``, judged, and
    (Holm-adjusted) below ``alpha``."""
    rng = np.random.default_rng(seed)
    idx = _indices(claims, sizes, int(reps), rng, **draw)
    order = list(claims)
    p = _p_values(judge, _resampled(claims, idx), target, order, int(reps), batched)
    return _rejected(p, alpha, holm, order, families)


def power_at(
    pilot: Mapping[str, Any],
    judge: Judge,
    target: Any,
    n: int | Mapping[str, int],
    *,
    reps: int = 1_000,
    seed: int = 0,
    alpha: float = stats.ALPHA,
    holm: bool = True,
    shared_seeds: bool = False,
    batched: bool = False,
    families: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """Power of each claim at ``n`` seeds: how often its (Holm-adjusted) p is below alpha.

    Each resample draws ``n`` rows with replacement from every claim's pilot rows (each
    unpaired arm gets ``n`` rows), the judge gives every claim's p-value, Holm's step-down
    adjusts them across the family, and a claim counts as reached where its adjusted p <
    ``alpha``. The pilot's empirical distribution stands in for the truth.

    Args:
      pilot: ``{claim_id: values}``, values `[m, ...]` rows or a tuple of unpaired arms
        `[m_a, ...]`, `[m_b, ...]`.
      judge: ``judge(samples, target) -> {claim_id: p}`` (see the module docstring).
      target: passed to the judge as is (the outcome each claim is powered for).
      n: seeds per arm in each resample, >= 1; or ``{claim_id: n}``, each claim's own
        (e.g. a claim on timing repeats, not seeds).
      reps: number of resamples, >= 1.
      seed: seed of the resampling generator (the result is reproducible).
      alpha: the family-wise level (the per-claim level if not ``holm``), in (0, 1).
      holm: adjust across the family; False counts raw p-values.
      shared_seeds: one seed axis for all claims (see the module docstring).
      batched: call the judge once on `[reps, n, ...]` arrays.
      families: claim id -> the family Holm's correction runs within; None: one.

    Returns:
      ``{claim_id: power}``, fractions of ``reps`` in [0, 1].
    """
    claims = _claims(pilot)
    sizes = _sizes(claims, n, "n")
    _check(reps, alpha)
    draw = dict(replace=True, shared=shared_seeds)
    rejected = _resampled_rejections(claims, judge, target, sizes, reps, seed, draw,
                                     alpha=alpha, holm=holm, batched=batched,
                                     families=families)  # fmt: skip
    return dict(zip(claims, map(float, rejected.mean(axis=0)), strict=True))


def power_curve(
    pilot: Mapping[str, Any],
    judge: Judge,
    target: Any,
    ns: Sequence[int],
    *,
    fixed: Mapping[str, int] | None = None,
    until: float | None = None,
    **resampling: Any,
) -> dict[str, dict[int, float]]:
    """``power_at`` at each ``n`` of ``ns`` in ascending order, with the same ``seed``
    (common random numbers, so the powers at different ``n`` differ by ``n``, less by
    chance): ``{claim_id: {n: power}}``.

    Args:
      pilot, judge, target: as in ``power_at``.
      ns: the candidate seeds per arm, each >= 1.
      fixed: claims whose n does not grow with the seeds (timing repeats, say) and their n
        at every candidate.
      until: stop after the first ``n`` at which every claim's power reaches this.
      **resampling: ``power_at``'s keywords (reps, seed, alpha, holm, shared_seeds,
        batched, families), the same at every ``n``.
    """
    if len(ns) == 0:
        raise ValueError("ns is empty")
    fixed = dict(fixed or {})
    curve: dict[str, dict[int, float]] = {claim: {} for claim in _claims(pilot)}
    for n in sorted(set(ns)):
        sizes = {claim: fixed.get(claim, n) for claim in curve}
        for claim, value in power_at(pilot, judge, target, sizes, **resampling).items():
            curve[claim][int(n)] = value
        if until is not None and all(smallest_n(c, until) is not None for c in curve.values()):
            break
    return curve


def smallest_n(curve: Mapping[int, float], target_power: float) -> int | None:
    """The smallest ``n`` of a claim's ``{n: power}`` reaching ``target_power``; None if
    none does."""
    return next((n for n in sorted(curve) if curve[n] >= target_power), None)


def n_for_power(
    pilot: Mapping[str, Any],
    judge: Judge,
    ns: Sequence[int],
    *,
    target: Any = None,
    target_power: float = 0.8,
    **resampling: Any,
) -> dict[str, int | None]:
    """The smallest ``n`` of ``ns`` at which each claim's power reaches ``target_power``
    (``power_curve`` up to the first ``n`` where every claim does).

    Args:
      pilot, judge: as in ``power_at``.
      ns: the candidate seeds per arm, each >= 1.
      target: passed to the judge.
      target_power: the power wanted, in (0, 1].
      **resampling: ``power_at``'s keywords (reps, seed, alpha, holm, shared_seeds,
        batched, families).

    Returns:
      ``{claim_id: smallest n with power >= target_power, or None if no n in ns reaches it}``.
    """
    if len(ns) == 0:
        raise ValueError("ns is empty")
    if not 0.0 < target_power <= 1.0:
        raise ValueError(f"target_power={target_power} must be in (0, 1]")
    curve = power_curve(pilot, judge, target, ns, until=target_power, **resampling)
    return {claim: smallest_n(c, target_power) for claim, c in curve.items()}


def stability(
    values_by_claim: Mapping[str, Any],
    judge: Judge,
    n_subset: int,
    *,
    target: Any = None,
    reps: int = 200,
    seed: int = 0,
    alpha: float = stats.ALPHA,
    holm: bool = True,
    shared_seeds: bool = False,
    batched: bool = False,
    families: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """How often a random ``n_subset`` of the seeds gives each claim's full-sample verdict.

    The verdict is (Holm-adjusted) ``p < alpha`` or not, on the full sample and on each of
    ``reps`` subsets of ``n_subset`` distinct rows of every array (drawn without
    replacement; one subset for all claims with ``shared_seeds``).

    Args:
      values_by_claim: ``{claim_id: values}`` as ``power_at``'s pilot.
      judge: ``judge(samples, target) -> {claim_id: p}``.
      n_subset: rows per subset, 1 to the fewest rows of any array.
      target: passed to the judge.
      reps, seed, alpha, holm, shared_seeds, batched, families: as in ``power_at``.

    Returns:
      ``{claim_id: fraction of subsets whose verdict equals the full sample's}``.
    """
    claims = _claims(values_by_claim)
    sizes = _sizes(claims, n_subset, "n_subset")
    _check(reps, alpha)
    order = list(claims)
    full = {c: tuple(x[None] for x in a) if arms else a[0][None] for c, (a, arms) in claims.items()}
    p_full = _p_values(judge, full, target, order, 1, batched)
    full_verdict = _rejected(p_full, alpha, holm, order, families)
    draw = dict(replace=False, shared=shared_seeds)
    rejected = _resampled_rejections(claims, judge, target, sizes, reps, seed, draw,
                                     alpha=alpha, holm=holm, batched=batched,
                                     families=families)  # fmt: skip
    agree = (rejected == full_verdict).mean(axis=0)
    return dict(zip(order, map(float, agree), strict=True))
