"""REPORT.md: the sweep, each claim's verdict, the final policies, caveats and figures.

``write_report`` assembles the page from one writer per section (``_header``,
``_claims_section``, ``_policies_section``, ``_excluded_section``, ``_figures_section``),
each returning its markdown lines.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from carryjax import claims, io, paths, results, stats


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


def _cell(text: str) -> str:
    """Text for a markdown table cell: a bare "|" would end the cell."""
    return text.replace("|", "\\|")


DIRECTION_TEXT = {
    +1: "paper: A > B",
    -1: "paper: A < B",
    0: f"paper: within ±{claims.TOLERANCE:.0%}",
}


def write_report(
    res: results.Results,
    rows: list[claims.Row],
    drawn: list[str],
    out: Path,
    paths: paths.PathSet | None,
) -> Path:
    """Write ``out/REPORT.md`` from the claims' rows, the figures drawn and the paths.

    Args:
      res: the sweep's results.
      rows: ``claims.evaluate_claims(res, paths)``.
      drawn: names of the figures written (linked; the rest read "not drawn").
      out: the output folder.
      paths: the path figures' data, or None if they were not drawn.

    Returns:
      The path of the report written.
    """
    lines = _header(res) + _claims_section(rows, drawn) + _policies_section(res)
    lines += ["", "## Caveats", ""] + _caveats(res)
    lines += _excluded_section(res) + _figures_section(drawn, paths)
    path = out / "REPORT.md"
    io.atomic_write_bytes(path, "\n".join(lines).encode())
    print(f"wrote {path}", file=sys.stderr)
    return path


def _header(res: results.Results) -> list[str]:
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
        f"Written by `python -m carryjax.figures {res.directory}`. Paper: `../shared/paper.md`; "
        "every number of the task: `../shared/SPEC.md`.",
        "",
        f"- **Seeds:** {n_seeds} per arm ({', '.join(map(str, s['seeds']))}); "
        f"{len(res.arms)} arms in {len(groups)} compiled programs",
        f"- **Wall time:** {s.get('wall_seconds', float('nan')):.1f} s for the sweep command "
        f"(groups: {compile_s:.1f} s compiling + {run_s:.1f} s running, "
        f"{group_wall:.1f} s wall in total)",
        f"- **Machine:** {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores, "
        f"{machine.get('platform', '?')}; JAX devices: {', '.join(s.get('devices', []))}; "
        f"jax {versions.get('jax', '?')}, python {versions.get('python', '?')}",
        "",
    ]


def _claims_section(rows: list[claims.Row], drawn: list[str]) -> list[str]:
    """The verdict rule, one table row per claim, and the count of each verdict."""
    lines = [
        "## Verdict rule",
        "",
        claims.VERDICT_RULE,
        "## The paper's claims",
        "",
        "| claim | paper's statement | metric | A | B | IQM of A [95% CI] | IQM of B [95% CI] "
        "| A − B [95% CI] | verdict | figure |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        c = row.claim
        diff = _ci(row.diff, pct=c.direction == 0)
        figure = f"[{c.figure}]({c.figure}.png)" if c.figure in drawn else "not drawn"
        metric = _cell(c.metric + f" ({DIRECTION_TEXT[c.direction]})")
        n_a, n_b = row.n
        lines.append(
            f"| {c.id} | {_cell(c.paper)} | {metric} | {c.a} (n={n_a}) | {c.b} (n={n_b}) | "
            f"{_ci(row.a)} | {_ci(row.b)} | {diff} | **{row.verdict}** | {figure} |"
        )
    counts = {v: sum(r.verdict == v for r in rows) for v in ("reproduced", "not reproduced")}
    return lines + [
        "",
        f"{counts['reproduced']} of {len(rows)} claims reproduced, "
        f"{counts['not reproduced']} not reproduced, "
        f"{len(rows) - sum(counts.values())} inconclusive.",
        "",
    ]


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
    "fig7_sampling_maxq": "average max-Q vs episode, and max-Q − exact V* (overestimation)",
    "fig8_curriculum": "easy stage of the curriculum; hard with curriculum; hard without",
    "fig9_actions": "joint vs reduced actions: return per stage; compute time per run",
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
        f"Curves: IQM over seeds of each seed's trailing moving average (window: 5% of the "
        f"stage's episodes, 1 to 50; stated on each axis), band: pointwise 95% stratified "
        f"bootstrap. Paths: arm {path_set.arm.name() if path_set else 'n/a'}, first "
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
    ]  # fmt: skip
    return out
