"""The paper's figures and a reproduction report, drawn from a sweep's results.

    python -m carryjax.figures runs/paper [--out figures]

Reads ``runs/<sweep>/`` as written by ``python -m carryjax.sweep`` and writes, into the
output folder, a PNG (150 dpi) and a PDF of each figure, ``paths_after.gif`` and
``REPORT.md``:

  fig5_bounds            discounted return vs episode, penalty vs clamp (easy)
  fig6_sampling_return   discounted return vs episode, random vs revised (hard)
  fig7_sampling_maxq     average max-Q vs episode, and max-Q minus the exact V*
  fig8_curriculum        easy stage of the curriculum; hard with curriculum; hard without
  fig9_actions           joint vs reduced actions: return vs episode; compute time per run
  fig10_paths_before     greedy paths of the untrained network, and the exact optimum
  fig11_paths_after      greedy paths of the trained network, and the exact optimum
  fig_greedy_fraction    greedy return / V*(start) vs environment steps, every arm

Every curve is the interquartile mean (IQM) over seeds with a 95% stratified-bootstrap
band (``carryjax.stats``); per-episode curves are first smoothed per seed by a trailing
moving average whose window the axis label states. A seed whose training went
non-finite (``failed_episode >= 0``) is left out of every figure and statistic, with a
printed note and a line in the report. Plotting lives here and nowhere else.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from collections.abc import Callable, Sequence
from io import BytesIO
from pathlib import Path
from typing import Any, NamedTuple

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from matplotlib.patches import Circle, Rectangle

from carryjax import config as C
from carryjax import io, stats

matplotlib.use("Agg")  # files only, never a window; pyplot picks its backend lazily

DPI = 150
# The ablations in the paper's order, with each one's arms as the paper lists them.
ABLATIONS = {
    "bounds": ("penalty", "clamp"),
    "sampling": ("random", "revised"),
    "curriculum": ("curriculum", "normal"),
    "actions": ("joint", "reduced"),
    "combined": ("combined",),
}
# Paper Sec. V-D, one seed on an i5-6200U laptop: seconds for the easy and hard stage.
PAPER_SECONDS = {"joint": (820.0, 5897.0), "reduced": (556.0, 3297.0)}
TOLERANCE = 0.10  # "differs little": the relative difference's interval within +-10%
CONVERGED = 0.8  # "converged": the moving-average return reaches 80% of V*(start)
MIN_RUNS = 3  # fewer runs per arm than this: no verdict (inconclusive)
PATH_SEEDS = 3  # seeds drawn in the path figures
REQUIRED = (
    "seeds",
    "failed_episode",
    "env_steps",
    "all_starts_success",
    "eval_greedy_fraction",
    "eval_env_steps",
    "final_greedy_fraction",
    "final_greedy_success",
    "final_greedy_steps",
    "final_optimal_steps",
    *(
        f"metrics_{k}"
        for k in ("discounted_return", "success", "mean_max_q", "mean_overestimation", "env_steps")
    ),
)


class MissingResults(RuntimeError):
    """The results directory is missing or incomplete; the message is one line."""


# --------------------------------------------------------------------------- loading


@dataclasses.dataclass
class ArmData:
    """One arm's results, its failed seeds already removed."""

    key: str  # directory name
    labels: list[tuple[str, str]]  # (ablation, label) pairs that name it
    config: C.TrainConfig
    run: dict  # run.json
    results: dict[str, np.ndarray]  # results.npz, rows = kept seeds
    kept: np.ndarray  # [S] bool, over the seeds in results.npz as written
    excluded: list[tuple[int, int]]  # (seed, episode where training went non-finite)
    v_start: np.ndarray  # [n_stages] exact V* at each stage's start
    color: str

    @property
    def seeds(self) -> np.ndarray:
        return self.results["seeds"]

    @property
    def stage_names(self) -> tuple[str, ...]:
        return {"easy": ("easy",), "hard": ("hard",), "curriculum": ("easy", "hard")}[
            self.config.schedule
        ]

    def stage_index(self, task: str) -> int:
        return self.stage_names.index(task)

    def stage_episodes(self, stage: int) -> slice:
        budgets = [s.episodes for s in self.config.stages]
        return slice(sum(budgets[:stage]), sum(budgets[: stage + 1]))

    def metric(self, name: str, stage: int) -> np.ndarray:
        """`[S, E_stage]` per-episode metric of one stage."""
        return self.results[f"metrics_{name}"][:, self.stage_episodes(stage)].astype(np.float64)

    def name(self, ablation: str | None = None) -> str:
        """The arm's label in ``ablation``, or every label it has, with its schedule."""
        if ablation is not None:
            for abl, label in self.labels:
                if abl == ablation:
                    return label
        labels = list(dict.fromkeys(label for _, label in self.labels)) or [self.key]
        task = " → ".join(self.stage_names)
        return f"{' = '.join(labels)} ({task})"


