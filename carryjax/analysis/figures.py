"""Every figure of the analysis (the only module here that imports matplotlib): the
paper's, drawn from a sweep's results, the studies' (agents, difficulty) and the
benchmark's bar chart; and the commands that draw them.

    python -m carryjax figures runs/paper [--out figures] [--replication runs/replication]
                               [--agents runs/agents] [--difficulty runs/difficulty]
    python -m carryjax figures --bench figures/bench.json [--png figures/bench.png]
    python -m carryjax report agents runs/agents [--out figures]          # agents_main
    python -m carryjax report difficulty runs/difficulty [--out figures]  # difficulty_main

The first reads ``runs/<sweep>/`` as written by ``python -m carryjax sweep`` and writes,
into the output folder, a PNG (150 dpi) and a PDF of each figure, ``paths_after.gif``
and ``REPORT.md`` (``carryjax.analysis.report.paper``):

  fig5_bounds            discounted return vs episode, penalty vs clamp (easy)
  fig6_sampling_return   discounted return vs episode, random vs revised (hard)
  fig7_sampling_maxq     average max-Q vs episode, and max-Q minus the exact V*
  fig8_curriculum        curriculum vs normal against env steps, the easy stage's cost shaded
  fig9_actions           joint vs reduced actions: return / V* vs episode; compute time per run
  fig10_paths_before     greedy paths of the untrained network, and the exact optimum
  fig11_paths_after      greedy paths of the trained network, and the exact optimum
  fig_greedy_fraction    greedy return / V*(start) vs environment steps, every arm

Every curve is the interquartile mean (IQM) over seeds with a pointwise 95% bootstrap
band (``carryjax.analysis.stats``: each x on its own, not a band for the whole curve); per-episode
curves are first smoothed per seed by a trailing moving average whose window the axis
label states. A seed whose training went non-finite (``failed_episode >= 0``) is left out
of every figure and statistic, with a printed note and a line in the report. ``--agents``
adds the agents sweep's section (``carryjax.analysis.report.agents``: ``fig_agents.png``,
``AGENTS.md``) to REPORT.md, ``--difficulty`` the difficulty study's
(``carryjax.analysis.report.difficulty``: ``fig_difficulty_*``, ``DIFFICULTY.md``). The second
draws ``bench.png`` (``bench_chart``). ``write_agents`` and ``write_difficulty`` write a
study's page (the study module's ``write``) and draw its figures, for ``--agents`` and
``--difficulty`` and for ``report STUDY`` (``carryjax.analysis.report`` calls
``agents_main`` and ``difficulty_main``). Imports go one way: this module imports the
report modules, none of them imports it.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from io import BytesIO
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from matplotlib.patches import Circle, Rectangle

from carryjax.analysis import claims, decide, paths, rates, report, stats, survival
from carryjax.analysis import plan as plan_file
from carryjax.analysis import study as study_lib
from carryjax.analysis.report import agents, difficulty, paper, text, verdicts
from carryjax.analysis.report import study as study_report
from carryjax.learn import config
from carryjax.run import io, results

matplotlib.use("Agg")  # files only, never a window; pyplot picks its backend lazily

DPI = 150
# Paper Sec. V-D, one seed on an i5-6200U laptop: seconds for the easy and hard stage.
PAPER_SECONDS = {"joint": (820.0, 5897.0), "reduced": (556.0, 3297.0)}
AGENTS_COLORS = {"joint": "tab:blue", "reduced": "tab:orange", "iql": "tab:green", "vdn": "tab:red"}
DIFFICULTY_COLORS = {
    "random": "tab:gray",
    "revised": "tab:blue",
    "dose": "tab:purple",
    "per": "tab:orange",
    "auto": "tab:green",
    "combo": "tab:red",
}
STUDY_COLORS = {**DIFFICULTY_COLORS, "curriculum": "tab:brown"}  # the paper's curriculum added
DIFFICULTY_MARKERS = {
    "random": "o", "revised": "s", "dose": "D", "per": "^", "auto": "v", "combo": "P"
}  # fmt: skip


# ---------------------------------------------------------------------------- helpers


def _save(fig, out: Path, name: str, say: bool = True) -> None:
    io.atomic_write_figure(out, name, fig, DPI)
    plt.close(fig)
    if say:
        print(f"wrote {out / name}.png and .pdf", file=sys.stderr)


def _band(ax, x: np.ndarray, runs: np.ndarray, *, color, label: str, seed: int = 0) -> None:
    """IQM over runs `[S, T]` at each x `[T]`, with its 95% bootstrap band."""
    band = stats.iqm_band(runs, seed=seed)
    n = runs.shape[0]
    ax.plot(x, band.point, color=color, lw=1.6, label=f"{label} (n={n})")
    ax.fill_between(x, band.lo, band.hi, color=color, alpha=0.25, lw=0)


def _episode_curve(ax, arm: results.ArmData, metric: str, stage: int, label: str) -> int:
    """Smoothed per-episode IQM curve of one stage; returns the window used."""
    values = arm.metric(metric, stage)
    window = claims.smoothing_window(values.shape[1])
    smooth = stats.moving_average(values, window)
    episodes = np.arange(1, values.shape[1] + 1)
    _band(ax, episodes, smooth, color=arm.color, label=label)
    return window


def _v_star_line(ax, arm: results.ArmData, stage: int, label: bool = True) -> None:
    text = f"V*(start) = {arm.v_start[stage]:.0f}" if label else None
    ax.axhline(arm.v_start[stage], color=arm.color, ls="--", lw=0.9, alpha=0.8, label=text)


def _return_axes(ax, window: int, title: str) -> None:
    ax.set_xlabel("episode")
    ax.set_ylabel(f"discounted return (moving avg., {window} ep.)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")


def _skip(name: str, why: str) -> None:
    print(f"note: {name} skipped: {why}", file=sys.stderr)


# ---------------------------------------------------------------------------- figures


def _return_figure(
    res: results.Results, out: Path, name: str, ablation: str, task: str, title: str
) -> bool:
    """One panel: discounted return vs episode of an ablation's arms on one task."""
    arms = res.pair(ablation)
    if arms is None:
        _skip(name, f"the sweep has no complete {ablation} ablation")
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    for arm in arms:
        stage = arm.stage_index(task)
        window = _episode_curve(ax, arm, "discounted_return", stage, arm.name(ablation))
    _v_star_line(ax, arms[-1], arms[-1].stage_index(task))
    _return_axes(ax, window, title)
    _save(fig, out, name)
    return True


def fig5_bounds(res: results.Results, out: Path) -> bool:
    title = "Fig. 5: map bounds, easy task (IQM, pointwise 95% CI)"
    return _return_figure(res, out, "fig5_bounds", "bounds", "easy", title)


