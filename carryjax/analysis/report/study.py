"""The studies' page (STUDY.md): difficulty x method, the Sec. V-C regime and the agents,
judged on the confirmation's seeds under the frozen study plan.

    python -m carryjax report study runs/study --plan sweeps/study_plan.toml [--out figures]
        [--report figures/REPORT.md]
    # -> figures/STUDY.md, fig_dose_response.{png,pdf}, fig_regime_km.{png,pdf}

Each study opens with its primary endpoints (Holm within them), their exact success-rate
tests (Fisher's, each rate with its Clopper-Pearson interval), the log-rank test of the
censored times, the power at n the plan declared, and the verdicts
(``carryjax.analysis.study``). Its secondary endpoints follow, labelled exploratory (Holm
within them, apart). The agents study judges each arm against its own action set's
optimum; against the joint V*, beside it, a comparison that the action sets decide is
shown as built in and not tested. ``section`` is the page's text; ``summary_lines`` the
shorter section REPORT.md holds (``text.splice`` puts it there).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from carryjax.analysis import rates, study, study_plan, survival
from carryjax.analysis.report import agents, text
from carryjax.run import io, results

HEADING = "## The studies: difficulty x method, the Sec. V-C regime, the agents"
ARM_NAMES = {
    "random": "random (k = 0)", "revised": "revised (k = 1)", "auto": "auto curriculum",
    "curriculum": "paper's curriculum", **agents.LABELS,
}  # fmt: skip
TITLES = {
    "difficulty": "Difficulty x method: where revised sampling and the curriculum help",
    "regime": "The Sec. V-C regime: the paper's curriculum against normal learning",
    "agents": "The agents, each against an optimum it can reach",
}


class Page(NamedTuple):
    """The confirmation judged: its results, plan, outcomes, rows, and the page's lines."""

    res: results.Results
    plan: study_plan.Plan
    data: dict[tuple[str, str], study.Outcome]
    rows: list[study.Row]
    lines: list[str]


# ------------------------------------------------------------------------ cells


def rate_text(o: study.Outcome) -> str:
    """``k/n = rate [Clopper-Pearson]``."""
    k, n = int(o.success.sum()), len(o.success)
    iv = rates.clopper_pearson(k, n)
    return f"{k}/{n} = {iv.point:.2f} [{iv.lo:.2f}, {iv.hi:.2f}]"


def effect_text(row: study.Row) -> str:
    e = row.test.effect
    if row.endpoint.kind == "success":
        return f"{e.point:+.2f} [{e.lo:+.2f}, {e.hi:+.2f}]"
    return f"{100 * e.point:+.0f}% [{100 * e.lo:+.0f}%, {100 * e.hi:+.0f}%]"


def margin_text(e: study.Endpoint) -> str:
    return f"±{e.margin:g}" if e.kind == "success" else f"±{100 * e.margin:.0f}%"


def side_text(row: study.Row, o: study.Outcome) -> str:
    """An arm's cell: its success rate, or its runs that never held the threshold, or its
    median value error."""
    kind = row.endpoint.kind
    if kind == "success":
        return rate_text(o)
    if kind == "time":
        never = int((~o.observed).sum())
        km = survival.kaplan_meier(o.time, o.observed)
        below = km.t[km.survival <= 0.5]
        median = text.steps_text(float(below[0])) if len(below) else "not reached"
        return f"median {median}; {never}/{len(o.observed)} never"
    return f"median {np.median(o.value_error):.1f}"


def _power(plan: study_plan.Plan, eid: str) -> str:
    e = plan.entries[eid]
    return f"{e.power_at_n:.2f}" + (" (underpowered)" if e.underpowered else "")


TABLE = [
    "| endpoint | statement | A | B | effect A − B [95% CI] | margin | test p | Holm p | "
    "power at n | verdict |",
    "|---|---|---|---|---|---|---|---|---|---|",
]


def _line(plan: study_plan.Plan, row: study.Row) -> str:
    e = row.endpoint
    a = f"{ARM_NAMES.get(e.a, e.a)}: {side_text(row, row.a)}"
    b = f"{ARM_NAMES.get(e.b, e.b)}: {side_text(row, row.b)}"
    return (
        f"| {e.id} | {text.cell(e.text)} | {a} | {b} | {effect_text(row)} | "
        f"{margin_text(e)} | {text.p_text(row.test.p)} | {text.p_text(row.p_holm)} | "
        f"{_power(plan, e.id)} | **{row.verdict}** |"
    )


