"""The studies' endpoints, their exact or censoring-aware tests, verdicts and power.

Three studies read one sweep each (``sweeps/study.toml``; its pilot
``sweeps/study_pilot.toml``):

* **difficulty**: on each level (an ablation), the paper's two remedies, revised
  sampling (``revised``) and the automatic curriculum (``auto``), against random
  sampling (``random``);
* **regime** (the paper's Sec. V-C, curriculum against normal learning): on one level,
  the paper's two-stage curriculum (``curriculum``: an easy start, then the level)
  against ``random``, the automatic curriculum beside them;
* **agents**: the robots as one agent (``joint`` 25 or ``reduced`` 5 + 5 actions) or as
  two (``iql``, ``vdn``) on the paper's hard task with curriculum (ablation ``agents``)
  and on the far task (``agents_far``).

Per run (``outcomes``): success, the final greedy return >= ``THRESHOLD`` of the arm's
*own* optimum (the exact V*(start) of its action set: the joint one for joint, IQL and
VDN, which act jointly; the reduced set's for reduced); the environment steps, every
stage counted, until the greedy return holds that threshold (``claims.greedy_time``),
censored at the run's last step when it never does; and, for the agents, the value error
(mean ``|V - V*|`` over valid states, ``report.agents.q_errors``).

An endpoint (``Endpoint``) compares arm A with arm B of one ablation on one of three kinds:

* ``success``: Fisher's exact test (two-sided) of the two success rates; the effect is
  the difference of the rates with Newcombe's hybrid score interval (each rate's own
  interval is Clopper-Pearson's);
* ``time``: the log-rank test (two-sided) of the censored times; the effect is
  RMST(A) / RMST(B) - 1, the restricted mean times up to the shorter arm's budget, with
  its percentile bootstrap interval (each arm's runs resampled on their own);
* ``value``: the Mann-Whitney U test (two-sided) of the per-seed value errors; the
  effect is median(A) / median(B) - 1 with its percentile bootstrap interval.

The verdict (``verdict``) reads the effect against the endpoint's direction (+1: A's is
larger, -1: smaller, in the effect's own sign) and margin: Holm-adjusted p < alpha,
*reproduced* when the effect's sign is the direction, else *opposite*; otherwise *no
meaningful effect* when the interval lies within +-margin, *underpowered* when the plan
declared it so, else *inconclusive*. Holm runs within each study's primary endpoints
and, apart, within its secondary ones. A comparison whose answer the action sets decide
(``built_in``: an arm whose own optimum is below the threshold of the other's can never
succeed against it) is shown, never tested.

``outcome_shares`` simulates a design from the pilot: success counts drawn binomially
from the pilot's rates (``(k + 1/2) / (n + 1)``, so that 0 of 10 or 10 of 10 is not
taken for certain), times and value errors resampled from the pilot's runs, each
endpoint judged as above, Holm within the family, and counts each verdict.
``power_table`` takes as an endpoint's target the decided verdict it reaches most often
at the largest n, and its power as the share reaching it; ``power_at``, the share
reaching a given target (by default the one the pilot's point lies in).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
import scipy.stats

from carryjax.analysis import claims, rates, stats, survival
from carryjax.analysis.report import agents
from carryjax.env import optimal
from carryjax.learn import config
from carryjax.run import results

THRESHOLD = claims.CONVERGED  # success: final greedy return >= 0.9 of the arm's own V*
KINDS = ("success", "time", "value")
STUDIES = ("difficulty", "regime", "agents")
ROLES = ("primary", "secondary")
TESTS = {
    "success": "Fisher's exact test, two-sided; Newcombe's interval of the rate difference",
    "time": "log-rank test, two-sided; RMST ratio up to the shorter budget, bootstrap interval",
    "value": "Mann-Whitney U test, two-sided; ratio of medians, bootstrap interval",
}
# The smallest effect that matters, per kind, in the effect's units.
MARGINS = {
    "success": 0.2,  # a fifth of the runs: one run in five more or fewer succeeds
    "time": 0.2,  # a fifth of B's restricted mean time (the paper claims' time margin)
    "value": 0.2,  # a fifth of B's median value error
}
DECIDED = ("reproduced", "no meaningful effect", "opposite")
VERDICTS = (*DECIDED, "underpowered", "inconclusive")
BASELINE = "random"
REMEDIES = ("revised", "auto")  # the difficulty study's methods against the baseline
REGIME_ARMS = ("random", "curriculum", "auto")
AGENT_ARMS = ("joint", "reduced", "iql", "vdn")
AGENT_TASKS = {"agents": "hard", "agents_far": "far"}  # ablation -> the task it runs
BOOTSTRAP = 2_000  # resamples of a time or value effect's interval
POWER_BOOTSTRAP = 200  # the same, inside each power simulation


class Endpoint(NamedTuple):
    """One comparison: arm ``a`` against arm ``b`` of ``ablation`` on ``kind``."""

    id: str
    study: str  # "difficulty" | "regime" | "agents"
    ablation: str
    a: str
    b: str
    kind: str  # "success" | "time" | "value"
    direction: int  # +1: A's effect is positive (more success; longer), -1: negative
    margin: float
    role: str  # "primary" | "secondary"
    text: str  # the statement, in words

    @property
    def family(self) -> str:
        """Holm's family: the study and the role."""
        return f"{self.study} {self.role}"


