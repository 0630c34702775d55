"""What a run is, apart from its state: the static shape of its program (``Static``) and
its traced numbers (``RunSpec``), with the exact V* every run is measured against.

    spec = make_spec(config)        # RunSpec of one run
    specs = stack([spec_a, spec_b])  # RunSpec of two runs, leading axis [run]

Runs whose configs give equal ``Static`` share one compiled program; everything in a
``RunSpec`` is a traced leaf, so one program serves many configs vmapped side by side.
A run is padded to ``N_STAGES`` stages; a stage with a zero episode budget ends it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from carryjax import config, env, optimal, per

N_STAGES = 2


@struct.dataclass
class RunSpec:
    """The traced numbers of one run; stack along a leading axis for many runs."""

    env: env.EnvParams  # geometry and rewards; start and max_steps come from the stage
    start: jax.Array  # (N_STAGES, 2, 2) int32 start cells per stage
    max_steps: jax.Array  # (N_STAGES,) int32
    episodes: jax.Array  # (N_STAGES,) int32 episode budget; 0 pads a shorter run
    target_period: jax.Array  # (N_STAGES,) int32 updates between target copies
    v_start: jax.Array  # (N_STAGES,) float32 exact V* at each stage's start
    optimal_steps: jax.Array  # (N_STAGES,) int32 optimal greedy path length
    v_star: jax.Array  # (nx, ny, nx, ny) float32 exact V* over the clamped lattice
    lr: jax.Array  # () float32 Adam learning rate
    revised: jax.Array  # () bool revised sampling (one success in every minibatch)
    eps_start: jax.Array  # () float32
    eps_end: jax.Array  # () float32
    eps_fraction: jax.Array  # () float32
    learning_starts: jax.Array  # () int32 transitions before the first update
    # start distributions (None: every stage's start is fixed): per stage, the first
    # n_start_table[stage] entries of start_table[stage] (flat lattice indices)
    start_table: jax.Array | None = None  # (N_STAGES, S) int32
    n_start_table: jax.Array | None = None  # (N_STAGES,) int32
    success_k: jax.Array | None = None  # () int32 success rows per minibatch (make_spec sets it)
    # prioritised replay (carryjax.per), None unless dqn.sampling="prioritised"
    per: Any = None  # per.PERSpec of () float32 alpha, beta, eps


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


def _drawn_starts(cfg: config.TrainConfig) -> bool:
    return any(s.task and env.TASKS[s.task].starts != "fixed" for s in cfg.stages)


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
    )


def success_k(dqn: config.DQNConfig) -> int:
    """Success rows per minibatch: ``dqn.success_k``, else 1 for revised sampling, 0 else."""
    if dqn.success_k >= 0:
        return dqn.success_k
    return int(dqn.sampling == "revised")


def make_spec(cfg: config.TrainConfig) -> RunSpec:
    """The traced numbers of ``cfg``'s run, with the exact V* it is measured against
    (``cfg`` is validated first: ``config.validate`` checks an equal config once)."""
    config.validate(cfg)
    stages = list(cfg.stages)
    params = [config.env_params(cfg.env, s) for s in stages]
    solution = optimal.solution(params[0])  # cached: the runs of a geometry share it
    v_start, steps = [], []
    for p in params:
        v_start.append(float(optimal.value_at_start(solution, p)))
        steps.append(int(optimal.greedy_rollout(solution.q, p).steps))
    pad = N_STAGES - len(stages)
    if pad < 0:
        raise config.ConfigError(f"schedule: at most {N_STAGES} stages are supported")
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
    )


def _start_tables(cfg: config.TrainConfig, params: list, pad: int) -> dict[str, jax.Array]:
    """Each stage's start distribution (``optimal.with_starts``); a fixed start is a
    table of one entry, and a padding stage repeats the last stage's."""
    tables, counts = [], []
    for s, p in zip(cfg.stages, params, strict=True):
        task = env.TASKS[s.task] if s.task else None
        if task is None or task.starts == "fixed":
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


def stack(trees: Sequence[Any]) -> Any:
    """Stack pytrees of equal structure along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
