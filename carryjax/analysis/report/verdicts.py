"""REPORT.md's confirmation section: the one verdict table under the frozen plan, then the
tables beside it (sensitivity, the pilot's power table, exact rate tests, censored
times), from a ``decide.Confirmation``."""

from __future__ import annotations

import numpy as np

from carryjax.analysis import claims, decide
from carryjax.analysis.report import text

HEADER = [
    "| claim | role | paper's statement | n | effect [95% CI] | P(A > B) [95% CI] | margin | "
    "p (raw) | p (Holm) | verdict | stability | power at n |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def _p_improvement(iv) -> str:
    return "—" if iv is None else f"{iv.point:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"


def _n(row: claims.Row) -> str:
    if row.a is None:
        return "—"
    unit = " repeats" if claims.pairs_on(row.claim) == claims.REPEATS else ""
    return f"{row.n[0]}{unit}"


def _line(conf: decide.Confirmation, row: claims.Row) -> str:
    c, e = row.claim, conf.plan.entries[row.claim.id]
    verdict = conf.verdicts[c.id]
    stable = conf.stability.get(c.id)
    power = f"{e.power_at_n:.2f}" + (" (underpowered)" if e.underpowered else "")
    return (
        f"| {c.id} | {text.role_text(c)} | {text.cell(c.paper)} | {_n(row)} | "
        f"{text.interval_text(row)} | {_p_improvement(conf.improvement.get(c.id))} | "
        f"{text.DIRECTION[c.direction]}, {text.margin_text(c)} | {text.p_text(row.p)} | "
        f"{text.p_text(row.p_adjusted)} | **{verdict}** | "
        f"{'—' if stable is None else f'{stable:.2f}'} | {power} |"
    )


def counts(conf: decide.Confirmation, primary: bool | None = None) -> str:
    """How many claims (the primary ones, the secondary ones, or all) got each final
    verdict."""
    rows = [r for r in conf.rows if primary is None or r.claim.primary == primary]
    got = [conf.verdicts[r.claim.id] for r in rows]
    names = ("reproduced", "no meaningful effect", "opposite", decide.UNDERPOWERED,
             "inconclusive", claims.NOT_RUN)  # fmt: skip
    decided = sum(v in decide.OUTCOMES for v in got)
    parts = ", ".join(f"{got.count(v)} {v}" for v in names if got.count(v))
    return f"{decided} of {len(rows)} decided ({parts})"


def section(conf: decide.Confirmation, res, drawn: list[str]) -> list[str]:
    """The confirmation's lines: the plan, the verdict table, and the tables beside it."""
    p = conf.plan
    s = res.summary
    seeds = s["seeds"]
    lines = [
        "## Verdicts: the confirmation grid under the frozen plan",
        "",
        f"The confirmation grid (`{res.directory}`): {len(seeds)} seeds per arm "
        f"({seeds[0]}-{seeds[-1]}, disjoint from the pilot's), judged under the plan "
        f"`{p.path}` of SHA-256 `{p.sha256}` (the run's `sweep.json` records the same: "
        "`git log -- sweeps/plan.toml` shows it committed before the grid's results). "
        f"The plan fixes each claim's metric, direction, margin, test, family and n; Holm's "
        "correction runs within each family (primary, secondary). A claim the plan "
        "declared underpowered at n that comes out inconclusive reads *underpowered*.",
        "",
        f"- All claims: {counts(conf)}.",
        f"- Primary claims: {counts(conf, True)}.",
        f"- Secondary claims: {counts(conf, False)}.",
        "",
        "*effect*: A − B in the claim's units, a percentage of B's, or the ratio A / B (a "
        "spread, judged on the log scale); *P(A > B)*: the chance a random seed of A has "
        "the larger value (paired bootstrap interval; 0.5 is no difference, read with the "
        "direction: for a time or a spread the paper's A is the smaller); *stability*: the "
        f"share of 200 random subsets of {decide.PILOT_SEEDS} seeds (the pilot's size) "
        "whose adjusted verdict is this one; *power at n*: the pilot's, from the plan.",
        "",
    ]
    for primary, title in ((True, "Primary claims"), (False, "Secondary claims")):
        part = [r for r in conf.rows if r.claim.primary == primary]
        lines += [f"### {title}", "", *HEADER, *(_line(conf, r) for r in part), ""]
    return lines + _sensitivity(conf) + _power(conf) + _rates(conf) + _survival(conf, drawn)


def _sensitivity(conf: decide.Confirmation) -> list[str]:
    variants = list(next(iter(conf.sensitivity.values()), {}))
    lines = [
        "### Sensitivity",
        "",
        "Each verdict re-judged by the full procedure (Holm within the families) with every "
        "margin halved and doubled, and with the convergence threshold (greedy return / V* "
        f"of the final task, {claims.RUN_OF_EVALS} evaluations in a row) at 0.85 and 0.95 "
        f"instead of {claims.CONVERGED}; the adjusted verdicts.",
        "",
        "| claim | verdict | " + " | ".join(variants) + " |",
        "|---|---|" + "---|" * len(variants),
    ]
    for row in conf.rows:
        cells = [conf.sensitivity[row.claim.id][v] for v in variants]
        marked = [c if c == row.adjusted else f"**{c}**" for c in cells]
        lines.append(f"| {row.claim.id} | {row.adjusted} | " + " | ".join(marked) + " |")
    return lines + ["", "A verdict that changes is in bold.", ""]


def _power(conf: decide.Confirmation) -> list[str]:
    p = conf.plan
    ns = p.judge["ns"]
    lines = [
        "### Power table (the pilot: exploratory)",
        "",
        f"From the pilot ({', '.join(p.pilot)}: seeds 0-19), per claim, the power to reach "
        f"its target outcome (where the pilot's point estimate lies) after Holm within its "
        f"family, at each n seeds per arm: {p.judge['resamples']} resamples of the pilot's "
        f"per-seed rows, each judged by the bootstrap-normal test ({p.judge['inner']} inner "
        f"resamples). The plan's n is {p.seeds}; a claim under {p.target_power:.0%} there is "
        "declared underpowered.",
        "",
        "| claim | target | pilot effect | n for 80% | " + " | ".join(f"n={n}" for n in ns) + " |",
        "|---|---|---|---|" + "---|" * len(ns),
    ]
    for cid, e in p.entries.items():
        cells = [f"{x:.2f}" for x in e.power] or ["—"] * len(ns)
        n80 = "—" if e.n_for_power is None else str(e.n_for_power)
        if e.n_for_power is None and e.power:
            n80 = f"> {ns[-1]}"
        lines.append(f"| {cid} | {e.target} | {e.pilot_effect:+.3g} | {n80} | "
                     + " | ".join(cells) + " |")  # fmt: skip
    return lines + [""]


def _rate(iv, k: int, n: int) -> str:
    return f"{k}/{n}: {iv.point:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"


def _rates(conf: decide.Confirmation) -> list[str]:
    lines = [
        "### Success and failure rates, tested exactly",
        "",
        f"Per ablation, each arm's share of seeds whose final greedy return is at least "
        f"{claims.CONVERGED} of V* from the final task's start (*success*), and whose greedy "
        "policy never converged (*never converged*: the censored runs of the times), with "
        "Clopper-Pearson intervals; McNemar's exact test pairs the arms by seed "
        "(two-sided). No verdicts: a table beside them.",
        "",
        "| ablation | A | B | rate | A: k/n, rate [95% CI] | B: k/n, rate [95% CI] | McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in conf.rates:
        t = r.test
        ka, kb = (round(float(iv.point) * r.n) for iv in (t.a, t.b))
        lines.append(f"| {r.ablation} | {r.a} | {r.b} | {r.what} | {_rate(t.a, ka, r.n)} | "
                     f"{_rate(t.b, kb, r.n)} | {text.p_text(t.p)} |")  # fmt: skip
    return lines + [""]


def _survival(conf: decide.Confirmation, drawn: list[str]) -> list[str]:
    figure = "[fig_km](fig_km.png)" if "fig_km" in drawn else "not drawn"
    profile = "[fig_profiles](fig_profiles.png)" if "fig_profiles" in drawn else "not drawn"
    lines = [
        "### Times to the threshold as censored data",
        "",
        "Each time-to-threshold claim's two arms as censored data: a run that never reached "
        "the threshold is censored at its budget, not counted as a time. Kaplan-Meier "
        f"curves: {figure}; the log-rank test (two-sided); the restricted mean time up to τ "
        "(the shorter arm's longest time: nothing extrapolated), A's minus B's as a "
        "percentage of B's, with its paired bootstrap interval. Performance profiles of the "
        f"final greedy return / V* per ablation: {profile}.",
        "",
        "| claim | A | B | censored A | censored B | median time A | median time B | log-rank p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in conf.survival:
        med = [_median(c) for c in r.curves]
        ca, cb = int(r.a.censored.sum()), int(r.b.censored.sum())
        tau = text.steps_text(r.tau)
        lines.append(f"| {r.claim} | {r.a.label} | {r.b.label} | {ca}/{len(r.a.values)} | "
                     f"{cb}/{len(r.b.values)} | {med[0]} | {med[1]} | "
                     f"{text.p_text(r.logrank_p)} | {_rmst(r)} | {tau} |")  # fmt: skip
    return lines + [""]


def _rmst(r: decide.SurvivalRow) -> str:
    """The restricted mean times' difference, as a percentage of B's."""
    d = r.rmst
    if d is None or not np.isfinite(r.rmst_b) or r.rmst_b <= 0:
        return "n/a"
    pct = [100 * float(x) / r.rmst_b for x in d]
    return f"{pct[0]:+.1f}% [{pct[1]:+.1f}%, {pct[2]:+.1f}%] of B's"


def _median(curve) -> str:
    """The Kaplan-Meier median: the first time the curve is at or below 0.5."""
    below = np.flatnonzero(np.asarray(curve.survival) <= 0.5)
    return "not reached" if len(below) == 0 else text.steps_text(float(curve.t[below[0]]))
