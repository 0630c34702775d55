"""The difficulty survey (exploratory): where the paper's two remedies for rare success
(revised sampling, a curriculum) matter, against random sampling and prioritised replay,
over tasks of rising difficulty, at equal environment-step budgets. Its decisive
counterpart, success rates tested exactly on fresh seeds under a frozen plan, is the
studies' (``carryjax.analysis.study``, ``report.study``).

    python -m carryjax report difficulty runs/difficulty --out figures [--report figures/REPORT.md]
    # -> figures/DIFFICULTY.md, fig_difficulty_greedy.{png,pdf}, fig_difficulty_steps.{png,pdf}

From a sweep of ``sweeps/difficulty.toml`` (or of a subset of its levels and methods,
as the studies' sweeps): one ablation per difficulty level, in the
file's order (the paper's hard task first), each with arms named by ``METHODS``:
``random`` (k = 0 success rows per minibatch), ``revised`` (the paper's k = 1), ``dose``
(a larger k), ``per`` (proportional prioritised replay), ``auto`` (the automatic
curriculum, random sampling) and ``combo`` (the automatic curriculum with prioritised
replay, or with the dose's k).
Per seed it measures, on the level's final task:

- ``greedy / V*``: the final weights' greedy return from the task's start over the exact
  V*(start) (``claims.final_greedy``);
- ``steps to 0.9 V*``: environment steps, every stage counted (a curriculum's band stages
  included), until the start's greedy return holds 0.9 V* for ``claims.RUN_OF_EVALS``
  evaluations in a row (``claims.greedy_time``); a run that never does is censored at its
  last environment step (a lower bound), and the censored runs are counted.

The verdicts are the project's (``carryjax.analysis.claims``): per level, each method against
random sampling and the combination against its sampling method alone (``per`` or
``dose``), on both metrics, by the paired bootstrap of IQM(A) - IQM(B) over seeds, the
margins of the paper's claims (0.02 V*; a fifth of B's steps) and the rule
``claims.verdict``, with Holm's correction across the whole study (one family). A steps
comparison in which no run of either side reaches 0.9 V* is not tested (both sides are
their budget).
``write`` writes the page; the two figures are ``carryjax.analysis.figures``'s
(``fig_difficulty_greedy``, ``fig_difficulty_steps``, from the page's ``levels``), whose
``write_difficulty`` does both for ``report difficulty`` and for the figures command's
``--difficulty`` (which puts the section into REPORT.md). The claim rows' cells are
printed as the agents section prints them (``report.text``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import NamedTuple

import numpy as np

from carryjax.analysis import claims, stats
from carryjax.analysis.report import text
from carryjax.learn import runspec
from carryjax.run import io, results

METHODS = ("random", "revised", "dose", "per", "auto", "combo")
BASELINE = "random"
# (A, B): each method against random sampling, and the combination against its sampling
# alone (``combo`` stands for the partner: prioritised replay or the dose, ``partner``).
COMPARISONS = (
    ("revised", "random"),
    ("dose", "random"),
    ("per", "random"),
    ("auto", "random"),
    ("combo", "random"),
    ("combo", "combo"),
)
READING = {
    "reproduced": "helps",
    "no meaningful effect": "no difference",
    "opposite": "hurts",
    "inconclusive": "inconclusive",
}
GREEDY_MARGIN = 0.02  # = 1 - γ: what one step more on the way costs the final reward
STEPS_MARGIN = 0.2  # a fifth of B's steps: the paper claims' time-to-threshold margin
MARGINS = {
    "greedy": f"{GREEDY_MARGIN}: 1 - γ, what one step more on the way costs the final reward",
    "steps": f"±{100 * STEPS_MARGIN:.0f}% of B's steps (the paper claims' time-to-threshold "
    "margin)",
}


@dataclasses.dataclass
class Cell:
    """One method on one level: per-seed values `[S]`, seeds in ``seeds`` order."""

    seeds: np.ndarray
    greedy: np.ndarray  # final greedy return / V*(final task's start)
    steps: np.ndarray  # env steps (every stage) until the greedy return holds 0.9 V*
    censored: np.ndarray  # bool: never held it (``steps`` is then the run's total)
    env_steps: np.ndarray  # the run's environment steps in all


class Level(NamedTuple):
    """One difficulty level: its ablation's name, what it is, its final task, the exact
    V*(start), and each method's ``Cell`` and label (``METHODS`` order, those present)."""

    name: str
    about: str
    task: str
    v_start: float
    cells: dict[str, Cell]
    labels: dict[str, str]
    partner: str = "dose"  # what ``combo`` adds the curriculum to (``partner``)

    def comparisons(self) -> list[tuple[str, str]]:
        """``COMPARISONS`` on this level, the combination's partner filled in, those whose
        two methods it holds."""
        pairs = [(a, self.partner if b == "combo" else b) for a, b in COMPARISONS]
        return [(a, b) for a, b in pairs if a in self.cells and b in self.cells]

    @property
    def budget(self) -> float:
        """The level's environment-step budget: the most steps any of its runs took."""
        return float(max(c.env_steps.max() for c in self.cells.values()))


