"""DQN training as one pure, jitted program, vmapped over runs (seeds x arms).

    trainer = make_train(config)                   # closes over everything static
    spec = make_spec(config)                       # traced per-run numbers (+ exact V*)
    state = jax.jit(trainer.train)(jax.random.PRNGKey(0), spec)   # one whole run

or, for many runs in lockstep with progress bars and checkpoints, ``fit`` below, which
calls ``trainer.run_chunk`` on stacked states between which plain Python reports,
evaluates and checkpoints.

A run is a list of stages (curriculum: easy then hard, weights carried over; buffer,
epsilon and Adam state start afresh). Every run is padded to ``N_STAGES`` stages; a
stage with a zero episode budget ends the run, so one program serves "easy", "hard" and
"curriculum" runs side by side. Budgets are in episodes, as in the paper: a run stops
learning once its own budget is spent, while runs beside it in the vmap go on; ``fit``
steps runs in tiles and moves the active ones into fewer tiles between chunks, so a
finished run soon stops costing steps. A run's numbers never depend on its neighbours,
its tile or its device.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # before jax starts: both CPU cores as two devices
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from carryjax import buffer as B
from carryjax import config as C
from carryjax import dqn, optimal, rng
from carryjax import env as E
from carryjax.networks import QNetwork, opaque_relu

N_STAGES = 2


# --------------------------------------------------------------------------- records


@struct.dataclass
class RunSpec:
    """The traced numbers of one run; stack along a leading axis for many runs."""

    env: E.EnvParams  # geometry and rewards; start and max_steps come from the stage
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


@struct.dataclass
class Episodes:
    """Running sums of the episode in flight, one entry per parallel env."""

    ret: jax.Array  # (n_envs,) float32 undiscounted return
    disc_ret: jax.Array  # (n_envs,) float32 discounted return (paper's "reward sum")
    disc: jax.Array  # (n_envs,) float32 gamma^t
    length: jax.Array  # (n_envs,) int32
    sum_max_q: jax.Array  # (n_envs,) float32 sum over steps of max_a Q(s_t, a)
    sum_over: jax.Array  # (n_envs,) float32 sum of max_a Q(s_t, a) - V*(s_t)
    n_over: jax.Array  # (n_envs,) int32 steps where V*(s_t) is defined (on the map)


METRICS = (
    "discounted_return",  # paper's "discounted reward sum"
    "episode_return",
    "length",
    "success",
    "mean_max_q",  # paper's "average of maximum Q value"
    "mean_overestimation",  # mean of max_a Q(s, a) - V*(s): ours, from the exact solver
    "stage",
    "env_steps",  # environment steps of the run when the episode ended
)


@struct.dataclass
class TrainState:
    params: Any  # network parameters
    target_params: Any
    opt_state: Any
    buffer: B.BufferState
    env_state: E.EnvState  # leaves with leading (n_envs,)
    episodes_in_flight: Episodes
    key: jax.Array  # (2,) uint32
    stage: jax.Array  # () int32 current stage; N_STAGES once finished
    stage_episodes: jax.Array  # () int32 episodes finished in this stage
    episodes: jax.Array  # () int32 episodes recorded in total
    updates: jax.Array  # () int32 gradient updates in this stage
    total_updates: jax.Array  # () int32
    env_steps: jax.Array  # () int32 environment steps in total
    lane_steps: jax.Array  # () int32 steps computed in this run's lane, active or not
    failed_episode: jax.Array  # () int32 first episode with a non-finite loss/params, or -1
    active: jax.Array  # () bool still learning
    metrics: jax.Array  # (max_episodes, len(METRICS)) float32, NaN until written


class Trainer(NamedTuple):
    """The pure functions of one compiled program (see ``make_train``)."""

    init: Callable[[chex.PRNGKey, RunSpec], TrainState]
    step: Callable[..., TrainState]  # (state, spec, axis_name=None)
    run_chunk: Callable[..., TrainState]  # (states, specs, n_steps, tile=None)
    train: Callable[[chex.PRNGKey, RunSpec], TrainState]
    evaluate: Callable[[Any, RunSpec], dict]
    evaluate_all_starts: Callable[[Any, RunSpec], jax.Array]
    network: QNetwork
    max_episodes: int


# ---------------------------------------------------------------------- static shape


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


def static_of(config: C.TrainConfig) -> Static:
    params = C.env_params(config.env, config.stages[0])
    return Static(
        nx=params.nx,
        ny=params.ny,
        n_obstacles=len(config.env.obstacles),
        bounds=config.env.bounds,
        action_set=config.env.action_set,
        scale_obs=config.env.scale_obs,
        hidden=tuple(config.dqn.hidden),
        batch_size=config.dqn.batch_size,
        capacity=config.dqn.capacity,
        n_envs=config.n_envs,
        eval_horizon=config.eval_horizon,
    )


_SOLUTIONS: dict[Any, optimal.Solution] = {}


def _solution(config: C.TrainConfig) -> optimal.Solution:
    """Exact solution for a config's geometry, cached: many runs share one."""
    env_cfg = dataclasses.replace(config.env, scale_obs=True)
    if env_cfg not in _SOLUTIONS:
        _SOLUTIONS[env_cfg] = optimal.solve(C.env_params(env_cfg, config.stages[0]))
    return _SOLUTIONS[env_cfg]


