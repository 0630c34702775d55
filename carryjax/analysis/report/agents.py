"""The agents ablation's section and figure: the robots as one agent (joint 25 or reduced
5 + 5 actions) or as two (IQL, VDN), every arm measured against the exact joint optimum.

    python -m carryjax report agents runs/agents --out figures
    # -> figures/AGENTS.md and figures/fig_agents.png

From a sweep of ``sweeps/agents.toml`` or the studies' pilot (arms named ``joint``,
``reduced``, ``iql``, ``vdn`` in an ablation ``agents``). Per seed it measures, on the
final task (hard):

- ``greedy / V*``: the final greedy return from the hard start over the exact *joint*
  V* (the reduced arm's own optimum is lower: one robot moves a step);
- ``all-starts success``: the greedy policy's success rate over every valid start;
- ``value error``: mean over valid states of ``|V(s) - V*(s)|``, V the learner's own
  estimate (``train.estimated_value``: max Q, VDN's sum of the heads' maxima, IQL's
  mean of them) and V* that of the arm's own action set;
- ``Q error``: mean over valid states and actions of ``|Q - Q*|`` where the
  decomposition defines it: the central arms' Q against their action set's Q*; VDN's
  ``Q1(s, a1) + Q2(s, a2)`` against the joint ``Q*(s, 5 a1 + a2)``; IQL's ``Qi(s, ai)``
  against ``max_aj Q*(s, ai, aj)`` (robot i's move when its partner moves best), since
  an IQL head estimates the team's value on its own and ``Q1 + Q2`` counts it twice;
- ``steps to the joint return``: environment steps until the hard-start greedy return
  (evaluated after every chunk) first reaches the joint arm's final greedy return (its
  IQM over seeds); a run that never does is censored at its last environment step.

A sweep may hold the same four arms on a harder task of the family (ablation
``agents_far``: the ``far`` task); each task present gets its own table, and its claims
join one family. The verdicts are the project's (``carryjax.analysis.claims``): the paired
bootstrap of IQM(A) - IQM(B) over seeds (``stats.paired_difference``), each claim's
margin declared here before the data, the rule ``claims.verdict`` (reproduced / no
meaningful effect / opposite / inconclusive) and Holm's correction across this family
(``claims.evaluate_claims(..., family=...)``), apart from the paper's claims.
``write`` writes the page; the figure is ``carryjax.analysis.figures``'s (``fig_agents``,
from the page's ``tasks``), whose ``write_agents`` does both for ``report agents`` and
for the figures command's ``--agents`` (which puts the section into REPORT.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from carryjax import env
from carryjax.analysis import claims, stats
from carryjax.analysis.report import text
from carryjax.env import optimal
from carryjax.learn import config, dqn, networks, train
from carryjax.run import io, results

# The agents ablations a sweep may hold: name -> (the task's name, how the section calls it).
ABLATIONS = {
    "agents": ("hard", "the paper's hard task with curriculum"),
    "agents_far": ("far", "the family's far task, one stage"),
}
ABLATION = "agents"
ARMS = ("joint", "reduced", "iql", "vdn")
LABELS = {"joint": "joint 25", "reduced": "reduced 5+5", "iql": "IQL", "vdn": "VDN"}


@dataclasses.dataclass
class ArmMetrics:
    """One arm's per-seed measurements, `[S]` each, seeds in ``seeds`` order."""

    seeds: np.ndarray
    greedy_fraction: np.ndarray  # final greedy return / joint V*(hard start)
    all_starts: np.ndarray
    value_error: np.ndarray
    q_error: np.ndarray
    steps_to_joint: np.ndarray  # env steps, censored at the run's last step
    reached: np.ndarray  # bool: steps_to_joint is not censored
    env_steps: np.ndarray  # the run's environment steps in all
    curve_steps: np.ndarray  # [S, chunk] env steps at each evaluation
    curve_fraction: np.ndarray  # [S, chunk] hard-start greedy return / joint V*
    v_own: float  # the exact V*(start) of the arm's own action set


class Hypothesis(NamedTuple):
    """One claim of the section, A against B on an ``ArmMetrics`` field; ``direction`` and
    ``margin`` as in ``claims.Claim`` (+1: A > B, -1: A < B, 0: A and B differ little)."""

    id: str
    text: str
    a: str
    b: str
    metric: str
    direction: int
    margin: float
    units: str
    relative: bool = False