# ------------------------------------------------------------------------ metrics


def cell_of(arm: results.ArmData) -> Cell:
    """An arm's ``Cell``, measured as the paper claims measure (``carryjax.analysis.claims``)."""
    steps, censored = claims.greedy_time(arm, "steps")
    return Cell(
        seeds=np.asarray(arm.seeds),
        greedy=claims.final_greedy(arm),
        steps=steps,
        censored=np.asarray(censored, bool),
        env_steps=arm.results["env_steps"].astype(np.float64),
    )


def method_label(method: str, arm: results.ArmData) -> str:
    """How tables and figures name a method (the dose's k read from its config)."""
    k = runspec.success_k(arm.config.dqn)
    return {
        "random": "random (k = 0)",
        "revised": "revised (k = 1)",
        "dose": f"revised k = {k}",
        "per": "PER",
        "auto": "auto curriculum",
        "combo": "auto + PER" if arm.config.dqn.sampling == "prioritised" else f"auto + k = {k}",
    }[method]


def partner(arm: results.ArmData) -> str:
    """The method a combination arm adds the curriculum to: "per" or "dose"."""
    return "per" if arm.config.dqn.sampling == "prioritised" else "dose"


def measure(res: results.Results) -> list[Level]:
    """Every level of the sweep (each ablation with a ``random`` arm), in the file's order."""
    levels = []
    for ablation in res.summary.get("ablations", []):
        base = res.arm(ablation["name"], BASELINE)
        if base is None or len(base.seeds) == 0:
            continue
        cells, labels = {}, {}
        for method in METHODS:
            arm = res.arm(ablation["name"], method)
            if arm is not None and len(arm.seeds) > 0:
                cells[method], labels[method] = cell_of(arm), method_label(method, arm)
        task = base.config.stages[-1].task or "hard"
        combo = res.arm(ablation["name"], "combo")
        levels.append(Level(ablation["name"], str(ablation.get("claim", "")), task,
                            float(base.v_start[-1]), cells, labels,
                            "dose" if combo is None else partner(combo)))  # fmt: skip
    if not levels:
        raise results.MissingResults(f"{res.directory}: no ablation with a {BASELINE!r} arm")
    return levels


def interval(values: np.ndarray) -> stats.Interval:
    """IQM over seeds of ``values`` `[S]` with its 95% percentile bootstrap interval."""
    return stats.iqm_ci(np.asarray(values, np.float64))


# ------------------------------------------------------------------------ verdicts


def _side(level: Level, method: str, metric: str) -> claims.Side:
    cell = level.cells[method]
    censored = cell.censored if metric == "steps" else None
    return claims.Side(level.labels[method], getattr(cell, metric), cell.seeds, censored)