def counts(rows: list[study.Row]) -> str:
    """How many rows got each verdict: "4 of 6 decided (2 reproduced, ...)"."""
    got = [r.verdict for r in rows]
    decided = sum(v in study.DECIDED for v in got)
    parts = ", ".join(f"{got.count(v)} {v}" for v in study.VERDICTS if got.count(v))
    return f"{decided} of {len(rows)} decided ({parts})"


def table(plan: study_plan.Plan, rows: list[study.Row]) -> list[str]:
    return [*TABLE, *(_line(plan, r) for r in rows)]


# ------------------------------------------------------------------------ sections


def _rates_matrix(plan: study_plan.Plan, data) -> list[str]:
    """Every difficulty arm's success rate on every level (the dose-response's data)."""
    methods = [m for m in ("random", *study.REMEDIES, "curriculum")
               if any((lv, m) in data for lv in plan.levels)]  # fmt: skip
    lines = [
        "| level | V*(start) | " + " | ".join(ARM_NAMES[m] for m in methods) + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for lv in plan.levels:
        cells = [rate_text(data[lv, m]) if (lv, m) in data else "—" for m in methods]
        lines.append(f"| {lv} | {data[lv, 'random'].v_own:.2f} | " + " | ".join(cells) + " |")
    return lines


def _agents_views(data) -> list[str]:
    """Each agents arm's success against its own optimum and against the joint V*, and the
    comparisons against the joint V* that the action sets decide."""
    lines = [
        "| task | arm | own V*(start) | own V* / joint V* | success vs own optimum | "
        "success vs joint V* | final greedy / own V* (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    built = []
    for ablation, task in study.AGENT_TASKS.items():
        if (ablation, "joint") not in data:
            continue
        for arm in study.AGENT_ARMS:
            o = data.get((ablation, arm))
            if o is None:
                continue
            k_joint = int((o.joint_fraction >= study.THRESHOLD).sum())
            lines.append(
                f"| {task} | {ARM_NAMES[arm]} | {o.v_own:.2f} | {o.v_own / o.v_joint:.3f} | "
                f"{rate_text(o)} | {k_joint}/{len(o.seeds)} | {np.median(o.fraction):.3f} |"
            )
            if arm != "joint":
                why = study.built_in(o, data[ablation, "joint"], (ARM_NAMES[arm], "joint 25"))
                if why:
                    built.append(f"- {task}: {ARM_NAMES[arm]} against joint 25, success "
                                 f"against the joint V*: built in, not tested: {why}.")  # fmt: skip
    return lines + ([""] + built if built else [])


def _study_lines(plan, data, rows, name: str) -> list[str]:
    mine = [r for r in rows if r.endpoint.study == name]
    primary = [r for r in mine if r.endpoint.role == "primary"]
    secondary = [r for r in mine if r.endpoint.role == "secondary"]
    lines = [f"### {TITLES[name]}", ""]
    if name == "difficulty":
        lines += [f"Levels {', '.join(plan.levels)} (kept by the pilot's rule: random "
                  "sampling's success rates nearest 0.9, 0.6 and 0.3). Each remedy against "
                  "random sampling at the level's budget of environment steps.", ""]  # fmt: skip
    elif name == "regime":
        lines += [f"On {plan.regime} (the kept level where random sampling succeeds least). "
                  "The paper's curriculum: an easy stage from the paper's easy start on the "
                  "same rewards (15% of the budget), then the level from its weights; the "
                  "automatic curriculum (three band stages) beside it.", ""]  # fmt: skip
    else:
        lines += ["Success against the arm's own exact optimum: the joint V* for joint, IQL "
                  "and VDN (they act jointly), the reduced set's V* for reduced. Value "
                  "error: mean |V - V*| over valid states, V* of the arm's own action "
                  "set.", ""]  # fmt: skip
    lines += [f"**Primary endpoints** (Holm within these {len(primary)}): {counts(primary)}.", ""]
    lines += table(plan, primary)
    if name == "difficulty":
        lines += ["", "![success rate by difficulty](fig_dose_response.png)", "",
                  "Success rate of every arm (final greedy return >= 0.9 V*(start)), "
                  "Clopper-Pearson 95% intervals:", "", *_rates_matrix(plan, data)]  # fmt: skip
    if name == "regime":
        lines += ["", "![Kaplan-Meier, the regime](fig_regime_km.png)"]
    if name == "agents":
        lines += ["", *_agents_views(data)]
    if secondary:
        lead = (f"Secondary endpoints, exploratory (Holm within these {len(secondary)}, "
                f"apart): {counts(secondary)}.")  # fmt: skip
        lines += ["", lead, "", *table(plan, secondary)]
    return lines


def _sweep_line(res: results.Results, plan: study_plan.Plan) -> str:
    s = res.summary
    seeds = s.get("seeds", [])
    span = f" ({min(seeds)}-{max(seeds)})" if seeds else ""
    return (
        f"`{plan.sweep}` (results `{res.directory}`): {plan.seeds} seeds per arm{span}, "
        f"{len(res.arms)} arms, {int(s.get('env_steps', 0)):,} environment steps in "
        f"{s.get('wall_seconds', float('nan')):.0f} s wall ({text.machine_text(s)}), judged "
        f"under the frozen plan `{plan.path.name}` (SHA-256 `{plan.sha256[:16]}…`, written "
        f"from the pilot `{plan.pilot}` and committed before this run). A run succeeds when "
        f"its final greedy return is >= {plan.threshold} of its own action set's exact "
        "V*(start); its time is the environment steps, every stage counted, until the greedy "
        "return holds that threshold, censored at the run's budget when it never does."
    )


RULE = (
    "Tests: success rates by Fisher's exact test (two-sided), the effect the rate "
    "difference with Newcombe's score interval; times by the log-rank test, the effect "
    "the ratio of restricted mean times up to the shorter budget (bootstrap interval); "
    "value errors by the Mann-Whitney U test, the effect the ratio of medians. Verdict: "
    "Holm-adjusted p < 0.05, *reproduced* in the stated direction, else *opposite*; "
    "otherwise *no meaningful effect* when the interval lies within the margin, "
    "*underpowered* when the plan declared it so, else *inconclusive*."
)


def section(res: results.Results, plan: study_plan.Plan, data, rows) -> list[str]:
    """STUDY.md's lines."""
    lines = [HEADING, "", _sweep_line(res, plan), "", RULE, ""]
    for name in study.STUDIES:
        lines += _study_lines(plan, data, rows, name) + [""]
    return lines


def summary_lines(page: Page) -> list[str]:
    """REPORT.md's section: each study's primary table, the rest on STUDY.md."""
    more = (
        "Each study's secondary endpoints (exploratory), rates of every arm, the agents' "
        "views against the joint V* and the figures: [STUDY.md](STUDY.md)."
    )
    lines = [HEADING, "", _sweep_line(page.res, page.plan), "", RULE, "", more, ""]
    for name in study.STUDIES:
        primary = [
            r for r in page.rows if r.endpoint.study == name and r.endpoint.role == "primary"
        ]
        lines += [f"**{TITLES[name]}**: {counts(primary)}.", "", *table(page.plan, primary), ""]
    return lines


def judge(directory: Path | str, plan_path: Path | str) -> Page:
    """The confirmation in ``directory`` judged under the plan (``PlanMismatch`` if it ran
    under another); the page's lines included."""
    res = results.load_results(directory)
    plan = study_plan.load(plan_path)
    study_plan.check_run(plan, res.summary, directory)
    endpoints = plan.endpoints()
    data = study.outcomes(res, endpoints)  # every arm an endpoint reads: the tables' too
    rows = study.judge(endpoints, data, underpowered=plan.underpowered(), alpha=plan.alpha)
    return Page(res, plan, data, rows, section(res, plan, data, rows))


def write(page: Page, out: Path | str) -> None:
    """Write the judged page to ``out/STUDY.md`` (``carryjax.analysis.figures.write_study``
    draws its figures)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(out / "STUDY.md", "\n".join(page.lines).encode())
