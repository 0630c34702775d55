"""What a run is, apart from its state: the static shape of its program (``Static``) and
its traced numbers (``RunSpec``), with the exact V* every run is measured against.

    spec = make_spec(config)        # RunSpec of one run
    specs = stack([spec_a, spec_b])  # RunSpec of two runs, leading axis [run]

Runs whose configs give equal ``Static`` share one compiled program; everything in a
``RunSpec`` is a traced leaf, so one program serves many configs vmapped side by side.
A program's stage count is the length of its specs' stage axis: the most stages of its
runs (``n_stages``), never fewer than ``N_STAGES``; a shorter run is padded with stages
of zero episodes, and such a stage ends it. The stage schedule the training step
follows is here too: ``stage_over`` and ``advance`` (when a stage's budget, in episodes
or env steps, is spent, and what comes next), ``progress`` (what epsilon and PER's beta
anneal over), ``stage_env`` and ``start_envs`` (a stage's environment and starts).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config, curriculum, per

N_STAGES = 2  # the fewest stages a program has (the paper grid's programs have 2)


@struct.dataclass
class RunSpec:
    """The traced numbers of one run; stack along a leading axis for many runs."""

    env: env.EnvParams  # geometry and rewards; start and max_steps come from the stage
    # n_stages: the program's stage count (``n_stages``), N_STAGES or more
    start: jax.Array  # (n_stages, 2, 2) int32 start cells per stage (greedy evaluation's)
    max_steps: jax.Array  # (n_stages,) int32
    episodes: jax.Array  # (n_stages,) int32 episode budget; 0 pads a shorter run
    target_period: jax.Array  # (n_stages,) int32 updates between target copies
    v_start: jax.Array  # (n_stages,) float32 exact V* at each stage's start
    optimal_steps: jax.Array  # (n_stages,) int32 optimal greedy path length
    v_star: jax.Array  # (nx, ny, nx, ny) float32 exact V* over the clamped lattice
    lr: jax.Array  # () float32 Adam learning rate
    revised: jax.Array  # () bool revised sampling (one success in every minibatch)
    eps_start: jax.Array  # () float32
    eps_end: jax.Array  # () float32
    eps_fraction: jax.Array  # () float32
    learning_starts: jax.Array  # () int32 transitions before the first update
    # start distributions (None: every stage's start is fixed): per stage, the first
    # n_start_table[stage] entries of start_table[stage] (flat lattice indices)
    start_table: jax.Array | None = None  # (n_stages, S) int32
    n_start_table: jax.Array | None = None  # (n_stages,) int32
    success_k: jax.Array | None = None  # () int32 success rows per minibatch (make_spec sets it)
    # prioritised replay (carryjax.learn.per), None unless dqn.sampling="prioritised"
    per: Any = None  # per.PERSpec of () float32 alpha, beta, eps
    # env-step budgets (StageConfig.env_steps; 0: none), None unless Static.step_budgets
    env_steps: jax.Array | None = None  # (n_stages,) int32


@dataclasses.dataclass(frozen=True)
class Static:
    """What fixes a program's shapes; runs with equal ``Static`` share one program."""

    nx: int
    ny: int
    n_obstacles: int
    bounds: str
    action_set: str
    scale_obs: bool
    hidden: tuple[int, ...]
    batch_size: int
    capacity: int
    n_envs: int
    eval_horizon: int
    learner: str = "central"  # "central" | "iql" | "vdn" (config.DQNConfig.learner)
    fail: bool = False  # the carry can fail (env.EnvParams.fail)
    drawn_starts: bool = False  # some stage draws its start (RunSpec.start_table)
    prioritised: bool = False  # prioritised replay (dqn.sampling="prioritised")
    eps_carry: bool = False  # epsilon carried over between stages (dqn.eps_carry)
    step_budgets: bool = False  # some stage has an env-step budget (RunSpec.env_steps)
    # The run's stages (at least N_STAGES). Not part of the program's identity: runs of
    # different stage counts share a program, padded to the most (``n_stages``).
    n_stages: int = dataclasses.field(default=N_STAGES, compare=False)


def _drawn_starts(cfg: config.TrainConfig) -> bool:
    if cfg.schedule == "auto":  # the band stages draw
        return True
    return any(s.task and env.TASKS[s.task].starts != "fixed" for s in cfg.stages)


def n_stages(configs: Sequence[config.TrainConfig]) -> int:
    """The stage count of the program that runs ``configs`` side by side: the most stages
    of any of them, never fewer than ``N_STAGES``."""
    return max(static_of(c).n_stages for c in configs)