_STEPS = "fraction of B's"
HYPOTHESES = (
    Hypothesis("vdn-reduced-steps", "VDN reaches the joint arm's greedy return in fewer "
               "environment steps than reduced actions", "vdn", "reduced", "steps_to_joint",
               -1, 0.2, _STEPS, True),
    Hypothesis("iql-reduced-steps", "IQL reaches the joint arm's greedy return in fewer "
               "environment steps than reduced actions", "iql", "reduced", "steps_to_joint",
               -1, 0.2, _STEPS, True),
    Hypothesis("vdn-joint-steps", "VDN reaches the joint arm's greedy return in fewer "
               "environment steps than the joint arm", "vdn", "joint", "steps_to_joint", -1,
               0.2, _STEPS, True),
    Hypothesis("vdn-joint-greedy", "VDN's final greedy policy is as good as the joint arm's",
               "vdn", "joint", "greedy_fraction", 0, 0.02, claims.V),
    Hypothesis("vdn-reduced-greedy", "VDN's final greedy policy is better than reduced "
               "actions' (against the joint V*)", "vdn", "reduced", "greedy_fraction", +1,
               0.02, claims.V),
    Hypothesis("vdn-iql-starts", "VDN's greedy policy succeeds from more starts than IQL's",
               "vdn", "iql", "all_starts", +1, 0.05, "share of valid starts"),
    Hypothesis("vdn-iql-value", "VDN's value estimate is closer to V* than IQL's", "vdn",
               "iql", "value_error", -1, 0.2, "fraction of B's", True),
)  # fmt: skip
MARGINS = {
    "steps_to_joint": "0.2: a fifth of B's steps (the paper claims' time-to-threshold margin)",
    "greedy_fraction": "0.02 = 1 - γ: what one step more on the way costs the final reward",
    "all_starts": "0.05: one valid start in twenty",
    "value_error": "0.2: a fifth of B's error",
}


# ------------------------------------------------------------------------ metrics


def q_tables(arm: results.ArmData, directory: Path | str) -> np.ndarray:
    """`[S, nx, ny, nx, ny, A]` each kept seed's final network outputs over the lattice,
    from the sweep ``directory``'s weights (``results.load_params``: checked against the
    arm's network, ``WrongShape`` if they are not its)."""
    cfg = arm.config
    env_params = config.env_params(cfg.env, cfg.hard)
    trainer = train.make_train(cfg)
    obs = jax.vmap(env.observation, (0, None))(optimal.all_cells(env_params), env_params)
    params = results.load_params(directory, arm)
    q = jax.jit(jax.vmap(lambda p: trainer.network.apply(p, obs)))(params)
    return np.asarray(q).reshape(len(arm.seeds), *env_params.lattice_shape, q.shape[-1])


def valid_states(env_params: env.EnvParams) -> np.ndarray:
    """`[nx, ny, nx, ny]` bool: the lattice states a run may start in (``env.valid_start``),
    those the value and Q errors average over."""
    cells = optimal.all_cells(env_params)
    valid = jax.vmap(env.valid_start, (0, None))(cells, env_params)
    return np.asarray(valid).reshape(env_params.lattice_shape)


def q_errors(learner: str, q: np.ndarray, solution: optimal.Solution, valid: np.ndarray):
    """Per seed: the value error and the Q error (module docstring) over ``valid`` states.

    Args:
      q: `[S, ..., A]` network outputs; ``solution`` the exact Q* and V* of the arm's own
        action set; ``valid``: `[...]` bool.
    """
    q_star, v_star = np.asarray(solution.q), np.asarray(solution.v)
    if learner == "central":
        value = q.max(-1)
        q_err = np.abs(q - q_star[None])
    else:
        heads = np.asarray(networks.split_heads(jnp.asarray(q), 2))  # [S, ..., 2, 5]
        value = np.asarray(dqn.factored_max_q(learner, jnp.asarray(heads)))
        pair = q_star.reshape(*q_star.shape[:-1], env.N_MOVES, env.N_MOVES)  # [..., a1, a2]
        if learner == "vdn":
            q_sum = heads[..., 0, :, None] + heads[..., 1, None, :]
            q_err = np.abs(q_sum - pair[None])
        else:  # each head against its move's value when the partner moves best
            marginal = np.stack([pair.max(-1), pair.max(-2)], axis=-2)  # [..., 2, 5]
            q_err = np.abs(heads - marginal[None])
        q_err = q_err.reshape(*q_err.shape[: 1 + valid.ndim], -1)
    value_err = np.abs(value - v_star[None])
    return value_err[:, valid].mean(-1), q_err[:, valid].mean((-1, -2))