@dataclasses.dataclass
class Results:
    directory: Path
    summary: dict  # sweep.json
    arms: dict[str, ArmData]  # key -> arm

    def arm(self, ablation: str, label: str) -> ArmData | None:
        for abl in self.summary["ablations"]:
            if abl["name"] == ablation and label in abl["arms"]:
                return self.arms.get(abl["arms"][label])
        return None

    def pair(self, ablation: str) -> list[ArmData] | None:
        """The ablation's arms in the paper's order, or None if one is missing or empty."""
        arms = [self.arm(ablation, label) for label in ABLATIONS[ablation]]
        if any(a is None or len(a.seeds) == 0 for a in arms):
            return None
        return arms

    @property
    def excluded(self) -> list[tuple[str, int, int]]:
        return [(a.key, s, e) for a in self.arms.values() for s, e in a.excluded]


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        raise MissingResults(f"{path}: missing ({what})")
    return path


def load_results(directory: Path | str) -> Results:
    """Read a sweep's results; drop every seed whose training went non-finite.

    Raises:
      MissingResults: the directory, ``sweep.json`` or an arm's files are missing,
        unreadable or lack an array; one line naming it.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise MissingResults(f"{directory}: no such results directory (run carryjax.sweep first)")
    hint = "the sweep has not finished: rerun python -m carryjax.sweep"
    try:
        summary = io.load_json(_require(directory / "sweep.json", hint))
        for field in ("name", "seeds", "ablations", "arms", "groups"):
            if field not in summary:
                raise MissingResults(f"{directory / 'sweep.json'}: lacks {field!r}")
        arms: dict[str, ArmData] = {}
        palette = plt.get_cmap("tab10").colors
        for key in _arm_order(summary):
            arm_dir = directory / key
            run = io.load_json(_require(arm_dir / "run.json", hint))
            results = io.load_npz(_require(arm_dir / "results.npz", hint))
            for name in REQUIRED:
                if name not in results:
                    raise MissingResults(f"{arm_dir / 'results.npz'}: lacks {name!r}")
            _require(arm_dir / "params.npz", hint)
            config = C.apply_overrides(C.TrainConfig(), dict(run["overrides"]))
            failed = results["failed_episode"]
            kept = failed < 0
            excluded = [(int(s), int(e)) for s, e in zip(results["seeds"], failed, strict=True)]
            excluded = [(s, e) for s, e in excluded if e >= 0]
            for seed, episode in excluded:
                print(
                    f"note: excluding {key} seed {seed}: training went non-finite at "
                    f"episode {episode}",
                    file=sys.stderr,
                )
            n_seeds = len(results["seeds"])
            results = {
                k: (v[kept] if v.ndim and v.shape[0] == n_seeds else v) for k, v in results.items()
            }
            v_start = np.array([_v_start(config, stage) for stage in config.stages])
            arms[key] = ArmData(
                key=key,
                labels=[tuple(x) for x in summary["arms"][key]],
                config=config,
                run=run,
                results=results,
                kept=kept,
                excluded=excluded,
                v_start=v_start,
                color=palette[len(arms) % len(palette)],
            )
    except io.CorruptFileError as err:
        raise MissingResults(str(err)) from None
    except (KeyError, TypeError) as err:
        raise MissingResults(f"{directory}: malformed results ({err!r})") from None
    except C.ConfigError as err:
        raise MissingResults(f"{directory}: an arm's overrides no longer apply ({err})") from None
    return Results(directory, summary, arms)


_SOLUTIONS: dict[C.EnvConfig, Any] = {}


def exact_solution(config: C.TrainConfig):
    """``optimal.solve`` for a config's geometry (any stage: the start does not enter),
    on the clamped lattice as the trainer's V* is; cached, arms share geometries."""
    from carryjax import optimal

    key = dataclasses.replace(config.env, bounds="clamp", scale_obs=True)
    if key not in _SOLUTIONS:
        _SOLUTIONS[key] = optimal.solve(C.env_params(key, config.stages[0]))
    return _SOLUTIONS[key]


def _v_start(config: C.TrainConfig, stage: C.StageConfig) -> float:
    """Exact V* at a stage's start (the number ``train.make_spec`` measures against)."""
    from carryjax import optimal

    return float(optimal.value_at_start(exact_solution(config), C.env_params(config.env, stage)))


def _arm_order(summary: dict) -> list[str]:
    """Arm keys in the paper's ablation order, so every figure gives an arm one colour."""
    order = []
    by_name = {a["name"]: a for a in summary["ablations"]}
    names = [n for n in ABLATIONS if n in by_name] + [n for n in by_name if n not in ABLATIONS]
    for name in names:
        arms = by_name[name]["arms"]
        labels = [x for x in ABLATIONS.get(name, ()) if x in arms] + sorted(
            x for x in arms if x not in ABLATIONS.get(name, ())
        )
        order += [arms[label] for label in labels]
    order += list(summary["arms"])
    return list(dict.fromkeys(order))


# ---------------------------------------------------------------------------- helpers