def _claim(level: Level, a: str, b: str, metric: str) -> claims.Claim:
    sides = (_side(level, a, metric), _side(level, b, metric))
    la, lb = level.labels[a], level.labels[b]
    if metric == "greedy":
        text = f"{la}'s final greedy policy is better than {lb}'s"
        margin, units, relative = GREEDY_MARGIN, claims.V, False
    else:
        text = f"{la} reaches 0.9 V* in fewer environment steps than {lb}"
        margin, units, relative = STEPS_MARGIN, "fraction of B's", True
    return claims.Claim(
        f"{level.name}: {a} vs {b} ({metric})", level.name, text, metric,
        +1 if metric == "greedy" else -1, margin, units, relative, "fig_difficulty",
        lambda res, ctx: sides, time_to_threshold=metric == "steps",
    )  # fmt: skip


def _budget_bound(cell: Cell) -> bool:
    """Whether more than half of a cell's runs never held 0.9 V*: then its steps' median
    is the budget, a lower bound, not a time measured."""
    return 2 * int(cell.censored.sum()) > len(cell.censored)


def family(levels: list[Level]) -> tuple[tuple[claims.Claim, ...], list[str]]:
    """Every comparison on every level, both metrics, as one family of ``claims.Claim``;
    and the ids of the steps comparisons left out because more than half of the runs of
    each side never held 0.9 V* (``_budget_bound``: the difference is then the budgets',
    not a measurement)."""
    out, untested = [], []
    for level in levels:
        for a, b in level.comparisons():
            for metric in ("greedy", "steps"):
                claim = _claim(level, a, b, metric)
                bound = _budget_bound(level.cells[a]) and _budget_bound(level.cells[b])
                if metric == "steps" and bound:
                    untested.append(claim.id)
                else:
                    out.append(claim)
    return tuple(out), untested


def judge(levels: list[Level]) -> tuple[list[claims.Row], list[str]]:
    """The family's rows under the project's verdict rule, Holm across the whole study,
    and the untested steps comparisons' ids."""
    claims_, untested = family(levels)
    return claims.evaluate_claims(None, family=claims_), untested


def readings(levels: list[Level], rows: list[claims.Row]) -> dict[tuple[str, str], dict[str, str]]:
    """Per comparison (A, B) in ``Level.comparisons`` order, per level: "helps", "hurts",
    "mixed", "no difference" or "inconclusive", from the Holm-adjusted verdicts of its two
    metrics (an untested one left out)."""
    got: dict[tuple[str, str], dict[str, list[str]]] = {}
    for row in rows:
        level, pair = row.claim.id.split(": ", 1)
        a, b = pair.split(" (")[0].split(" vs ")
        got.setdefault((a, b), {}).setdefault(level, []).append(READING[row.adjusted])
    out: dict[tuple[str, str], dict[str, str]] = {}
    pairs = dict.fromkeys(p for lv in levels for p in lv.comparisons())
    for pair in pairs:
        if pair not in got:
            continue
        out[pair] = {}
        for level in (lv.name for lv in levels):
            if level in got[pair]:
                out[pair][level] = _reading(got[pair][level])
    return out


def _reading(verdicts: list[str]) -> str:
    helps, hurts = "helps" in verdicts, "hurts" in verdicts
    if helps and hurts:
        return "mixed"
    if helps or hurts:
        return "helps" if helps else "hurts"
    return "no difference" if all(v == "no difference" for v in verdicts) else "inconclusive"


# ------------------------------------------------------------------------ outputs


def _greedy_cell(cell: Cell) -> str:
    i = interval(cell.greedy)
    return f"{i.point:.3f} [{i.lo:.3f}, {i.hi:.3f}]"


def _steps_cell(cell: Cell) -> str:
    i = interval(cell.steps)
    steps = text.steps_text
    return (f"{steps(i.point)} [{steps(i.lo)}, {steps(i.hi)}] "
            f"({int(cell.censored.sum())}/{len(cell.seeds)} never)")  # fmt: skip


def _matrix(levels: list[Level], methods: list[str], names: list[str], fmt, title: str):
    lines = [title, "", "| level | " + " | ".join(names) + " |",
             "|---|" + "---|" * len(names)]  # fmt: skip
    for level in levels:
        cells = [fmt(level.cells[m]) if m in level.cells else "—" for m in methods]
        lines.append(f"| {level.name} | " + " | ".join(cells) + " |")
    return lines + [""]


