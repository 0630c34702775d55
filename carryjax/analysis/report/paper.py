"""REPORT.md: the sweep, each claim's verdict, the final policies, caveats and figures.

``write_report`` assembles the page from one writer per section (``_header``,
``_claims_section``, ``_grids_section``, ``_constraints_section``, ``_timing_section``,
``_policies_section``, ``_excluded_section``, ``_figures_section``), each returning its
markdown lines; an agents sweep's section (``carryjax.analysis.report.agents``) follows the
final policies when given. With a second grid's rows (the replication grid: the same arms on
other seeds), ``_grids_section`` sets each claim's verdicts in both side by side and counts
the flips. The cells the studies' pages print alike come from ``report.text``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

from carryjax.analysis import claims, paths, stats
from carryjax.analysis.report import text
from carryjax.run import io, results


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "n/a"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}" if abs(x) >= 0.01 or x == 0 else f"{x:.2e}"


def _ci(ci: stats.Interval | None, pct: bool = False) -> str:
    if ci is None:
        return "n/a"
    if pct:
        return f"{100 * ci.point:+.1f}% [{100 * ci.lo:+.1f}%, {100 * ci.hi:+.1f}%]"
    return f"{_fmt(ci.point)} [{_fmt(ci.lo)}, {_fmt(ci.hi)}]"


# The paper reproduced, as the report's header cites it.
PAPER = "Reinforcement Learning for multi-mobile manipulators cooperation with obstacle avoidance"
PAPER_AUTHOR = "Hotae Lee"


class Grid(NamedTuple):
    """A sweep's results and its claims' rows."""

    res: results.Results
    rows: list[claims.Row]


def write_report(
    res: results.Results,
    rows: list[claims.Row],
    drawn: list[str],
    out: Path,
    paths: paths.PathSet | None,
    *,
    replication: Grid | None = None,
    constraints: dict | None = None,
    timing: dict | None = None,
    agents: list[str] | None = None,
    agents_dir: Path | str | None = None,
    difficulty: list[str] | None = None,
    difficulty_dir: Path | str | None = None,
    confirmation: list[str] | None = None,
    confirmation_dir: Path | str | None = None,
    plan: Path | str | None = None,
    studies: list[str] | None = None,
    studies_dir: Path | str | None = None,
    study_plan: Path | str | None = None,
) -> Path:
    """Write ``out/REPORT.md`` from the claims' rows, the figures drawn and the paths.

    Args:
      res: the sweep's results.
      rows: ``claims.evaluate_claims(res, ...)``.
      drawn: names of the figures written (linked; the rest read "not drawn").
      out: the output folder.
      paths: the path figures' data, or None if they were not drawn.
      replication: a second grid (same arms, other seeds) to set beside this one.
      constraints: ``paths.constraint_counts(res)``, or None.
      timing: ``claims.step_timing(...)``, or None.
      agents: the agents sweep's section (``agents.write``), or None.
      agents_dir: the agents sweep's folder, named in the command the report gives.
      difficulty: the difficulty study's section (``difficulty.write``), or None.
      difficulty_dir: the difficulty sweep's folder, named in the command.
      confirmation: the confirmation grid's section (``verdicts.section``), or None: then
        it opens the report, and the paper and replication grids follow as the pilot.
      confirmation_dir, plan: the confirmation sweep's folder and its plan, named in the
        command.
      studies: the studies' section (``report.study.summary_lines``), or None: it
        follows the confirmation's.
      studies_dir, study_plan: the studies' sweep folder and plan, named in the command.

    Returns:
      The path of the report written.
    """
    lines = _header(res, "paper grid")
    options = "" if replication is None else f" --replication {replication.res.directory}"
    options += "" if agents_dir is None else f" --agents {agents_dir}"
    options += "" if difficulty_dir is None else f" --difficulty {difficulty_dir}"
    if confirmation is not None:
        options += f" --confirmation {confirmation_dir} --plan {plan}"
    if studies is not None:
        options += f" --study {studies_dir} --study-plan {study_plan}"
    lines[2] = lines[2].replace(f"{res.directory}`", f"{res.directory}{options}`")
    if replication is not None:
        lines = lines[:-1] + _header(replication.res, "replication grid")[4:]
    if confirmation is not None:
        lines += (
            confirmation
            + ([""] + studies if studies else [])
            + [
                "# The pilot (exploratory)",
                "",
                "The paper grid (seeds 0-9) and the replication grid (10-19), from which the "
                "plan's power table came: judged by the same claims, margins and families, but "
                "exploratory (the plan was written after them).",
                "",
            ]
        )
    elif studies:
        lines += studies + [""]
    lines += _claims_section(rows, drawn)
    lines += _grids_section(rows, replication) + _constraints_section(res, constraints, paths)
    lines += _timing_section(timing) + _policies_section(res)
    lines += ([""] + agents) if agents else []  # the agents sweep's section
    lines += ([""] + difficulty) if difficulty else []  # the difficulty study's section
    lines += ["", "## Caveats", ""] + _caveats(res)
    lines += _excluded_section(res) + _figures_section(drawn, paths)
    path = out / "REPORT.md"
    io.atomic_write_bytes(path, "\n".join(lines).encode())
    print(f"wrote {path}", file=sys.stderr)
    return path


def _header(res: results.Results, what: str) -> list[str]:
    """Title, seeds, wall time and machine of the sweep."""
    s = res.summary
    machine = s.get("machine", {})
    versions = s.get("versions", {})
    groups = s.get("groups", [])
    group_wall = sum(g.get("wall_seconds", 0.0) for g in groups)
    compile_s = sum(g.get("compile_seconds", 0.0) for g in groups)
    run_s = sum(g.get("run_seconds", 0.0) for g in groups)
    n_seeds = len(s["seeds"])
    return [
        f"# Reproduction report: sweep `{s['name']}`",
        "",
        f'Written by `python -m carryjax figures {res.directory}`. Paper: "{PAPER}" '
        f"({PAPER_AUTHOR}); every number of the task: `docs/task.md`.",
        "",
        f"- **{what.capitalize()}** (`{res.directory}`): {n_seeds} seeds per arm "
        f"({', '.join(map(str, s['seeds']))}); {len(res.arms)} arms in {len(groups)} compiled "
        f"programs; {s.get('wall_seconds', float('nan')):.1f} s for the sweep command (groups: "
        f"{compile_s:.1f} s compiling + {run_s:.1f} s running, {group_wall:.1f} s wall in "
        f"total, at once); {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores; JAX "
        f"devices: {', '.join(s.get('devices', []))}; jax {versions.get('jax', '?')}",
        "",
    ]


def _side(row: claims.Row, which: str) -> str:
    side = row.a if which == "a" else row.b
    label = row.claim.id if side is None else side.label
    if side is None:
        return "n/a"
    if side.values is None:
        return f"{label} (fixed)"
    return f"{label} (n={row.n[0] if which == 'a' else row.n[1]})"


def _censored(row: claims.Row) -> str:
    if not row.claim.time_to_threshold:
        return ""
    return text.censored_text(row) or "n/a"


def _diff(row: claims.Row) -> str:
    """The effect and its interval: A − B, a percentage of B's (relative claims), or the
    ratio A / B (log-ratio claims: a spread)."""
    if row.claim.log_ratio and row.diff is not None:
        return text.ratio_text(row.diff)
    return _ci(row.diff, pct=row.claim.relative)


_CLAIMS_HEADER = [
    "| claim | Sec. | paper's statement | metric | A | B | IQM of A [95% CI] | IQM of B "
    "[95% CI] | effect: A − B, or A / B [95% CI] | paper | margin (units) | ρ | censored | "
    "verdict | Holm-adjusted (p) | figure |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
]


def _claim_line(row: claims.Row, drawn: list[str]) -> str:
    c = row.claim
    figure = f"[{c.figure}]({c.figure}.png)" if c.figure in drawn else "not drawn"
    b_iqm = _ci(row.b_iqm) if row.b_iqm is not None else (
        _fmt(row.b.reference) if row.b is not None else "n/a")  # fmt: skip
    return (
        f"| {c.id} | {c.section} | {text.cell(c.paper)} | {text.cell(c.metric)} | "
        f"{_side(row, 'a')} | {_side(row, 'b')} | {_ci(row.a_iqm)} | {b_iqm} | {_diff(row)} | "
        f"{text.DIRECTION[c.direction]} | {text.margin_text(c)} ({c.units}) | "
        f"{text.rho_text(row)} | {_censored(row)} | **{row.verdict}** | **{row.adjusted}** "
        f"({text.p_text(row.p_adjusted)}) | {figure} |"
    )


def _claims_section(rows: list[claims.Row], drawn: list[str]) -> list[str]:
    """The verdict rule, the margins, one table row per claim (the primary claims' table,
    then the secondary ones'), the count of each verdict (and the claims not run, if
    any)."""
    lines = [
        "## Verdict rule",
        "",
        claims.VERDICT_RULE,
        "## The paper's claims (paper grid)",
        "",
        "Time-to-threshold claims give the censored runs (never converged, counted at their "
        "total: a lower bound) as A · B. ρ: the between-arm correlation of the per-seed "
        "values (paired claims; of their logs for a ratio). The effect is A − B in the "
        "claim's units, a percentage of B's (units \"fraction of B's\"), or the ratio A / B "
        'with its percentage (units "ratio A / B": a spread, judged on the log scale).',
    ]
    for primary, title in ((True, "Primary claims"), (False, "Secondary claims")):
        part = [r for r in rows if r.claim.primary == primary]
        if not part:
            continue
        what = ("the paper's headline statements (Sec. V's results, Sec. VI-A's conclusion)"
                if primary else "hedged remarks, other readings of a statement and the "
                "parts a statement decomposes into")  # fmt: skip
        lines += ["", f"### {title}", "", f"{title}: {what}.", "", *_CLAIMS_HEADER]
        lines += [_claim_line(row, drawn) for row in part]
    lines += ["", _count_line(rows, "raw"), _count_line(rows, "adjusted")]
    primaries = [r for r in rows if r.claim.primary]
    if primaries and len(primaries) < len(rows):
        lines.append(_count_line(primaries, "raw", "primary "))
        lines.append(_count_line(primaries, "adjusted", "primary "))
    not_run = [r.claim.id for r in rows if r.verdict == claims.NOT_RUN]
    if not_run:
        lines.append(f"- Not run (the sweep did not run their arms; outside Holm's family): "
                     f"{', '.join(not_run)}.")  # fmt: skip
    lines += [""]
    lines += ["Margins, declared with each claim before the data:", ""]
    reasons = dict.fromkeys(f"- {c.id}: {claims.margin_reason(c)}" for c in (r.claim for r in rows))
    return lines + list(reasons) + [""]


def _count_line(rows: list[claims.Row], which: str, kind: str = "") -> str:
    """How many of ``rows`` have each raw or adjusted verdict (``kind``: "primary " for
    the primary claims' line; Holm's adjustment is the whole family's either way)."""
    pick = (lambda r: r.verdict) if which == "raw" else (lambda r: r.adjusted)
    counts = text.verdict_counts(pick(r) for r in rows)
    return f"- {which.capitalize()} verdicts of the {len(rows)} {kind}claims: {counts}."


def _grids_section(rows: list[claims.Row], replication: Grid | None) -> list[str]:
    """Each claim's verdicts in the paper and the replication grid, and the flips."""
    lines = ["## The verdicts in two grids", ""]
    if replication is None:
        return lines + [
            "No replication grid given (`python -m carryjax figures runs/paper "
            "--replication runs/replication`).",
            "",
        ]
    lines += [
        f"The same arms, budgets and code on two sets of seeds (replication grid: seeds "
        f"{', '.join(map(str, replication.res.summary['seeds']))}); a flip is a claim whose "
        "verdict differs between the grids.",
        "",
        "| claim | role | paper grid: effect [95% CI] | raw | adjusted | replication: effect "
        "[95% CI] | raw | adjusted | flips |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for x, y in zip(rows, replication.rows, strict=True):
        flip = [w for w, f in (("raw", x.verdict != y.verdict),
                               ("adjusted", x.adjusted != y.adjusted)) if f]  # fmt: skip
        lines.append(
            f"| {x.claim.id} | {text.role_text(x.claim)} | {_diff(x)} | {x.verdict} | "
            f"{x.adjusted} | {_diff(y)} | {y.verdict} | {y.adjusted} | {', '.join(flip) or '—'} |"
        )
    n = len(rows)
    raw, adj = claims.flips(rows, replication.rows), claims.flips(rows, replication.rows, True)
    return lines + [
        "",
        f"Raw verdicts flip in {raw} of {n} claims; Holm-adjusted verdicts in {adj} of {n}.",
        "",
    ]


def _constraints_section(
    res: results.Results, constraints: dict | None, path_set: paths.PathSet | None
) -> list[str]:
    """Per arm, the constraint steps of the trained greedy paths and of the exact optimum."""
    lines = ["## Constraints along the greedy paths", ""]
    if not constraints:
        return lines + ["Not computed.", ""]
    lines += [
        "Per greedy path from the arm's final task's start (to the target, else to a drop, "
        "counted once, else to the first repeated state): steps with the robots farther "
        "apart than the separation limit, and steps with a robot within the obstacle radius "
        "of an obstacle (the states after each step). Trained: mean per path over seeds "
        "[min, max], and the seeds with any; optimum: the exact Q*'s greedy path, which the "
        "claims paths-separation and paths-obstacles judge the trained counts against. The "
        "reward charges −2 × separation per step beyond the limit and −1 per step at an "
        "obstacle.",
        "",
        "| arm | task | trained: steps beyond limit | seeds with any | trained: steps at an "
        "obstacle | seeds with any | trained path length | optimum: beyond limit | "
        "optimum: at an obstacle | optimum path length |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, (learned, exact) in constraints.items():
        arm = res.arms[key]
        n = len(learned.length)
        stat = lambda x: f"{np.mean(x):.1f} [{np.min(x)}, {np.max(x)}]"
        lines.append(
            f"| {arm.name()} | {arm.stage_names[-1]} | {stat(learned.beyond_separation)} | "
            f"{int(np.sum(learned.beyond_separation > 0))}/{n} | {stat(learned.on_obstacle)} | "
            f"{int(np.sum(learned.on_obstacle > 0))}/{n} | {stat(learned.length)} | "
            f"{int(exact.beyond_separation[0])} | {int(exact.on_obstacle[0])} | "
            f"{int(exact.length[0])} |"
        )
    return lines + [""]


def _timing_rows(timing: dict, single: bool) -> list[str]:
    """One table row per program of the vectorised or the unvectorised timings."""
    out = []
    for label, values in timing.items():
        if label.endswith(claims.SINGLE) != single:
            continue
        v = np.asarray(values) * 1e6
        q1, q3 = np.percentile(v, [25, 75])
        name = label.removesuffix(claims.SINGLE)
        out.append(f"| {name} | {np.median(v):.2f} µs | {q1:.2f}-{q3:.2f} µs | "
                   f"{v.min():.2f}-{v.max():.2f} µs | {len(v)} |")  # fmt: skip
    return out


def _timing_section(timing: dict | None) -> list[str]:
    """The controlled per-step timings of the two action sets, vectorised and not."""
    lines = ["## Step timing of the two action sets", ""]
    if not timing:
        return lines + ["Not measured.", ""]
    header = ["| program | median | 25%-75% | min-max | repeats |", "|---|---|---|---|---|"]
    lines += [
        "The cost of a step of each program (`step_timing.json`, with the CPU that measured "
        "them), in one process, the two programs taking turns, after their learning start. "
        "The spread shows how steady the machine was; the claims' intervals resample these "
        "repeats, repeat r of both programs paired.",
        "",
        "**Vectorised**, as the sweep runs it (actions-step-cost-vmap; actions-time scales "
        "each run's env steps by its median): each program (joint, reduced; curriculum) "
        "steps 8 runs vmapped on one device in repeated chunks of 500 lockstep steps. "
        "Seconds per run-step:",
        "",
        *header,
        *_timing_rows(timing, single=False),
        "",
    ]
    single = _timing_rows(timing, single=True)
    if single:
        lines += [
            "**Unvectorised**, as the paper ran it (actions-step-cost): one run of one "
            "environment, its jitted training step called and waited for once per "
            "environment step. Seconds per environment step:",
            "",
            *header,
            *single,
            "",
        ]
    return lines


def _policies_section(res: results.Results) -> list[str]:
    """Per arm: the final greedy policy's return, success and the compute time per run."""
    lines = [
        "## Final policies",
        "",
        "Greedy policy of the final weights. *Greedy / V\\**: discounted return of the "
        "greedy rollout from the final task's start over the exact V*(start) (1 = optimal). "
        "*Success, all starts*: share of every valid start state (on the map, off the "
        "obstacles, within the separation limit, not already at the target) from which "
        "the greedy policy reaches the target. *Compute time*: per run, as in actions-time. "
        "IQM over seeds [95% CI].",
        "",
        "| arm | task | seeds | greedy / V* | reaches target from start | success, all starts "
        "| compute time per run (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for arm in res.arms.values():
        n = len(arm.seeds)
        if n == 0:
            lines.append(f"| {arm.name()} | {' → '.join(arm.stage_names)} | 0 | n/a | n/a | n/a "
                         "| n/a |")  # fmt: skip
            continue
        last = len(arm.stage_names) - 1
        frac = stats.iqm_ci(arm.results["final_greedy_fraction"][:, last])
        success = int(arm.results["final_greedy_success"][:, last].sum())
        starts = stats.iqm_ci(arm.results["all_starts_success"])
        seconds = stats.iqm_ci(claims.compute_seconds(arm).sum(axis=1))
        lines.append(
            f"| {arm.name()} | {' → '.join(arm.stage_names)} | {n} | {_ci(frac)} | "
            f"{success}/{n} seeds | {_ci(starts)} | {_ci(seconds)} |"
        )
    return lines


def _excluded_section(res: results.Results) -> list[str]:
    """Every seed left out because its training went non-finite, or a line saying none."""
    lines = ["", "## Excluded runs", ""]
    if res.excluded:
        lines.append("Left out of every figure and statistic (training went non-finite):")
        lines.append("")
        lines += [f"- excluded: `{k}` seed {s_}, non-finite at episode {e}" for k, s_, e in
                  res.excluded]  # fmt: skip
    else:
        lines.append("None: every run's loss and weights stayed finite.")
    return lines


CAPTIONS = {
    "fig5_bounds": "discounted return vs episode, penalty vs clamp, easy task",
    "fig6_sampling_return": "discounted return vs episode, random vs revised, hard task",
    "fig7_sampling_maxq": "average max-Q vs episode, and max-Q − exact V* (its sign in the "
    "panel's title)",
    "fig8_curriculum": "curriculum vs normal against the run's environment steps, both "
    "stages counted (shaded: the curriculum's easy stage): greedy return / V* from the hard "
    "start, and the hard-task training return / V*",
    "fig9_actions": "joint vs reduced actions: return / V*(start) per stage (each arm over "
    "its own optimum); compute time per run: env steps x the timed cost of a run-step",
    "fig10_paths_before": "greedy paths of the untrained network from the hard start",
    "fig11_paths_after": "greedy paths of the trained network from the hard start",
    "fig_greedy_fraction": "greedy return / V*(start) vs environment steps, every arm",
}


def _figures_section(drawn: list[str], path_set: paths.PathSet | None) -> list[str]:
    """A link and caption per figure drawn, and how the curves and paths were made."""
    lines = ["", "## Figures", ""]
    for name in drawn:
        lines.append(f"- [{name}]({name}.png) ([pdf]({name}.pdf)): {CAPTIONS.get(name, '')}")
    if path_set is not None:
        lines.append("- [paths_after.gif](paths_after.gif): the trained pair moving")
    return lines + [
        "",
        "Curves: IQM over seeds of each seed's trailing moving average (window: 5% of the "
        "stage's episodes, 1 to 50; stated on each axis). Bands: pointwise 95% bootstrap "
        "intervals of the IQM, each x on its own (not a band the whole curve lies in with "
        f"95%). Paths: arm {path_set.arm.name() if path_set else 'n/a'}, first "
        f"{paths.PATH_SEEDS} seeds, greedy actions on the tabulated network Q, drawn until the "
        "target or the first repeated state (a greedy policy then loops).",
        "",
    ]


def _caveats(res: results.Results) -> list[str]:
    """What limits the report's reading: budgets, seeds, the compute-time measure."""
    budgets = sorted(
        {(t, s.episodes, s.max_steps) for a in res.arms.values()
         for t, s in zip(a.stage_names, a.config.stages, strict=True)}
    )  # fmt: skip
    ours = "; ".join(f"{t} {e} episodes of at most {m:,} steps" for t, e, m in budgets)
    paper = {("easy", 500, 2_000), ("hard", 3_000, 10_000)}
    reading = (
        "the paper's own budgets."
        if set(budgets) <= paper
        else "shorter budgets than the paper's test the claims early in training."
    )
    n = len(res.summary["seeds"])
    out = [
        f"- Budgets: {ours} (the paper: easy 500 of at most 2,000, hard 3,000 of at most "
        f"10,000): {reading}",
        f"- {n} seeds per arm (the paper: 1). "
        + ("With so few seeds the intervals are wide, and the percentile bootstrap still "
           "tends to make them too narrow (it under-covers for small samples)." if n < 10
           else "IQM over 10 or more seeds trims outliers; intervals are per claim."),
        "- Compute time per run divides a program's run time evenly over the run-steps it "
        "computed (idle lanes of busy tiles included); a program with fewer runs a device "
        "steps narrower tiles, and an arm with another action count is a program of its "
        "own, so the comparison is of programs as the sweep ran them, not of isolated "
        "runs.",
        "- Training-curve metrics are of the ε-greedy behaviour policy (ε ends at 0.1), "
        "so even a converged run stays below V*(start) on average.",
        "- With 10 seeds the percentile bootstrap covers a little under 95%: on synthetic "
        "normal data with a known answer (tests/test_stats.py), 92-94% for the paired and "
        "the independent interval alike.",
        "- Greedy evaluations come once a chunk of environment steps and jump between "
        "reaching and not reaching the target, so a time to converge has that resolution; "
        "a run that never converges is counted at its total steps (a lower bound) and "
        "listed as censored.",
        "- The claims share arms, so their tests are not independent; Holm's correction "
        "holds whatever their dependence.",
    ]  # fmt: skip
    return out
