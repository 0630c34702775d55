"""Decisive verdicts: each claim's per-seed rows, the power of the plan's tests at n seeds,
how stable a verdict is under another seed draw, and how it moves with its margin and
threshold.

A claim's **rows** are its per-seed values as its test sees them: `[S, 2, k]`, A's and
B's ``k`` values of seed ``s`` (a fixed reference as B's column; logs for a log-ratio
claim; a run's seconds for ``actions-time``), rows of several grids (the pilot: the paper
grid's seeds 0-9 and the replication grid's 10-19) stacked. ``rows_of`` reads them
through the claims' own measures, so the power analysis sees what the verdict sees.

The **judge** is the verdict's test made cheap enough to repeat thousands of times: the
statistic (``IQM(A) - IQM(B)``, pooled over a run's ``k`` values, relative where the
claim is) on a resample, its standard error from ``inner`` paired bootstrap resamples of
that resample, and each outcome's p-value read off the normal distribution of that mean
and spread (two-sided, as ``claims.outcome_p_values`` reads the percentile bootstrap).
On the claims' own resamples of 10,000 it agrees with the percentile test on most rows;
it is what the power table and the stability column use, never a verdict.

* ``power_table``: per claim, the power at each candidate n of the plan's target outcome
  after Holm within its family (``carryjax.analysis.power.power_at``, the pilot's rows
  resampled with replacement);
* ``stability``: per claim, how often ``reps`` random subsets of ``n_subset`` seeds of
  a grid give the grid's adjusted verdict (the same outcome, or inconclusive again);
* ``sensitivity``: the verdicts re-judged (the full procedure) with each margin ×0.5
  and ×2, and with the convergence threshold at 0.85 and 0.95.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.stats

from carryjax.analysis import claims, paths, plan, power, rates, stats, survival
from carryjax.run import io, results

# The verdicts a judge can reach, in ``claims.verdict``'s order of checking.
OUTCOMES = claims.VERDICTS[:-1]
# Candidate seeds per arm of the power table.
NS = (10, 20, 30, 40, 50, 60, 80, 100, 150, 200)
# The convergence thresholds and margin factors of ``sensitivity``.
THRESHOLDS = (0.85, 0.95)
MARGIN_FACTORS = (0.5, 2.0)


class Judge(NamedTuple):
    """The power analysis' settings (a plan's ``[judge]``)."""

    resamples: int = 400  # outer resamples per n (the power's standard error <= 2.5%)
    inner: int = 100  # inner bootstrap resamples for each outer resample's standard error
    seed: int = 0


DEFAULT_JUDGE = Judge()


# ------------------------------------------------------------------------------- rows


def _rows(claim: claims.Claim, a: claims.Side, b: claims.Side, timing) -> np.ndarray | None:
    """`[S, 2, k]` rows of one grid's sides (None: fewer than ``claims.MIN_RUNS``)."""
    if claim.log_ratio:
        a, b = claims.on_log_scale(a), claims.on_log_scale(b)
    av = stats.as_runs(a.values)
    if b.values is None:
        bv = np.full_like(av, b.reference)
    else:
        pair = claims.paired_rows(a, b)
        if pair is None:
            return None
        av, bv = stats.as_runs(pair[0]), stats.as_runs(pair[1])
    if claim.id == "actions-time":  # env steps x the arm's median seconds per run-step
        av = av * float(np.median(timing[a.label]))
        bv = bv * float(np.median(timing[b.label]))
    if av.shape != bv.shape:
        raise ValueError(f"claim {claim.id!r}: A's values {av.shape}, B's {bv.shape}")
    return np.stack([av, bv], axis=1)


def rows_of(
    grids: Sequence[tuple[object, claims.Context]],
    family: tuple[claims.Claim, ...] = claims.CLAIMS,
) -> dict[str, np.ndarray]:
    """Each claim's rows `[S, 2, k]` over the ``grids`` (``(results, Context)`` pairs),
    stacked in order; a claim with no rows in any grid (not run, not measured) is left
    out. A step-cost claim's rows are the first grid's timing repeats (the grids share
    one timing)."""
    out = {}
    for claim in family:
        parts = []
        for res, ctx in grids[:1] if claims.pairs_on(claim) == claims.REPEATS else grids:
            sides = claim.measure(res, ctx)
            if sides is None or sides == claims.NOT_RUN:
                continue
            rows = _rows(claim, *sides, ctx.timing)
            if rows is not None:
                parts.append(rows)
        if parts:
            out[claim.id] = np.concatenate(parts, axis=0)
    return out