def arm_metrics(
    res: results.Results,
    label: str,
    v_joint: float,
    joint_return: float | None,
    ablation: str = ABLATION,
) -> ArmMetrics:
    """``ArmMetrics`` of arm ``label`` of ``ablation``; ``joint_return`` the joint arm's
    final greedy return (None while measuring the joint arm itself: its own IQM is used)."""
    arm = res.arm(ablation, label)
    if arm is None or len(arm.seeds) == 0:
        raise results.MissingResults(f"{res.directory}: no arm {label!r} in ablation {ablation}")
    r = arm.results
    hard = arm.stage_index("hard")
    final_return = r["final_greedy_return"][:, hard].astype(np.float64)
    if joint_return is None:
        joint_return = float(stats.iqm(final_return))
    curve = r["eval_greedy_return"][:, :, hard].astype(np.float64)
    curve_steps = r["eval_env_steps"].astype(np.float64)
    hit = curve >= joint_return
    reached = hit.any(axis=1)
    first = np.argmax(hit, axis=1)
    env_steps = r["env_steps"].astype(np.float64)
    steps = np.where(reached, curve_steps[np.arange(len(first)), first], env_steps)
    cfg = arm.config
    valid = valid_states(config.env_params(cfg.env, cfg.hard))
    q = q_tables(arm, res.directory)
    value_err, q_err = q_errors(cfg.dqn.learner, q, results.exact_solution(cfg), valid)
    return ArmMetrics(
        seeds=np.asarray(arm.seeds),
        greedy_fraction=final_return / v_joint,
        all_starts=r["all_starts_success"].astype(np.float64),
        value_error=value_err,
        q_error=q_err,
        steps_to_joint=steps,
        reached=reached,
        env_steps=env_steps,
        curve_steps=curve_steps,
        curve_fraction=curve / v_joint,
        v_own=float(arm.v_start[hard]),
    )


class Task(NamedTuple):
    """One agents ablation measured: its arms' metrics, the joint V*(start) and the
    joint arm's final greedy return (IQM over seeds)."""

    ablation: str
    metrics: dict[str, ArmMetrics]
    v_joint: float
    joint_return: float


def measure(res: results.Results, ablation: str = ABLATION) -> Task:
    """Every arm's metrics of one agents ablation."""
    joint_arm = res.arm(ablation, "joint")
    if joint_arm is None:
        raise results.MissingResults(f"{res.directory}: no arm 'joint' in ablation {ablation}")
    v_joint = float(joint_arm.v_start[joint_arm.stage_index("hard")])
    joint = arm_metrics(res, "joint", v_joint, None, ablation)
    joint_return = float(stats.iqm(joint.greedy_fraction)) * v_joint
    metrics = {"joint": joint}
    for label in ARMS[1:]:
        metrics[label] = arm_metrics(res, label, v_joint, joint_return, ablation)
    return Task(ablation, metrics, v_joint, joint_return)


def measure_all(res: results.Results) -> list[Task]:
    """``measure`` of every agents ablation the sweep holds (``ABLATIONS`` order)."""
    names = {a["name"] for a in res.summary.get("ablations", [])}
    tasks = [measure(res, name) for name in ABLATIONS if name in names]
    if not tasks:
        raise results.MissingResults(f"{res.directory}: no ablation {' or '.join(ABLATIONS)}")
    return tasks


# ------------------------------------------------------------------------ verdicts


def _measure(task: Task, h: Hypothesis) -> claims.Measure:
    """The claims module's ``Measure`` of one hypothesis on one task's metrics."""

    def side(label: str) -> claims.Side:
        m = task.metrics[label]
        censored = ~m.reached if h.metric == "steps_to_joint" else None
        return claims.Side(LABELS[label], getattr(m, h.metric), m.seeds, censored)

    return lambda res, ctx: (side(h.a), side(h.b))


# The metrics measured against the joint arm's final return or the joint V*.
JOINT_REFERENCED = ("steps_to_joint", "greedy_fraction")