@dataclasses.dataclass
class Outcome:
    """One arm's runs, `[S]` each, seeds in ``seeds`` order."""

    seeds: np.ndarray
    success: np.ndarray  # bool: final greedy return >= THRESHOLD of the arm's own V*
    fraction: np.ndarray  # final greedy return / the arm's own V*(start)
    time: np.ndarray  # env steps, every stage, until the greedy return holds THRESHOLD
    observed: np.ndarray  # bool: it did (else ``time`` is the run's last step, censored)
    env_steps: np.ndarray  # the run's environment steps in all
    v_own: float  # the arm's own exact V*(start)
    v_joint: float  # the joint action set's exact V*(start)
    value_error: np.ndarray | None = None  # mean |V - V*| over valid states (agents)

    @property
    def joint_fraction(self) -> np.ndarray:
        """Final greedy return / the joint action set's V*(start)."""
        return self.fraction * self.v_own / self.v_joint

    @property
    def budget(self) -> float:
        """The arm's environment-step budget: the most steps any of its runs took."""
        return float(np.max(self.env_steps))

    def take(self, index: np.ndarray) -> Outcome:
        """The runs at ``index`` (a resample)."""
        pick = lambda x: None if x is None else np.asarray(x)[index]  # noqa: E731
        return dataclasses.replace(
            self, **{f.name: pick(getattr(self, f.name)) for f in dataclasses.fields(self)
                     if f.name not in ("v_own", "v_joint")}
        )  # fmt: skip


class Test(NamedTuple):
    """An endpoint's test on data: the effect with its interval, the raw p-value."""

    effect: stats.Interval
    p: float


class Row(NamedTuple):
    """An endpoint judged: its test, the Holm-adjusted p and the verdict."""

    endpoint: Endpoint
    a: Outcome
    b: Outcome
    test: Test
    p_holm: float
    verdict: str


# ------------------------------------------------------------------------ the runs


def _v_joint(cfg: config.TrainConfig) -> float:
    """The joint action set's exact V* at the final stage's start, for any arm's config."""
    joint = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, action_set="joint"))
    params = config.env_params(joint.env, joint.stages[-1])
    return float(optimal.value_at_start(results.exact_solution(joint), params))