def _effects(rows: list[claims.Row], pair: tuple[str, str], level: str) -> str:
    """A level's two differences A - B as text: greedy / V* and steps (relative)."""
    out = []
    for row in rows:
        if row.claim.id.startswith(f"{level}: {pair[0]} vs {pair[1]} (") and row.diff is not None:
            d = row.diff.point
            out.append(f"{d:+.2f} V*" if row.claim.metric == "greedy" else f"{100 * d:+.0f}% steps")
    return ", ".join(out)


def _sentence(a: str, b: str, by_level: dict[str, str], effects: dict[str, str]) -> str:
    """One line: on which levels A helps, hurts, ... against B, each with its differences."""
    groups: dict[str, list[str]] = {}
    for level, reading in by_level.items():
        groups.setdefault(reading, []).append(f"{level} ({effects[level]})")
    what = {"helps": "helps on", "mixed": "helps on one metric and hurts on the other on",
            "hurts": "hurts on", "no difference": "makes no difference on",
            "inconclusive": "is inconclusive on"}  # fmt: skip
    parts = [f"{text} {', '.join(groups[r])}" for r, text in what.items() if r in groups]
    return f"- **{a}** against {b}: " + "; ".join(parts) + "."


def section(res: results.Results, levels: list[Level], rows: list[claims.Row],
            untested: list[str]) -> list[str]:  # fmt: skip
    """The section's markdown lines: what ran, the two measures per level and method,
    the verdicts, one sentence per method."""
    summary = res.summary
    present = [m for m in METHODS if any(m in lv.cells for lv in levels)]
    first = levels[0]
    names = [first.labels.get(m, m) for m in present]
    lines = [
        "## Where the paper's methods matter",
        "",
        f"`sweeps/{summary['name']}.toml` (results `{res.directory}`; this section: `python -m "
        f"carryjax report difficulty {res.directory}`): {len(levels)} difficulty "
        f"levels x {len(present)} methods x {len(summary['seeds'])} seeds, "
        f"{summary['env_steps']:,} environment steps in {summary['wall_seconds']:.0f} s "
        f"wall ({text.machine_text(summary)}). Every method of a "
        "level has the same budget of environment steps (a curriculum's stages counted). "
        f"Methods: {', '.join(names)}.",
        "",
        "| level | task | V*(start) | budget (env steps) | chosen as (the sweep file) |",
        "|---|---|---|---|---|",
    ]
    for level in levels:
        lines.append(f"| {level.name} | `{level.task}` | {level.v_start:.2f} | "
                     f"{level.budget:,.0f} | {level.about} |")  # fmt: skip
    lines.append("")
    lines += _matrix(
        levels,
        present,
        names,
        _greedy_cell,
        "Final greedy return / V*(start), IQM over seeds [95% bootstrap interval]:",
    )
    lines += _matrix(levels, present, names, _steps_cell,
                     "Environment steps until the greedy return holds 0.9 V* (every stage "
                     "counted), IQM [95% interval]; a run that never does counts as its "
                     "budget (a lower bound), and how many never did is given:")  # fmt: skip
    lines += _regime_lines(levels) + _verdict_lines(levels, rows, untested)
    lines += ["", "Margins:", ""] + [f"- {m}: {why}" for m, why in MARGINS.items()]
    return lines + [
        "",
        "![greedy return by level](fig_difficulty_greedy.png)",
        "![steps to 0.9 V* by level](fig_difficulty_steps.png)",
        "",
    ]


def regime_levels(levels: list[Level]) -> list[str]:
    """The levels in the paper's Sec. V-C regime: most runs of random sampling never hold
    0.9 V* within the budget, while most runs of a curriculum arm (auto, combo) do."""
    out = []
    for lv in levels:
        curricula = [lv.cells[m] for m in ("auto", "combo") if m in lv.cells]
        if _budget_bound(lv.cells[BASELINE]) and any(not _budget_bound(c) for c in curricula):
            out.append(lv.name)
    return out