def static_of(cfg: config.TrainConfig) -> Static:
    params = config.env_params(cfg.env, cfg.stages[0])
    env_cfg = config.stage_env_config(cfg.env, cfg.stages[0])
    return Static(
        nx=params.nx,
        ny=params.ny,
        n_obstacles=len(env_cfg.obstacles),
        bounds=env_cfg.bounds,
        action_set=env_cfg.action_set,
        scale_obs=env_cfg.scale_obs,
        hidden=tuple(cfg.dqn.hidden),
        batch_size=cfg.dqn.batch_size,
        capacity=cfg.dqn.capacity,
        n_envs=cfg.n_envs,
        eval_horizon=cfg.eval_horizon,
        learner=cfg.dqn.learner,
        fail=params.fail,
        drawn_starts=_drawn_starts(cfg),
        prioritised=cfg.dqn.sampling == "prioritised",
        eps_carry=cfg.dqn.eps_carry,
        step_budgets=any(s.env_steps > 0 for s in cfg.stages),
        n_stages=max(N_STAGES, len(cfg.stages)),
    )


def success_k(dqn: config.DQNConfig) -> int:
    """Success rows per minibatch: ``dqn.success_k``, else 1 for revised sampling, 0 else."""
    if dqn.success_k >= 0:
        return dqn.success_k
    return int(dqn.sampling == "revised")


def make_spec(cfg: config.TrainConfig, n_stages: int | None = None) -> RunSpec:
    """The traced numbers of ``cfg``'s run, with the exact V* it is measured against
    (``cfg`` is validated first: ``config.validate`` checks an equal config once).

    Args:
      n_stages: the program's stage count (default: the run's own, ``Static.n_stages``);
        the run is padded to it with stages of zero episodes.

    Raises:
      config.ConfigError: a bad value, a band no start qualifies for, or more stages
        than ``n_stages``.
    """
    config.validate(cfg)
    stages = list(cfg.stages)
    n_stages = n_stages or static_of(cfg).n_stages
    params = [config.env_params(cfg.env, s) for s in stages]
    solution = optimal.solution(params[0])  # cached: the runs of a geometry share it
    v_start, steps = [], []
    for p in params:
        v_start.append(float(optimal.value_at_start(solution, p)))
        steps.append(int(optimal.greedy_rollout(solution.q, p).steps))
    pad = n_stages - len(stages)
    if pad < 0:
        raise config.ConfigError(f"schedule: {len(stages)} stages, more than n_stages={n_stages}")
    start = [np.asarray(p.start) for p in params] + [np.asarray(params[-1].start)] * pad
    return RunSpec(
        env=params[0],
        start=jnp.asarray(np.stack(start), jnp.int32),
        max_steps=jnp.asarray([int(p.max_steps) for p in params] + [1] * pad, jnp.int32),
        episodes=jnp.asarray([s.episodes for s in stages] + [0] * pad, jnp.int32),
        target_period=jnp.asarray([s.target_period for s in stages] + [1] * pad, jnp.int32),
        v_start=jnp.asarray(v_start + [np.nan] * pad, jnp.float32),
        optimal_steps=jnp.asarray(steps + [-1] * pad, jnp.int32),
        v_star=solution.v,
        lr=jnp.float32(cfg.dqn.lr),
        revised=jnp.bool_(cfg.dqn.sampling == "revised"),
        eps_start=jnp.float32(cfg.dqn.eps_start),
        eps_end=jnp.float32(cfg.dqn.eps_end),
        eps_fraction=jnp.float32(cfg.dqn.eps_fraction),
        learning_starts=jnp.int32(cfg.dqn.learning_starts),
        **(_start_tables(cfg, params, pad) if _drawn_starts(cfg) else {}),
        success_k=jnp.int32(success_k(cfg.dqn)),
        per=per.spec_of(cfg.dqn) if cfg.dqn.sampling == "prioritised" else None,
        env_steps=_step_budgets(cfg, pad),
    )


def _step_budgets(cfg: config.TrainConfig, pad: int) -> jax.Array | None:
    """`[n_stages]` int32 each stage's env-step budget (0: none), or None when no stage
    has one (``Static.step_budgets``: the program then leaves step budgets out)."""
    if not static_of(cfg).step_budgets:
        return None
    return jnp.asarray([s.env_steps for s in cfg.stages] + [0] * pad, jnp.int32)