def outcome(res: results.Results, ablation: str, label: str, values: bool = False) -> Outcome:
    """Arm ``label`` of ``ablation``'s runs as an ``Outcome``; ``values``: with the value
    errors (the agents; its final weights read from the sweep's directory).

    Raises:
      results.MissingResults: the sweep has no such arm, or none of its runs.
    """
    arm = res.arm(ablation, label)
    if arm is None or len(arm.seeds) == 0:
        raise results.MissingResults(f"{res.directory}: no arm {label!r} in ablation {ablation}")
    fraction = claims.final_greedy(arm)
    time, censored = claims.greedy_time(arm, "steps")
    v_own, v_joint = float(arm.v_start[-1]), _v_joint(arm.config)
    value_error = None
    if values:
        cfg = arm.config
        valid = agents.valid_states(config.env_params(cfg.env, cfg.hard))
        q = agents.q_tables(arm, res.directory)
        value_error, _ = agents.q_errors(cfg.dqn.learner, q, results.exact_solution(cfg), valid)
    return Outcome(
        seeds=np.asarray(arm.seeds),
        success=fraction >= THRESHOLD,
        fraction=fraction,
        time=np.asarray(time, np.float64),
        observed=~np.asarray(censored, bool),
        env_steps=arm.results["env_steps"].astype(np.float64),
        v_own=v_own,
        v_joint=v_joint,
        value_error=value_error,
    )


def outcomes(res: results.Results, endpoints: Sequence[Endpoint]) -> dict[tuple[str, str], Outcome]:
    """Every arm the endpoints read: (ablation, arm) -> ``Outcome`` (value errors for the
    arms of a value endpoint's ablation)."""
    valued = {e.ablation for e in endpoints if e.kind == "value"}
    keys = sorted({(e.ablation, arm) for e in endpoints for arm in (e.a, e.b)})
    return {(abl, arm): outcome(res, abl, arm, abl in valued) for abl, arm in keys}


# ------------------------------------------------------------------------ the endpoints


def difficulty_endpoints(levels: Sequence[str]) -> list[Endpoint]:
    """Each remedy against random sampling on each level: success (primary) and the time
    to the threshold (secondary). The paper's direction: a remedy helps."""
    out = []
    for level in levels:
        for m in REMEDIES:
            name = {"revised": "revised sampling (k = 1)", "auto": "the automatic curriculum"}[m]
            out.append(Endpoint(f"{level}: {m} success", "difficulty", level, m, BASELINE,
                                "success", +1, MARGINS["success"], "primary",
                                f"{name} succeeds more often than random sampling"))  # fmt: skip
            out.append(Endpoint(f"{level}: {m} time", "difficulty", level, m, BASELINE,
                                "time", -1, MARGINS["time"], "secondary",
                                f"{name} holds 0.9 V* sooner than random sampling"))  # fmt: skip
    return out


def regime_endpoints(level: str) -> list[Endpoint]:
    """Sec. V-C on ``level``: the paper's curriculum against normal learning, success and
    time (primary: "converges much faster and becomes more stable"), and against the
    automatic curriculum (secondary). The automatic curriculum against normal learning
    is the difficulty study's (its success primary there, its time secondary)."""

    def e(i, a, b, kind, d, role, text):
        return Endpoint(f"{level} regime: {i}", "regime", level, a, b, kind, d,
                        MARGINS[kind], role, text)  # fmt: skip

    return [
        e("curriculum success", "curriculum", "random", "success", +1, "primary",
          "the paper's curriculum succeeds more often than normal learning"),
        e("curriculum time", "curriculum", "random", "time", -1, "primary",
          "the paper's curriculum holds 0.9 V* sooner than normal learning"),
        e("curriculum vs auto success", "curriculum", "auto", "success", +1, "secondary",
          "the paper's curriculum succeeds more often than the automatic one"),
        e("curriculum vs auto time", "curriculum", "auto", "time", -1, "secondary",
          "the paper's curriculum holds 0.9 V* sooner than the automatic one"),
    ]  # fmt: skip


