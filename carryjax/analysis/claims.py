"""The paper's claims (Sec. V-VI), the per-run metric each is judged on, and the verdict.

Each ``Claim`` states the paper's direction and a margin, the smallest difference that
matters, in the claim's own units, fixed here before any data. ``evaluate_claims``
measures both sides (``Side``: per-run values `[S]` or `[S, stage]`, seeds, censored
runs), bootstraps the difference of their IQMs (paired where the arms share seeds,
``carryjax.analysis.stats``) and reads it by ``verdict``; Holm's correction across the family
gives each claim an adjusted verdict beside the raw one (rule: ``VERDICT_RULE``). A
claim whose arms the sweep did not run (a sweep of some of the ablations) reads
``NOT_RUN``, raw and adjusted, outside Holm's family. A claim on a spread
(``Claim.log_ratio``) is judged on the logs of its per-run values, its margin a log
ratio; ``Claim.primary`` marks the paper's headline statements (the report shows them
apart from the secondary ones; one family all the same).
"""

from __future__ import annotations

import contextlib
import contextvars
import time
from collections.abc import Callable, Iterator, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from carryjax.analysis import paths, stats
from carryjax.learn import config, runspec, train
from carryjax.run import io, results

ALPHA = stats.ALPHA  # 95% intervals; the family-wise level of the adjusted verdicts
CLAIM_REPS = 10_000  # resamples per claim: p-values down to 1e-4 for Holm's smallest level
CONVERGED = 0.9  # greedy return / V*(start) that counts as converged (about 5 steps late)
RUN_OF_EVALS = 3  # converged: this many evaluations in a row at CONVERGED (or all left)
MIN_RUNS = 3  # fewer runs per arm than this: no verdict (inconclusive)
# The paper's "after 400 episodes for easy task and 2500 episodes for hard task" (Sec. V-D),
# as fractions of its budgets (500 and 3,000), so they scale with a sweep's budgets.
SETTLED = {"easy": 400 / 500, "hard": 2_500 / 3_000}
# The rise of a curve (sampling-maxq-rise): the share of its own late level it rises to.
RISE = 0.9
# A spread's margin on the log scale (a ratio scale): A's spread a quarter above B's, or
# a fifth below (log(1.25) = -log(0.8)).
SPREAD_MARGIN = float(np.log(1.25))
# The key suffix of the unvectorised step timings in ``step_timing``'s dict.
SINGLE = "/single"
VERDICTS = ("reproduced", "no meaningful effect", "opposite", "inconclusive")
# The verdict of a claim whose arms the sweep did not run: no test, outside Holm's family.
NOT_RUN = "not run"