def _start_tables(cfg: config.TrainConfig, params: list, pad: int) -> dict[str, jax.Array]:
    """Each stage's start distribution (``optimal.with_starts``; an automatic
    curriculum's band stages: ``curriculum.band_tables``); a fixed start is a table of
    one entry, and a padding stage repeats the last stage's."""
    tables, counts = [], []
    bands = curriculum.band_tables(cfg) if cfg.schedule == "auto" else []
    for i, (s, p) in enumerate(zip(cfg.stages, params, strict=True)):
        task = env.TASKS[s.task] if s.task else None
        if i < len(bands):
            tables.append(np.asarray(bands[i].start_table))
            counts.append(int(bands[i].n_start_table))
        elif task is None or task.starts == "fixed":
            table = np.zeros(int(np.prod(p.lattice_shape)), np.int32)
            table[0] = int(optimal.state_index(jnp.asarray(p.start), p))
            tables.append(table), counts.append(1)
        else:
            drawn = optimal.with_starts(p, task.starts, task.band)
            tables.append(np.asarray(drawn.start_table)), counts.append(int(drawn.n_start_table))
    tables, counts = tables + tables[-1:] * pad, counts + counts[-1:] * pad
    return {
        "start_table": jnp.asarray(np.stack(tables), jnp.int32),
        "n_start_table": jnp.asarray(counts, jnp.int32),
    }


def last_stage(spec: RunSpec) -> int:
    """The index of a program's last stage (its specs' stage axis, static under jit)."""
    return spec.episodes.shape[-1] - 1


def stage_over(
    spec: RunSpec, stage: jax.Array, stage_episodes: jax.Array, stage_steps: jax.Array
) -> jax.Array:
    """`[]` bool whether ``stage``'s budget is spent: its recorded episodes reached its
    episode budget, or (where it has one) its env steps reached its step budget."""
    over = stage_episodes >= spec.episodes[stage]
    if spec.env_steps is None:
        return over
    budget = spec.env_steps[stage]
    return over | ((budget > 0) & (stage_steps >= budget))


def progress(
    spec: RunSpec, stage: jax.Array, episodes: jax.Array, steps: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The counter and horizon that epsilon's schedule and PER's beta anneal over in
    ``stage``: its env steps over its step budget where it has one, else its episodes
    over its episode budget (``episodes``, ``steps``: `[]` done so far)."""
    if spec.env_steps is None:
        return episodes, spec.episodes[stage]
    by_steps = spec.env_steps[stage] > 0
    return (
        jnp.where(by_steps, steps, episodes),
        jnp.where(by_steps, spec.env_steps[stage], spec.episodes[stage]),
    )


def advance(
    spec: RunSpec,
    stage: jax.Array,
    active: jax.Array,
    stage_episodes: jax.Array,
    stage_steps: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """After a step: whether the run moves on to its next stage (``stage_over``), its
    stage then, and whether it is still running (not past its last stage, nor on a
    padding stage of zero episodes).

    Args:
      stage: `[]` int32 the run's stage (``n_stages`` once finished).
      stage_episodes, stage_steps: `[]` and `[n_stages]` int32 after the step.
    """
    last = last_stage(spec)
    now = jnp.minimum(stage, last)
    switch = active & stage_over(spec, now, stage_episodes, stage_steps[now])
    next_stage = stage + switch.astype(jnp.int32)
    next_budget = spec.episodes[jnp.minimum(next_stage, last)]
    still = active & (next_stage <= last) & jnp.where(switch, next_budget > 0, True)
    return switch, next_stage, still


def stage_env(spec: RunSpec, stage: jax.Array) -> env.EnvParams:
    """The environment of ``stage`` (clipped to the last stage): its start, step limit
    and start distribution."""
    stage = jnp.minimum(stage, last_stage(spec))
    params = spec.env.replace(start=spec.start[stage], max_steps=spec.max_steps[stage])
    if spec.start_table is None:
        return params
    return params.replace(
        start_table=spec.start_table[stage], n_start_table=spec.n_start_table[stage]
    )


def start_envs(
    spec: RunSpec, stage: jax.Array, n_envs: int, key: jax.Array | None = None
) -> env.EnvState:
    """Every env at ``stage``'s start; drawn from its distribution with ``key`` (which a
    fixed start leaves unused)."""
    if spec.start_table is None:
        cells = jnp.broadcast_to(spec.start[jnp.minimum(stage, last_stage(spec))], (n_envs, 2, 2))
        return env.EnvState(cells=cells, time=jnp.zeros(n_envs, jnp.int32))
    keys = jax.random.split(key, n_envs)
    return jax.vmap(env.reset, (0, None))(keys, stage_env(spec, stage))[1]


def stack(trees: Sequence[Any]) -> Any:
    """Stack pytrees of equal structure along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
