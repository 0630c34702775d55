"""The paper's claims, the per-run metric each is judged on, and the verdict rule.

Each ``Claim`` compares two arms of one ablation on a per-run metric (``per_run``: one
array `[S]` per stratum); ``evaluate_claims`` bootstraps the difference of their IQMs
(``carryjax.stats``) and ``verdict`` reads it by the rule ``VERDICT_RULE`` states, which
REPORT.md quotes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from carryjax import paths, results, stats

TOLERANCE = 0.10  # "differs little": the relative difference's interval within +-10%
CONVERGED = 0.8  # "converged": the moving-average return reaches 80% of V*(start)
MIN_RUNS = 3  # fewer runs per arm than this: no verdict (inconclusive)


def smoothing_window(n_episodes: int) -> int:
    """Moving-average window of a stage's curves: 5% of its episodes, 1 to 50."""
    return int(max(1, min(50, n_episodes // 20)))


def compute_seconds(arm: results.ArmData) -> np.ndarray:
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


class Claim(NamedTuple):
    id: str
    ablation: str
    paper: str  # the paper's statement
    metric: str  # the metric, precisely
    a: str  # the difference is a - b
    b: str
    direction: int  # +1: the paper says a > b; -1: a < b; 0: a and b differ little
    figure: str
    per_run: Callable[[results.ArmData], list[np.ndarray]]  # one array [S] per stratum (stage)


def _last(values: np.ndarray, fraction: float) -> np.ndarray:
    n = values.shape[1]
    return values[:, n - max(1, int(round(fraction * n))) :]


def _normalized_return(arm: results.ArmData, task: str) -> np.ndarray:
    """`[S, E]` discounted return of each episode of ``task`` over the exact V*(start)."""
    stage = arm.stage_index(task)
    return arm.metric("discounted_return", stage) / arm.v_start[stage]


def _final_return(task: str) -> Callable[[results.ArmData], list[np.ndarray]]:
    def f(arm: results.ArmData) -> list[np.ndarray]:
        return [_last(_normalized_return(arm, task), 0.10).mean(axis=1)]

    return f


def _episodes_to_converge(task: str) -> Callable[[results.ArmData], list[np.ndarray]]:
    def f(arm: results.ArmData) -> list[np.ndarray]:
        ret = _normalized_return(arm, task)
        return [stats.first_reaching(ret, CONVERGED, smoothing_window(ret.shape[1]))]

    return f


def _fluctuation(tasks: Sequence[str]) -> Callable[[results.ArmData], list[np.ndarray]]:
    def f(arm: results.ArmData) -> list[np.ndarray]:
        return [_last(_normalized_return(arm, task), 0.5).std(axis=1) for task in tasks]

    return f


def _mean_max_q(arm: results.ArmData) -> list[np.ndarray]:
    return [_last(arm.metric("mean_max_q", arm.stage_index("hard")), 0.5).mean(axis=1)]


def _compute_total(arm: results.ArmData) -> list[np.ndarray]:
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


def evaluate_claims(res: results.Results, paths: paths.PathSet | None) -> list[Row]:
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