def smoothing_window(n_episodes: int) -> int:
    """Moving-average window of a stage's curves: 5% of its episodes, 1 to 50."""
    return int(max(1, min(50, n_episodes // 20)))


def compute_seconds(arm: results.ArmData) -> np.ndarray:
    """Compute time of each run as the sweep ran it, `[S, n_stages]` seconds per stage:
    the group's run time over the run-steps it computed (``lane_steps``, idle lanes
    included) times the run's steps (env steps / n_envs) in each stage. Not a controlled
    comparison across groups (``step_timing`` is)."""
    group = arm.run["group"]
    per_step = group["run_seconds"] / max(group["lane_steps"], 1)
    return per_step * _stage_steps(arm) / arm.config.n_envs


def _stage_steps(arm: results.ArmData) -> np.ndarray:
    """`[S, n_stages]` environment steps of each run in each stage."""
    if arm.step_budgets:  # a stage may end mid-episode: its env steps as recorded
        return arm.results["stage_env_steps"].astype(np.float64)
    steps = arm.results["metrics_env_steps"].astype(np.float64)
    ends = [steps[:, arm.stage_episodes(i).stop - 1] for i in range(len(arm.stage_names))]
    ends[-1] = arm.results["env_steps"].astype(np.float64)  # a run may step past its last episode
    return np.diff(np.stack([np.zeros_like(ends[0])] + ends, axis=1), axis=1)


# ----------------------------------------------------------------------- per-run metrics


class Side(NamedTuple):
    """One side of a claim: an arm's per-run values, or a fixed reference."""

    label: str
    values: np.ndarray | None  # [S] or [S, k] per-run values; None: the reference
    seeds: np.ndarray  # [S]
    censored: np.ndarray | None = None  # [S] bool: never reached (value = its budget)
    reference: float = 0.0  # the value compared with, when ``values`` is None


class Context(NamedTuple):
    """What the claims need beyond the sweep's arrays, computed by the figures command."""

    paths: paths.PathSet | None = None
    constraints: dict | None = None  # paths.constraint_counts(res)
    timing: dict | None = None  # step_timing(...): label -> [R] seconds per run-step


def _real_evals(arm: results.ArmData) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per seed, the env steps `[C_i]` and final-task greedy return / V* `[C_i]` of its
    real evaluations (those after a run ended repeat its last step count: dropped)."""
    steps = arm.results["eval_env_steps"].astype(np.float64)
    frac = arm.results["eval_greedy_fraction"][..., len(arm.stage_names) - 1].astype(np.float64)
    keep = [np.concatenate([[True], np.diff(x) > 0]) for x in steps]
    return [x[k] for x, k in zip(steps, keep, strict=True)], [
        y[k] for y, k in zip(frac, keep, strict=True)
    ]


_THRESHOLD = contextvars.ContextVar("converged", default=CONVERGED)


@contextlib.contextmanager
def converged_threshold(value: float) -> Iterator[None]:
    """Within the block, a run counts as converged at ``value`` of V* instead of
    ``CONVERGED`` (the sensitivity of a verdict to its threshold)."""
    if not 0.0 < value <= 1.0:
        raise ValueError(f"threshold={value} must be in (0, 1]")
    token = _THRESHOLD.set(float(value))
    try:
        yield
    finally:
        _THRESHOLD.reset(token)


def threshold() -> float:
    """The greedy return / V* that counts as converged here (``CONVERGED`` unless set by
    ``converged_threshold``)."""
    return _THRESHOLD.get()


def converged_at(frac: np.ndarray) -> int:
    """Index of the first evaluation from which ``RUN_OF_EVALS`` in a row (or all that are
    left) reach the threshold (``threshold()``); -1 if none does."""
    hit = np.asarray(frac) >= threshold()
    for c in range(len(hit)):
        if hit[c : c + RUN_OF_EVALS].all():
            return c
    return -1


def greedy_time(arm: results.ArmData, unit: str) -> tuple[np.ndarray, np.ndarray]:
    """`[S]` env steps (``unit="steps"``) or episodes (``"episodes"``), both stages
    counted, until the greedy policy converges from the final task's start, and `[S]`
    censored: never converged, valued at the run's total (a lower bound)."""
    steps, frac = _real_evals(arm)
    ends = arm.results["metrics_env_steps"].astype(np.float64)  # [S, E] at each episode's end
    out, censored = [], []
    for i, (x, y) in enumerate(zip(steps, frac, strict=True)):
        c = converged_at(y)
        at = x[c] if c >= 0 else float(arm.results["env_steps"][i])
        out.append(at if unit == "steps" else float(np.sum(ends[i] <= at)))
        censored.append(c < 0)
    return np.array(out), np.array(censored)


def final_greedy(arm: results.ArmData) -> np.ndarray:
    """`[S]` greedy return / V* from the final task's start of the run's final weights."""
    return arm.results["final_greedy_fraction"][:, len(arm.stage_names) - 1].astype(np.float64)


def _normalized(arm: results.ArmData, metric: str, task: str) -> np.ndarray:
    """`[S, E]` a per-episode metric of ``task``'s stage over the exact V*(start)."""
    stage = arm.stage_index(task)
    return arm.metric(metric, stage) / arm.v_start[stage]


def _part(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Episodes ``[lo, hi)`` (fractions) of `[S, E]` values: at least one, the last if
    the stage is too short for the part to hold one (the last 10% of 4 episodes)."""
    n = values.shape[1]
    start = min(int(round(lo * n)), n - 1)
    return values[:, start : max(int(round(hi * n)), start + 1)]


def fluctuation(arm: results.ArmData, metric: str, task: str, lo: float, hi: float) -> np.ndarray:
    """`[S]` detrended fluctuation: the standard deviation, over episodes ``[lo, hi)``
    (fractions of the stage), of the per-episode metric / V*(start) minus its centred
    moving average (``smoothing_window`` episodes, ``stats.detrended``). NaN (missing)
    for a stage under 40 episodes: a 1-episode window takes the whole value out, and the
    std left is rounding."""
    values = _normalized(arm, metric, task)
    window = smoothing_window(values.shape[1])
    if window < 2:
        return np.full(values.shape[0], np.nan)
    return np.nanstd(_part(stats.detrended(values, window), lo, hi), axis=1)


def mean_part(arm: results.ArmData, metric: str, task: str, lo: float, hi: float) -> np.ndarray:
    """`[S]` mean of the per-episode metric / V*(start) over episodes ``[lo, hi)``."""
    return np.nanmean(_part(_normalized(arm, metric, task), lo, hi), axis=1)


def rise_time(arm: results.ArmData, metric: str, task: str) -> tuple[np.ndarray, np.ndarray]:
    """`[S]` episodes of ``task``'s stage until the per-episode metric / V*(start), as a
    trailing moving average of ``smoothing_window`` episodes (the figures' curves; full
    windows only, counted 1-based as ``stats.first_reaching``), first reaches ``RISE``
    times its own late level (its mean over the stage's last half), and `[S]` censored:
    never reached, or a late level not above 0 (no rise to measure), valued at the
    stage's episodes (a lower bound)."""
    values = _normalized(arm, metric, task)
    window = min(smoothing_window(values.shape[1]), values.shape[1])
    late = np.nanmean(_part(values, 0.5, 1.0), axis=1)
    smooth = stats.moving_average(values, window)[:, window - 1 :]
    out, censored = [], []
    for row, curve, level in zip(values, smooth, late, strict=True):
        n = int(np.sum(np.isfinite(row)))  # the seed's episodes (fewer under step budgets)
        hit = (curve >= RISE * level) & np.isfinite(curve) if level > 0 else np.zeros(0, bool)
        reached = bool(hit.any())
        out.append(float(np.argmax(hit) + window) if reached else float(n))
        censored.append(not reached)
    return np.array(out), np.array(censored)


def rise_fluctuation(arm: results.ArmData, metric: str, task: str) -> np.ndarray:
    """`[S]` detrended fluctuation (as ``fluctuation``) of the per-episode metric /
    V*(start) over each seed's rise: the stage's episodes up to its ``rise_time`` (all of
    them if censored), and at least the stage's first 10% (ε's decay), so the std has
    a few windows of episodes even when the curve starts at its late level."""
    values = _normalized(arm, metric, task)
    n = values.shape[1]
    if smoothing_window(n) < 2:  # as ``fluctuation``: no spread left to measure
        return np.full(values.shape[0], np.nan)
    residual = stats.detrended(values, smoothing_window(n))
    rise, _ = rise_time(arm, metric, task)
    stop = np.maximum(rise, max(int(round(0.1 * n)), 1)).astype(int)
    return np.array([np.nanstd(r[:k]) for r, k in zip(residual, stop, strict=True)])


def final_stage_time(arm: results.ArmData) -> tuple[np.ndarray, np.ndarray]:
    """`[S]` environment steps of the final stage alone (the hard stage: a curriculum's
    easy stage not counted) until the greedy policy converges from the final task's
    start (``converged_at``), judged on the evaluations made in that stage (after the
    earlier stages' env steps), and `[S]` censored: never converged in it, valued at the
    stage's steps (a lower bound). For a run of one stage this is ``greedy_time``."""
    steps, frac = _real_evals(arm)
    stage_steps = _stage_steps(arm)
    before = stage_steps[:, :-1].sum(axis=1)  # [S] env steps of the earlier stages
    out, censored = [], []
    for i, (x, y) in enumerate(zip(steps, frac, strict=True)):
        keep = x > before[i]
        c = converged_at(y[keep])
        out.append(float(x[keep][c] - before[i]) if c >= 0 else float(stage_steps[i, -1]))
        censored.append(c < 0)
    return np.array(out), np.array(censored)


# ------------------------------------------------------------------------------ claims

# A measure gives the claim's two sides; None when they cannot be measured (an arm without
# a usable seed, paths or timings not computed): inconclusive; NOT_RUN when the sweep did
# not run the claim's arms.
Measure = Callable[[results.Results, Context], tuple[Side, Side] | str | None]


class Claim(NamedTuple):
    id: str
    section: str  # where the paper says it
    paper: str  # the paper's statement
    metric: str  # the metric, precisely
    direction: int  # +1: the paper says A > B; -1: A < B; 0: A and B differ little
    margin: float  # smallest difference that matters, in ``units``
    units: str
    relative: bool  # compare (IQM_A - IQM_B) / |IQM_B|
    figure: str
    measure: Measure
    time_to_threshold: bool = False  # censored counts shown
    # The paper's headline statement (a Sec. V subsection's result, or the conclusion's,
    # Sec. VI-A), else secondary: a hedged remark, another reading of a statement, or a
    # part a statement decomposes into. Shown apart; one Holm family all the same.
    primary: bool = True
    # A spread (ratio scale): judged on log(A) - log(B) of the per-seed values, the
    # margin a log ratio (``SPREAD_MARGIN``); the report shows exp of it, A / B.
    log_ratio: bool = False


def _arm_side(res, ablation: str, label: str, per_run: Callable) -> Side | str | None:
    """The arm's side; NOT_RUN if the sweep has no such arm, None if it kept no seed."""
    arm = res.arm(ablation, label)
    if arm is None:
        return NOT_RUN
    if len(arm.seeds) == 0:
        return None
    out = per_run(arm)
    values, censored = out if isinstance(out, tuple) else (out, None)
    return Side(label, values, arm.seeds, censored)


def between(ablation: str, a: str, b: str, per_run: Callable) -> Measure:
    """Two arms of one ablation on the same per-run metric (``per_run(arm)`` -> `[S]`,
    `[S, k]`, or (values, censored))."""

    def measure(res: results.Results, _: Context):
        sides = (_arm_side(res, ablation, a, per_run), _arm_side(res, ablation, b, per_run))
        if NOT_RUN in sides:
            return NOT_RUN
        return None if None in sides else sides

    return measure


def against(ablation: str, a: str, per_run: Callable, reference: float, name: str) -> Measure:
    """One arm's per-run metric against a fixed ``reference`` value."""

    def measure(res: results.Results, _: Context):
        side = _arm_side(res, ablation, a, per_run)
        if side is None or side == NOT_RUN:
            return side
        return side, Side(name, None, side.seeds, None, reference)

    return measure


def within(ablation: str, label: str, a: tuple[str, Callable], b: tuple[str, Callable]) -> Measure:
    """One arm's two per-run metrics, ``(name, per_run)`` each, paired by seed: e.g. its
    spread after a point of training against before it."""

    def measure(res: results.Results, _: Context):
        sides = [_arm_side(res, ablation, label, per_run) for _, per_run in (a, b)]
        if NOT_RUN in sides or None in sides:
            return NOT_RUN if NOT_RUN in sides else None
        return tuple(side._replace(label=f"{label}, {name}")
                     for side, (name, _) in zip(sides, (a, b), strict=True))  # fmt: skip

    return measure


def _paths_run(res: results.Results) -> bool:
    """Whether the sweep ran an arm the path claims can be read on (``paths.drawable``)."""
    return any(paths.drawable(arm) for arm in res.arms.values())


def _paths_reach(res: results.Results, ctx: Context):
    p = ctx.paths
    if p is None:
        return None if _paths_run(res) else NOT_RUN
    return Side("after", p.after_fraction, p.arm.seeds), Side(
        "before", p.before_fraction, p.arm.seeds
    )


def _path_constraint(field: str) -> Measure:
    """The trained greedy paths' count of ``field`` per seed against the exact optimal
    path's own count from the same start (``paths.arm_constraints``): the optimum itself
    may touch a constraint (from the hard start it clips an obstacle once)."""

    def measure(res: results.Results, ctx: Context):
        if ctx.paths is None or ctx.constraints is None:
            return None if _paths_run(res) else NOT_RUN
        arm = ctx.paths.arm
        learned, exact = ctx.constraints[arm.key]
        values = getattr(learned, field).astype(np.float64)
        best = float(np.asarray(getattr(exact, field))[0])
        return Side("trained", values, arm.seeds), Side("optimal path", None, arm.seeds, None, best)

    return measure


def _actions_time(res: results.Results, ctx: Context):
    """Per-run env steps (both stages) of each actions arm, scaled in ``evaluate_claims``
    by the controlled per-step timings of ``ctx.timing``."""
    arms = {label: res.arm("actions", label) for label in ("reduced", "joint")}
    if None in arms.values():
        return NOT_RUN
    if ctx.timing is None:
        return None
    sides = []
    for label, arm in arms.items():
        if len(arm.seeds) == 0 or label not in ctx.timing:
            return None
        sides.append(Side(label, arm.results["env_steps"].astype(np.float64), arm.seeds))
    return tuple(sides)


def _step_cost(single: bool) -> Measure:
    """Each actions arm's timed cost of a step, `[R]` µs per repeat (``ctx.timing``:
    ``step_timing``'s unvectorised timings with ``single``, else the vectorised ones),
    the repeats as the pairing index: repeat ``r`` of both programs ran side by side."""

    def measure(res: results.Results, ctx: Context):
        if any(res.arm("actions", label) is None for label in ("reduced", "joint")):
            return NOT_RUN
        sides = []
        for label in ("reduced", "joint"):
            key = label + SINGLE if single else label
            if ctx.timing is None or key not in ctx.timing:
                return None
            t = 1e6 * np.asarray(ctx.timing[key], np.float64)
            sides.append(Side(label, t, np.arange(len(t))))
        return tuple(sides)

    return measure


V = "fraction of V*(start)"
RATIO = "ratio A / B"  # the units of a log-ratio claim
_LATE_GREEDY = (
    "per seed, the greedy return / V*(start) from the final task's start of the final "
    "weights (at the end of the paper's budget)"
)
_TO_GREEDY = (
    "per seed, {unit} of the run (both stages counted, a curriculum's easy stage "
    f"included) until the greedy return / V*(start) of the final task reaches {CONVERGED} "
    f"at {RUN_OF_EVALS} evaluations in a row (or all that are left); a run that never "
    "does counts as its total, a lower bound (censored)"
)
_TO_GREEDY_HARD = (
    "per seed, environment steps of the hard stage alone (a curriculum's easy stage not "
    f"counted) until the greedy return / V*(start) from the hard start reaches {CONVERGED} "
    f"at {RUN_OF_EVALS} of the hard stage's evaluations in a row (or all that are left); "
    "a run that never does counts as the hard stage's steps, a lower bound (censored)"
)
_FLUCT = (
    "per seed, detrended fluctuation of the {what} / V*(start): the std over {part} of each "
    "episode's value minus its centred moving average (5% of the stage's episodes); "
    "judged on log(A) − log(B)"
)
_RISE = (
    "per seed, episodes of the hard stage until the episode's mean max-Q / V*(start), as "
    "a trailing moving average (5% of the stage's episodes, full windows), first reaches "
    f"{RISE:.0%} of its own late level (its mean over the stage's last half); a run that "
    "never does (or whose late level is not above 0) counts as the stage's episodes "
    "(censored)"
)
_COST = (
    "µs per environment step of one run's training step (act, store, learn), {how}; after "
    "its learning start, the two programs timed in turns, repeat r of each paired "
    "(n counts repeats, not seeds)"
)
_SINGLE_HOW = (
    "unvectorised as the paper ran it: one run, one environment, the jitted step called "
    "and waited for once per environment step"
)
_VMAP_HOW = "vectorised as the sweep runs it: 8 runs vmapped, 500 lockstep steps a call"
_STEP_MARGIN = "0.02 = 1 - γ: what one step more on the way costs the final reward"
_SPREAD_REASON = (
    "log(1.25) ≈ 0.22 on log(A) − log(B): A's spread a quarter above B's, or a fifth below "
    "(A / B outside 0.8-1.25); a spread has a ratio scale, so its margin is relative, the "
    "same for a curve that fluctuates by 0.3 V* (early, ε high) as by 0.05 V* (late)"
)
_TIME_REASON = "0.2: a fifth of B's time to converge"
_RISE_REASON = "0.2: a fifth of B's episodes to the rise, as for the times to converge"
_COST_REASON = (
    "0.1: a tenth of the cost of a step, under a third of the saving the paper reports "
    "(556 / 820 s and 3,297 / 5,897 s: 32% and 44% less)"
)
_PATH_REASON = (
    "0.5: under one step per path in the IQM, beyond (or short of) the optimal path's own "
    "count from the same start"
)
_SETTLED = "the paper's 400 / 2,500 (of 500 / 3,000)"
CLAIMS = (
    Claim("bounds-train-return", "V-A", "penalty reward does not show any convergence while "
          "constrained action converges (Fig. 5: the training curves)",
          "per seed, the mean discounted return / V*(start) of the last 10% of the easy "
          "task's ε-greedy training episodes (Fig. 5's curve at its end), each arm over its "
          "own V*", +1, 0.02, V, False, "fig5_bounds",
          between("bounds", "clamp", "penalty",
                  lambda a: mean_part(a, "discounted_return", "easy", 0.9, 1.0))),
    Claim("bounds-converge", "V-A", "constrained action converges, penalty reward does not "
          "(read as the final greedy policy)", _LATE_GREEDY + "; easy task", +1, 0.02, V,
          False, "fig5_bounds", between("bounds", "clamp", "penalty", final_greedy),
          primary=False),
    Claim("bounds-fast", "V-A", "constrained action converges faster",
          _TO_GREEDY.format(unit="environment steps"), -1, 0.2, "fraction of B's", True,
          "fig_greedy_fraction",
          between("bounds", "clamp", "penalty", lambda a: greedy_time(a, "steps")),
          time_to_threshold=True),
    Claim("sampling-return", "V-B", "the two sampling methods show no remarkable difference",
          "per seed, the mean discounted return / V*(start) of the last 10% of the hard "
          "task's ε-greedy training episodes (both arms earn the same reward terms)",
          0, 0.02, V, False, "fig6_sampling_return",
          between("sampling", "revised", "random",
                  lambda a: mean_part(a, "discounted_return", "hard", 0.9, 1.0))),
    Claim("sampling-stable", "V-B", "revised sampling is more stable (discounted return)",
          _FLUCT.format(what="discounted return", part="the hard task's last half"), -1,
          SPREAD_MARGIN, RATIO, False, "fig6_sampling_return",
          between("sampling", "revised", "random",
                  lambda a: fluctuation(a, "discounted_return", "hard", 0.5, 1.0)),
          log_ratio=True),
    Claim("sampling-early", "V-B, VI-A",
          "revised sampling steadies the early, low-exploration phase",
          _FLUCT.format(what="discounted return", part="the hard task's first 10% (ε decays)"),
          -1, SPREAD_MARGIN, RATIO, False, "fig6_sampling_return",
          between("sampling", "revised", "random",
                  lambda a: fluctuation(a, "discounted_return", "hard", 0.0, 0.1)),
          log_ratio=True),
    Claim("sampling-maxq", "V-B", "average max-Q looks only a little different",
          "per seed, the mean over the hard task's last half of each episode's mean of "
          "max_a Q(s, a) − V*(s) (the exact value error), / V*(start)", 0, 0.02, V, False,
          "fig7_sampling_maxq",
          between("sampling", "revised", "random",
                  lambda a: mean_part(a, "mean_overestimation", "hard", 0.5, 1.0)),
          primary=False),
    Claim("sampling-maxq-stable", "V-B", "random sampling's max-Q is more stable than revised's",
          _FLUCT.format(what="episode's mean max-Q", part="the hard task's last half"), +1,
          SPREAD_MARGIN, RATIO, False, "fig7_sampling_maxq",
          between("sampling", "revised", "random",
                  lambda a: fluctuation(a, "mean_max_q", "hard", 0.5, 1.0)),
          primary=False, log_ratio=True),
    Claim("sampling-maxq-rise", "V-B", "random sampling's max-Q rises fast early; revised's "
          "rises steadily (so revised takes more episodes to rise)", _RISE, +1, 0.2,
          "fraction of B's", True, "fig7_sampling_maxq",
          between("sampling", "revised", "random",
                  lambda a: rise_time(a, "mean_max_q", "hard")),
          time_to_threshold=True, primary=False),
    Claim("sampling-maxq-smooth", "V-B", "revised sampling's max-Q rises steadily; random's "
          "rises with lucky inclusions of many success cases (revised's rise is smoother)",
          _FLUCT.format(what="episode's mean max-Q", part="the seed's rise (the hard stage's "
                        "episodes to its sampling-maxq-rise point, at least its first 10%)"),
          -1, SPREAD_MARGIN, RATIO, False, "fig7_sampling_maxq",
          between("sampling", "revised", "random",
                  lambda a: rise_fluctuation(a, "mean_max_q", "hard")),
          primary=False, log_ratio=True),
    Claim("curriculum-fast-hard", "V-C, VI-A", "after the easy stage, curriculum learning "
          "converges much faster on the hard task", _TO_GREEDY_HARD, -1, 0.2,
          "fraction of B's", True, "fig8_curriculum",
          between("curriculum", "curriculum", "normal", final_stage_time),
          time_to_threshold=True),
    Claim("curriculum-fast-total", "V-C", "curriculum learning converges much faster, its "
          "easy stage counted", _TO_GREEDY.format(unit="environment steps"), -1, 0.2,
          "fraction of B's", True, "fig8_curriculum",
          between("curriculum", "curriculum", "normal", lambda a: greedy_time(a, "steps")),
          time_to_threshold=True, primary=False),
    Claim("curriculum-stable", "V-C, VI-A", "curriculum learning becomes more stable",
          _FLUCT.format(what="discounted return", part="the hard stage's last half"), -1,
          SPREAD_MARGIN, RATIO, False, "fig8_curriculum",
          between("curriculum", "curriculum", "normal",
                  lambda a: fluctuation(a, "discounted_return", "hard", 0.5, 1.0)),
          log_ratio=True),
    Claim("curriculum-greater", "V-C", "curriculum learning achieves greater performance",
          _LATE_GREEDY + "; hard start", +1, 0.02, V, False, "fig_greedy_fraction",
          between("curriculum", "curriculum", "normal", final_greedy), primary=False),
    Claim("actions-time", "V-D, VI-A",
          "reduced actions lower the computation time (paper: 556 + 3297 s vs 820 + 5897 s)",
          "per seed, compute seconds of the run, both stages: its env steps times the median "
          "seconds per run-step of its program, timed side by side (both programs, "
          "alternating, same width); resampled over seeds and over timing repeats; its two "
          "factors: actions-step-cost(-vmap), actions-steps", -1, 0.1,
          "fraction of B's", True, "fig9_actions", _actions_time),
    Claim("actions-step-cost", "V-D", "reduced actions make a step cheaper (the time's first "
          "factor; as the paper ran it)", _COST.format(how=_SINGLE_HOW), -1, 0.1,
          "fraction of B's", True, "fig9_actions", _step_cost(single=True), primary=False),
    Claim("actions-step-cost-vmap", "V-D", "reduced actions make a step cheaper (the time's "
          "first factor; as the sweep runs it)", _COST.format(how=_VMAP_HOW), -1, 0.1,
          "fraction of B's", True, "fig9_actions", _step_cost(single=False), primary=False),
    Claim("actions-steps", "V-D", "reduced actions need more steps to converge (the time's "
          "second factor; 'if we consider the meaning of one step')",
          _TO_GREEDY.format(unit="environment steps"), +1, 0.2, "fraction of B's", True,
          "fig9_actions",
          between("actions", "reduced", "joint", lambda a: greedy_time(a, "steps")),
          time_to_threshold=True, primary=False),
    Claim("actions-episodes", "V-D", "reduced actions need more episodes to converge",
          _TO_GREEDY.format(unit="episodes"), +1, 0.2, "fraction of B's", True,
          "fig9_actions",
          between("actions", "reduced", "joint", lambda a: greedy_time(a, "episodes")),
          time_to_threshold=True, primary=False),
    Claim("actions-fluctuate", "V-D, VI-A", "reduced actions fluctuate more until enough "
          "exploration", _FLUCT.format(what="discounted return", part="each stage's episodes "
          f"before {_SETTLED}") + "; a run's two stages pooled", +1, SPREAD_MARGIN, RATIO,
          False, "fig9_actions",
          between("actions", "reduced", "joint", lambda a: np.stack(
              [fluctuation(a, "discounted_return", t, 0.0, SETTLED[t]) for t in SETTLED], 1)),
          log_ratio=True),
    Claim("actions-settle", "V-D", "after 400 easy / 2,500 hard episodes the reduced-action "
          "runs' fluctuation decreases: they become quite stable", _FLUCT.format(
              what="discounted return", part=f"each stage's episodes after {_SETTLED} (A) "
              "and before it (B)") + "; the reduced arm alone, paired by seed, a run's two "
          "stages pooled", -1, SPREAD_MARGIN, RATIO, False, "fig9_actions",
          within("actions", "reduced",
                 ("after", lambda a: np.stack([fluctuation(
                     a, "discounted_return", t, SETTLED[t], 1.0) for t in SETTLED], 1)),
                 ("before", lambda a: np.stack([fluctuation(
                     a, "discounted_return", t, 0.0, SETTLED[t]) for t in SETTLED], 1))),
          primary=False, log_ratio=True),
    Claim("paths-reach", "VI-A", "before training the robots move meaninglessly; after it "
          "they reach the target (Fig. 10, 11)", "greedy return / V*(start) from the hard "
          "start of the trained network vs the same seed's untrained network", +1, 0.5, V,
          False, "fig11_paths_after", _paths_reach),
    Claim("paths-separation", "VI-A", "the trained robots keep their distance under the limit",
          "per seed, steps of the trained greedy path from the hard start (to the target, a "
          "drop, or its first repeated state) with the robots farther apart than the limit, "
          "against the exact optimal path's own count from that start", 0, 0.5,
          "steps per path", False, "fig11_paths_after", _path_constraint("beyond_separation")),
    Claim("paths-obstacles", "VI-A", "the trained robots avoid the obstacles",
          "per seed, steps of the same path with a robot within the obstacle radius of an "
          "obstacle, against the exact optimal path's own count (it clips an obstacle once)",
          0, 0.5, "steps per path", False, "fig11_paths_after", _path_constraint("on_obstacle")),
)  # fmt: skip


REPEATS = "repeats"  # what the step-cost claims pair on: timing repeats, not seeds


def pairs_on(claim: Claim) -> str:
    """What a claim's per-run values pair on: seeds, or (a step's cost, ``_step_cost``)
    the timing repeats, side by side."""
    return REPEATS if claim.id.startswith("actions-step-cost") else "seeds"


def margin_reason(claim: Claim) -> str:
    """Why the claim's margin is what it is (REPORT.md prints it)."""
    if claim.id == "paths-reach":
        return "0.5: reaching the target (about 0.9-1) against not reaching it (about 0 or less)"
    if claim.id == "actions-time":
        return "0.1: a tenth of the compute time"
    if claim.id.startswith("actions-step-cost"):
        return _COST_REASON
    if claim.id == "sampling-maxq-rise":
        return _RISE_REASON
    if claim.log_ratio:
        return _SPREAD_REASON
    if claim.units == V:
        return _STEP_MARGIN
    if claim.units == "steps per path":
        return _PATH_REASON
    return _TIME_REASON


# ----------------------------------------------------------------------------- verdict


def outcome_p_values(values: np.ndarray, direction: int, margin: float) -> dict[str, float]:
    """Bootstrap p-value of each decisive outcome from the resampled differences
    `[reps]` (two-sided, as the equal-tailed interval: an outcome holds at level alpha
    exactly when its p-value is below alpha).

    ``direction != 0``: reproduced (interval beyond +margin in the paper's direction),
    no meaningful effect (inside +-margin), opposite (beyond 0 the other way).
    ``direction == 0`` ("differs little"): reproduced (inside +-margin), opposite (beyond
    the margin on either side: a meaningful difference).
    """
    tail = lambda t, above: min(1.0, 2 * stats.tail_fraction(values, t, above))
    inside = max(tail(-margin, False), tail(margin, True))
    if direction == 0:
        return {"reproduced": inside, "opposite": min(tail(margin, False), tail(-margin, True))}
    d = direction
    return {
        "reproduced": tail(d * margin, d < 0),
        "no meaningful effect": inside,
        "opposite": tail(0.0, d > 0),
    }


def verdict(p_values: dict[str, float], level: float = ALPHA) -> tuple[str, float]:
    """The first outcome (in ``VERDICTS`` order) whose p-value is below ``level``, and that
    p-value; ("inconclusive", the smallest p-value) if none is."""
    for name in VERDICTS[:-1]:
        p = p_values.get(name, np.nan)
        if np.isfinite(p) and p < level:
            return name, p
    finite = [p for p in p_values.values() if np.isfinite(p)]
    return "inconclusive", min(finite) if finite else float("nan")


class Row(NamedTuple):
    claim: Claim
    a: Side | None
    b: Side | None
    a_iqm: stats.Interval | None
    b_iqm: stats.Interval | None  # None: B is a fixed reference
    diff: stats.Interval | None
    n: tuple[int, int]
    paired: bool
    correlation: float  # across paired seeds; NaN when unpaired
    p: float  # p-value of the raw verdict's test (of the smallest, if inconclusive)
    verdict: str
    p_adjusted: float  # Holm's, across the family of claims
    adjusted: str


def censored_counts(row: Row) -> tuple[int | None, int | None]:
    """Censored runs of A and of B (None where the metric has no threshold)."""
    count = lambda x: None if x is None or x.censored is None else int(x.censored.sum())
    return count(row.a), count(row.b)


def paired_rows(a: Side, b: Side) -> tuple[np.ndarray, np.ndarray] | None:
    """A's and B's values on their common seeds, in A's order (None: fewer than MIN_RUNS)."""
    common = [s for s in a.seeds if s in set(b.seeds.tolist())]
    if len(common) < MIN_RUNS:
        return None
    ia = [int(np.flatnonzero(a.seeds == s)[0]) for s in common]
    ib = [int(np.flatnonzero(b.seeds == s)[0]) for s in common]
    return a.values[ia], b.values[ib]


def log_values(values: np.ndarray) -> np.ndarray:
    """``log(values)``, NaN (missing, as the IQM reads it) where a value is not above 0."""
    v = np.asarray(values, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(v > 0, np.log(np.where(v > 0, v, 1.0)), np.nan)


def on_log_scale(side: Side) -> Side:
    if side.values is None:
        return side._replace(reference=float(log_values(side.reference)))
    return side._replace(values=log_values(side.values))


def _bootstrap(claim: Claim, a: Side, b: Side, ctx: Context) -> tuple[stats.Bootstrap, bool, float]:
    """The difference's bootstrap, whether it was paired, and the between-arm correlation
    (of a log-ratio claim: of the logs)."""
    if claim.log_ratio:
        a, b = on_log_scale(a), on_log_scale(b)
    kw = {"relative": claim.relative, "reps": CLAIM_REPS}
    if b.values is None:
        return (
            stats.independent_difference(a.values, None, reference=b.reference, **kw),
            False,
            np.nan,
        )
    if claim.id == "actions-time":
        return _time_bootstrap(a, b, ctx.timing), True, stats.correlation(a.values, b.values)
    pair = paired_rows(a, b)
    if pair is None:
        return stats.independent_difference(a.values, b.values, **kw), False, np.nan
    return stats.paired_difference(*pair, **kw), True, stats.correlation(*pair)


def _time_bootstrap(a: Side, b: Side, timing: dict, seed: int = 0) -> stats.Bootstrap:
    """Relative difference of per-run compute seconds, ``IQM(steps) x median(step time)``
    per arm: seeds resampled jointly, and the timing repeats (measured in alternation,
    so repeat ``r`` of both arms ran side by side) resampled jointly too."""
    ta, tb = np.asarray(timing[a.label]), np.asarray(timing[b.label])
    rng = np.random.default_rng(seed)
    (idx,) = stats.stratified_indices(rng, [len(a.values)], CLAIM_REPS)
    (rdx,) = stats.stratified_indices(rng, [len(ta)], CLAIM_REPS)
    cost = lambda steps, t: stats.iqm(steps, axis=-1) * np.median(t, axis=-1)
    rel = lambda ca, cb: (ca - cb) / np.abs(cb)
    point = rel(cost(a.values, ta), cost(b.values, tb))
    values = rel(cost(a.values[idx], ta[rdx]), cost(b.values[idx], tb[rdx]))
    return stats.Bootstrap(stats.percentile_interval(point, values), values)


def _row(claim: Claim, sides: tuple[Side, Side] | str | None, ctx: Context) -> Row:
    if sides == NOT_RUN:
        return Row(claim, None, None, None, None, None, (0, 0), False, np.nan, np.nan,
                   NOT_RUN, np.nan, NOT_RUN)  # fmt: skip
    if sides is None:
        return Row(claim, None, None, None, None, None, (0, 0), False, np.nan, np.nan,
                   "inconclusive", np.nan, "inconclusive")  # fmt: skip
    a, b = sides
    n = (len(a.seeds), len(b.seeds) if b.values is not None else len(a.seeds))
    a_iqm = _side_iqm(a, claim, ctx)
    b_iqm = None if b.values is None else _side_iqm(b, claim, ctx)
    if min(n) < MIN_RUNS:
        return Row(claim, a, b, a_iqm, b_iqm, None, n, False, np.nan, np.nan, "inconclusive",
                   np.nan, "inconclusive")  # fmt: skip
    boot, paired, rho = _bootstrap(claim, a, b, ctx)
    name, p = verdict(outcome_p_values(boot.values, claim.direction, claim.margin))
    return Row(claim, a, b, a_iqm, b_iqm, boot.interval, n, paired, rho, p, name, np.nan, name)


def _side_iqm(side: Side, claim: Claim, ctx: Context) -> stats.Interval:
    """A side's IQM and its interval; of a log-ratio claim exp(IQM(log x)), so that the
    ratio of A's and B's is the effect the claim is judged on."""
    values = side.values
    if claim.id == "actions-time":
        values = values * float(np.median(ctx.timing[side.label]))  # seconds per run
    if claim.log_ratio:
        iv = stats.independent_difference(log_values(values), None, reps=stats.REPS).interval
        return stats.Interval(*(np.exp(x) for x in iv))
    return stats.independent_difference(values, None, reps=stats.REPS).interval


def evaluate_claims(
    res: results.Results,
    path_set: paths.PathSet | None = None,
    constraints: dict | None = None,
    timing: dict | None = None,
    family: tuple[Claim, ...] = CLAIMS,
    families: Mapping[str, str] | None = None,
) -> list[Row]:
    """Every claim's row, with Holm's adjusted verdict within its family.

    Holm's step-down correction is applied to the p-value of each claim's raw verdict
    (one test per claim): a raw verdict keeps its name when its adjusted p-value is below
    ``ALPHA``, else it reads inconclusive. A claim whose arms the sweep did not run reads
    ``NOT_RUN``, raw and adjusted, and is not in the family (its p-value is NaN: Holm
    counts only the claims tested). ``family``: the paper's claims by default; another
    family (e.g. ``carryjax.analysis.report.agents``'s) is judged by the same rule.
    ``families``: claim id -> the name of the family it is corrected in (a plan's
    ``family``); None: all of ``family`` is one.
    """
    ctx = Context(path_set, constraints, timing)
    rows = [_row(claim, claim.measure(res, ctx), ctx) for claim in family]
    return adjust(rows, families)


def adjust(rows: list[Row], families: Mapping[str, str] | None = None) -> list[Row]:
    """The rows with Holm's adjusted p-value and verdict, within each family (claim id ->
    family name; None: one family), as ``evaluate_claims`` describes."""
    names = None if families is None else [families[r.claim.id] for r in rows]
    adjusted = stats.holm_within([r.p for r in rows], names)
    out = []
    for row, p_adj in zip(rows, adjusted, strict=True):
        if row.verdict == NOT_RUN:
            out.append(row)
            continue
        keep = row.verdict != "inconclusive" and np.isfinite(row.p) and p_adj < ALPHA
        out.append(row._replace(p_adjusted=p_adj, adjusted=row.verdict if keep else "inconclusive"))
    return out


def flips(first: list[Row], second: list[Row], adjusted: bool = False) -> int:
    """How many claims' verdicts differ between two grids' rows (same claims, in order)."""
    pick = (lambda r: r.adjusted) if adjusted else (lambda r: r.verdict)
    return sum(pick(x) != pick(y) for x, y in zip(first, second, strict=True))


# ------------------------------------------------------------------------ step timing


def measure_step_seconds(
    configs: dict[str, config.TrainConfig], *, width: int = 8, steps: int = 500, repeats: int = 15
) -> dict[str, list[float]]:
    """Seconds per run-step of each config's training program, timed side by side.

    Each program steps ``width`` runs (seeds 0..width-1), first past its learning start,
    then ``repeats`` times ``steps`` lockstep steps, the programs taking turns (their
    order alternating each repeat) so load on the machine falls on both alike. Returns
    label -> `[repeats]` seconds per run-step (over the env steps the runs actually took).
    """
    programs = {}
    for label, cfg in configs.items():
        trainer = train.make_train(cfg)
        specs = runspec.stack([runspec.make_spec(cfg)] * width)
        keys = jnp.stack([jax.random.PRNGKey(s) for s in range(width)])
        chunk = jax.jit(trainer.run_chunk)
        state = jax.jit(jax.vmap(trainer.init))(keys, specs)
        state = jax.block_until_ready(
            chunk(state, specs, jnp.int32(cfg.dqn.learning_starts + steps))
        )
        programs[label] = [chunk, state, specs]
    times: dict[str, list[float]] = {label: [] for label in configs}
    labels = list(configs)
    for r in range(repeats):
        for label in labels if r % 2 == 0 else labels[::-1]:
            chunk, state, specs = programs[label]
            before = int(np.sum(state.env_steps))
            start = time.perf_counter()
            state = jax.block_until_ready(chunk(state, specs, jnp.int32(steps)))
            seconds = time.perf_counter() - start
            programs[label][1] = state
            times[label].append(seconds / max(int(np.sum(state.env_steps)) - before, 1))
    return times


def measure_single_step_seconds(
    configs: dict[str, config.TrainConfig], *, steps: int = 300, repeats: int = 15
) -> dict[str, list[float]]:
    """Seconds per environment step of each config's training step unvectorised, as the
    paper ran it: one run (seed 0) of one environment, the jitted single-run
    ``trainer.step`` (its state donated, so the replay buffer is updated in place) called
    from Python and waited for once per environment step.

    Each program first steps past its learning start, then ``repeats`` times ``steps``
    steps, the programs taking turns (their order alternating each repeat) as in
    ``measure_step_seconds``. Returns label -> `[repeats]` seconds per env step.
    """
    programs = {}
    for label, cfg in configs.items():
        trainer = train.make_train(cfg)
        spec = runspec.make_spec(cfg)
        step = jax.jit(trainer.step, donate_argnums=0)
        state = jax.jit(trainer.init)(jax.random.PRNGKey(0), spec)
        for _ in range(-(-cfg.dqn.learning_starts // cfg.n_envs) + steps):
            state = step(state, spec)
        programs[label] = [step, jax.block_until_ready(state), spec]
    times: dict[str, list[float]] = {label: [] for label in configs}
    labels = list(configs)
    for r in range(repeats):
        for label in labels if r % 2 == 0 else labels[::-1]:
            step, state, spec = programs[label]
            before = int(state.env_steps)
            start = time.perf_counter()
            for _ in range(steps):
                state = jax.block_until_ready(step(state, spec))
            seconds = time.perf_counter() - start
            programs[label][1] = state
            times[label].append(seconds / max(int(state.env_steps) - before, 1))
    return times


def step_timing(res: results.Results, path) -> dict[str, list[float]] | None:
    """The actions arms' step timings: label -> `[R]` seconds per run-step of the
    vectorised program (``measure_step_seconds``, as the sweep runs it), and label +
    ``SINGLE`` -> `[R]` seconds per env step unvectorised (``measure_single_step_seconds``,
    as the paper ran it). Each part is read from ``path`` (JSON) when it holds both arms'
    configs measured on this CPU (``results.cpu_id``), else measured; the file is
    rewritten when a part was measured."""
    arms = {label: res.arm("actions", label) for label in ("joint", "reduced")}
    if any(a is None for a in arms.values()):
        return None
    keys = {label: a.key for label, a in arms.items()}
    saved: dict = {}
    try:
        loaded = io.load_json(path)
        if loaded.get("arms") == keys and results.measured_here(loaded["machine"]):
            saved = loaded
    except (FileNotFoundError, io.CorruptFileError):
        pass
    configs = {label: a.config for label, a in arms.items()}
    vectorised = saved.get("seconds_per_run_step")
    single = saved.get("seconds_per_env_step_single")
    if vectorised is None or single is None:
        vectorised = vectorised or measure_step_seconds(configs)
        single = single or measure_single_step_seconds(configs)
        io.atomic_write_json(path, {"arms": keys, "machine": results.machine(),
                                    "seconds_per_run_step": vectorised,
                                    "seconds_per_env_step_single": single})  # fmt: skip
    return {**vectorised, **{label + SINGLE: t for label, t in single.items()}}


VERDICT_RULE = f"""\
Each claim compares two sides on a per-run metric: two arms, or one arm against a fixed
value. Each side is summarised by its interquartile mean (IQM) over seeds. The interval
is the 95% percentile bootstrap ({CLAIM_REPS:,} resamples) of IQM(A) − IQM(B) (over
\\|IQM(B)\\| where the claim's units are "fraction of B's"). Arms share their seeds (seed
k of every arm starts from the same initialisation and random stream), so the bootstrap
is **paired**: one draw of seed indices resamples both arms, and a run's stages go with
the run; the table gives the between-arm correlation of the per-seed values. An arm
against a fixed value resamples its own seeds.

A claim on a **spread** (a detrended fluctuation: a ratio scale) compares the logs of
the per-seed values: its interval is of IQM(log A) − IQM(log B), paired as above, its
margin ±log(1.25), and the tables give it as the ratio A / B = exp of it (×0.80: a
fifth less); their IQMs of A and B are then exp(IQM(log x)), whose ratio it is. A
claim on a step's cost pairs the timing repeats (repeat r of both programs ran side by
side) as the others pair seeds.

Each claim declares, before any data, a **margin** m in its own units: the smallest
difference that matters. With the interval [lo, hi] and the paper's direction:

* **reproduced**: the interval lies beyond +m in the paper's direction;
* **no meaningful effect**: it lies inside ±m (checked second);
* **opposite**: it lies beyond 0 the other way;
* **inconclusive**: none of these.

A "differs little" claim (paper: A ≈ B) is **reproduced** when the interval lies
inside ±m, **opposite** (a meaningful difference) when it lies beyond ±m, else
inconclusive. An arm with fewer than {MIN_RUNS} usable seeds gives inconclusive.

Each verdict rests on one test (the interval beyond or inside a bound), whose bootstrap
p-value is below 0.05 exactly when the 95% interval says so. **Holm's correction**
across the family of claims adjusts those p-values; the *adjusted* verdict keeps the raw
one when its adjusted p-value is below 0.05 and reads inconclusive otherwise. Read the
adjusted column for the family's claims at once, the raw one claim by claim.

**Primary** claims are the paper's headline statements: each Sec. V subsection's result
and the conclusion's (Sec. VI-A). **Secondary** ones are its hedged remarks, another
reading of a statement (e.g. the final greedy policy where the paper reads a training
curve) and the parts a statement decomposes into (a compute time: the cost of a step
and the steps). Both are judged by the same rule; Holm's family is all the claims, or,
under a plan (``carryjax.analysis.plan``: the confirmation grid, and the pilot grids
beside it), each of the plan's families on its own (primary, secondary).
"""