def fig6_sampling_return(res: results.Results, out: Path) -> bool:
    title = "Fig. 6: minibatch sampling, hard task (IQM, pointwise 95% CI)"
    return _return_figure(res, out, "fig6_sampling_return", "sampling", "hard", title)


def fig7_sampling_maxq(res: results.Results, out: Path) -> bool:
    arms = res.pair("sampling")
    if arms is None:
        _skip("fig7_sampling_maxq", "the sweep has no complete sampling ablation")
        return False
    fig, (ax_q, ax_o) = plt.subplots(1, 2, figsize=(11.5, 4.2), layout="constrained")
    for arm in arms:
        stage = arm.stage_index("hard")
        window = _episode_curve(ax_q, arm, "mean_max_q", stage, arm.name("sampling"))
        _episode_curve(ax_o, arm, "mean_overestimation", stage, arm.name("sampling"))
    ax_q.set_ylabel(f"episode mean of max$_a$ Q(s, a) (mov. avg., {window} ep.)")
    ax_q.set_title("(a) average max-Q per episode")
    ax_o.axhline(0.0, color="k", lw=0.8)
    ax_o.set_ylabel(f"episode mean of max$_a$ Q − V*(s) (mov. avg., {window} ep.)")
    ax_o.set_title(f"(b) max-Q against the exact V*: {_error_sign(res, arms)}")
    for ax in (ax_q, ax_o):
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 7: minibatch sampling, hard task (IQM over seeds, pointwise 95% CI)")
    _save(fig, out, "fig7_sampling_maxq")
    return True


def _error_sign(res: results.Results, arms: list[results.ArmData]) -> str:
    """The sign of max-Q − V* for Fig. 7b's title: underestimation if every arm's IQM
    curve lies below 0, overestimation if above, both otherwise."""
    curves = [
        stats.iqm(arm.metric("mean_overestimation", arm.stage_index("hard")), axis=0)
        for arm in arms
    ]
    values = np.concatenate(curves)[np.isfinite(np.concatenate(curves))]
    if len(values) and np.all(values < 0):
        return "underestimation (below V* throughout)"
    if len(values) and np.all(values > 0):
        return "overestimation (above V* throughout)"
    return "over- and underestimation"


def fig8_curriculum(res: results.Results, out: Path) -> bool:
    arms = res.pair("curriculum")
    if arms is None:
        _skip("fig8_curriculum", "the sweep has no complete curriculum ablation")
        return False
    curriculum, normal = arms
    if curriculum.stage_names != ("easy", "hard"):
        _skip("fig8_curriculum", "the curriculum arm does not run easy then hard")
        return False
    fig, (ax_g, ax_r) = plt.subplots(1, 2, figsize=(13, 4.6), layout="constrained")
    easy_end = claims._stage_steps(curriculum)[:, 0]  # [S] env steps of the easy stage
    for arm in arms:
        x, runs = _greedy_fraction_runs(arm)
        _band(ax_g, x, runs, color=arm.color, label=arm.name("curriculum"))
        x, runs = _return_vs_steps(arm, "hard")
        _band(ax_r, x, runs, color=arm.color, label=arm.name("curriculum") + ", hard stage")
    cost = stats.iqm(easy_end)
    for ax in (ax_g, ax_r):
        ax.axvspan(0, cost, color=curriculum.color, alpha=0.08, lw=0,
                   label=f"curriculum's easy stage (IQM {cost:,.0f} env steps)")  # fmt: skip
        ax.axhline(1.0, color="k", ls="--", lw=0.8)
        ax.set_xlabel("environment steps of the run (both stages; easy stage included)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    ax_g.set_ylabel("greedy return / V*(hard start)")
    ax_g.set_title("(a) greedy policy from the hard start, evaluated after every chunk")
    window = claims.smoothing_window(normal.metric("discounted_return", 0).shape[1])
    ax_r.set_ylabel(f"training return / V*(hard start), mov. avg. {window} ep.")
    ax_r.set_title("(b) hard-task training episodes (ε-greedy)")
    fig.suptitle("Fig. 8: curriculum vs normal learning, costed in environment steps "
                 "(IQM over seeds, pointwise 95% CI)")  # fmt: skip
    _save(fig, out, "fig8_curriculum")
    return True


def _return_vs_steps(
    arm: results.ArmData, task: str, points: int = 300
) -> tuple[np.ndarray, np.ndarray]:
    """Each seed's smoothed training return / V*(start) of ``task``'s stage against the
    run's env steps at each episode's end, on one grid `[G]`: `[S, G]` (NaN off its range)."""
    stage = arm.stage_index(task)
    values = arm.metric("discounted_return", stage) / arm.v_start[stage]
    smooth = stats.moving_average(values, claims.smoothing_window(values.shape[1]))
    steps = arm.metric("env_steps", stage)
    grid = np.linspace(np.nanmin(steps[:, 0]), np.nanmax(steps), points)
    runs = [
        np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in zip(steps, smooth, strict=True)
    ]
    return grid, np.stack(runs)


def _run_seconds(arm: results.ArmData, timing: dict | None) -> np.ndarray:
    """`[S, n_stages]` seconds per run and stage: env steps x the arm's timed median cost
    of a run-step (``claims.step_timing``), else as the sweep ran it (``compute_seconds``)."""
    label = arm.name("actions")
    if timing is None or label not in timing:
        return claims.compute_seconds(arm)
    return claims._stage_steps(arm) * float(np.median(timing[label]))


def fig9_actions(res: results.Results, out: Path, timing: dict | None = None) -> bool:
    arms = res.pair("actions")
    if arms is None:
        _skip("fig9_actions", "the sweep has no complete actions ablation")
        return False
    if any(a.stage_names != ("easy", "hard") for a in arms):
        _skip("fig9_actions", "the actions arms do not run easy then hard")
        return False
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4), layout="constrained")
    for stage, (ax, task) in enumerate(zip(axes[:2], ("easy", "hard"), strict=True)):
        for arm in arms:
            values = arm.metric("discounted_return", stage) / arm.v_start[stage]
            window = claims.smoothing_window(values.shape[1])
            episodes = np.arange(1, values.shape[1] + 1)
            label = f"{arm.name('actions')}, V* = {arm.v_start[stage]:.0f}"
            _band(ax, episodes, stats.moving_average(values, window), color=arm.color, label=label)
        ax.axhline(1.0, color="k", ls="--", lw=0.8, label="optimal (each arm's own V*)")
        _return_axes(ax, window, f"({'ab'[stage]}) {task} stage")
        ax.set_ylabel(f"discounted return / V*(start) (moving avg., {window} ep.)")
    ax = axes[2]
    width = 0.38
    for i, arm in enumerate(arms):
        seconds = _run_seconds(arm, timing)
        ci = [stats.iqm_ci(seconds[:, s]) for s in range(2)]
        x = np.arange(2) + (i - 0.5) * width
        point = np.array([c.point for c in ci])
        err = np.array([[c.point - c.lo for c in ci], [c.hi - c.point for c in ci]])
        ax.bar(x, point, width, color=arm.color, label=arm.name("actions"))
        ax.errorbar(x, point, yerr=err, fmt="none", ecolor="k", capsize=3, lw=1)
    ax.set_ylim(0, 1.45 * ax.get_ylim()[1])  # room for the paper's numbers and the legend
    ax.set_xticks(np.arange(2), ["easy stage", "hard stage"])
    ax.set_ylabel("compute time per run (s)")
    how = "env steps x timed step cost" if timing else "as the sweep ran it"
    ax.set_title(f"(c) compute time per run, {how} (IQM, 95% CI)")
    paper = ", ".join(f"{label} {e:.0f} + {h:.0f} s" for label, (e, h) in PAPER_SECONDS.items())
    ours = [stats.iqm(_run_seconds(a, timing).sum(axis=1)) for a in arms]
    paper_ratio = sum(PAPER_SECONDS["reduced"]) / sum(PAPER_SECONDS["joint"])
    ratio = f"reduced / joint, both stages: ours {ours[1] / ours[0]:.2f}, paper {paper_ratio:.2f}"
    ax.text(
        0.02, 0.97, f"paper (1 seed, laptop):\n{paper}\n{ratio}", transform=ax.transAxes,
        va="top", fontsize=8, bbox={"fc": "white", "ec": "0.7"},
    )  # fmt: skip
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Fig. 9: joint (25) vs reduced (10) actions, with curriculum, return over each "
                 "arm's own optimum (IQM over seeds, pointwise 95% CI)")  # fmt: skip
    _save(fig, out, "fig9_actions")
    return True