def make_spec(config: C.TrainConfig) -> RunSpec:
    """The traced numbers of ``config``'s run, with the exact V* it is measured against."""
    C.validate(config)
    stages = list(config.stages)
    params = [C.env_params(config.env, s) for s in stages]
    solution = _solution(config)
    v_start, steps = [], []
    for p in params:
        v_start.append(float(optimal.value_at_start(solution, p)))
        steps.append(int(optimal.greedy_rollout(solution.q, p).steps))
    pad = N_STAGES - len(stages)
    if pad < 0:
        raise C.ConfigError(f"schedule: at most {N_STAGES} stages are supported")
    start = [np.asarray(p.start) for p in params] + [np.asarray(params[-1].start)] * pad
    return RunSpec(
        env=params[0],
        start=jnp.asarray(np.stack(start), jnp.int32),
        max_steps=jnp.asarray([s.max_steps for s in stages] + [1] * pad, jnp.int32),
        episodes=jnp.asarray([s.episodes for s in stages] + [0] * pad, jnp.int32),
        target_period=jnp.asarray([s.target_period for s in stages] + [1] * pad, jnp.int32),
        v_start=jnp.asarray(v_start + [np.nan] * pad, jnp.float32),
        optimal_steps=jnp.asarray(steps + [-1] * pad, jnp.int32),
        v_star=solution.v,
        lr=jnp.float32(config.dqn.lr),
        revised=jnp.bool_(config.dqn.sampling == "revised"),
        eps_start=jnp.float32(config.dqn.eps_start),
        eps_end=jnp.float32(config.dqn.eps_end),
        eps_fraction=jnp.float32(config.dqn.eps_fraction),
        learning_starts=jnp.int32(config.dqn.learning_starts),
    )