def built_in(task: Task, h: Hypothesis) -> str:
    """Why a hypothesis's answer on ``task`` follows from the action sets alone ("" if it
    does not): one of its arms has an own optimum below the joint arm's final return, so
    it can never reach that return, nor a greedy / joint V* above its own optimum's."""
    if h.metric not in JOINT_REFERENCED:
        return ""
    for label in (h.a, h.b):
        v_own = task.metrics[label].v_own
        if v_own < task.joint_return:
            return (f"{LABELS[label]}'s own optimum, {v_own:.2f}, lies below the joint arm's "
                    f"final return, {task.joint_return:.2f}")  # fmt: skip
    return ""


def built_ins(tasks: list[Task]) -> list[tuple[str, str, str]]:
    """(claim id, statement, why) of every hypothesis the action sets decide."""
    return [(f"{ABLATIONS[t.ablation][0]}: {h.id}", h.text, why) for t in tasks
            for h in HYPOTHESES if (why := built_in(t, h))]  # fmt: skip


def section_built_ins(tasks: list[Task]) -> list[str]:
    """The section's list of the hypotheses the action sets decide ([] if none)."""
    decided = built_ins(tasks)
    if not decided:
        return []
    lines = ["Built in, not tested (the action sets decide them):", ""]
    return lines + [f"- {cid}: {statement}: {why}." for cid, statement, why in decided] + [""]


def family(tasks: list[Task]) -> tuple[claims.Claim, ...]:
    """Every hypothesis on every task measured, as ``claims.Claim``s (one family), but
    those the action sets decide (``built_in``): they are shown, not tested."""
    out = []
    for task in tasks:
        name, _ = ABLATIONS[task.ablation]
        for h in HYPOTHESES:
            if built_in(task, h):
                continue
            out.append(claims.Claim(
                f"{name}: {h.id}", task.ablation, h.text, h.metric, h.direction, h.margin,
                h.units, h.relative, "fig_agents", _measure(task, h),
                time_to_threshold=h.metric == "steps_to_joint",
            ))  # fmt: skip
    return tuple(out)


def judge(res: results.Results, tasks: list[Task]) -> list[claims.Row]:
    """The family's rows under the project's verdict rule, Holm across the family."""
    return claims.evaluate_claims(res, family=family(tasks))


# ------------------------------------------------------------------------ outputs

_FORMAT: dict[str, Callable[[float], str]] = {
    "steps_to_joint": lambda x: f"{x / 1e3:,.0f}k",
    "greedy_fraction": lambda x: f"{x:.3f}",
    "all_starts": lambda x: f"{x:.3f}",
    "value_error": lambda x: f"{x:.1f}",
    "q_error": lambda x: f"{x:.1f}",
    "env_steps": lambda x: f"{x / 1e3:,.0f}k",
}