def fig_greedy_fraction(res: results.Results, out: Path) -> bool:
    tasks = ("easy", "hard")
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.4), layout="constrained")
    drawn = False
    for ax, task in zip(axes, tasks, strict=True):
        for arm in res.arms.values():
            if arm.stage_names[-1] != task or len(arm.seeds) == 0:
                continue
            x, runs = _greedy_fraction_runs(arm)
            if len(x) == 1:
                ci = stats.iqm_ci(runs[:, 0])
                err = [[ci.point - ci.lo], [ci.hi - ci.point]]
                ax.errorbar(x, [ci.point], yerr=err, fmt="o", color=arm.color, capsize=3,
                            label=f"{arm.name()} (n={runs.shape[0]})")  # fmt: skip
            else:
                _band(ax, x, runs, color=arm.color, label=arm.name())
            drawn = True
        ax.axhline(1.0, color="k", ls="--", lw=0.8, label="optimal (V*)")
        ax.set_xlabel("environment steps of the run (a curriculum's easy stage included)")
        ax.set_ylabel(f"greedy return / V*(start), {task} start")
        ax.set_title(f"arms whose final task is {task}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    if not drawn:
        plt.close(fig)
        _skip("fig_greedy_fraction", "no arm has evaluations")
        return False
    fig.suptitle(
        "Greedy policy evaluated after every chunk of training, from the final task's start "
        "(IQM over seeds, pointwise 95% CI)"
    )
    _save(fig, out, "fig_greedy_fraction")
    return True


def _greedy_fraction_runs(arm: results.ArmData, points: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Each seed's greedy fraction of the final stage on one grid of env steps `[G]`,
    as runs `[S, G]`; a single point `[1]`, `[S, 1]` (at the seeds' IQM step count) when
    every seed ended within its first chunk and so has one evaluation.

    Seeds are evaluated after every chunk, so their step counts differ: each is
    interpolated linearly onto the grid. A seed's evaluations after its run ended repeat
    its last step count and are dropped; it keeps its final value to the grid's end."""
    steps = arm.results["eval_env_steps"].astype(np.float64)  # (S, chunks)
    frac = arm.results["eval_greedy_fraction"][..., len(arm.stage_names) - 1].astype(np.float64)
    firsts = [np.concatenate([[True], np.diff(x) > 0]) for x in steps]
    if max(int(f.sum()) for f in firsts) == 1:
        return np.array([stats.iqm(steps[:, 0])]), frac[:, :1]
    grid = np.linspace(steps[:, 0].min(), steps.max(), points)
    runs = [np.interp(grid, x[f], y[f]) for x, y, f in zip(steps, frac, firsts, strict=True)]
    return grid, np.stack(runs)


def _map_env(train_config: config.TrainConfig) -> config.EnvConfig:
    """The environment the paths ran in: the last stage's (its named task's, if any)."""
    return config.stage_env_config(train_config.env, train_config.stages[-1])


def _marker_scale(train_config: config.TrainConfig) -> float:
    """Markers and bars shrink with the map: 1 on the paper's 7 x 7."""
    e = _map_env(train_config)
    return min(1.0, 7.0 / max(e.width, e.height))


def _draw_map(ax, train_config: config.TrainConfig) -> None:
    e = _map_env(train_config)
    ax.add_patch(Rectangle((0, 0), e.width, e.height, fill=False, ec="k", lw=1.2))
    ax.set_xticks(np.arange(0, e.width + 1e-9, e.cell), minor=True)
    ax.set_yticks(np.arange(0, e.height + 1e-9, e.cell), minor=True)
    ax.grid(which="both", color="0.92", lw=0.5)
    ax.set_axisbelow(True)
    for i, (ox, oy) in enumerate(e.obstacles):
        label = f"obstacle (r = {e.obstacle_radius})" if i == 0 else None
        ax.add_patch(Circle((ox, oy), e.obstacle_radius, fc="0.55", ec="0.3", label=label))
    tx, ty = e.target
    ax.add_patch(
        Circle((tx, ty), e.reach_radius, fc="gold", ec="darkgoldenrod", alpha=0.5,
               label=f"target (reach r = {e.reach_radius})")
    )  # fmt: skip
    ax.plot([tx], [ty], marker="*", color="darkgoldenrod", ms=12, ls="none")
    pad = 0.4 / _marker_scale(train_config)
    ax.set_xlim(-pad, e.width + pad)
    ax.set_ylim(-pad, e.height + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (map units)")
    ax.set_ylabel("y (map units)")


ROBOT_COLORS = ("tab:blue", "tab:orange")


def _draw_path(
    ax, path: paths.Path2D, train_config: config.TrainConfig, snapshots: int = 6
) -> None:
    e, scale = _map_env(train_config), _marker_scale(train_config)
    xy = path.cells.astype(np.float64) * e.cell  # (T + 1, 2, 2)
    for r, color in enumerate(ROBOT_COLORS):
        ax.plot(xy[:, r, 0], xy[:, r, 1], color=color, lw=1.4, alpha=0.9,
                label=f"robot {r + 1} path")  # fmt: skip
    times = np.unique(np.linspace(0, len(xy) - 1, min(snapshots, len(xy))).round().astype(int))
    for k, t in enumerate(times):
        alpha = 0.35 + 0.65 * (k + 1) / len(times)
        sep = np.linalg.norm(xy[t, 0] - xy[t, 1])
        bar = "tab:red" if sep > e.max_separation else "k"
        ax.plot(xy[t, :, 0], xy[t, :, 1], color=bar, lw=3.5 * scale, alpha=alpha,
                solid_capstyle="round", label="carried object" if k == 0 else None)  # fmt: skip
        for r, (color, marker) in enumerate(zip(ROBOT_COLORS, "os", strict=True)):
            ax.plot(xy[t, r, 0], xy[t, r, 1], marker=marker, color=color, ms=7 * scale,
                    alpha=alpha, mec="k", ls="none")  # fmt: skip
    ax.annotate("start", xy[0].mean(axis=0), textcoords="offset points", xytext=(-28, -14),
                fontsize=8)  # fmt: skip


def _path_title(what: str, path: paths.Path2D) -> str:
    if path.steps >= 0:
        return f"{what}: reaches the target in {path.steps} steps"
    if path.loops:
        return f"{what}: loops after {len(path.cells) - 1} steps, never reaches"
    return f"{what}: does not reach in {len(path.cells) - 1} steps"


def fig_paths(path_set: paths.PathSet, out: Path, when: str) -> None:
    """fig10_paths_before / fig11_paths_after: seeds' greedy paths and the exact optimum."""
    runs = path_set.before if when == "before" else path_set.after
    train_config = path_set.arm.config
    n = len(runs) + 1
    fig, axes = plt.subplots(1, n, figsize=(4.3 * n, 4.8), layout="constrained")
    for ax, (seed, path) in zip(axes, runs, strict=False):
        _draw_map(ax, train_config)
        _draw_path(ax, path, train_config)
        ax.set_title(_path_title(f"seed {seed}", path), fontsize=9)
    _draw_map(axes[-1], train_config)
    _draw_path(axes[-1], path_set.optimal, train_config)
    axes[-1].set_title(_path_title("exact optimum (value iteration)", path_set.optimal), fontsize=9)
    handles, labels = axes[-1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    number, stage_text = (10, "before training") if when == "before" else (11, "after training")
    fig.suptitle(
        f"Fig. {number}: greedy paths {stage_text}, hard start, arm {path_set.arm.name()}\n"
        "bar: the carried object at a few steps (red: robots farther apart than the limit)"
    )
    _save(fig, out, f"fig{number}_paths_{when}")


def paths_gif(path_set: paths.PathSet, out: Path, fps: int = 3) -> None:
    """paths_after.gif: the first trained seed's pair moving along its greedy path."""
    seed, path = path_set.after[0]
    train_config = path_set.arm.config
    e = _map_env(train_config)
    xy = path.cells.astype(np.float64) * e.cell
    fig, ax = plt.subplots(figsize=(5, 5.2))
    _draw_map(ax, train_config)
    fig.tight_layout()  # once: a layout engine would rerun on every frame
    trails = [ax.plot([], [], color=c, lw=1.4)[0] for c in ROBOT_COLORS]
    (bar,) = ax.plot([], [], color="k", lw=4, solid_capstyle="round")
    robots = [
        ax.plot([], [], marker=m, color=c, ms=9, mec="k", ls="none")[0]
        for c, m in zip(ROBOT_COLORS, "os", strict=True)
    ]
    title = ax.set_title("")

    def frame(t: int):
        for r in range(2):
            trails[r].set_data(xy[: t + 1, r, 0], xy[: t + 1, r, 1])
            robots[r].set_data([xy[t, r, 0]], [xy[t, r, 1]])
        sep = np.linalg.norm(xy[t, 0] - xy[t, 1])
        bar.set_data(xy[t, :, 0], xy[t, :, 1])
        bar.set_color("tab:red" if sep > e.max_separation else "k")
        end = ""
        if t == len(xy) - 1:
            end = " (target)" if path.steps >= 0 else " (loops)" if path.loops else ""
        title.set_text(f"trained greedy policy, seed {seed}: step {t}/{len(xy) - 1}{end}")
        return [*trails, bar, *robots, title]

    frames = list(range(len(xy))) + [len(xy) - 1] * fps  # hold the last frame a second
    anim = animation.FuncAnimation(fig, frame, frames=frames, blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "paths_after.gif"
        anim.save(target, writer=animation.PillowWriter(fps=fps), dpi=100)
        io.atomic_write_bytes(out / "paths_after.gif", target.read_bytes())
    plt.close(fig)
    print(f"wrote {out / 'paths_after.gif'}", file=sys.stderr)


# ------------------------------------------------------------------ the studies' figures


def fig_agents(tasks: list[agents.Task], path: Path) -> None:
    """The agents study's figure (``fig_agents.png``): per task a row of four panels: the
    start's greedy return over env steps (IQM of the seeds, each interpolated onto one
    grid), and per seed the final greedy / V*, the all-starts success and the steps to the
    joint arm's return (open: censored)."""
    fig, axes = plt.subplots(len(tasks), 4, figsize=(20, 4.5 * len(tasks)), squeeze=False)
    for row, task in zip(axes, tasks, strict=True):
        _agents_panels(row, task)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _agents_panels(axes, task: agents.Task) -> None:
    name, _ = agents.ABLATIONS[task.ablation]
    metrics, ax = task.metrics, axes[0]
    top = max(float(m.curve_steps.max()) for m in metrics.values())
    grid = np.linspace(0, top, 200)
    for label, m in metrics.items():
        curves = np.stack(
            [np.interp(grid, s, f) for s, f in zip(m.curve_steps, m.curve_fraction, strict=True)]
        )
        ax.plot(grid / 1e3, stats.iqm(curves), color=AGENTS_COLORS[label],
                label=agents.LABELS[label])  # fmt: skip
    ax.set(xlabel="environment steps (k)", ylabel="greedy return / joint V*", ylim=(-0.5, 1.05))
    ax.set_title(f"{name}: (a) greedy return from the start while training")
    ax.legend()
    panels = (
        ("greedy_fraction", "final greedy return / joint V*", "(b) final policy"),
        ("all_starts", "success over all valid starts", "(c) from every start"),
        ("steps_to_joint", "env steps (k)", "(d) steps to the joint arm's return"),
    )
    for ax, (metric, ylabel, title) in zip(axes[1:], panels, strict=True):
        for i, (label, m) in enumerate(metrics.items()):
            values = getattr(m, metric) / (1e3 if metric == "steps_to_joint" else 1.0)
            x = i + np.linspace(-0.15, 0.15, len(values))
            filled = m.reached if metric == "steps_to_joint" else np.ones(len(values), bool)
            color = AGENTS_COLORS[label]
            ax.scatter(x[filled], values[filled], color=color, s=18)
            ax.scatter(x[~filled], values[~filled], facecolors="none", edgecolors=color)
            ax.hlines(stats.iqm(values), i - 0.3, i + 0.3, color="k", lw=1.5)
        ax.set_xticks(range(len(metrics)), [agents.LABELS[k] for k in metrics])
        ax.set(ylabel=ylabel)
        ax.set_title(f"{name}: {title}")


def _difficulty_axes(levels: list[difficulty.Level]):
    fig, ax = plt.subplots(figsize=(1.6 * len(levels) + 3.5, 4.2))
    ticks = [f"{lv.name}\n({text.steps_text(lv.budget)} steps)" for lv in levels]
    ax.set_xticks(range(len(levels)), ticks)
    ax.set_xlabel("difficulty level (budget in environment steps)")
    ax.grid(axis="y", alpha=0.3)
    return fig, ax


def _difficulty_offsets(methods: list[str]) -> dict[str, float]:
    width = 0.5
    return {m: (i - (len(methods) - 1) / 2) * width / max(len(methods) - 1, 1)
            for i, m in enumerate(methods)}  # fmt: skip


def _difficulty_methods(levels: list[difficulty.Level]) -> list[str]:
    return [m for m in difficulty.METHODS if any(m in lv.cells for lv in levels)]


def fig_difficulty_greedy(
    levels: list[difficulty.Level], out: Path, name: str = "fig_difficulty_greedy"
) -> None:
    """The difficulty study's first figure: x the difficulty level, y the IQM of the final
    greedy return / V* with its 95% interval, one line per method."""
    fig, ax = _difficulty_axes(levels)
    methods = _difficulty_methods(levels)
    shift = _difficulty_offsets(methods)
    for m in methods:
        xs, ys, lo, hi = [], [], [], []
        for i, lv in enumerate(levels):
            if m in lv.cells:
                iv = difficulty.interval(lv.cells[m].greedy)
                xs.append(i + shift[m]), ys.append(iv.point)
                lo.append(iv.point - iv.lo), hi.append(iv.hi - iv.point)
        label = next(lv.labels[m] for lv in levels if m in lv.labels)
        ax.errorbar(xs, ys, yerr=[lo, hi], color=DIFFICULTY_COLORS[m],
                    marker=DIFFICULTY_MARKERS[m], ms=5, capsize=3, lw=1.4,
                    label=label)  # fmt: skip
    ax.axhline(claims.CONVERGED, color="k", ls=":", lw=1)
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.set_ylabel("final greedy return / V*(start)\n(IQM over seeds, 95% interval)")
    ax.set_title("Final greedy policy by difficulty level")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _save(fig, out, name, say=False)


def fig_difficulty_steps(
    levels: list[difficulty.Level], out: Path, name: str = "fig_difficulty_steps"
) -> None:
    """The difficulty study's second figure: x the difficulty level, y the IQM of
    environment steps to 0.9 V* (censored runs at their budget) with its 95% interval, the
    number of censored runs beside each point (an open marker: most runs censored), the
    level's budget as a grey bar."""
    fig, ax = _difficulty_axes(levels)
    methods = _difficulty_methods(levels)
    shift = _difficulty_offsets(methods)
    for i, lv in enumerate(levels):
        ax.hlines(lv.budget / 1e3, i - 0.35, i + 0.35, color="0.6", lw=3, alpha=0.5,
                  label="budget" if i == 0 else None)  # fmt: skip
    for m in methods:
        color, xs, ys = DIFFICULTY_COLORS[m], [], []
        for i, lv in enumerate(levels):
            if m not in lv.cells:
                continue
            cell = lv.cells[m]
            iv = difficulty.interval(cell.steps)
            x, n_cens = i + shift[m], int(cell.censored.sum())
            face = "none" if 2 * n_cens > len(cell.seeds) else color
            ax.errorbar([x], [iv.point / 1e3], yerr=[[(iv.point - iv.lo) / 1e3],
                        [(iv.hi - iv.point) / 1e3]], color=color, marker=DIFFICULTY_MARKERS[m],
                        mfc=face, ms=6, capsize=3, lw=1.2)  # fmt: skip
            if n_cens:
                ax.annotate(f"{n_cens}", (x, iv.point / 1e3), xytext=(3, 4),
                            textcoords="offset points", fontsize=7, color=color)  # fmt: skip
            xs.append(x), ys.append(iv.point / 1e3)
        label = next(lv.labels[m] for lv in levels if m in lv.labels)
        ax.plot(xs, ys, color=color, lw=1.0, alpha=0.7, label=label)
    ax.set_ylabel("environment steps to 0.9 V* (k)\n(IQM, 95% interval; censored at the budget)")
    ax.set_title("Steps until the greedy policy holds 0.9 V* (numbers: runs that never do)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _save(fig, out, name, say=False)


# ---------------------------------------------------------------------- the bench chart


def bench_chart(bench: dict[str, Any], path: Path) -> None:
    """``make bench``'s bar chart: env steps/s and updates/s (log scale), from the report
    ``carryjax.bench`` writes (``bench.json``), as an atomically written PNG."""
    fig, (ax_env, ax_train) = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=(1, 1.6))
    env_rows = bench["env_steps"]
    bars = ax_env.bar(
        [f"{r['episodes']:,} ep\n{r['devices']} dev" for r in env_rows],
        [r["steps_per_s"] for r in env_rows],
        color="tab:blue",
    )
    ax_env.bar_label(bars, labels=[f"{r['steps_per_s']:.2g}" for r in env_rows], fontsize=7)
    ax_env.set_yscale("log")
    ax_env.set_ylabel("environment steps / s")
    ax_env.set_title("carryjax env, random actions")
    labels, values, colors = [], [], []
    for r in bench["train"]:
        labels.append(f"carryjax\n{r['seeds']} seed{'s' * (r['seeds'] > 1)}\n{r['devices']} dev")
        values.append(r["updates_per_s"])
        colors.append("tab:blue")
    peer_colors = {"numpy": "tab:gray", "rejax": "tab:orange", "sb3": "tab:green"}
    for name, p in bench["peers"].items():
        if "updates_per_s" in p:
            n, k = p["processes_n"], p["seeds_per_process"]
            labels.append(f"{name.split('_')[0]}\n{n} proc x\n{k} seed{'s' * (k > 1)}")
            values.append(p["updates_per_s"])
            colors.append(peer_colors.get(name.split("_")[0], "tab:red"))
    bars = ax_train.bar(labels, values, color=colors)
    ax_train.bar_label(bars, labels=[f"{v:,.0f}" for v in values], fontsize=7)
    products = bench.get("flops", {}).get("products_alone")
    if products:  # the ceiling if all but the update's matrix products cost nothing
        ax_train.axhline(products["updates_per_s"], color="tab:blue", ls="--", lw=1)
        ax_train.annotate(
            f"the update's matrix products alone, {products['devices']} dev: "
            f"{products['updates_per_s']:,.0f}",
            (0.99, products["updates_per_s"]),
            xycoords=("axes fraction", "data"),
            ha="right",
            va="bottom",
            fontsize=7,
            color="tab:blue",
        )
    ax_train.set_yscale("log")
    ax_train.set_ylabel("DQN updates / s (whole machine)")
    ax_train.set_title("training, paper settings (MLP 16-32, batch 50, 1 update/step)")
    ax_train.tick_params(axis="x", labelsize=7)
    for ax in (ax_env, ax_train):
        ax.grid(axis="y", which="both", alpha=0.3)
    m = bench["machine"]
    fig.suptitle(f"{m['cpu_model']}, {m['cores']} cores", fontsize=9)
    fig.tight_layout()
    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    io.atomic_write_bytes(path, buffer.getvalue())


# ------------------------------------------------------------------------------- main


def fig_km(conf: decide.Confirmation, out: Path) -> bool:
    """Kaplan-Meier curves of each time-to-threshold claim's two arms (the confirmation
    grid): the share of runs not yet converged against the time, censored runs ticked."""
    rows = conf.survival
    if not rows:
        _skip("fig_km", "no time-to-threshold claim with two measured arms")
        return False
    cols = min(3, len(rows))
    lines = -(-len(rows) // cols)
    fig, axes = plt.subplots(lines, cols, figsize=(4.2 * cols, 3.2 * lines), squeeze=False)
    for ax, row in zip(axes.flat, rows, strict=False):
        for side, curve, color in zip((row.a, row.b), row.curves, ("tab:blue", "tab:orange"),
                                      strict=True):  # fmt: skip
            t = np.concatenate([[0.0], curve.t])
            surv = np.concatenate([[1.0], curve.survival])
            ax.step(
                t, surv, where="post", color=color, label=f"{side.label} (n={len(side.values)})"
            )
            cens = side.values[side.censored]
            if len(cens):
                at = np.interp(cens, t, surv)  # the curve's value where a run is censored
                ax.plot(cens, at, "|", color=color, ms=8)
        ax.set_title(f"{row.claim}\nlog-rank p = {text.p_text(row.logrank_p)}", fontsize=9)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("runs not converged")
        ax.set_xlabel("episodes" if "episodes" in row.claim or "rise" in row.claim else "env steps")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(rows) :]:
        ax.set_visible(False)
    fig.suptitle("Times to the threshold, censored runs as censored (Kaplan-Meier)")
    fig.tight_layout()
    _save(fig, out, "fig_km")
    return True


def fig_profiles(conf: decide.Confirmation, out: Path) -> bool:
    """Performance profiles of the final greedy return / V* (rliable's): per ablation, the
    share of each arm's seeds at or above each tau, with a 95% bootstrap band."""
    if not conf.profiles:
        _skip("fig_profiles", "no ablation with both arms")
        return False
    taus = np.linspace(0.0, 1.05, 106)
    fig, axes = plt.subplots(1, len(conf.profiles), figsize=(4 * len(conf.profiles), 3.2),
                             squeeze=False)  # fmt: skip
    for ax, (ablation, arms) in zip(axes[0], conf.profiles.items(), strict=True):
        for (label, values), color in zip(arms.items(), ("tab:blue", "tab:orange"), strict=True):
            v = np.asarray(values, np.float64)
            v = v[np.isfinite(v)]
            lo, hi = stats.performance_profile_band(v, taus)
            ax.plot(
                taus, stats.performance_profile(v, taus), color=color, label=f"{label} (n={len(v)})"
            )
            ax.fill_between(taus, lo, hi, color=color, alpha=0.2, lw=0)
        ax.axvline(claims.CONVERGED, color="k", ls=":", lw=1)
        ax.set_title(ablation)
        ax.set_xlabel("final greedy return / V*  (tau)")
        ax.set_ylabel("share of seeds >= tau")
        ax.legend(fontsize=7)
    fig.suptitle("Performance profiles, confirmation grid")
    fig.tight_layout()
    _save(fig, out, "fig_profiles")
    return True


def _context(res: results.Results, timing: dict | None) -> claims.Context:
    return claims.Context(paths.compute_paths(res), paths.constraint_counts(res), timing)


def confirm(res: results.Results, the_plan: plan_file.Plan, out: Path, timing_path: Path):
    """Judge a confirmation sweep's results under its plan (checked by the caller:
    ``plan.check_run``) and draw its Kaplan-Meier and profile figures; returns the
    ``Confirmation`` and the figures drawn."""
    conf = decide.confirm(res, _context(res, claims.step_timing(res, timing_path)), the_plan)
    drawn = [f.__name__ for f in (fig_km, fig_profiles) if f(conf, out)]
    return conf, drawn


def make_figures(
    directory: Path | str,
    out: Path | str = "figures",
    replication: Path | str | None = None,
    agents: Path | str | None = None,
    difficulty: Path | str | None = None,
    confirmation: Path | str | None = None,
    plan: Path | str | None = None,
    studies: Path | str | None = None,
    study_plan: Path | str | None = None,
) -> list[claims.Row]:
    """Draw every figure and write REPORT.md; returns the claims' rows (the
    confirmation's, judged under ``plan``, when given; else the paper grid's).

    With ``confirmation`` (a sweep of ``sweeps/confirmation.toml``) and ``plan`` (the plan
    file it ran under), REPORT.md opens with its verdicts under the plan, and the paper
    and replication grids' tables follow as the exploratory pilot, judged under the same
    plan's claims and families (``plan.PlanMismatch`` before anything is drawn if the run
    ran under another plan).

    With ``replication`` (a second sweep of the same arms on other seeds), REPORT.md sets
    each claim's verdicts in both grids side by side; with ``agents`` (a sweep of
    ``sweeps/agents.toml``) it includes the agents section, with ``difficulty`` (a sweep of
    ``sweeps/difficulty.toml``) the difficulty study's, with ``studies`` (a sweep of
    ``sweeps/study.toml``) and ``study_plan`` (its plan) the studies' primary tables
    (``write_study``: STUDY.md and its figures). The actions arms' step timings
    are read from ``out/step_timing.json`` or measured once and written there."""
    res = results.load_results(directory)
    second = None if replication is None else results.load_results(replication)
    out = Path(out)
    if (confirmation is None) != (plan is None):
        raise plan_file.PlanError("--confirmation and --plan go together")
    the_plan = None if plan is None else plan_file.load(plan)
    conf_res = None if confirmation is None else results.load_results(confirmation)
    if the_plan is not None:  # refuse a run of another plan before anything is written
        plan_file.check_run(the_plan, conf_res.summary, confirmation)
    if (studies is None) != (study_plan is None):
        raise plan_file.PlanError("--study and --study-plan go together")
    # judged before anything is written: a mismatched plan stops here
    studied = None if studies is None else study_report.judge(studies, study_plan)
    out.mkdir(parents=True, exist_ok=True)
    drawn = []
    timing = claims.step_timing(res, out / "step_timing.json")
    for fig in (fig5_bounds, fig6_sampling_return, fig7_sampling_maxq, fig8_curriculum):
        if fig(res, out):
            drawn.append(fig.__name__)
    if fig9_actions(res, out, timing):
        drawn.append("fig9_actions")
    path_set = paths.compute_paths(res)
    if path_set is None:
        _skip("fig10/fig11 paths", "no arm with a hard stage and a usable seed")
    else:
        fig_paths(path_set, out, "before")
        fig_paths(path_set, out, "after")
        paths_gif(path_set, out)
        drawn += ["fig10_paths_before", "fig11_paths_after"]
    if fig_greedy_fraction(res, out):
        drawn.append("fig_greedy_fraction")
    constraints = paths.constraint_counts(res)
    judged = {} if the_plan is None else {"family": plan_file.family(the_plan),
                                          "families": the_plan.families}  # fmt: skip
    rows = claims.evaluate_claims(res, path_set, constraints, timing, **judged)
    grid = None
    if second is not None:
        rows2 = claims.evaluate_claims(
            second, paths.compute_paths(second), paths.constraint_counts(second), timing, **judged
        )
        grid = paper.Grid(second, rows2)
    confirmed = None
    if the_plan is not None:
        conf, conf_drawn = confirm(conf_res, the_plan, out, out / "step_timing.json")
        drawn += conf_drawn
        confirmed = verdicts.section(conf, conf_res, drawn)
    section = None if agents is None else write_agents(agents, out)
    study = None if difficulty is None else write_difficulty(difficulty, out)
    study_lines = None if studied is None else write_study(studied, out)
    paper.write_report(res, rows, drawn, out, path_set, replication=grid,
                       constraints=constraints, timing=timing, agents=section,
                       agents_dir=agents, difficulty=study,
                       difficulty_dir=difficulty, confirmation=confirmed,
                       confirmation_dir=confirmation, plan=plan, studies=study_lines,
                       studies_dir=studies, study_plan=study_plan)  # fmt: skip
    return rows if the_plan is None else conf.rows


def fig_dose_response(page: study_report.Page, out: Path, name: str = "fig_dose_response") -> None:
    """The difficulty study's dose-response: x the level, ordered by random sampling's
    success rate (easiest left), y each method's success rate (final greedy return >=
    0.9 V*(start)) with its Clopper-Pearson 95% interval, one line per method."""
    base = {lv: page.data[lv, study_lib.BASELINE].success.mean() for lv in page.plan.levels}
    levels = sorted(page.plan.levels, key=lambda lv: -base[lv])
    methods = [m for m in (study_lib.BASELINE, *study_lib.REMEDIES, "curriculum")
               if any((lv, m) in page.data for lv in levels)]  # fmt: skip
    fig, ax = plt.subplots(figsize=(1.8 * len(levels) + 3.8, 4.2))
    shift = _difficulty_offsets(methods)
    markers = {**DIFFICULTY_MARKERS, "curriculum": "X"}
    for m in methods:
        xs, ys, lo, hi = [], [], [], []
        for i, lv in enumerate(levels):
            o = page.data.get((lv, m))
            if o is not None:
                iv = rates.clopper_pearson(int(o.success.sum()), len(o.success))
                xs.append(i + shift[m]), ys.append(iv.point)
                lo.append(iv.point - iv.lo), hi.append(iv.hi - iv.point)
        n = len(next(page.data[lv, m] for lv in levels if (lv, m) in page.data).seeds)
        ax.errorbar(xs, ys, yerr=[lo, hi], color=STUDY_COLORS[m], marker=markers[m], ms=5,
                    capsize=3, lw=1.4, label=f"{study_report.ARM_NAMES[m]} (n={n})")  # fmt: skip
    budgets = [max(o.budget for (lv2, _), o in page.data.items() if lv2 == lv) for lv in levels]
    ticks = [f"{lv}\n({text.steps_text(b)} steps)" for lv, b in zip(levels, budgets, strict=True)]
    ax.set_xticks(range(len(levels)), ticks)
    ax.set_xlabel("difficulty level, by random sampling's success (budget in environment steps)")
    ax.set_ylabel("success rate: final greedy return\n>= 0.9 V*(start) (95% exact interval)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(f"Success by difficulty (confirmation, seeds {page.plan.first_seed}-"
                 f"{page.plan.first_seed + page.plan.seeds - 1})")  # fmt: skip
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _save(fig, out, name, say=False)


def fig_regime_km(page: study_report.Page, out: Path, name: str = "fig_regime_km") -> None:
    """Kaplan-Meier curves of the regime's arms: the share of runs that do not yet hold
    0.9 V* against the environment steps, censored runs ticked."""
    lv = page.plan.regime
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for m in study_lib.REGIME_ARMS:
        o = page.data.get((lv, m))
        if o is None:
            continue
        curve = survival.kaplan_meier(o.time, o.observed)
        t = np.concatenate([[0.0], curve.t]) / 1e3
        surv = np.concatenate([[1.0], curve.survival])
        ax.step(t, surv, where="post", color=STUDY_COLORS[m],
                label=f"{study_report.ARM_NAMES[m]} (n={len(o.seeds)})")  # fmt: skip
        cens = o.time[~o.observed] / 1e3
        if len(cens):
            ax.plot(cens, np.interp(cens, t, surv), "|", color=STUDY_COLORS[m], ms=8)
    ax.set(xlabel="environment steps (k), every stage counted",
           ylabel="runs not yet holding 0.9 V*", ylim=(-0.02, 1.02))  # fmt: skip
    ax.set_title(f"The Sec. V-C regime on {lv}: time to 0.9 V*")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    _save(fig, out, name, say=False)


def write_study(page: study_report.Page, out: Path | str) -> list[str]:
    """Write the judged studies' ``out/STUDY.md`` (``study_report.write``) and its two
    figures; returns REPORT.md's section (``study_report.summary_lines``)."""
    study_report.write(page, out)
    out = Path(out)
    fig_dose_response(page, out)
    fig_regime_km(page, out)
    print(f"wrote {out / 'STUDY.md'}, fig_dose_response and fig_regime_km (.png/.pdf)",
          file=sys.stderr)  # fmt: skip
    return study_report.summary_lines(page)


def write_agents(directory: Path | str, out: Path | str) -> list[str]:
    """Measure the agents sweep in ``directory``, write ``out/AGENTS.md`` (``agents.write``)
    and ``out/fig_agents.png``; returns the section's lines (REPORT.md includes them)."""
    page = agents.write(directory, out)
    out = Path(out)
    fig_agents(page.tasks, out / "fig_agents.png")
    print(f"wrote {out / 'AGENTS.md'} and {out / 'fig_agents.png'}", file=sys.stderr)
    return page.lines


def write_difficulty(directory: Path | str, out: Path | str) -> list[str]:
    """Measure the difficulty sweep in ``directory``, write ``out/DIFFICULTY.md``
    (``difficulty.write``) and both figures (png and pdf); returns the section's lines
    (REPORT.md includes them)."""
    page = difficulty.write(directory, out)
    out = Path(out)
    fig_difficulty_greedy(page.levels, out)
    fig_difficulty_steps(page.levels, out)
    print(f"wrote {out / 'DIFFICULTY.md'} and fig_difficulty_*.png/.pdf", file=sys.stderr)
    return page.lines


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax figures") -> int:
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Draw the paper's figures and REPORT.md from a sweep's results, "
        "or the benchmark's chart from bench.json (--bench).",
    )
    parser.add_argument("results", type=Path, nargs="?", help="a sweep's results, e.g. runs/paper")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="default: figures/")
    parser.add_argument(
        "--replication", type=Path, help="a second grid (same arms, other seeds) for REPORT.md"
    )
    parser.add_argument("--agents", type=Path, help="an agents sweep: its section in REPORT.md")
    parser.add_argument("--difficulty", type=Path, help="a difficulty sweep: its section too")
    parser.add_argument(
        "--confirmation", type=Path, help="a confirmation grid: its verdicts under --plan"
    )
    parser.add_argument("--plan", type=Path, help="the plan file the confirmation ran under")
    parser.add_argument("--study", type=Path, help="the studies' confirmation (sweeps/study.toml)")
    parser.add_argument("--study-plan", type=Path, help="the study plan it ran under")
    parser.add_argument("--bench", type=Path, help="draw the bench chart from this bench.json")
    parser.add_argument("--png", type=Path, help="the bench chart's file; default: beside --bench")
    args = parser.parse_args(argv)
    if (args.results is None) == (args.bench is None):
        parser.error("give a results directory or --bench BENCH_JSON, not both")
    if args.bench is not None:
        return _bench_main(args.bench, args.png or args.bench.with_suffix(".png"))
    if args.png is not None:
        parser.error("--png goes with --bench")
    if args.replication is not None and args.results is None:
        parser.error("--replication goes with a results directory")
    try:
        rows = make_figures(args.results, args.out, args.replication, args.agents,
                            args.difficulty, args.confirmation, args.plan, args.study,
                            args.study_plan)  # fmt: skip
    except (results.MissingResults, plan_file.PlanError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for row in rows:
        print(f"{row.claim.id:22s} {row.verdict:22s} (Holm: {row.adjusted})")
    return 0


def _bench_main(bench_json: Path, png: Path) -> int:
    """``--bench``: the chart of a bench.json; exit 2 with one line if it is unreadable."""
    try:
        bench = io.load_json(bench_json)
    except (FileNotFoundError, io.CorruptFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    bench_chart(bench, png)
    print(f"wrote {png}", file=sys.stderr)
    return 0


def report_main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax report") -> int:
    """``report STUDY RUNS ...``: a study's page and figures, by the study's own command
    line (``STUDY --help``): ``agents_main`` or ``difficulty_main``."""
    parser = argparse.ArgumentParser(prog=prog, description="Write a study's page and figures.")
    parser.add_argument("study", choices=report.STUDIES, help="which study's page")
    args, rest = parser.parse_known_args(argv)
    command = {"agents": agents_main, "difficulty": difficulty_main, "study": study_main}[
        args.study
    ]
    return command(rest, prog=f"{prog} {args.study}")


def agents_main(
    argv: list[str] | None = None, prog: str = "python -m carryjax report agents"
) -> int:
    """``report agents RUNS [--out DIR]``: the agents study's page and figure."""
    parser = argparse.ArgumentParser(prog=prog, description=agents.__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, help="a sweep of sweeps/agents.toml")
    parser.add_argument("--out", type=Path, default=Path("figures"))
    args = parser.parse_args(argv)
    try:
        write_agents(args.runs, args.out)
    except results.MissingResults as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def study_main(argv: list[str] | None = None, prog: str = "python -m carryjax report study") -> int:
    """``report study RUNS --plan PLAN [--out DIR] [--report REPORT.md]``: the studies'
    page and figures under their plan, and their section put into an existing REPORT.md."""
    parser = argparse.ArgumentParser(prog=prog, description=study_report.__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, help="a sweep of sweeps/study.toml")
    parser.add_argument("--plan", type=Path, default=Path("sweeps/study_plan.toml"),
                        help="the plan it ran under (default: sweeps/study_plan.toml)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("figures"))
    parser.add_argument("--report", type=Path, help="an existing REPORT.md to put the section in")
    args = parser.parse_args(argv)
    if args.report is not None and not args.report.is_file():
        print(f"error: {args.report}: no such report", file=sys.stderr)
        return 2
    try:
        lines = write_study(study_report.judge(args.runs, args.plan), args.out)
    except (results.MissingResults, plan_file.PlanError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.report is not None:  # where `make figures` puts it: after the confirmation
        text.splice(args.report, lines, before=("# The pilot (exploratory)", "## Caveats"))
        print(f"wrote its section into {args.report}", file=sys.stderr)
    return 0


def difficulty_main(
    argv: list[str] | None = None, prog: str = "python -m carryjax report difficulty"
) -> int:
    """``report difficulty RUNS [--out DIR] [--report REPORT.md]``: the difficulty study's
    page and figures, and its section put into an existing REPORT.md."""
    parser = argparse.ArgumentParser(prog=prog, description=difficulty.__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, help="a sweep of sweeps/difficulty.toml or regime.toml")
    parser.add_argument("--out", type=Path, default=Path("figures"))
    parser.add_argument("--report", type=Path, help="an existing REPORT.md to put the section in")
    args = parser.parse_args(argv)
    try:
        lines = write_difficulty(args.runs, args.out)
    except results.MissingResults as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.report is not None:
        if not args.report.is_file():
            print(f"error: {args.report}: no such report", file=sys.stderr)
            return 2
        difficulty.splice(args.report, lines)
        print(f"wrote its section into {args.report}", file=sys.stderr)
    return 0