# The agents study's comparisons, before the pilot: (ablation, A, B, kind, role).
AGENT_COMPARISONS = (
    ("agents", "vdn", "iql", "value", "primary"),
    ("agents_far", "iql", "joint", "success", "primary"),
    ("agents_far", "vdn", "joint", "success", "primary"),
    ("agents_far", "reduced", "joint", "success", "primary"),
    ("agents", "iql", "joint", "success", "secondary"),
    ("agents", "vdn", "joint", "success", "secondary"),
    ("agents", "reduced", "joint", "success", "secondary"),
    ("agents_far", "vdn", "iql", "value", "secondary"),
    *((abl, a, "joint", "time", "secondary") for abl in AGENT_TASKS for a in AGENT_ARMS[1:]),
)


def agent_endpoints(directions: Mapping[str, int]) -> list[Endpoint]:
    """``AGENT_COMPARISONS`` as endpoints, each with its direction from ``directions``
    (endpoint id -> +1 / -1: where the pilot's point lies; +1 when absent)."""
    out = []
    for ablation, a, b, kind, role in AGENT_COMPARISONS:
        eid = f"{AGENT_TASKS[ablation]}: {a} vs {b} {kind}"
        d = int(directions.get(eid, +1))
        word = {
            "success": ("succeeds more often than", "succeeds less often than"),
            "time": ("takes longer than", "holds 0.9 of its optimum sooner than"),
            "value": ("has a larger value error than", "has a smaller value error than"),
        }[kind][0 if d > 0 else 1]
        text = f"{agents.LABELS[a]} {word} {agents.LABELS[b]}"
        if kind != "value":
            text += " (each against its own optimum)"
        out.append(Endpoint(eid, "agents", ablation, a, b, kind, d, MARGINS[kind], role, text))
    return out


def built_in(a: Outcome, b: Outcome, names: tuple[str, str] = ("A", "B")) -> str:
    """Why a success comparison *against the joint V** follows from the action sets
    alone ("" if it does not): one arm's own optimum lies below the threshold of the
    joint V*, so it can never succeed against it (``names``: how to call A and B)."""
    for name, o in zip(names, (a, b), strict=True):
        if o.v_own < THRESHOLD * o.v_joint:
            return (
                f"{name}'s own optimum is {o.v_own / o.v_joint:.3f} of the joint V*, below "
                f"the threshold {THRESHOLD}: it cannot succeed against the joint V*"
            )
    return ""


# ------------------------------------------------------------------------ the tests


def newcombe(k_a: int, n_a: int, k_b: int, n_b: int, alpha: float = stats.ALPHA) -> stats.Interval:
    """``k_a / n_a - k_b / n_b`` with Newcombe's hybrid score interval (his method 10:
    each rate's Wilson interval, combined), which keeps its coverage near ``1 - alpha``
    at rates of 0 and 1, where the Wald interval collapses."""
    p_a, p_b = k_a / n_a, k_b / n_b
    conf = 1 - alpha
    lo_a, hi_a = scipy.stats.binomtest(k_a, n_a).proportion_ci(conf, "wilson")
    lo_b, hi_b = scipy.stats.binomtest(k_b, n_b).proportion_ci(conf, "wilson")
    d = p_a - p_b
    lo = d - np.sqrt((p_a - lo_a) ** 2 + (hi_b - p_b) ** 2)
    hi = d + np.sqrt((hi_a - p_a) ** 2 + (p_b - lo_b) ** 2)
    return stats.Interval(np.float64(d), np.float64(lo), np.float64(hi))


def _ratio_interval(point: float, values: np.ndarray, alpha: float) -> stats.Interval:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return stats.Interval(np.float64(point), np.float64(np.nan), np.float64(np.nan))
    return stats.percentile_interval(point, values, alpha)