def _regime_lines(levels: list[Level]) -> list[str]:
    found = regime_levels(levels)
    where = ", ".join(found) if found else "none of the levels"
    return [
        "The paper's Sec. V-C regime (plain learning does not converge within the budget "
        "while the curriculum does), read as: more than half of random sampling's runs "
        "never hold 0.9 V*, and at most half of a curriculum arm's runs: "
        f"{where}.",
        "",
    ]


def _verdict_lines(levels: list[Level], rows: list[claims.Row], untested: list[str]):
    """The verdict table, its counts and one sentence per comparison."""
    lines = [
        "Verdicts by the report's one rule (`carryjax.analysis.claims`: the paired bootstrap of "
        f"IQM(A) − IQM(B), {claims.CLAIM_REPS:,} resamples, margins declared before the "
        f"data), Holm's correction across the study's {len(rows)} tests (one family). "
        "Each method is compared with random sampling, and the combination with its "
        "sampling alone (the curriculum's own effect there); *helps* = reproduced (A "
        "better than B beyond the margin), *no difference* = no meaningful effect, "
        "*hurts* = opposite. Censored: runs that never held 0.9 V*, A · B.",
        "",
        "| level | A | B | metric | A − B [95% CI] | margin | ρ | censored | verdict | "
        "Holm-adjusted (p) | reading |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        c = row.claim
        margin = f"±{100 * c.margin:.0f}% of B's" if c.relative else f"{c.margin:g} V*"
        metric = "greedy / V*" if c.metric == "greedy" else "steps to 0.9 V*"
        diff, p = text.interval_text(row), text.p_text(row.p_adjusted)
        lines.append(
            f"| {c.section} | {row.a.label} | {row.b.label} | {metric} | {diff} | {margin} | "
            f"{text.rho_text(row)} | {text.censored_text(row)} | {row.verdict} | "
            f"**{row.adjusted}** ({p}) | {READING[row.adjusted]} |"
        )
    counts = text.verdict_counts(r.adjusted for r in rows)
    lines += ["", f"- Holm-adjusted verdicts of the {len(rows)} tests: {counts}."]
    lines += ["- The rule leaving steps comparisons untested was widened after the first "
              "run of the sweep (from \"no run of either side\" to \"more than half of "
              "each side\" never holding 0.9 V*): with 9 or 10 of 10 runs at the budget on "
              "both sides it had read \"no meaningful effect\" off the budgets."]  # fmt: skip
    if untested:
        lines.append(f"- Not tested (more than half of the runs of each side never held 0.9 V*, "
                     f"so both medians are the budget): {', '.join(untested)}.")  # fmt: skip
    lines += ["", "Where each method matters (Holm-adjusted verdicts on both metrics; *mixed*: "
              "it helps on one and hurts on the other; in brackets the differences A − B of "
              "the IQMs, final greedy / V* and steps to 0.9 V*):", ""]  # fmt: skip
    labels = {m: lv.labels[m] for lv in levels[::-1] for m in lv.labels}
    for (a, b), by_level in readings(levels, rows).items():
        effects = {level: _effects(rows, (a, b), level) for level in by_level}
        lines.append(_sentence(labels[a], labels[b], by_level, effects))
    return lines


HEADING = "## Where the paper's methods matter"


def splice(report: Path, lines: list[str]) -> None:
    """Put the section into an existing REPORT.md (``text.splice``)."""
    text.splice(report, lines)


class Page(NamedTuple):
    """The difficulty sweep measured and judged: its levels (the figures' data), its
    claims' rows, the untested comparisons and the section's lines (DIFFICULTY.md;
    REPORT.md includes them)."""

    res: results.Results
    levels: list[Level]
    rows: list[claims.Row]
    untested: list[str]
    lines: list[str]


def write(directory: Path | str, out: Path | str) -> Page:
    """Measure the difficulty sweep in ``directory`` and write ``out/DIFFICULTY.md``;
    returns the page (``carryjax.analysis.figures.write_difficulty`` draws its figures)."""
    res = results.load_results(directory)
    levels = measure(res)
    rows, untested = judge(levels)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = section(res, levels, rows, untested)
    io.atomic_write_bytes(out / "DIFFICULTY.md", "\n".join(lines).encode())
    return Page(res, levels, rows, untested, lines)