# ------------------------------------------------------------------------------ judge


def statistic(x: np.ndarray, relative: bool) -> np.ndarray:
    """``IQM(A) - IQM(B)`` of `[..., n, 2, k]` rows (over ``|IQM(B)|`` if ``relative``),
    each arm's IQM over its ``n * k`` pooled values: `[...]`."""
    lead = x.shape[:-3]
    a = stats.iqm(x[..., 0, :].reshape(*lead, -1), axis=-1)
    b = stats.iqm(x[..., 1, :].reshape(*lead, -1), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (a - b) / np.abs(b) if relative else a - b


def _tail(point: np.ndarray, se: np.ndarray, t: float, above: bool) -> np.ndarray:
    """P(N(point, se) >= t) (``above``) or <= t; a step where se is 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (point - t) / se
        p = scipy.stats.norm.cdf(z if above else -z)
    step = np.where(point >= t if above else point <= t, 1.0, 0.0)
    return np.where(se > 0, p, step)


def outcome_p(point: np.ndarray, se: np.ndarray, direction: int, margin: float) -> np.ndarray:
    """`[..., 3]` p-values of ``OUTCOMES`` (NaN where an outcome does not apply) from the
    statistic's mean and standard error, as ``claims.outcome_p_values`` reads a bootstrap
    (two-sided: twice the tail, at most 1)."""
    tail = lambda t, above: np.minimum(1.0, 2 * _tail(point, se, t, above))
    inside = np.maximum(tail(-margin, False), tail(margin, True))
    nan = np.full_like(point, np.nan, dtype=np.float64)
    if direction == 0:
        opposite = np.minimum(tail(margin, False), tail(-margin, True))
        out = [inside, nan, opposite]
    else:
        d = direction
        out = [tail(d * margin, d < 0), inside, tail(0.0, d > 0)]
    p = np.stack(out, axis=-1)
    return np.where(np.isfinite(point)[..., None], p, np.nan)


def judge_p(
    x: np.ndarray, claim: claims.Claim, inner: int, rng: np.random.Generator, block: int = 50
) -> np.ndarray:
    """`[R, 3]` outcome p-values of `[R, n, 2, k]` resampled rows: the statistic, its
    standard error from ``inner`` paired resamples (one set of inner indices for all R),
    read as normal."""
    n = x.shape[1]
    idx = rng.integers(0, n, size=(inner, n))
    point = statistic(x, claim.relative)
    se = np.empty_like(point)
    for lo in range(0, x.shape[0], block):  # [block, inner, n, 2, k] at a time
        inner_stats = statistic(x[lo : lo + block][:, idx], claim.relative)
        with np.errstate(invalid="ignore"):
            se[lo : lo + block] = np.nanstd(inner_stats, axis=1, ddof=1)
    return outcome_p(point, se, claim.direction, claim.margin)


def make_judge(family: tuple[claims.Claim, ...], settings: Judge = DEFAULT_JUDGE):
    """A batched judge for ``power.power_at``: ``judge(samples, target)`` with
    ``samples[c]`` `[R, n, 2, k]` and ``target[c]`` an outcome of ``OUTCOMES`` returns
    ``{c: [R] p-values of that outcome}``."""
    by_id = {c.id: c for c in family}
    rng = np.random.default_rng(settings.seed + 1)

    def judge(samples: Mapping[str, np.ndarray], target: Mapping[str, str]):
        out = {}
        for cid, x in samples.items():
            p = judge_p(np.asarray(x, np.float64), by_id[cid], settings.inner, rng)
            out[cid] = p[:, OUTCOMES.index(target[cid])]
        return out

    return judge


def pilot_target(point: float, direction: int, margin: float) -> str:
    """The outcome the pilot's point estimate lies in: the one its claim is powered for
    (``direction == 0``: inside the margin is "reproduced")."""
    if not np.isfinite(point):
        return "reproduced"
    inside = abs(point) < margin
    if direction == 0:
        return "reproduced" if inside else "opposite"
    if direction * point >= margin:
        return "reproduced"
    return "opposite" if direction * point <= -margin else "no meaningful effect"


class PowerRow(NamedTuple):
    claim: str
    target: str
    point: float  # the pilot's statistic on all its rows
    rows: int  # the pilot's rows (seeds, or timing repeats)
    power: dict[int, float]  # n -> power of the target after Holm within the family


def power_table(
    pilot: Mapping[str, np.ndarray],
    family: tuple[claims.Claim, ...],
    families: Mapping[str, str],
    *,
    ns: Sequence[int] = NS,
    fixed: Mapping[str, int] | None = None,
    settings: Judge = DEFAULT_JUDGE,
    alpha: float = stats.ALPHA,
) -> list[PowerRow]:
    """Per claim of ``pilot`` (rows `[S, 2, k]`), the power at each n of ``ns`` of the
    outcome its pilot point lies in (``pilot_target``), Holm within ``families`` over the
    claims in ``pilot``. ``fixed``: claims whose n does not grow with the seeds (the timing
    repeats of a step's cost) and their n at every candidate."""
    by_id = {c.id: c for c in family}
    ids = [c.id for c in family if c.id in pilot]
    point = {c: float(statistic(pilot[c], by_id[c].relative)) for c in ids}
    target = {c: pilot_target(point[c], by_id[c].direction, by_id[c].margin) for c in ids}
    curve = power.power_curve({c: pilot[c] for c in ids}, make_judge(family, settings), target,
                              ns, fixed=fixed, reps=settings.resamples, seed=settings.seed,
                              alpha=alpha, batched=True,
                              families={c: families[c] for c in ids})  # fmt: skip
    return [PowerRow(c, target[c], point[c], len(pilot[c]), curve[c]) for c in ids]


# -------------------------------------------------------------------------- stability


def _verdicts(p: np.ndarray, names: list[str | None], alpha: float) -> np.ndarray:
    """`[R, m]` adjusted verdicts (index into ``OUTCOMES``, 3 = inconclusive) from `[R, m,
    3]` outcome p-values: each claim's first outcome below ``alpha`` and its p, Holm within
    each family (``names[j]``), kept where its adjusted p is below ``alpha``."""
    reps, m, _ = p.shape
    with np.errstate(invalid="ignore"):
        below = np.where(np.isfinite(p), p < alpha, False)
    first = np.where(below.any(axis=2), np.argmax(below, axis=2), 3)
    smallest = np.nanmin(np.where(np.isfinite(p), p, np.inf), axis=2)
    chosen = np.where(first < 3, np.take_along_axis(p, np.minimum(first, 2)[..., None], 2)[..., 0],
                      smallest)  # fmt: skip
    chosen = np.where(np.isfinite(chosen), chosen, np.nan)
    adjusted = stats.holm_within(chosen, names)
    with np.errstate(invalid="ignore"):
        return np.where((first < 3) & (adjusted < alpha), first, 3)


def stability(
    rows: Mapping[str, np.ndarray],
    family: tuple[claims.Claim, ...],
    families: Mapping[str, str],
    verdicts: Mapping[str, str],
    n_subset: int,
    *,
    fixed: Mapping[str, int] | None = None,
    reps: int = 200,
    settings: Judge = DEFAULT_JUDGE,
    alpha: float = stats.ALPHA,
) -> dict[str, float]:
    """Per claim of ``rows``, the share of ``reps`` random subsets of ``n_subset`` seeds
    (drawn without replacement, one draw for all claims whose rows are seeds; ``fixed``
    claims keep all their rows) whose adjusted verdict, by the judge and Holm within
    ``families``, is the grid's adjusted verdict ``verdicts[claim]`` ("inconclusive"
    included)."""
    by_id = {c.id: c for c in family}
    ids = [c.id for c in family if c.id in rows]
    fixed = dict(fixed or {})
    seeds = {len(rows[c]) for c in ids if c not in fixed}
    if n_subset > min(seeds):
        raise ValueError(f"subsets of {n_subset} seeds from {min(seeds)}")
    rng = np.random.default_rng(settings.seed + 2)
    order = {m: np.argsort(rng.random((reps, m)), axis=1)[:, :n_subset] for m in sorted(seeds)}
    p = np.empty((reps, len(ids), 3))
    for j, c in enumerate(ids):
        x = rows[c]
        sub = x[None].repeat(reps, 0) if c in fixed else x[order[len(x)]]
        p[:, j] = judge_p(sub, by_id[c], settings.inner, rng)
    got = _verdicts(p, [families[c] for c in ids], alpha)
    want = np.array([claims.VERDICTS.index(verdicts[c]) for c in ids])
    agree = (got == want[None]).mean(axis=0)
    return {c: float(agree[j]) for j, c in enumerate(ids)}


# ------------------------------------------------------------------------ sensitivity


def with_margins(family: tuple[claims.Claim, ...], factor: float) -> tuple[claims.Claim, ...]:
    """The claims with every margin times ``factor``."""
    return tuple(c._replace(margin=c.margin * factor) for c in family)


def sensitivity(evaluate, family: tuple[claims.Claim, ...]) -> dict[str, dict[str, str]]:
    """Each claim's adjusted verdict under each variant: ``evaluate(family)`` -> rows (the
    full procedure), run with the margins ×0.5 and ×2 and, within
    ``claims.converged_threshold``, at each of ``THRESHOLDS``. Returns ``{claim_id:
    {variant: verdict}}``, the variants named "margin x0.5", "margin x2", "threshold 0.85",
    "threshold 0.95"."""
    out: dict[str, dict[str, str]] = {c.id: {} for c in family}
    for factor in MARGIN_FACTORS:
        for row in evaluate(with_margins(family, factor)):
            out[row.claim.id][f"margin x{factor:g}"] = row.adjusted
    for value in THRESHOLDS:
        with claims.converged_threshold(value):
            for row in evaluate(family):
                out[row.claim.id][f"threshold {value:g}"] = row.adjusted
    return out


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax plan") -> int:
    """``plan PILOT... --out sweeps/plan.toml``: the power table of the pilot grids and
    the plan file written from it."""
    parser = argparse.ArgumentParser(prog=prog, description=main.__doc__.splitlines()[0])
    parser.add_argument("pilot", type=Path, nargs="+", help="the pilot sweeps' folders")
    parser.add_argument(
        "--confirmation",
        type=Path,
        default=Path("sweeps/confirmation.toml"),
        help="the confirmation sweep file (its seeds are the plan's n)",
    )
    parser.add_argument(
        "--timing",
        type=Path,
        default=Path("figures/step_timing.json"),
        help="the actions arms' step timings (measured if absent)",
    )
    parser.add_argument("--out", type=Path, default=Path("sweeps/plan.toml"))
    parser.add_argument("--resamples", type=int, default=DEFAULT_JUDGE.resamples)
    parser.add_argument("--inner", type=int, default=DEFAULT_JUDGE.inner)
    args = parser.parse_args(argv)  # fmt: skip
    try:  # the seeds alone: the sweep file names the plan this command is to write
        raw = tomllib.loads(args.confirmation.read_text())
        first = int(raw.get("first_seed", 0))
        conf_seeds = tuple(range(first, first + int(raw.get("seeds", 1))))
    except (OSError, ValueError, tomllib.TOMLDecodeError) as err:
        print(f"error: {args.confirmation}: {err}", file=sys.stderr)
        return 2
    try:
        grids = []
        for directory in args.pilot:
            res = results.load_results(directory)
            timing = claims.step_timing(res, args.timing)
            ctx = claims.Context(paths.compute_paths(res), paths.constraint_counts(res), timing)
            grids.append((res, ctx))
    except results.MissingResults as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    used = sorted({int(s) for res, _ in grids for s in res.summary["seeds"]})
    if set(used) & set(conf_seeds):
        print(f"error: {args.confirmation}: its seeds overlap the pilot's", file=sys.stderr)
        return 2
    family = claims.CLAIMS
    rows = rows_of(grids, family)
    repeats = {
        c.id: len(rows[c.id])
        for c in family
        if claims.pairs_on(c) == claims.REPEATS and c.id in rows
    }
    settings = Judge(args.resamples, args.inner)
    families = {c.id: plan.family_name(c) for c in family}
    table = power_table(rows, family, families, fixed=repeats, settings=settings)
    for row in table:
        cells = " ".join(f"{n}:{row.power[n]:.2f}" for n in sorted(row.power))
        print(f"{row.claim:24s} {row.target:22s} {cells}")
    text = plan.plan_text(table, family, pilot=[r.summary["name"] for r, _ in grids],
                     pilot_seeds=f"{used[0]}-{used[-1]}", sweep=args.confirmation.name,
                     first_seed=conf_seeds[0], seeds=len(conf_seeds), fixed=repeats,
                     settings=settings)  # fmt: skip
    io.atomic_write_bytes(args.out, text.encode())
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


# -------------------------------------------------------------- the confirmation's verdicts

# The pilot's size: the stability column draws subsets of this many seeds.
PILOT_SEEDS = 10
UNDERPOWERED = "underpowered"  # an inconclusive verdict the plan declared underpowered
# The ablations whose two arms the rate and survival tables compare, A first.
PAIRS = (("bounds", "clamp", "penalty"), ("sampling", "revised", "random"),
         ("curriculum", "curriculum", "normal"), ("actions", "reduced", "joint"))  # fmt: skip


class RateRow(NamedTuple):
    ablation: str
    a: str
    b: str
    what: str  # "success" (final greedy >= threshold) or "never converged"
    n: int  # the seeds both arms ran
    test: object  # rates.RateTest


class SurvivalRow(NamedTuple):
    claim: str
    a: claims.Side
    b: claims.Side
    logrank_p: float  # two-sided
    curves: tuple  # (survival.Curve of A, of B)
    tau: float  # the restriction of the mean times: the shorter arm's longest time
    rmst: stats.Interval | None  # RMST(A) - RMST(B) up to tau, paired by seed
    rmst_b: float  # RMST(B) up to tau (the difference's scale)


class Confirmation(NamedTuple):
    """A grid judged under a plan: ``rows`` (the full procedure), the final ``verdicts``
    (an inconclusive underpowered claim reads ``UNDERPOWERED``), and beside them
    P(A > B), stability, sensitivity, the exact rate tests and the censored times."""

    plan: object  # plan.Plan
    rows: list[claims.Row]
    verdicts: dict[str, str]
    improvement: dict[str, stats.Interval | None]
    stability: dict[str, float]
    sensitivity: dict[str, dict[str, str]]
    rates: list[RateRow]
    survival: list[SurvivalRow]
    profiles: dict[str, dict[str, np.ndarray]]  # ablation -> arm label -> [S] greedy / V*


def final_verdict(row: claims.Row, underpowered: bool) -> str:
    """The verdict the report gives: the adjusted one, "underpowered" for an inconclusive
    claim the plan declared underpowered."""
    return UNDERPOWERED if row.adjusted == "inconclusive" and underpowered else row.adjusted


def improvement(row: claims.Row) -> stats.Interval | None:
    """P(A > B) over the claim's seeds (paired), on the runs whose values are all finite;
    None for a claim against a fixed value or with under ``claims.MIN_RUNS`` such runs."""
    if row.a is None or row.b is None or row.b.values is None:
        return None
    pair = claims.paired_rows(row.a, row.b)
    if pair is None:
        return None
    a, b = stats.as_runs(pair[0]), stats.as_runs(pair[1])
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if ok.sum() < claims.MIN_RUNS:
        return None
    return stats.probability_of_improvement(a[ok], b[ok], paired=True)


def rate_rows(res) -> list[RateRow]:
    """Per ablation of ``PAIRS`` the sweep ran: its two arms' success rates (final greedy
    return / V* at least ``claims.threshold()``) and their rates of never converging
    (``claims.greedy_time``'s censored runs), each pair by McNemar's exact test on their
    common seeds."""
    out = []
    for ablation, la, lb in PAIRS:
        arm_a, arm_b = res.arm(ablation, la), res.arm(ablation, lb)
        if arm_a is None or arm_b is None or len(arm_a.seeds) == 0 or len(arm_b.seeds) == 0:
            continue
        side = lambda arm, v: claims.Side(arm.name(), np.asarray(v, np.float64), arm.seeds)
        success = [claims.final_greedy(arm) >= claims.threshold() for arm in (arm_a, arm_b)]
        never = [claims.greedy_time(arm, "steps")[1] for arm in (arm_a, arm_b)]
        for what, (va, vb) in (("success", success), ("never converged", never)):
            pair = claims.paired_rows(side(arm_a, va), side(arm_b, vb))
            if pair is None:
                continue
            test = rates.compare_rates(pair[0] > 0.5, pair[1] > 0.5, paired=True)
            out.append(RateRow(ablation, la, lb, what, len(pair[0]), test))
    return out


def survival_rows(rows: list[claims.Row]) -> list[SurvivalRow]:
    """Each time-to-threshold claim with two measured arms: both arms' Kaplan-Meier
    curves, the two-sided log-rank test, and the restricted mean times' difference up to
    the shorter arm's longest time (paired by seed; censored runs as censored, not as
    times)."""
    out = []
    for row in rows:
        if not row.claim.time_to_threshold or row.a is None or row.b is None:
            continue
        a, b = row.a, row.b
        if a.censored is None or b.censored is None or b.values is None:
            continue
        curves = tuple(survival.kaplan_meier(s.values, ~s.censored) for s in (a, b))
        p = survival.logrank(a.values, ~a.censored, b.values, ~b.censored)
        tau = float(min(np.max(a.values), np.max(b.values)))
        times = claims.paired_rows(a, b)
        flags = claims.paired_rows(a._replace(values=a.censored), b._replace(values=b.censored))
        diff, rmst_b = None, float("nan")
        if times is not None and tau > 0:
            ta, tb = (np.asarray(x, np.float64) for x in times)
            oa, ob = (~np.asarray(x, bool) for x in flags)
            diff = survival.rmst_difference(ta, oa, tb, ob, tau=tau, paired=True)
            rmst_b = survival.rmst(tb, ob, tau)
        out.append(SurvivalRow(row.claim.id, a, b, p, curves, tau, diff, rmst_b))
    return out


def confirm(res, ctx: claims.Context, the_plan, *, reps: int = 200) -> Confirmation:
    """Judge ``res`` (with its paths, constraints and timing in ``ctx``) under the plan:
    the claims as the plan states them, Holm within its families; then the columns
    beside the verdicts (``Confirmation``)."""
    family = plan.family(the_plan)
    families = the_plan.families

    def evaluate(fam):
        return claims.evaluate_claims(res, ctx.paths, ctx.constraints, ctx.timing,
                                      family=fam, families=families)  # fmt: skip

    rows = evaluate(family)
    entries = the_plan.entries
    verdicts = {r.claim.id: final_verdict(r, entries[r.claim.id].underpowered) for r in rows}
    grid_rows = rows_of([(res, ctx)], family)
    repeats = {c.id: len(grid_rows[c.id]) for c in family
               if claims.pairs_on(c) == claims.REPEATS and c.id in grid_rows}  # fmt: skip
    settings = Judge(**{k: v for k, v in the_plan.judge.items() if k != "ns"})
    seeds = [len(x) for c, x in grid_rows.items() if c not in repeats]
    stable = {}  # subsets of the pilot's size need more seeds than it had
    if seeds and min(seeds) > PILOT_SEEDS:
        verdict_of = {r.claim.id: r.adjusted for r in rows}
        stable = stability(grid_rows, family, families, verdict_of, PILOT_SEEDS,
                           fixed=repeats, reps=reps, settings=settings)  # fmt: skip
    profiles = {}
    for ablation, la, lb in PAIRS:
        arms = {label: res.arm(ablation, label) for label in (la, lb)}
        if all(a is not None and len(a.seeds) for a in arms.values()):
            profiles[ablation] = {label: claims.final_greedy(a) for label, a in arms.items()}
    return Confirmation(
        plan=the_plan,
        rows=rows,
        verdicts=verdicts,
        improvement={r.claim.id: improvement(r) for r in rows},
        stability=stable,
        sensitivity=sensitivity(evaluate, family),
        rates=rate_rows(res),
        survival=survival_rows(rows),
        profiles=profiles,
    )
