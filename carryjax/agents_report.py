"""The agents ablation's section and figure: the robots as one agent (joint 25 or reduced
5 + 5 actions) or as two (IQL, VDN), every arm measured against the exact joint optimum.

    python -m carryjax.agents_report runs/agents --out figures
    # -> figures/AGENTS.md and figures/fig_agents.png

From a sweep of ``sweeps/agents.toml`` (arms named ``joint``, ``reduced``, ``iql``, ``vdn``
in an ablation ``agents``). Per seed it measures, on the final task (hard):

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

Each verdict pairs the arms by seed (arms share each seed's initialisation and random
stream) and bootstraps the mean of the per-seed differences (10,000 resamples of the
seeds, a 95% percentile interval): a directional claim is *supported* when the interval
excludes 0 on its side, *contradicted* when it excludes 0 on the other, else
*inconclusive*; an equivalence claim is supported when the interval lies within its
margin. matplotlib is imported here, by the analysis layer's top (nothing imports it).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from flax import traverse_util  # noqa: E402

from carryjax import config, dqn, env, io, networks, optimal, results, stats, train  # noqa: E402

ABLATION = "agents"
ARMS = ("joint", "reduced", "iql", "vdn")
LABELS = {"joint": "joint 25", "reduced": "reduced 5+5", "iql": "IQL", "vdn": "VDN"}
COLORS = {"joint": "tab:blue", "reduced": "tab:orange", "iql": "tab:green", "vdn": "tab:red"}
REPS = 10_000
EQUIVALENCE_MARGIN = 0.05  # of V*, for "as good as" claims on greedy / V*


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


class Claim(NamedTuple):
    text: str
    a: str
    b: str
    metric: str  # an ArmMetrics field
    direction: str  # "less" | "greater" | "equivalent"


CLAIMS = (
    Claim(
        "VDN reaches the joint arm's greedy return in fewer environment steps than reduced actions",
        "vdn",
        "reduced",
        "steps_to_joint",
        "less",
    ),
    Claim(
        "IQL reaches the joint arm's greedy return in fewer environment steps than reduced actions",
        "iql",
        "reduced",
        "steps_to_joint",
        "less",
    ),
    Claim(
        "VDN reaches the joint arm's greedy return in fewer environment steps than the joint arm",
        "vdn",
        "joint",
        "steps_to_joint",
        "less",
    ),
    Claim(
        f"VDN's final greedy policy is as good as the joint arm's (within "
        f"{EQUIVALENCE_MARGIN:.2f} V*)",
        "vdn",
        "joint",
        "greedy_fraction",
        "equivalent",
    ),
    Claim(
        "VDN's final greedy policy is better than reduced actions' (against the joint V*)",
        "vdn",
        "reduced",
        "greedy_fraction",
        "greater",
    ),
    Claim(
        "VDN's greedy policy succeeds from more starts than IQL's",
        "vdn",
        "iql",
        "all_starts",
        "greater",
    ),
    Claim("VDN's value estimate is closer to V* than IQL's", "vdn", "iql", "value_error", "less"),
)


# ------------------------------------------------------------------------ metrics


def q_tables(arm: results.ArmData, params_file: Path) -> np.ndarray:
    """`[S, nx, ny, nx, ny, A]` each kept seed's final network outputs over the lattice."""
    cfg = arm.config
    env_params = config.env_params(cfg.env, cfg.hard)
    trainer = train.make_train(cfg)
    obs = jax.vmap(env.observation, (0, None))(optimal.all_cells(env_params), env_params)
    flat = io.load_npz(params_file)
    params = traverse_util.unflatten_dict({k: v[arm.kept] for k, v in flat.items()}, sep="/")
    q = jax.jit(jax.vmap(lambda p: trainer.network.apply(p, obs)))(params)
    return np.asarray(q).reshape(len(arm.seeds), *env_params.lattice_shape, q.shape[-1])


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
    res: results.Results, label: str, v_joint: float, joint_return: float | None
) -> ArmMetrics:
    """``ArmMetrics`` of arm ``label``; ``joint_return`` the joint arm's final greedy
    return (None while measuring the joint arm itself: its own IQM is used)."""
    arm = res.arm(ABLATION, label)
    if arm is None or len(arm.seeds) == 0:
        raise results.MissingResults(f"{res.directory}: no arm {label!r} in ablation {ABLATION}")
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
    env_params = config.env_params(cfg.env, cfg.hard)
    valid = np.asarray(
        jax.vmap(env.valid_start, (0, None))(optimal.all_cells(env_params), env_params)
    ).reshape(env_params.lattice_shape)
    q = q_tables(arm, res.directory / arm.key / "params.npz")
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
    )