def up_to(o: Outcome, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """An arm's times and event flags censored at ``tau`` (the shorter arm's budget): a run
    that reached the threshold after ``tau`` counts as censored there."""
    return np.minimum(o.time, tau), o.observed & (o.time <= tau)


def rmst_ratio(a: Outcome, b: Outcome, *, reps: int, seed: int, alpha: float) -> stats.Interval:
    """``RMST(A) / RMST(B) - 1`` up to the shorter budget, bootstrap interval (each arm's
    runs resampled on their own)."""
    tau = min(a.budget, b.budget)
    (ta, oa), (tb, ob) = up_to(a, tau), up_to(b, tau)
    point = survival.rmst(ta, oa, tau) / survival.rmst(tb, ob, tau) - 1
    rng = np.random.default_rng(seed)
    ia, ib = stats.arm_indices(rng, len(ta), len(tb), reps, paired=False, unit="seeds")
    ra = survival.rmst_rows(ta[ia], oa[ia], tau)
    rb = survival.rmst_rows(tb[ib], ob[ib], tau)
    return _ratio_interval(point, ra / rb - 1, alpha)


def median_ratio(x: np.ndarray, y: np.ndarray, *, reps: int, seed: int, alpha: float):
    """``median(x) / median(y) - 1`` with its percentile bootstrap interval."""
    rng = np.random.default_rng(seed)
    ia, ib = stats.arm_indices(rng, len(x), len(y), reps, paired=False, unit="seeds")
    point = float(np.median(x) / np.median(y) - 1)
    values = np.median(x[ia], axis=1) / np.median(y[ib], axis=1) - 1
    return _ratio_interval(point, values, alpha)


def test(
    endpoint: Endpoint,
    a: Outcome,
    b: Outcome,
    *,
    reps: int = BOOTSTRAP,
    seed: int = 0,
    alpha: float = stats.ALPHA,
) -> Test:
    """The endpoint's test on arms A and B (``TESTS``)."""
    if endpoint.kind == "success":
        k_a, k_b = int(a.success.sum()), int(b.success.sum())
        n_a, n_b = len(a.success), len(b.success)
        return Test(newcombe(k_a, n_a, k_b, n_b, alpha), rates.fisher_exact(k_a, n_a, k_b, n_b))
    if endpoint.kind == "time":
        tau = min(a.budget, b.budget)
        with np.errstate(invalid="ignore", divide="ignore"):  # no variance: p is NaN, then 1
            p = survival.logrank(*up_to(a, tau), *up_to(b, tau))
        effect = rmst_ratio(a, b, reps=reps, seed=seed, alpha=alpha)
        return Test(effect, 1.0 if not np.isfinite(p) else p)
    if endpoint.kind == "value":
        if a.value_error is None or b.value_error is None:
            raise ValueError(f"{endpoint.id}: the arms carry no value errors")
        x, y = np.asarray(a.value_error), np.asarray(b.value_error)
        p = float(scipy.stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)
        return Test(median_ratio(x, y, reps=reps, seed=seed, alpha=alpha), p)
    raise ValueError(f"{endpoint.id}: kind {endpoint.kind!r} must be one of {KINDS}")


def verdict(effect: stats.Interval, p_holm: float, direction: int, margin: float,
            underpowered: bool = False, alpha: float = stats.ALPHA) -> str:  # fmt: skip
    """The verdict of an effect (module docstring)."""
    if p_holm < alpha and float(effect.point) != 0:
        return "reproduced" if np.sign(float(effect.point)) == direction else "opposite"
    if np.isfinite(effect.lo) and -margin < float(effect.lo) and float(effect.hi) < margin:
        return "no meaningful effect"
    return "underpowered" if underpowered else "inconclusive"


def target_of(endpoint: Endpoint, effect: float) -> str:
    """The outcome a point effect lies in: beyond the margin, its direction's verdict;
    within it, no meaningful effect."""
    if abs(effect) < endpoint.margin:
        return "no meaningful effect"
    return "reproduced" if np.sign(effect) == endpoint.direction else "opposite"


def judge(
    endpoints: Sequence[Endpoint],
    data: Mapping[tuple[str, str], Outcome],
    *,
    underpowered: Mapping[str, bool] | None = None,
    reps: int = BOOTSTRAP,
    alpha: float = stats.ALPHA,
) -> list[Row]:
    """Every endpoint's test on ``data`` ((ablation, arm) -> ``Outcome``), Holm within each
    ``Endpoint.family``, and its verdict."""
    underpowered = underpowered or {}
    tests = [test(e, data[e.ablation, e.a], data[e.ablation, e.b], reps=reps, seed=i,
                  alpha=alpha) for i, e in enumerate(endpoints)]  # fmt: skip
    adjusted = stats.holm_within(np.array([t.p for t in tests]), [e.family for e in endpoints])
    return [
        Row(e, data[e.ablation, e.a], data[e.ablation, e.b], t, float(p),
            verdict(t.effect, float(p), e.direction, e.margin, underpowered.get(e.id, False),
                    alpha))
        for e, t, p in zip(endpoints, tests, adjusted, strict=True)
    ]  # fmt: skip


# ------------------------------------------------------------------------ power


def _simulated(o: Outcome, n: int, rng: np.random.Generator) -> Outcome:
    """``n`` runs like the pilot's ``o``: its runs resampled with replacement, the success
    flags then redrawn binomially from the pilot's smoothed rate (module docstring)."""
    drawn = o.take(rng.integers(0, len(o.seeds), n))
    rate = (o.success.sum() + 0.5) / (len(o.success) + 1)
    drawn.success = rng.random(n) < rate
    return drawn


def outcome_shares(
    endpoints: Sequence[Endpoint],
    pilot: Mapping[tuple[str, str], Outcome],
    n: int,
    *,
    reps: int = 400,
    seed: int = 0,
    alpha: float = stats.ALPHA,
) -> dict[str, dict[str, float]]:
    """Per endpoint, the share of ``reps`` simulated confirmations of ``n`` runs per arm
    (``_simulated``) giving each verdict, Holm within the endpoints' families."""
    if n < 2 or reps < 1:
        raise ValueError(f"n={n} must be >= 2 and reps={reps} >= 1")
    rng = np.random.default_rng(seed)
    counts = {e.id: dict.fromkeys(VERDICTS, 0) for e in endpoints}
    keys = sorted({(e.ablation, arm) for e in endpoints for arm in (e.a, e.b)})
    for _ in range(reps):
        data = {k: _simulated(pilot[k], n, rng) for k in keys}
        for row in judge(endpoints, data, reps=POWER_BOOTSTRAP, alpha=alpha):
            counts[row.endpoint.id][row.verdict] += 1
    return {eid: {v: c / reps for v, c in got.items()} for eid, got in counts.items()}


def power_at(endpoints, pilot, n: int, targets: Mapping[str, str] | None = None,
             **kwargs) -> dict[str, float]:  # fmt: skip
    """Per endpoint, the share of simulated confirmations of ``n`` runs per arm whose
    verdict is its target (``targets``; by default the pilot point's, ``target_of``)."""
    if targets is None:
        targets = {}
        for e in endpoints:
            t = test(e, pilot[e.ablation, e.a], pilot[e.ablation, e.b], reps=POWER_BOOTSTRAP)
            targets[e.id] = target_of(e, float(t.effect.point))
    shares = outcome_shares(endpoints, pilot, n, **kwargs)
    return {eid: shares[eid][targets[eid]] for eid in shares}


def power_table(endpoints, pilot, ns: Sequence[int], **kwargs):
    """The design's power over ``ns``: (targets, curves). An endpoint's target is the
    decided verdict its simulations reach most often at the largest n (the outcome the
    design is most likely to give; ties in ``DECIDED`` order), and its curve is the share
    reaching it at each n: endpoint id -> {n: power}."""
    shares = {n: outcome_shares(endpoints, pilot, n, **kwargs) for n in ns}
    top = shares[max(ns)]
    targets = {e.id: max(DECIDED, key=lambda v, e=e: (top[e.id][v], -DECIDED.index(v)))
               for e in endpoints}  # fmt: skip
    curves = {e.id: {n: shares[n][e.id][targets[e.id]] for n in ns} for e in endpoints}
    return targets, curves