def smoothing_window(n_episodes: int) -> int:
    """Moving-average window of a stage's curves: 5% of its episodes, 1 to 50."""
    return int(max(1, min(50, n_episodes // 20)))


def _save(fig, out: Path, name: str) -> None:
    for ext in ("png", "pdf"):
        buffer = BytesIO()
        metadata = {"CreationDate": None} if ext == "pdf" else {}
        fig.savefig(buffer, format=ext, dpi=DPI, bbox_inches="tight", metadata=metadata)
        io.atomic_write_bytes(out / f"{name}.{ext}", buffer.getvalue())
    plt.close(fig)
    print(f"wrote {out / name}.png and .pdf", file=sys.stderr)


def _band(ax, x: np.ndarray, runs: np.ndarray, *, color, label: str, seed: int = 0) -> None:
    """IQM over runs `[S, T]` at each x `[T]`, with its 95% bootstrap band."""
    band = stats.iqm_band(runs, seed=seed)
    n = runs.shape[0]
    ax.plot(x, band.point, color=color, lw=1.6, label=f"{label} (n={n})")
    ax.fill_between(x, band.lo, band.hi, color=color, alpha=0.25, lw=0)


def _episode_curve(ax, arm: ArmData, metric: str, stage: int, label: str) -> int:
    """Smoothed per-episode IQM curve of one stage; returns the window used."""
    values = arm.metric(metric, stage)
    window = smoothing_window(values.shape[1])
    smooth = stats.moving_average(values, window)
    episodes = np.arange(1, values.shape[1] + 1)
    _band(ax, episodes, smooth, color=arm.color, label=label)
    return window


def _v_star_line(ax, arm: ArmData, stage: int, label: bool = True) -> None:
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
    res: Results, out: Path, name: str, ablation: str, task: str, title: str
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


def fig5_bounds(res: Results, out: Path) -> bool:
    title = "Fig. 5: map bounds, easy task (IQM, 95% CI)"
    return _return_figure(res, out, "fig5_bounds", "bounds", "easy", title)


def fig6_sampling_return(res: Results, out: Path) -> bool:
    title = "Fig. 6: minibatch sampling, hard task (IQM, 95% CI)"
    return _return_figure(res, out, "fig6_sampling_return", "sampling", "hard", title)


def fig7_sampling_maxq(res: Results, out: Path) -> bool:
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
    ax_o.set_title("(b) overestimation against the exact V*")
    for ax in (ax_q, ax_o):
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle("Fig. 7: minibatch sampling, hard task (IQM over seeds, 95% CI)")
    _save(fig, out, "fig7_sampling_maxq")
    return True


def fig8_curriculum(res: Results, out: Path) -> bool:
    arms = res.pair("curriculum")
    if arms is None:
        _skip("fig8_curriculum", "the sweep has no complete curriculum ablation")
        return False
    curriculum, normal = arms
    if curriculum.stage_names != ("easy", "hard"):
        _skip("fig8_curriculum", "the curriculum arm does not run easy then hard")
        return False
    fig = plt.figure(figsize=(11.5, 7.6), layout="constrained")
    grid = fig.add_gridspec(2, 2)
    ax_easy = fig.add_subplot(grid[0, :])
    ax_cur = fig.add_subplot(grid[1, 0])
    ax_norm = fig.add_subplot(grid[1, 1], sharey=ax_cur)
    panels = (
        (ax_easy, curriculum, 0, "(a) curriculum: easy stage"),
        (ax_cur, curriculum, 1, "(b) curriculum: hard stage, from the easy-trained weights"),
        (ax_norm, normal, normal.stage_index("hard"), "(c) normal: hard task from scratch"),
    )
    for ax, arm, stage, title in panels:
        window = _episode_curve(ax, arm, "discounted_return", stage, arm.name("curriculum"))
        _v_star_line(ax, arm, stage)
        _return_axes(ax, window, title)
    fig.suptitle("Fig. 8: curriculum vs normal learning (IQM over seeds, 95% CI)")
    _save(fig, out, "fig8_curriculum")
    return True


def compute_seconds(arm: ArmData) -> np.ndarray:
    """Comparable compute time of each run, `[S, n_stages]` seconds per stage.

    Arms run in groups of different sizes, so a run's own wall clock is not comparable
    across groups. The cost of one run-step of the arm's program is the group's run time
    over the run-steps it computed (``lane_steps``, idle lanes of busy tiles included);
    a run's compute time is that cost times the run's steps (environment steps
    / n_envs) in each stage.
    """
    group = arm.run["group"]
    per_step = group["run_seconds"] / max(group["lane_steps"], 1)
    steps = arm.results["metrics_env_steps"].astype(np.float64)
    ends = [steps[:, arm.stage_episodes(i).stop - 1] for i in range(len(arm.stage_names))]
    ends[-1] = arm.results["env_steps"].astype(np.float64)  # a run may step past its last episode
    per_stage = np.diff(np.stack([np.zeros_like(ends[0])] + ends, axis=1), axis=1)
    return per_step * per_stage / arm.config.n_envs


def fig9_actions(res: Results, out: Path) -> bool:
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
            window = _episode_curve(ax, arm, "discounted_return", stage, arm.name("actions"))
            _v_star_line(ax, arm, stage, label=False)
        _return_axes(ax, window, f"({'ab'[stage]}) {task} stage (dashed: V*(start))")
    ax = axes[2]
    width = 0.38
    for i, arm in enumerate(arms):
        seconds = compute_seconds(arm)
        ci = [stats.iqm_ci(seconds[:, s]) for s in range(2)]
        x = np.arange(2) + (i - 0.5) * width
        point = np.array([c.point for c in ci])
        err = np.array([[c.point - c.lo for c in ci], [c.hi - c.point for c in ci]])
        ax.bar(x, point, width, color=arm.color, label=arm.name("actions"))
        ax.errorbar(x, point, yerr=err, fmt="none", ecolor="k", capsize=3, lw=1)
    ax.set_ylim(0, 1.45 * ax.get_ylim()[1])  # room for the paper's numbers and the legend
    ax.set_xticks(np.arange(2), ["easy stage", "hard stage"])
    ax.set_ylabel("compute time per run (s)")
    ax.set_title("(c) compute time per run (IQM, 95% CI)")
    paper = ", ".join(f"{label} {e:.0f} + {h:.0f} s" for label, (e, h) in PAPER_SECONDS.items())
    ours = [stats.iqm(compute_seconds(a).sum(axis=1)) for a in arms]
    paper_ratio = sum(PAPER_SECONDS["reduced"]) / sum(PAPER_SECONDS["joint"])
    ratio = f"reduced / joint, both stages: ours {ours[1] / ours[0]:.2f}, paper {paper_ratio:.2f}"
    ax.text(
        0.02, 0.97, f"paper (1 seed, laptop):\n{paper}\n{ratio}", transform=ax.transAxes,
        va="top", fontsize=8, bbox={"fc": "white", "ec": "0.7"},
    )  # fmt: skip
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Fig. 9: joint (25) vs reduced (10) actions, with curriculum (IQM, 95% CI)")
    _save(fig, out, "fig9_actions")
    return True


def fig_greedy_fraction(res: Results, out: Path) -> bool:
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
        "(IQM over seeds, 95% CI)"
    )
    _save(fig, out, "fig_greedy_fraction")
    return True


def _greedy_fraction_runs(arm: ArmData, points: int = 200) -> tuple[np.ndarray, np.ndarray]:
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


# ------------------------------------------------------------------------------ paths


class Path2D(NamedTuple):
    cells: np.ndarray  # (T + 1, 2, 2) int cells until success or the first repeated state
    steps: int  # steps to success, -1 if the greedy policy never gets there
    loops: bool  # the policy revisits a state (a deterministic greedy policy then cycles)
    discounted_return: float  # of the whole rollout (``horizon`` steps at most)


def greedy_path(q_table, env_params, horizon: int) -> Path2D:
    """Greedy path of a Q table `[nx, ny, nx, ny, A]` from ``env_params.start``."""
    from carryjax import optimal

    rollout = optimal.greedy_rollout(q_table, env_params, horizon=horizon)
    cells = np.asarray(rollout.cells)
    steps = int(rollout.steps)
    ret = float(rollout.discounted_return)
    if steps >= 0:
        return Path2D(cells[: steps + 1], steps, False, ret)
    seen: set[bytes] = set()
    for t, c in enumerate(cells):
        if c.tobytes() in seen:
            return Path2D(cells[: t + 1], -1, True, ret)
        seen.add(c.tobytes())
    return Path2D(cells, -1, False, ret)


def network_q_table(trainer, env_params) -> Callable[[Any], Any]:
    """Jitted ``params -> Q`` of the trainer's network over every clamped lattice state,
    `[nx, ny, nx, ny, A]`."""
    import jax

    from carryjax import env as E
    from carryjax import optimal

    obs = jax.vmap(E.observation, (0, None))(optimal.all_cells(env_params), env_params)

    @jax.jit
    def table(params):
        q = trainer.network.apply(params, obs)
        return q.reshape(env_params.lattice_shape + (q.shape[-1],))

    return table


def _path_arm(res: Results) -> ArmData | None:
    """The headline arm (combined, else curriculum, else any) with a hard stage, clamped
    bounds (the Q table covers the map only) and a usable seed."""
    usable = lambda a: (
        a is not None and len(a.seeds) > 0 and "hard" in a.stage_names
        and a.config.env.bounds == "clamp"
    )  # fmt: skip
    preferred = [res.arm("combined", "combined"), res.arm("curriculum", "curriculum")]
    return next((a for a in [*preferred, *res.arms.values()] if usable(a)), None)


@dataclasses.dataclass
class PathSet:
    arm: ArmData
    env_params: Any
    before: list[tuple[int, Path2D]]  # (seed, path) of the untrained network
    after: list[tuple[int, Path2D]]  # (seed, path) of the trained network
    optimal: Path2D
    before_fraction: np.ndarray  # [S] greedy return / V*(hard start), untrained
    after_fraction: np.ndarray  # [S] the same, trained (from results.npz)


def compute_paths(res: Results) -> PathSet | None:
    """Greedy paths from the hard start, before and after training, and the optimum."""
    import jax
    from flax import traverse_util

    from carryjax.train import make_spec, make_train

    arm = _path_arm(res)
    if arm is None:
        return None
    config = arm.config
    stage = arm.stage_index("hard")
    env_params = C.env_params(config.env, config.hard)
    trainer = make_train(config)
    spec = make_spec(config)
    q_table = network_q_table(trainer, env_params)
    # fit() keys run ``seed`` with PRNGKey(seed) and ``init`` splits it: the same weights.
    keys = jax.numpy.stack([jax.random.PRNGKey(int(seed)) for seed in arm.seeds])
    untrained = jax.jit(jax.vmap(lambda key: trainer.init(key, spec).params))(keys)
    flat = io.load_npz(res.directory / arm.key / "params.npz")
    trained = traverse_util.unflatten_dict({k: v[arm.kept] for k, v in flat.items()}, sep="/")
    horizon = config.eval_horizon
    n, drawn = len(arm.seeds), min(PATH_SEEDS, len(arm.seeds))
    pick = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    before = [greedy_path(q_table(pick(untrained, i)), env_params, horizon) for i in range(n)]
    after = [greedy_path(q_table(pick(trained, i)), env_params, horizon) for i in range(drawn)]
    seeds = [int(s) for s in arm.seeds[:drawn]]
    best = greedy_path(exact_solution(config).q, env_params, horizon)
    return PathSet(
        arm=arm,
        env_params=env_params,
        before=list(zip(seeds, before[:drawn], strict=True)),
        after=list(zip(seeds, after, strict=True)),
        optimal=best,
        before_fraction=np.array([p.discounted_return for p in before]) / arm.v_start[stage],
        after_fraction=arm.results["final_greedy_fraction"][:, stage].astype(np.float64),
    )


def _draw_map(ax, config: C.TrainConfig) -> None:
    e = config.env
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
    pad = 0.4
    ax.set_xlim(-pad, e.width + pad)
    ax.set_ylim(-pad, e.height + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (map units)")
    ax.set_ylabel("y (map units)")


ROBOT_COLORS = ("tab:blue", "tab:orange")


def _draw_path(ax, path: Path2D, config: C.TrainConfig, snapshots: int = 6) -> None:
    xy = path.cells.astype(np.float64) * config.env.cell  # (T + 1, 2, 2)
    for r, color in enumerate(ROBOT_COLORS):
        ax.plot(xy[:, r, 0], xy[:, r, 1], color=color, lw=1.4, alpha=0.9,
                label=f"robot {r + 1} path")  # fmt: skip
    times = np.unique(np.linspace(0, len(xy) - 1, min(snapshots, len(xy))).round().astype(int))
    for k, t in enumerate(times):
        alpha = 0.35 + 0.65 * (k + 1) / len(times)
        sep = np.linalg.norm(xy[t, 0] - xy[t, 1])
        bar = "tab:red" if sep > config.env.max_separation else "k"
        ax.plot(xy[t, :, 0], xy[t, :, 1], color=bar, lw=3.5, alpha=alpha, solid_capstyle="round",
                label="carried object" if k == 0 else None)  # fmt: skip
        for r, (color, marker) in enumerate(zip(ROBOT_COLORS, "os", strict=True)):
            ax.plot(xy[t, r, 0], xy[t, r, 1], marker=marker, color=color, ms=7, alpha=alpha,
                    mec="k", ls="none")  # fmt: skip
    ax.annotate("start", xy[0].mean(axis=0), textcoords="offset points", xytext=(-28, -14),
                fontsize=8)  # fmt: skip


def _path_title(what: str, path: Path2D) -> str:
    if path.steps >= 0:
        return f"{what}: reaches the target in {path.steps} steps"
    if path.loops:
        return f"{what}: loops after {len(path.cells) - 1} steps, never reaches"
    return f"{what}: does not reach in {len(path.cells) - 1} steps"


def fig_paths(paths: PathSet, out: Path, when: str) -> None:
    """fig10_paths_before / fig11_paths_after: seeds' greedy paths and the exact optimum."""
    runs = paths.before if when == "before" else paths.after
    config = paths.arm.config
    n = len(runs) + 1
    fig, axes = plt.subplots(1, n, figsize=(4.3 * n, 4.8), layout="constrained")
    for ax, (seed, path) in zip(axes, runs, strict=False):
        _draw_map(ax, config)
        _draw_path(ax, path, config)
        ax.set_title(_path_title(f"seed {seed}", path), fontsize=9)
    _draw_map(axes[-1], config)
    _draw_path(axes[-1], paths.optimal, config)
    axes[-1].set_title(_path_title("exact optimum (value iteration)", paths.optimal), fontsize=9)
    handles, labels = axes[-1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8)
    number, stage_text = (10, "before training") if when == "before" else (11, "after training")
    fig.suptitle(
        f"Fig. {number}: greedy paths {stage_text}, hard start, arm {paths.arm.name()}\n"
        "bar: the carried object at a few steps (red: robots farther apart than the limit)"
    )
    _save(fig, out, f"fig{number}_paths_{when}")


def paths_gif(paths: PathSet, out: Path, fps: int = 3) -> None:
    """paths_after.gif: the first trained seed's pair moving along its greedy path."""
    seed, path = paths.after[0]
    config = paths.arm.config
    xy = path.cells.astype(np.float64) * config.env.cell
    fig, ax = plt.subplots(figsize=(5, 5.2))
    _draw_map(ax, config)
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
        bar.set_color("tab:red" if sep > config.env.max_separation else "k")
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


# ----------------------------------------------------------------------------- claims


class Claim(NamedTuple):
    id: str
    ablation: str
    paper: str  # the paper's statement
    metric: str  # the metric, precisely
    a: str  # the difference is a - b
    b: str
    direction: int  # +1: the paper says a > b; -1: a < b; 0: a and b differ little
    figure: str
    per_run: Callable[[ArmData], list[np.ndarray]]  # one array [S] per stratum (stage)


def _last(values: np.ndarray, fraction: float) -> np.ndarray:
    n = values.shape[1]
    return values[:, n - max(1, int(round(fraction * n))) :]


def _normalized_return(arm: ArmData, task: str) -> np.ndarray:
    """`[S, E]` discounted return of each episode of ``task`` over the exact V*(start)."""
    stage = arm.stage_index(task)
    return arm.metric("discounted_return", stage) / arm.v_start[stage]


def _final_return(task: str) -> Callable[[ArmData], list[np.ndarray]]:
    def f(arm: ArmData) -> list[np.ndarray]:
        return [_last(_normalized_return(arm, task), 0.10).mean(axis=1)]

    return f


def _episodes_to_converge(task: str) -> Callable[[ArmData], list[np.ndarray]]:
    def f(arm: ArmData) -> list[np.ndarray]:
        ret = _normalized_return(arm, task)
        return [stats.first_reaching(ret, CONVERGED, smoothing_window(ret.shape[1]))]

    return f


def _fluctuation(tasks: Sequence[str]) -> Callable[[ArmData], list[np.ndarray]]:
    def f(arm: ArmData) -> list[np.ndarray]:
        return [_last(_normalized_return(arm, task), 0.5).std(axis=1) for task in tasks]

    return f


def _mean_max_q(arm: ArmData) -> list[np.ndarray]:
    return [_last(arm.metric("mean_max_q", arm.stage_index("hard")), 0.5).mean(axis=1)]


def _compute_total(arm: ArmData) -> list[np.ndarray]:
    return [compute_seconds(arm).sum(axis=1)]


_FLUCT = (
    "per seed, the standard deviation of the discounted return over the last half of "
    "the {stage}'s episodes, divided by V*(start) (a fraction of the optimum)"
)
_CONVERGE = (
    "episodes until the moving average (window: 5% of the stage's episodes, full windows "
    f"only) of the discounted return over V*(start) first reaches {CONVERGED}; a seed that "
    "never does counts as the stage's episode budget"
)
CLAIMS = (
    Claim(
        "bounds-converge",
        "bounds",
        "penalty reward does not converge; constrained action does",
        "per seed, the mean over the last 10% of the easy-task episodes of the discounted "
        "return over V*(start) (ε-greedy training episodes; 1 = optimal)",
        "clamp",
        "penalty",
        +1,
        "fig5_bounds",
        _final_return("easy"),
    ),
    Claim(
        "bounds-fast",
        "bounds",
        "constrained action converges fast (faster than penalty)",
        _CONVERGE,
        "clamp",
        "penalty",
        -1,
        "fig5_bounds",
        _episodes_to_converge("easy"),
    ),
    Claim(
        "sampling-stable",
        "sampling",
        "revised sampling is more stable in discounted return",
        "fluctuation: " + _FLUCT.format(stage="hard task"),
        "revised",
        "random",
        -1,
        "fig6_sampling_return",
        _fluctuation(["hard"]),
    ),
    Claim(
        "sampling-maxq",
        "sampling",
        "average max-Q differs little between the two",
        "per seed, the mean over the last half of the hard-task episodes of the episode's "
        "average of max_a Q(s, a); compared as the relative difference "
        f"(IQM_revised − IQM_random) / |IQM_random|, within ±{TOLERANCE:.0%}",
        "revised",
        "random",
        0,
        "fig7_sampling_maxq",
        _mean_max_q,
    ),
    Claim(
        "curriculum-fast",
        "curriculum",
        "curriculum learning converges faster",
        "hard-stage " + _CONVERGE + " (the curriculum's easy-stage episodes are not "
        "counted, as in the paper's Fig. 8)",
        "curriculum",
        "normal",
        -1,
        "fig8_curriculum",
        _episodes_to_converge("hard"),
    ),
    Claim(
        "curriculum-stable",
        "curriculum",
        "curriculum learning converges more stably",
        "fluctuation: " + _FLUCT.format(stage="hard stage"),
        "curriculum",
        "normal",
        -1,
        "fig8_curriculum",
        _fluctuation(["hard"]),
    ),
    Claim(
        "actions-time",
        "actions",
        "reduced actions are faster in wall time (paper: 556 + 3297 s vs 820 + 5897 s)",
        "compute time per run, both stages: the group's run seconds / the run-steps it "
        "computed (idle lanes of its busy tiles included), times the run's steps (arms run "
        "in groups of different sizes, so a run's own wall clock is not comparable)",
        "reduced",
        "joint",
        -1,
        "fig9_actions",
        _compute_total,
    ),
    Claim(
        "actions-fluctuate",
        "actions",
        "reduced actions make the return fluctuate more",
        "fluctuation: " + _FLUCT.format(stage="stage") + "; both stages, each a stratum",
        "reduced",
        "joint",
        +1,
        "fig9_actions",
        _fluctuation(["easy", "hard"]),
    ),
)
PATH_CLAIM = Claim(
    "paths",
    "paths",
    "before training the robots move meaninglessly; after it they reach the target (Fig. 10, 11)",
    "greedy discounted return from the hard start / V*(start), of the trained network vs "
    "the same seed's untrained network",
    "after",
    "before",
    +1,
    "fig11_paths_after",
    lambda arm: [],
)


class Row(NamedTuple):
    claim: Claim
    a: stats.Interval | None
    b: stats.Interval | None
    diff: stats.Interval | None
    n: tuple[int, int]
    verdict: str


def verdict(diff: stats.Interval, direction: int, n: tuple[int, int]) -> str:
    """The report's rule (see ``VERDICT_RULE``)."""
    lo, hi = float(diff.lo), float(diff.hi)
    if min(n) < MIN_RUNS or not (np.isfinite(lo) and np.isfinite(hi)):
        return "inconclusive"
    if direction == 0:
        if -TOLERANCE <= lo and hi <= TOLERANCE:
            return "reproduced"
        if lo > TOLERANCE or hi < -TOLERANCE:
            return "not reproduced"
        return "inconclusive"
    lo, hi = sorted((direction * lo, direction * hi))
    if lo > 0:
        return "reproduced"
    if hi < 0:
        return "not reproduced"
    return "inconclusive"


VERDICT_RULE = f"""\
Each claim compares two arms on a per-run metric. The arms' values are summarised by
their interquartile mean (IQM) over seeds; the 95% interval of the *difference* of
the two IQMs comes from rliable's stratified percentile bootstrap ({stats.REPS}
resamples: each arm's seeds — and, where a metric spans two stages, each stage's
seeds — are resampled with replacement on their own).

* **Direction claims** ("A is more stable / faster / higher than B"):
  **reproduced** if the interval of IQM(A) − IQM(B) excludes 0 in the paper's
  direction; **not reproduced** if it excludes 0 in the opposite direction;
  **inconclusive** if it contains 0.
* **"Differs little" claims**: on the relative difference
  (IQM(A) − IQM(B)) / |IQM(B)|: **reproduced** if its interval lies within
  ±{TOLERANCE:.0%}; **not reproduced** if it lies wholly outside (above +{TOLERANCE:.0%}
  or below −{TOLERANCE:.0%}); **inconclusive** otherwise.
* An arm with fewer than {MIN_RUNS} usable seeds gives **inconclusive**, whatever the
  interval (a bootstrap over one or two seeds has no spread to speak of). With few
  seeds the percentile interval is also somewhat too narrow: read small effects warily.
"""


def evaluate_claims(res: Results, paths: PathSet | None) -> list[Row]:
    rows = []
    for claim in CLAIMS:
        arms = res.pair(claim.ablation)
        if arms is None:
            rows.append(Row(claim, None, None, None, (0, 0), "inconclusive"))
            continue
        by_label = {arm.name(claim.ablation): arm for arm in arms}
        a = claim.per_run(by_label[claim.a])
        b = claim.per_run(by_label[claim.b])
        rows.append(_row(claim, a, b))
    if paths is None:
        rows.append(Row(PATH_CLAIM, None, None, None, (0, 0), "inconclusive"))
    else:
        rows.append(_row(PATH_CLAIM, [paths.after_fraction], [paths.before_fraction]))
    return rows


def _row(claim: Claim, a: list[np.ndarray], b: list[np.ndarray]) -> Row:
    diff = stats.difference_ci(a, b, relative=claim.direction == 0)
    n = (min(len(x) for x in a), min(len(x) for x in b))
    return Row(
        claim, stats.pooled_iqm_ci(a), stats.pooled_iqm_ci(b), diff, n,
        verdict(diff, claim.direction, n),
    )  # fmt: skip


# ----------------------------------------------------------------------------- report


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


DIRECTION_TEXT = {+1: "paper: A > B", -1: "paper: A < B", 0: f"paper: within ±{TOLERANCE:.0%}"}


def write_report(
    res: Results, rows: list[Row], drawn: list[str], out: Path, paths: PathSet | None
) -> Path:
    s = res.summary
    machine = s.get("machine", {})
    versions = s.get("versions", {})
    groups = s.get("groups", [])
    group_wall = sum(g.get("wall_seconds", 0.0) for g in groups)
    compile_s = sum(g.get("compile_seconds", 0.0) for g in groups)
    run_s = sum(g.get("run_seconds", 0.0) for g in groups)
    n_seeds = len(s["seeds"])
    lines = [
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
        "## Verdict rule",
        "",
        VERDICT_RULE,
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
    lines += [
        "",
        f"{counts['reproduced']} of {len(rows)} claims reproduced, "
        f"{counts['not reproduced']} not reproduced, "
        f"{len(rows) - sum(counts.values())} inconclusive.",
        "",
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
        seconds = stats.iqm_ci(compute_seconds(arm).sum(axis=1))
        lines.append(
            f"| {arm.name()} | {' → '.join(arm.stage_names)} | {n} | {_ci(frac)} | "
            f"{success}/{n} seeds | {_ci(starts)} | {_ci(seconds)} |"
        )
    lines += ["", "## Caveats", ""] + _caveats(res)
    lines += ["", "## Excluded runs", ""]
    if res.excluded:
        lines.append("Left out of every figure and statistic (training went non-finite):")
        lines.append("")
        lines += [f"- excluded: `{k}` seed {s_}, non-finite at episode {e}" for k, s_, e in
                  res.excluded]  # fmt: skip
    else:
        lines.append("None: every run's loss and weights stayed finite.")
    lines += ["", "## Figures", ""]
    captions = {
        "fig5_bounds": "discounted return vs episode, penalty vs clamp, easy task",
        "fig6_sampling_return": "discounted return vs episode, random vs revised, hard task",
        "fig7_sampling_maxq": "average max-Q vs episode, and max-Q − exact V* (overestimation)",
        "fig8_curriculum": "easy stage of the curriculum; hard with curriculum; hard without",
        "fig9_actions": "joint vs reduced actions: return per stage; compute time per run",
        "fig10_paths_before": "greedy paths of the untrained network from the hard start",
        "fig11_paths_after": "greedy paths of the trained network from the hard start",
        "fig_greedy_fraction": "greedy return / V*(start) vs environment steps, every arm",
    }
    for name in drawn:
        lines.append(f"- [{name}]({name}.png) ([pdf]({name}.pdf)): {captions.get(name, '')}")
    if paths is not None:
        lines.append("- [paths_after.gif](paths_after.gif): the trained pair moving")
    lines += [
        "",
        f"Curves: IQM over seeds of each seed's trailing moving average (window: 5% of the "
        f"stage's episodes, 1 to 50; stated on each axis), band: pointwise 95% stratified "
        f"bootstrap. Paths: arm {paths.arm.name() if paths else 'n/a'}, first "
        f"{PATH_SEEDS} seeds, greedy actions on the tabulated network Q, drawn until the "
        "target or the first repeated state (a greedy policy then loops).",
        "",
    ]
    path = out / "REPORT.md"
    io.atomic_write_bytes(path, "\n".join(lines).encode())
    print(f"wrote {path}", file=sys.stderr)
    return path


def _caveats(res: Results) -> list[str]:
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


# ------------------------------------------------------------------------------- main


def make_figures(directory: Path | str, out: Path | str = "figures") -> list[Row]:
    """Draw every figure and write REPORT.md; returns the claims' rows."""
    res = load_results(directory)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    drawn = []
    for fig in (
        fig5_bounds, fig6_sampling_return, fig7_sampling_maxq, fig8_curriculum, fig9_actions,
    ):  # fmt: skip
        if fig(res, out):
            drawn.append(fig.__name__)
    paths = compute_paths(res)
    if paths is None:
        _skip("fig10/fig11 paths", "no arm with a hard stage and a usable seed")
    else:
        fig_paths(paths, out, "before")
        fig_paths(paths, out, "after")
        paths_gif(paths, out)
        drawn += ["fig10_paths_before", "fig11_paths_after"]
    if fig_greedy_fraction(res, out):
        drawn.append("fig_greedy_fraction")
    rows = evaluate_claims(res, paths)
    write_report(res, rows, drawn, out, paths)
    return rows


def bench_chart(report: dict[str, Any], path: Path) -> None:
    """``make bench``'s bar chart: env steps/s and updates/s (log scale), from the report
    ``carryjax.bench`` writes, as an atomically written PNG."""
    fig, (ax_env, ax_train) = plt.subplots(1, 2, figsize=(13, 4.8), width_ratios=(1, 1.6))
    env_rows = report["env_steps"]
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
    for r in report["train"]:
        labels.append(f"carryjax\n{r['seeds']} seed{'s' * (r['seeds'] > 1)}\n{r['devices']} dev")
        values.append(r["updates_per_s"])
        colors.append("tab:blue")
    peer_colors = {"numpy": "tab:gray", "rejax": "tab:orange", "sb3": "tab:green"}
    for name, p in report["peers"].items():
        if "updates_per_s" in p:
            n, k = p["processes_n"], p["seeds_per_process"]
            labels.append(f"{name.split('_')[0]}\n{n} proc x\n{k} seed{'s' * (k > 1)}")
            values.append(p["updates_per_s"])
            colors.append(peer_colors.get(name.split("_")[0], "tab:red"))
    bars = ax_train.bar(labels, values, color=colors)
    ax_train.bar_label(bars, labels=[f"{v:,.0f}" for v in values], fontsize=7)
    products = report.get("flops", {}).get("products_alone")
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
    m = report["machine"]
    fig.suptitle(f"{m['cpu_model']}, {m['cores']} cores", fontsize=9)
    fig.tight_layout()
    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    io.atomic_write_bytes(path, buffer.getvalue())


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax.figures",
        description="Draw the paper's figures and REPORT.md from a sweep's results.",
    )
    parser.add_argument("results", type=Path, help="a sweep's results, e.g. runs/paper")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="default: figures/")
    args = parser.parse_args(argv)
    try:
        rows = make_figures(args.results, args.out)
    except MissingResults as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for row in rows:
        print(f"{row.claim.id:18s} {row.verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