def stack(trees: Sequence[Any]) -> Any:
    """Stack pytrees of equal structure along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


# --------------------------------------------------------------------------- program


def make_train(config: C.TrainConfig, max_episodes: int | None = None) -> Trainer:
    """Build the pure functions of one training program.

    Args:
      config: fixes the static shape (see ``Static``); its traced numbers come in the
        ``RunSpec`` given to each function, so one program serves many configs.
      max_episodes: length of the per-episode metric arrays (default: the config's
        total budget; a sweep passes the largest budget of its group).
    """
    C.validate(config)
    static = static_of(config)
    max_episodes = int(max_episodes or config.total_episodes)
    n_envs = static.n_envs
    network = QNetwork(
        n_actions=E.num_actions(static.action_set),
        hidden=static.hidden,
    )
    # The TD target's forward pass: the same network and bits, compiled faster.
    target_network = network.clone(activation=opaque_relu)
    buffer = B.make_buffer(static.capacity, static.batch_size)
    obs_dim = 2 * (3 + static.n_obstacles)

    def stage_env(spec: RunSpec, stage: jax.Array) -> E.EnvParams:
        stage = jnp.minimum(stage, N_STAGES - 1)
        return spec.env.replace(start=spec.start[stage], max_steps=spec.max_steps[stage])

    def optimizer(spec: RunSpec) -> optax.GradientTransformation:
        # Built inside the trace so the learning rate is a traced per-run number.
        # Flattened: Adam on one vector instead of six small arrays is fewer XLA ops.
        return optax.flatten(optax.adam(spec.lr))

    def fresh_episodes() -> Episodes:
        zf = jnp.zeros(n_envs, jnp.float32)
        zi = jnp.zeros(n_envs, jnp.int32)
        return Episodes(zf, zf, jnp.ones(n_envs, jnp.float32), zi, zf, zf, zi)

    def start_envs(spec: RunSpec, stage: jax.Array) -> E.EnvState:
        cells = jnp.broadcast_to(spec.start[jnp.minimum(stage, N_STAGES - 1)], (n_envs, 2, 2))
        return E.EnvState(cells=cells, time=jnp.zeros(n_envs, jnp.int32))

    def init(key: chex.PRNGKey, spec: RunSpec) -> TrainState:
        net_key, run_key = jax.random.split(key)
        params = network.init(net_key, jnp.zeros((obs_dim,), jnp.float32))
        return TrainState(
            params=params,
            target_params=params,
            opt_state=optimizer(spec).init(params),
            buffer=buffer.init(),
            env_state=start_envs(spec, jnp.int32(0)),
            episodes_in_flight=fresh_episodes(),
            key=run_key,
            stage=jnp.int32(0),
            stage_episodes=jnp.int32(0),
            episodes=jnp.int32(0),
            updates=jnp.int32(0),
            total_updates=jnp.int32(0),
            env_steps=jnp.int32(0),
            lane_steps=jnp.int32(0),
            failed_episode=jnp.int32(-1),
            active=spec.episodes[0] > 0,
            metrics=jnp.full((max_episodes, len(METRICS)), jnp.nan, jnp.float32),
        )

    def loss_fn(params, target_params, batch: B.Transition, env_params: E.EnvParams):
        observe = jax.vmap(E.observation, (0, None))
        obs_tm1 = observe(batch.cells.astype(jnp.int32), env_params)
        qa_tm1 = network.apply(params, obs_tm1, batch.action.astype(jnp.int32))
        q_t = target_network.apply(
            target_params, observe(batch.next_cells.astype(jnp.int32), env_params)
        )
        discount_t = jnp.where(batch.terminated, 0.0, env_params.discount)
        return dqn.squared_td_loss_of_taken(qa_tm1, batch.reward, discount_t, q_t)

    def step(state: TrainState, spec: RunSpec, axis_name: str | None = None) -> TrainState:
        """One vector step of ``n_envs`` environments and one gradient update, one run.

        A step in which the run does not learn (its buffer holds fewer than
        ``learning_starts`` transitions: the first steps of a stage) leaves out the
        loss, its gradient and Adam, at an eighth of the cost (about 20 vs 150 us, 8 runs
        on one core). Vmapped over runs with ``axis_name`` (the vmap's), the update is left out
        where no run of the vmap learns: a ``lax.cond`` on a predicate shared by the
        runs stays a branch under vmap (not both sides and a select).
        """
        # One split per step for every subkey (carryjax.rng: the words of jax.random.split).
        keys = rng.split(state.key, 2 + 2 * n_envs)
        key, sample_key = keys[0], keys[1]
        act_keys, env_keys = keys[2 : 2 + n_envs], keys[2 + n_envs :]
        stage = jnp.minimum(state.stage, N_STAGES - 1)
        env_params = stage_env(spec, stage)
        budget = spec.episodes[stage]
        active = state.active

        # Act.
        cells = state.env_state.cells  # (n_envs, 2, 2)
        obs = jax.vmap(E.observation, (0, None))(cells, env_params)
        q = network.apply(state.params, obs)  # (n_envs, A)
        eps = dqn.epsilon(
            state.stage_episodes, budget, spec.eps_start, spec.eps_end, spec.eps_fraction
        )
        actions = jax.vmap(dqn.epsilon_greedy, (0, 0, None))(act_keys, q, eps)
        _, env_state, reward, terminated, truncated, info = jax.vmap(
            E.step_autoreset, (0, 0, 0, None)
        )(env_keys, state.env_state, actions, env_params)

        # Store and learn.
        transitions = B.to_transition(cells, actions, reward, info["final_state"].cells, terminated)
        buf = buffer.add(state.buffer, transitions)
        batch = buffer.sample(buf, sample_key, spec.revised)
        do_update = active & (buf.size >= spec.learning_starts)
        if axis_name is None:
            any_learns = do_update
        else:
            any_learns = jax.lax.psum(do_update.astype(jnp.int32), axis_name) > 0

        def learn(params, target_params, opt_state, batch):
            loss, grads = jax.value_and_grad(loss_fn)(params, target_params, batch, env_params)
            param_updates, new_opt_state = optimizer(spec).update(grads, opt_state, params)
            new_params = optax.apply_updates(params, param_updates)
            # Selected here, a run of the tile that does not learn yet keeps its weights
            # in the same fused loops that update the others (3-5 us less than outside).
            return (
                loss,
                _where_tree(do_update, new_params, params),
                _where_tree(do_update, new_opt_state, opt_state),
            )

        def skip(params, target_params, opt_state, batch):
            return jnp.zeros((), jnp.float32), params, opt_state

        loss, params, opt_state = jax.lax.cond(
            any_learns, learn, skip, state.params, state.target_params, state.opt_state, batch
        )
        # Non-finite weights make the next loss non-finite, so the loss alone is checked.
        finite = jnp.isfinite(loss)
        updates = state.updates + do_update.astype(jnp.int32)
        target_params = _where_tree(
            do_update,
            dqn.periodic_target(params, state.target_params, updates, spec.target_period[stage]),
            state.target_params,
        )
        failed_now = do_update & ~finite & (state.failed_episode < 0)
        failed_episode = jnp.where(failed_now, state.episodes, state.failed_episode)

        # Episode bookkeeping.
        ep = state.episodes_in_flight
        max_q = q.max(axis=-1)
        v = optimal.lookup(spec.v_star, cells, env_params)
        on_map = jnp.isfinite(v)
        ep = Episodes(
            ret=ep.ret + reward,
            disc_ret=ep.disc_ret + ep.disc * reward,
            disc=ep.disc * env_params.discount,
            length=ep.length + 1,
            sum_max_q=ep.sum_max_q + max_q,
            sum_over=ep.sum_over + jnp.where(on_map, max_q - v, 0.0),
            n_over=ep.n_over + on_map.astype(jnp.int32),
        )
        done = terminated | truncated
        rank = jnp.cumsum(done) - 1
        record = active & done & (state.stage_episodes + rank < budget)
        slot = jnp.where(record, state.episodes + rank, max_episodes)  # out of range: dropped
        env_steps = state.env_steps + n_envs * active.astype(jnp.int32)
        rows = jnp.stack(  # (n_envs, len(METRICS)), in METRICS order
            [
                ep.disc_ret,
                ep.ret,
                ep.length.astype(jnp.float32),
                terminated.astype(jnp.float32),
                ep.sum_max_q / ep.length,
                ep.sum_over / jnp.maximum(ep.n_over, 1) + jnp.where(ep.n_over > 0, 0.0, jnp.nan),
                jnp.full(n_envs, stage, jnp.float32),
                jnp.full(n_envs, env_steps, jnp.float32),
            ],
            axis=-1,
        )
        metrics = state.metrics.at[slot].set(rows, mode="drop")
        ep = _where_tree(done, fresh_episodes(), ep)
        n_recorded = jnp.sum(record).astype(jnp.int32)
        stage_episodes = state.stage_episodes + n_recorded

        # Stage switch: weights carried over; buffer, epsilon, Adam and episodes afresh.
        switch = active & (stage_episodes >= budget)
        next_stage = state.stage + switch.astype(jnp.int32)
        next_budget = spec.episodes[jnp.minimum(next_stage, N_STAGES - 1)]
        still = active & (failed_episode < 0) & (next_stage < N_STAGES)
        still = still & jnp.where(switch, next_budget > 0, True)
        on_switch = partial(_where_tree, switch)
        return TrainState(
            params=params,
            target_params=on_switch(params, target_params),
            opt_state=on_switch(optimizer(spec).init(params), opt_state),
            buffer=_clear_if(switch, buf),
            env_state=on_switch(start_envs(spec, next_stage), env_state),
            episodes_in_flight=on_switch(fresh_episodes(), ep),
            key=key,
            stage=next_stage,
            stage_episodes=jnp.where(switch, 0, stage_episodes),
            episodes=state.episodes + n_recorded,
            updates=jnp.where(switch, 0, updates),
            total_updates=state.total_updates + do_update.astype(jnp.int32),
            env_steps=env_steps,
            lane_steps=state.lane_steps + 1,
            failed_episode=failed_episode,
            active=still,
            metrics=metrics,
        )

    def run_chunk(
        states: TrainState, specs: RunSpec, n_steps: jax.Array, tile: int | None = None
    ) -> TrainState:
        """Up to ``n_steps`` lockstep steps of a stack of runs (leading axis), stopping
        early once no run is active. The vmap is inside the loop, so finished runs cost
        a masked step but never a copy of their buffers.

        With ``tile``, the stack (a multiple of ``tile`` runs) is stepped one tile of
        ``tile`` runs after another, each tile until its own runs are done, so a tile
        with no active run costs nothing. ``fit`` packs the active runs into as few
        tiles as it can between chunks. A run's numbers do not depend on the tiling:
        its arithmetic is the same at every vmap size (tests/test_reliability.py).
        """
        vstep = jax.vmap(partial(step, axis_name=_TILE_AXIS), axis_name=_TILE_AXIS)

        def steps(s: TrainState, sp: RunSpec) -> TrainState:
            def cond(carry):
                i, s = carry
                return (i < n_steps) & jnp.any(s.active)

            def body(carry):
                i, s = carry
                return i + 1, vstep(s, sp)

            return jax.lax.while_loop(cond, body, (jnp.int32(0), s))[1]

        n_runs = states.active.shape[0]
        if tile is None or tile >= n_runs:
            return steps(states, specs)
        if n_runs % tile:
            raise ValueError(f"tile={tile} does not divide the {n_runs} runs")

        def split(x):
            return x.reshape(n_runs // tile, tile, *x.shape[1:])

        tiled, tiled_specs = jax.tree.map(split, states), jax.tree.map(split, specs)

        def one_tile(t, tiled):
            s = steps(*jax.tree.map(lambda x: x[t], (tiled, tiled_specs)))
            return jax.tree.map(lambda x, y: x.at[t].set(y), tiled, s)

        tiled = jax.lax.fori_loop(0, n_runs // tile, one_tile, tiled)
        return jax.tree.map(lambda x: x.reshape(n_runs, *x.shape[2:]), tiled)

    def train(key: chex.PRNGKey, spec: RunSpec) -> TrainState:
        """A whole run, start to end of budget, in one call (jit and vmap it)."""
        state = init(key, spec)
        return jax.lax.while_loop(lambda s: s.active, lambda s: step(s, spec), state)

    def greedy_action(params, cells: jax.Array, env_params: E.EnvParams) -> jax.Array:
        return jnp.argmax(network.apply(params, E.observation(cells, env_params))).astype(jnp.int32)

    def rollout(policy, start: jax.Array, env_params: E.EnvParams, horizon: int):
        """Deterministic greedy rollout (no slip): discounted return, success, steps."""

        def body(carry, _):
            cells, done, ret, disc, steps = carry
            next_cells, reward, terminated = E.transition(cells, policy(cells), env_params)
            live = ~done
            ret = ret + jnp.where(live, disc * reward, 0.0)
            steps = steps + live.astype(jnp.int32)
            cells = jnp.where(live, next_cells, cells)
            return (cells, done | terminated, ret, disc * env_params.discount, steps), None

        done0 = E.is_success(start, env_params)
        init_carry = (start, done0, jnp.float32(0), jnp.float32(1), jnp.int32(0))
        (_, done, ret, _, steps), _ = jax.lax.scan(body, init_carry, None, length=horizon)
        return ret, done, jnp.where(done, steps, -1)

    def evaluate(params, spec: RunSpec) -> dict:
        """Greedy policy from each stage's start: `[N_STAGES]` arrays. A padding stage
        (zero budget) reads NaN return and fraction, no success, and -1 steps."""

        def one(stage):
            env_params = stage_env(spec, stage)
            policy = lambda c: greedy_action(params, c, env_params)
            ret, success, steps = rollout(policy, env_params.start, env_params, static.eval_horizon)
            real = spec.episodes[stage] > 0
            return {
                "greedy_return": jnp.where(real, ret, jnp.nan),
                "greedy_fraction": jnp.where(real, ret / spec.v_start[stage], jnp.nan),
                "greedy_success": real & success,
                "greedy_steps": jnp.where(real, steps, -1),
                "optimal_steps": spec.optimal_steps[stage],
            }

        return jax.vmap(one)(jnp.arange(N_STAGES))

    def evaluate_all_starts(params, spec: RunSpec) -> jax.Array:
        """`[]` greedy success rate over every valid start of the clamped lattice: on the
        map, no robot on an obstacle, within the separation limit, not already a success.
        In clamp mode the greedy policy is tabulated once over the lattice (one batched
        forward pass) and rolled out by lookup; in penalty mode, where a rollout may leave
        the map, the network is queried at every step."""
        env_params = spec.env
        cells = optimal.all_cells(env_params)  # (S, 2, 2)
        valid = jax.vmap(_valid_start, (0, None))(cells, env_params)
        if static.bounds == "clamp":
            obs = jax.vmap(E.observation, (0, None))(cells, env_params)
            table = jnp.argmax(network.apply(params, obs), axis=-1).astype(jnp.int32)
            policy = lambda c: table[optimal.state_index(c, env_params)]
        else:
            policy = lambda c: greedy_action(params, c, env_params)
        _, success, _ = jax.vmap(lambda c: rollout(policy, c, env_params, static.eval_horizon))(
            cells
        )
        return jnp.sum(success & valid) / jnp.sum(valid)

    return Trainer(
        init=init,
        step=step,
        run_chunk=run_chunk,
        train=train,
        evaluate=evaluate,
        evaluate_all_starts=evaluate_all_starts,
        network=network,
        max_episodes=max_episodes,
    )


def metrics_dict(metrics: np.ndarray) -> dict[str, np.ndarray]:
    """``TrainState.metrics`` `[..., episode, len(METRICS)]` as name -> `[..., episode]`."""
    return {name: metrics[..., i] for i, name in enumerate(METRICS)}


_TILE_AXIS = "tile"  # the vmap over the runs of a tile (shard_map's mesh axis is "runs")


def _where_tree(pred: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where the scalar ``pred`` holds, else ``old``, leaf by leaf (``pred`` may
    also be `[n]` against leaves of leading axis ``n``)."""
    return jax.tree.map(lambda n, o: jnp.where(pred, n, o), new, old)


def _clear_if(switch: jax.Array, buf: B.BufferState) -> B.BufferState:
    """``B.clear`` where ``switch``; selects only the counters, never the stored data
    (a select over the data would copy the whole buffer every step)."""
    cleared = B.clear(buf)
    counters = ("size", "pos", "success_size", "success_pos")
    return buf._replace(
        **{f: jnp.where(switch, getattr(cleared, f), getattr(buf, f)) for f in counters}
    )


def _valid_start(cells: jax.Array, params: E.EnvParams) -> jax.Array:
    terms = E.reward_terms(cells, cells, params)
    return (terms["obstacle"] == 0) & (terms["separation"] == 0) & ~terms["success"]


# ------------------------------------------------------------------ host-side runner


@dataclasses.dataclass
class FitResult:
    """Results of ``fit`` as plain numpy arrays, one row per run."""

    metrics: dict[str, np.ndarray]  # name -> [run, episode]
    evals: dict[str, np.ndarray]  # name -> [run, chunk, stage]; plus "env_steps" [run, chunk]
    final: dict[str, np.ndarray]  # name -> [run, stage] greedy eval of the final weights
    all_starts_success: np.ndarray  # [run]
    failed_episode: np.ndarray  # [run] -1, or the episode where training became non-finite
    finished_at: np.ndarray  # [run] seconds from the start of the run loop to its end
    env_steps: np.ndarray  # [run]
    updates: np.ndarray  # [run]
    compile_seconds: float
    run_seconds: float
    chunks: int
    moves: int  # times the active runs were moved into fewer tiles between chunks
    lane_steps: int  # run-steps computed, masked and idle lanes of busy tiles included
    params: Any  # final network parameters, leaves [run, ...]


def _to_devices(tree: Any, sharding: jax.sharding.Sharding) -> Any:
    """Place host arrays (the same on every process) as global arrays split by ``sharding``.

    Each process fills only its own devices' shards, so this works unchanged across the
    processes of a ``jax.distributed`` cluster.
    """

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _host(x: jax.Array) -> np.ndarray:
    """A global array as one numpy array on every process (gathered across hosts)."""
    if isinstance(x, jax.Array) and jax.process_count() > 1 and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _device_mesh(devices: Sequence[jax.Device] | None) -> jax.sharding.Mesh:
    devices = list(devices or jax.devices())
    return jax.sharding.Mesh(np.array(devices), ("runs",))


def _checkpoint_arrays(state: TrainState, host: dict) -> dict[str, np.ndarray]:
    leaves = jax.tree.leaves(state)
    arrays = {f"leaf_{i:04d}": _host(x) for i, x in enumerate(leaves)}
    for name, value in host.items():
        arrays[f"host_{name}"] = np.asarray(value)
    return arrays


def save_checkpoint(path: Path, state: TrainState, host: dict, fingerprint: str) -> None:
    """Write the whole lockstep state atomically: a temp file, fsync, then rename."""
    from carryjax import io

    arrays = _checkpoint_arrays(state, host)  # every process gathers (a collective) ...
    arrays["fingerprint"] = np.asarray(fingerprint)
    if jax.process_index() == 0:  # ... and one writes
        io.atomic_savez(path, arrays)


def read_checkpoint(path: Path, fingerprint: str) -> dict[str, np.ndarray]:
    """Every array of a checkpoint, after checking it is whole and is this fit's.

    Raises:
      io.CorruptFileError: the file is truncated or corrupt, or belongs to another config
        or seed set (naming the file).
    """
    from carryjax import io

    arrays = io.load_npz(path)
    if str(arrays.get("fingerprint")) != fingerprint:
        raise io.CorruptFileError(f"{path}: checkpoint belongs to another config or seed set")
    return arrays


def restore_checkpoint(
    path: Path, arrays: dict[str, np.ndarray], like: TrainState
) -> tuple[TrainState, dict]:
    """The state in ``arrays`` (from ``read_checkpoint``) in the structure of ``like``."""
    from carryjax import io

    leaves, treedef = jax.tree.flatten(like)
    try:
        loaded = [arrays[f"leaf_{i:04d}"] for i in range(len(leaves))]
    except KeyError as err:
        raise io.CorruptFileError(f"{path}: checkpoint is missing {err.args[0]}") from None
    for i, (a, b) in enumerate(zip(loaded, leaves, strict=True)):
        if a.shape != b.shape or a.dtype != b.dtype:
            raise io.CorruptFileError(f"{path}: leaf {i} has shape {a.shape}, expected {b.shape}")
    host = {k[len("host_") :]: v for k, v in arrays.items() if k.startswith("host_")}
    return jax.tree.unflatten(treedef, loaded), host


def load_checkpoint(path: Path, like: TrainState, fingerprint: str) -> tuple[TrainState, dict]:
    """``read_checkpoint`` then ``restore_checkpoint``: a checkpoint into ``like``'s structure.

    Raises:
      io.CorruptFileError: the file is truncated, corrupt or from another config.
    """
    return restore_checkpoint(path, read_checkpoint(path, fingerprint), like)


def fingerprint_of(configs: Sequence[C.TrainConfig], seeds: Sequence[int]) -> str:
    import hashlib

    text = repr([dataclasses.asdict(c) for c in configs]) + repr(list(seeds))
    return hashlib.sha256(text.encode()).hexdigest()


TILE = 8  # most runs stepped together in one vmap; see ``fit``'s ``tile``


def _tiling(n_runs: int, n_dev: int, tile: int | None) -> tuple[int, int]:
    """(runs per tile, tiles per device): ``tile`` runs a tile, or fewer if a device has
    fewer; the last tile of a device is filled up with idle pads."""
    per_dev = -(-n_runs // n_dev)
    size = min(tile or per_dev, per_dev)  # every program of a sweep steps tiles this wide
    return size, -(-per_dev // size)


def layout(active: np.ndarray, n_dev: int) -> np.ndarray:
    """The run in each slot: active runs first, dealt round-robin over the devices, so
    that every device's active runs fill its first slots, hence its first tiles."""
    runs = np.concatenate([np.flatnonzero(active), np.flatnonzero(~active)])
    return runs.reshape(-1, n_dev).T.reshape(-1)


def _busy_tiles(active_in_slots: np.ndarray, n_dev: int, tile: int) -> int:
    """The most tiles with an active run on one device: what the next chunk costs."""
    return int(active_in_slots.reshape(n_dev, -1, tile).any(-1).sum(-1).max())


def fit(
    configs: Sequence[C.TrainConfig],
    seeds: Sequence[int],
    *,
    checkpoint: Path | str | None = None,
    devices: Sequence[jax.Device] | None = None,
    progress: bool | str = True,
    max_episodes: int | None = None,
    on_chunk: Callable[[int], None] | None = None,
    checkpoint_every: float = 0.0,
    tile: int | None = TILE,
) -> FitResult:
    """Train ``len(configs)`` runs in lockstep, one compiled program, sharded over devices.

    Each device steps its runs in tiles of at most ``tile`` runs, one tile after another.
    Between chunks, once runs have finished, the runs still active are moved into as few
    tiles as possible, so a finished run stops costing steps. Results do not depend on
    ``tile`` or on the device count (a run's arithmetic does not depend on its
    neighbours), only the wall time does.

    Args:
      configs: one config per run; all must share a ``Static`` shape.
      seeds: one integer seed per run (the run's key is ``PRNGKey(seed)``).
      checkpoint: file to write after every chunk and to resume from if it exists.
      devices: JAX devices to shard the runs over (default: all).
      progress: show a tqdm bar (a string is used as its label).
      max_episodes: length of the metric arrays (default: the largest budget).
      on_chunk: called with the chunk number after each chunk (and its checkpoint).
      checkpoint_every: seconds between checkpoints: 0 writes one after every chunk;
        otherwise after the first chunk, then once this long has passed, and at the end.
      tile: most runs stepped together in one vmap (None: all of a device's runs, and
        no moving of runs between chunks).

    Returns:
      ``FitResult`` with arrays of shape [run, ...] for the given runs, in order.
    """
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    if len(configs) != len(seeds) or not configs:
        raise ValueError(
            f"need one seed per config, got {len(configs)} configs, {len(seeds)} seeds"
        )
    if tile is not None and tile < 1:
        raise ValueError(f"tile must be >= 1 or None, got {tile}")
    statics = {static_of(c) for c in configs}
    if len(statics) != 1:
        raise ValueError("configs differ in static shape (action set, bounds, network, ...)")
    max_episodes = max_episodes or max(c.total_episodes for c in configs)
    trainer = make_train(configs[0], max_episodes=max_episodes)
    mesh = _device_mesh(devices)
    n_dev = mesh.devices.size
    n_runs = len(configs)
    tile_size, n_tiles = _tiling(n_runs, n_dev, tile)
    n_slots = tile_size * n_tiles * n_dev
    # Slots beyond the runs hold idle pads: the last run with a budget of zero episodes.
    run_specs = [make_spec(c) for c in configs]
    idle = run_specs[-1].replace(episodes=jnp.zeros_like(run_specs[-1].episodes))
    specs_host = jax.tree.map(np.asarray, stack(run_specs + [idle] * (n_slots - n_runs)))
    seeds_p = list(seeds) + [seeds[-1]] * (n_slots - n_runs)
    keys_host = np.stack([np.asarray(jax.random.PRNGKey(int(s))) for s in seeds_p])
    sharding = NamedSharding(mesh, P("runs"))
    chunk_steps = min(c.chunk_steps for c in configs)

    def place(tree: Any, order: np.ndarray) -> Any:
        """Host arrays in run order onto the devices in slot order."""
        return _to_devices(jax.tree.map(lambda x: np.asarray(x)[order], tree), sharding)

    def on_host(tree: Any, pads: bool = False) -> Any:
        """Device arrays in slot order as host arrays in run order: the runs, then (with
        ``pads``) the idle pads."""
        slots = np.argsort(order)[: None if pads else n_runs]
        return jax.tree.map(lambda x: _host(x)[slots], tree)

    # Runs are independent: no collectives, so the varying-axis checks have nothing to
    # find and would only demand casts on every loop carry.
    shard = partial(
        jax.shard_map, mesh=mesh, in_specs=P("runs"), out_specs=P("runs"), check_vma=False
    )
    init_fn = jax.jit(shard(jax.vmap(trainer.init)))
    chunk_fn = jax.jit(
        jax.shard_map(
            partial(trainer.run_chunk, tile=tile_size if n_tiles > 1 else None),
            mesh=mesh,
            in_specs=(P("runs"), P("runs"), P()),
            out_specs=P("runs"),
            check_vma=False,
        ),
        donate_argnums=0,
    )
    eval_fn = jax.jit(shard(jax.vmap(trainer.evaluate)))
    all_fn = jax.jit(shard(jax.vmap(trainer.evaluate_all_starts)))

    # A damaged or foreign checkpoint is named before anything is compiled.
    fingerprint = fingerprint_of(configs, seeds)
    path = Path(checkpoint) if checkpoint else None
    saved = read_checkpoint(path, fingerprint) if path and path.exists() else None

    t0 = time.perf_counter()
    order = layout(specs_host.episodes[:, 0] > 0, n_dev)
    specs = place(specs_host, order)
    states = init_fn(place(keys_host, order), specs)
    n_steps = jnp.int32(chunk_steps)
    compiled = chunk_fn.lower(states, specs, n_steps).compile()
    eval_compiled = eval_fn.lower(states.params, specs).compile()
    compile_seconds = time.perf_counter() - t0

    history: list[dict[str, np.ndarray]] = []
    moves = 0
    elapsed_before = 0.0
    finished_at = np.full(n_runs, np.nan)
    chunk = 0
    if saved is not None:
        # Checkpoints hold the runs alone, in run order: the pads of this layout start
        # afresh, so a fit resumes on any device count or tile (results do not depend
        # on either).
        runs_like = jax.tree.map(
            lambda x: jax.ShapeDtypeStruct((n_runs, *x.shape[1:]), x.dtype), states
        )
        loaded, host = restore_checkpoint(path, saved, runs_like)
        del saved
        fresh = on_host(states, pads=True)
        loaded = jax.tree.map(lambda x, f: np.concatenate([x, f[n_runs:]]), loaded, fresh)
        order = layout(np.asarray(loaded.active), n_dev)
        states, specs = place(loaded, order), place(specs_host, order)
        chunk = int(host["chunk"])
        elapsed_before = float(host["elapsed"])
        finished_at = np.asarray(host["finished_at"], np.float64)
        history = [{k: host[f"eval_{k}"][i] for k in _EVAL_KEYS} for i in range(int(host["chunk"]))]

    total = int(sum(c.total_episodes for c in configs))
    bar = _progress(progress, total)
    done_episodes = int(_host(states.episodes).sum())
    bar.update(done_episodes)
    t_start = time.perf_counter() - elapsed_before
    last_saved = elapsed_before
    active = on_host(states.active, pads=True)
    while active.any():
        states = compiled(states, specs, n_steps)
        evals = on_host(eval_compiled(states.params, specs))
        evals["env_steps"] = on_host(states.env_steps)
        history.append({k: evals[k] for k in _EVAL_KEYS})
        chunk += 1
        now = time.perf_counter() - t_start
        active = on_host(states.active, pads=True)
        finished_at = np.where(~active[:n_runs] & np.isnan(finished_at), now, finished_at)
        episodes = int(_host(states.episodes).sum())
        bar.update(episodes - done_episodes)
        done_episodes = episodes
        snapshot = None  # the whole state on the host, gathered at most once a chunk
        due = chunk == 1 or now - last_saved >= checkpoint_every or not active.any()
        if jax.process_count() > 1:  # clocks differ: process 0 decides for all
            from jax.experimental import multihost_utils

            due = bool(multihost_utils.broadcast_one_to_all(np.asarray(due)))
        if path is not None and due:
            last_saved = now
            snapshot = on_host(states, pads=True)
            host = {"chunk": chunk, "elapsed": now, "finished_at": finished_at}
            for k in _EVAL_KEYS:
                host[f"eval_{k}"] = np.stack([h[k] for h in history])
            runs_only = jax.tree.map(lambda x: x[:n_runs], snapshot)
            save_checkpoint(path, runs_only, host, fingerprint)
        if on_chunk is not None:
            on_chunk(chunk)
        # Move the active runs into fewer tiles once that shortens the next chunk.
        if n_tiles > 1 and active.any():
            packed = layout(active, n_dev)
            busy = _busy_tiles(active[order], n_dev, tile_size)
            if _busy_tiles(active[packed], n_dev, tile_size) < busy:
                if snapshot is None:
                    snapshot = on_host(states, pads=True)
                order, moves = packed, moves + 1
                states, specs = place(snapshot, order), place(specs_host, order)
    bar.close()
    run_seconds = time.perf_counter() - t_start
    finished_at = np.where(np.isnan(finished_at), run_seconds, finished_at)
    final = on_host(eval_compiled(states.params, specs))
    # The fields the result keeps, not the whole state: the buffers stay on the devices.
    runs = on_host(
        {
            "metrics": states.metrics,
            "failed_episode": states.failed_episode,
            "env_steps": states.env_steps,
            "updates": states.total_updates,
            "params": states.params,
        }
    )
    return FitResult(
        metrics=metrics_dict(runs["metrics"]),
        evals={k: np.stack([h[k] for h in history], axis=1) for k in _EVAL_KEYS} if history else {},
        final=final,
        all_starts_success=on_host(all_fn(states.params, specs)),
        failed_episode=runs["failed_episode"],
        finished_at=finished_at,
        env_steps=runs["env_steps"],
        updates=runs["updates"],
        compile_seconds=compile_seconds,
        run_seconds=run_seconds,
        chunks=chunk,
        moves=moves,
        lane_steps=int(_host(states.lane_steps).astype(np.int64).sum()),
        params=runs["params"],
    )


_EVAL_KEYS = ("greedy_return", "greedy_fraction", "greedy_success", "greedy_steps", "env_steps")


def _progress(progress: bool | str, total: int):
    from tqdm.auto import tqdm

    label = progress if isinstance(progress, str) else "episodes"
    return tqdm(total=total, desc=label, unit="ep", disable=progress is False, file=sys.stderr)


# ------------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax.train", description="Train DQN on the two-robot carry task."
    )
    parser.add_argument("--task", choices=C.SCHEDULES, default="hard", help="schedule of stages")
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds, 0..N-1")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    parser.add_argument("--checkpoint", type=Path, default=None, help="resume/save file")
    parser.add_argument(
        "--out", type=Path, default=None, help="directory for results.npz, params.npz, run.json"
    )
    args = parser.parse_args(argv)
    try:
        if args.seeds < 1:
            raise C.ConfigError(f"--seeds: must be >= 1, got {args.seeds}")
        config = C.apply_overrides(C.TrainConfig(schedule=args.task), args.overrides)
    except C.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from carryjax import io

    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    try:
        result = fit([config] * len(seeds), seeds, checkpoint=args.checkpoint)
    except io.CorruptFileError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    _print_summary(config, result, wall)
    if args.out is not None:
        from carryjax import sweep

        overrides = [f"schedule={args.task}", *args.overrides]  # rebuilds from TrainConfig()
        meta = sweep.run_metadata(config, seeds, overrides, [str(d) for d in jax.devices()])
        meta.update(wall_seconds=wall, compile_seconds=result.compile_seconds)
        sweep.write_results(args.out, config, result, slice(None), seeds, meta)
        print(f"results in {args.out}/ (results.npz, params.npz, run.json)")
    return 0


def _print_summary(config: C.TrainConfig, result: FitResult, wall: float) -> None:
    stages = {"easy": ["easy"], "hard": ["hard"], "curriculum": ["easy", "hard"]}[config.schedule]
    lines = [f"schedule={config.schedule}  runs={len(result.failed_episode)}"]
    for i, name in enumerate(stages):
        frac = result.final["greedy_fraction"][:, i]
        succ = result.final["greedy_success"][:, i]
        steps = result.final["greedy_steps"][:, i]
        opt = result.final["optimal_steps"][:, i]
        lines.append(
            f"  {name}: greedy return / V*(start) = {np.array2string(frac, precision=3)}, "
            f"success {int(succ.sum())}/{len(succ)}, steps {steps.tolist()} (optimal {int(opt[0])})"
        )
    lines.append(
        f"  greedy success over all valid starts: "
        f"{np.array2string(result.all_starts_success, precision=3)}"
    )
    updates = int(result.updates.sum())
    lines.append(
        f"  wall {wall:.1f} s (compile {result.compile_seconds:.1f} s, run "
        f"{result.run_seconds:.1f} s), {updates:,} updates, "
        f"{updates / max(result.run_seconds, 1e-9):,.0f} updates/s"
    )
    failed = np.flatnonzero(result.failed_episode >= 0)
    for r in failed:
        lines.append(f"  run {r}: FAILED, non-finite loss at episode {result.failed_episode[r]}")
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