def measure(res: results.Results) -> tuple[dict[str, ArmMetrics], float, float]:
    """Every arm's metrics, the joint V*(hard start) and the joint arm's greedy return."""
    joint_arm = res.arm(ABLATION, "joint")
    if joint_arm is None:
        raise results.MissingResults(f"{res.directory}: no arm 'joint' in ablation {ABLATION}")
    v_joint = float(joint_arm.v_start[joint_arm.stage_index("hard")])
    joint = arm_metrics(res, "joint", v_joint, None)
    joint_return = float(stats.iqm(joint.greedy_fraction)) * v_joint
    metrics = {"joint": joint}
    for label in ARMS[1:]:
        metrics[label] = arm_metrics(res, label, v_joint, joint_return)
    return metrics, v_joint, joint_return


# ------------------------------------------------------------------------ verdicts


def paired_bootstrap(a: np.ndarray, b: np.ndarray, reps: int = REPS, seed: int = 0):
    """Mean of the paired differences ``a - b`` `[S]` and its 95% percentile interval,
    the seeds resampled with replacement."""
    diff = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    idx = np.random.default_rng(seed).integers(0, len(diff), (reps, len(diff)))
    means = diff[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(diff.mean()), float(lo), float(hi)


def verdict(direction: str, lo: float, hi: float, margin: float = EQUIVALENCE_MARGIN) -> str:
    if direction == "equivalent":
        if -margin < lo and hi < margin:
            return "supported"
        return "contradicted" if lo >= margin or hi <= -margin else "inconclusive"
    sign = -1.0 if direction == "less" else 1.0
    lo, hi = sorted((sign * lo, sign * hi))
    return "supported" if lo > 0 else "contradicted" if hi < 0 else "inconclusive"


def paired(metrics: dict[str, ArmMetrics], claim: Claim):
    """The claim's two arms on their common seeds: (values of a, values of b)."""
    a, b = metrics[claim.a], metrics[claim.b]
    common = np.intersect1d(a.seeds, b.seeds)
    pick = lambda m: getattr(m, claim.metric)[np.searchsorted(m.seeds, common)]
    return pick(a), pick(b)


# ------------------------------------------------------------------------ outputs

_FORMAT: dict[str, Callable[[float], str]] = {
    "steps_to_joint": lambda x: f"{x / 1e3:,.0f}k",
    "greedy_fraction": lambda x: f"{x:.3f}",
    "all_starts": lambda x: f"{x:.3f}",
    "value_error": lambda x: f"{x:.1f}",
    "q_error": lambda x: f"{x:.1f}",
    "env_steps": lambda x: f"{x / 1e3:,.0f}k",
}


def markdown(res: results.Results, metrics: dict[str, ArmMetrics], v_joint, joint_return) -> str:
    """The section: what ran, the per-arm table, the paired verdicts, the caveats."""
    summary = res.summary
    cpu = summary.get("machine", {}).get("cpu", "unknown CPU")
    n_seeds = len(summary["seeds"])
    lines = [
        "## The robots as two agents: IQL and VDN beside joint and reduced actions",
        "",
        f"`sweeps/agents.toml`: {len(ARMS)} arms x {n_seeds} seeds on the hard task with "
        "curriculum (easy, then hard from its weights) at the paper's budgets, "
        f"{summary['env_steps']:,} environment steps in {summary['wall_seconds']:.0f} s wall "
        f"({cpu}, 2 cores as two devices, shared with other jobs). IQL and VDN: the paper's "
        "torso (MLP 16 -> 32) with a head of 5 moves per robot (10 outputs, the reduced "
        "arm's size), both robots epsilon-greedy on their own head and moving at once "
        "(joint action `5 a1 + a2`), the team reward, the same replay, target network and "
        "budgets. Every arm is measured against the exact joint optimum: V*(hard start) = "
        f"{v_joint:.2f}; the joint arm's final greedy return (IQM over seeds) is "
        f"{joint_return:.2f}. The reduced arm's own optimum is lower (one robot moves a "
        "step: 20 steps, not 11), so it cannot reach the joint return.",
        "",
        "| arm | greedy / V* | all-starts success | value error | Q error | reached joint "
        "return | steps to it | env steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label in ARMS:
        m = metrics[label]
        cell = lambda name, m=m: _FORMAT[name](float(stats.iqm(getattr(m, name))))
        lines.append(
            f"| {LABELS[label]} | {cell('greedy_fraction')} | {cell('all_starts')} | "
            f"{cell('value_error')} | {cell('q_error')} | {int(m.reached.sum())}/"
            f"{len(m.seeds)} | {cell('steps_to_joint')} | {cell('env_steps')} |"
        )
    lines += [
        "",
        "IQM over seeds. Value error: mean `|V - V*|` over valid states, V the learner's "
        "own estimate (max Q; VDN: the sum of the heads' maxima; IQL: their mean), V* of "
        "the arm's own action set. Q error: mean `|Q - Q*|` over valid states and actions: "
        "central arms against their action set's Q*, VDN's `Q1 + Q2` against the joint Q*, "
        "IQL's each head against `max_aj Q*(s, ai, aj)` (an IQL head values the team on its "
        "own; `Q1 + Q2` would count it twice). Steps to the joint return: censored at the "
        "run's last step when never reached.",
        "",
        "| claim | A - B (mean of paired differences) [95% CI] | verdict |",
        "|---|---|---|",
    ]
    for claim in CLAIMS:
        a, b = paired(metrics, claim)
        mean, lo, hi = paired_bootstrap(a, b)
        fmt = _FORMAT[claim.metric]
        if claim.metric in ("greedy_fraction", "all_starts"):
            fmt = lambda x: f"{x:+.3f}"
        lines.append(
            f"| {claim.text} | {fmt(mean)} [{fmt(lo)}, {fmt(hi)}] | "
            f"{verdict(claim.direction, lo, hi)} |"
        )
    lines += [
        "",
        f"Paired by seed over {n_seeds} seeds, {REPS:,} bootstrap resamples. Not yet run: "
        "the harder task of the task family (its fields have not landed).",
        "",
        "![agents](fig_agents.png)",
        "",
    ]
    return "\n".join(lines)


def figure(metrics: dict[str, ArmMetrics], path: Path) -> None:
    """Four panels: the hard-start greedy return over env steps (IQM of the seeds,
    each interpolated onto one grid), and per seed the final greedy / V*, the all-starts
    success and the steps to the joint arm's return (open: censored)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    top = max(float(m.curve_steps.max()) for m in metrics.values())
    grid = np.linspace(0, top, 200)
    for label, m in metrics.items():
        curves = np.stack(
            [np.interp(grid, s, f) for s, f in zip(m.curve_steps, m.curve_fraction, strict=True)]
        )
        ax.plot(grid / 1e3, stats.iqm(curves), color=COLORS[label], label=LABELS[label])
    ax.set(xlabel="environment steps (k)", ylabel="greedy return / joint V*", ylim=(-0.5, 1.05))
    ax.set_title("(a) hard-start greedy return while training")
    ax.legend()
    panels = (
        (axes[0, 1], "greedy_fraction", "final greedy return / joint V*", "(b) final policy"),
        (axes[1, 0], "all_starts", "success over all valid starts", "(c) from every start"),
        (axes[1, 1], "steps_to_joint", "env steps (k)", "(d) steps to the joint arm's return"),
    )
    for ax, name, ylabel, title in panels:
        for i, (label, m) in enumerate(metrics.items()):
            values = getattr(m, name) / (1e3 if name == "steps_to_joint" else 1.0)
            x = i + np.linspace(-0.15, 0.15, len(values))
            filled = m.reached if name == "steps_to_joint" else np.ones(len(values), bool)
            ax.scatter(x[filled], values[filled], color=COLORS[label], s=18)
            ax.scatter(x[~filled], values[~filled], facecolors="none", edgecolors=COLORS[label])
            ax.hlines(stats.iqm(values), i - 0.3, i + 0.3, color="k", lw=1.5)
        ax.set_xticks(range(len(metrics)), [LABELS[k] for k in metrics])
        ax.set(ylabel=ylabel)
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, help="a sweep of sweeps/agents.toml")
    parser.add_argument("--out", type=Path, default=Path("figures"))
    args = parser.parse_args(argv)
    try:
        res = results.load_results(args.runs)
        metrics, v_joint, joint_return = measure(res)
    except results.MissingResults as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    figure(metrics, args.out / "fig_agents.png")
    (args.out / "AGENTS.md").write_text(markdown(res, metrics, v_joint, joint_return))
    print(f"wrote {args.out / 'AGENTS.md'} and {args.out / 'fig_agents.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