def _arm_table(res: results.Results, task: Task) -> list[str]:
    name, about = ABLATIONS[task.ablation]
    arm = res.arm(task.ablation, "joint")
    budget = " then ".join(f"{s.episodes:,} {t}" for t, s in
                           zip(arm.stage_names, arm.config.stages, strict=True))  # fmt: skip
    lines = [
        f"### {about.capitalize()} (`{name}`: ablation `{task.ablation}`, {budget} episodes)",
        "",
        f"Exact joint V*(start) = {task.v_joint:.2f}; the joint arm's final greedy return "
        f"(IQM over seeds) is {task.joint_return:.2f}.",
        "",
        "| arm | greedy / V* | all-starts success | value error | Q error | reached joint "
        "return | steps to it | env steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label in ARMS:
        m = task.metrics[label]
        cell = lambda name, m=m: _FORMAT[name](float(stats.iqm(getattr(m, name))))
        lines.append(
            f"| {LABELS[label]} | {cell('greedy_fraction')} | {cell('all_starts')} | "
            f"{cell('value_error')} | {cell('q_error')} | {int(m.reached.sum())}/"
            f"{len(m.seeds)} | {cell('steps_to_joint')} | {cell('env_steps')} |"
        )
    return lines + [""]


def section(res: results.Results, tasks: list[Task], rows: list[claims.Row]) -> list[str]:
    """The section's markdown lines: what ran, a table per task, the family's verdicts."""
    summary = res.summary
    steps = int(sum(m.env_steps.sum() for t in tasks for m in t.metrics.values()))
    whole = "" if steps == summary["env_steps"] else f" of its {summary['env_steps']:,}"
    lines = [
        "## The robots as two agents: IQL and VDN beside joint and reduced actions",
        "",
        f"`sweeps/{summary.get('name', 'agents')}.toml` (results `{res.directory}`): "
        f"{len(ARMS)} arms x "
        f"{len(summary['seeds'])} seeds on {len(tasks)} task{'s' * (len(tasks) > 1)}, "
        f"{steps:,} environment steps{whole} in the sweep's {summary['wall_seconds']:.0f} s "
        f"wall ({text.machine_text(summary)}). IQL and VDN: the "
        "paper's torso (MLP 16 -> 32) with a head of 5 moves per robot (10 outputs, the "
        "reduced arm's size), both robots epsilon-greedy on their own head and moving at "
        "once (joint action `5 a1 + a2`), the team reward, the same replay, target network "
        "and budgets. Every arm is measured against the exact joint optimum; the reduced "
        "arm's own optimum is lower "
        "(one robot moves a step), so it cannot reach the joint return.",
        "",
    ]
    for task in tasks:
        lines += _arm_table(res, task)
    lines += [
        "IQM over seeds. Value error: mean `|V - V*|` over valid states, V the learner's "
        "own estimate (max Q; VDN: the sum of the heads' maxima; IQL: their mean), V* of "
        "the arm's own action set. Q error: mean `|Q - Q*|` over valid states and actions: "
        "central arms against their action set's Q*, VDN's `Q1 + Q2` against the joint Q*, "
        "IQL's each head against `max_aj Q*(s, ai, aj)` (an IQL head values the team on its "
        "own; `Q1 + Q2` would count it twice). Steps to the joint return: environment steps "
        "until the start's greedy return first reaches the joint arm's final one, censored "
        "at the run's last step when never reached.",
        "",
        "Verdicts by the report's one rule (`carryjax.analysis.claims`: the paired bootstrap of "
        f"IQM(A) − IQM(B), {claims.CLAIM_REPS:,} resamples, each margin declared before "
        "the data), Holm's correction across these claims (a family apart from the "
        "paper's); *reproduced* reads here: the statement holds beyond its margin. "
        "Censored: runs that never reached the joint return, A · B.",
        "",
        "| claim | statement | A | B | A − B [95% CI] | hypothesis | margin (units) | ρ | "
        "censored | verdict | Holm-adjusted (p) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        c = row.claim
        lines.append(
            f"| {c.id} | {c.paper} | {row.a.label} | {row.b.label} | {text.interval_text(row)} "
            f"| {text.DIRECTION[c.direction]} | {text.margin_text(c)} ({c.units}) | "
            f"{text.rho_text(row)} | {text.censored_text(row)} | **{row.verdict}** | "
            f"**{row.adjusted}** ({text.p_text(row.p_adjusted)}) |"
        )
    counts = text.verdict_counts(r.adjusted for r in rows)
    lines += ["", f"- Holm-adjusted verdicts of the {len(rows)} claims: {counts}.", ""]
    lines += section_built_ins(tasks)
    lines += ["Margins:", ""] + [f"- {m}: {why}" for m, why in MARGINS.items()]
    return lines + ["", "![agents](fig_agents.png)", ""]


def markdown(res: results.Results, tasks: list[Task], rows: list[claims.Row]) -> str:
    """AGENTS.md: the section on its own page."""
    return "\n".join(section(res, tasks, rows))


class Page(NamedTuple):
    """The agents sweep measured and judged: its tasks (the figure's data), its claims'
    rows and the section's lines (AGENTS.md; REPORT.md includes them)."""

    res: results.Results
    tasks: list[Task]
    rows: list[claims.Row]
    lines: list[str]


def write(directory: Path | str, out: Path | str) -> Page:
    """Measure the agents sweep in ``directory`` and write ``out/AGENTS.md``; returns the
    page (``carryjax.analysis.figures.write_agents`` draws its ``fig_agents.png``)."""
    res = results.load_results(directory)
    tasks = measure_all(res)
    rows = judge(res, tasks)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lines = section(res, tasks, rows)
    io.atomic_write_bytes(out / "AGENTS.md", "\n".join(lines).encode())
    return Page(res, tasks, rows, lines)
