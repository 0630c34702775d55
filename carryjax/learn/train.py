"""DQN training as one pure, jitted program, vmapped over runs (seeds x arms).

    trainer = make_train(config)                   # binds everything static
    spec = runspec.make_spec(config)                 # traced per-run numbers (+ exact V*)
    state = jax.jit(trainer.train)(jax.random.PRNGKey(0), spec)   # one whole run

or many runs in lockstep with ``carryjax.run.fit.fit``, which calls ``trainer.run_chunk`` on
stacked states and evaluates, reports and checkpoints between the calls.

A run is a list of stages (curriculum: easy then hard, weights carried over; buffer,
epsilon and Adam state start afresh), padded to its program's stage count
(``runspec.n_stages``): a stage of zero episodes ends the run, so one program serves
"easy", "hard", "curriculum" and "auto" runs side by side. Budgets are in episodes, as in
the paper, or in env steps too (``runspec.stage_over``): a run stops learning once its
own budget is spent, while the runs beside it in the vmap go on. A run's numbers never
depend on its neighbours, its tile (``fit``'s) or its device.

One step (``step``) is five named pieces, each a pure function of what it is given:
``act`` (epsilon-greedy actions, one environment step), ``store`` (into the replay buffer,
and the minibatch), ``learn`` (one gradient update and the target copy),
``record_episodes`` (the metrics of the episodes that ended) and ``advance_stage`` (the
switch to the next stage, and the new state).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from carryjax import env
from carryjax.env import optimal, rng
from carryjax.learn import buffer, config, dqn, losses, networks, per, runspec
from carryjax.learn.networks import QNetwork, opaque_relu
from carryjax.learn.records import CONSTRAINTS, METRICS, Episodes, fresh_episodes
from carryjax.learn.runspec import RunSpec, static_of

# --------------------------------------------------------------------------- state


@struct.dataclass
class TrainState:
    """One run's whole state (``fit`` stacks runs on a leading axis). Shapes of one run:
    the network maps obs_dim = 2 * (3 + n_obstacles) inputs through ``hidden`` to A
    actions (or two heads of 5 moves); P is its weights' count, A the action set's size.
    ``step`` checks the shapes (and ``run_chunk`` the run axis) at trace time."""

    params: Any  # {"params": {"Dense_i": {"kernel": (in, out), "bias": (out,)}}} float32
    target_params: Any  # the shapes and dtypes of params: the target network's weights
    opt_state: Any  # (ScaleByAdamState(count () int32, mu (P,), nu (P,) float32), EmptyState())
    buffer: buffer.BufferState  # data (capacity, ...) and success (success_capacity, ...) rings
    env_state: env.EnvState  # cells (n_envs, 2, 2) int32 [env, robot, (x, y)], time (n_envs,)
    episodes_in_flight: Episodes  # leaves (n_envs,) float32 / int32 running sums
    key: jax.Array  # (2,) uint32
    stage: jax.Array  # () int32 current stage; n_stages once finished
    stage_episodes: jax.Array  # () int32 episodes finished in this stage
    stage_steps: jax.Array  # (n_stages,) int32 environment steps of each stage
    episodes: jax.Array  # () int32 episodes recorded in total
    updates: jax.Array  # () int32 gradient updates in this stage
    total_updates: jax.Array  # () int32
    env_steps: jax.Array  # () int32 environment steps in total
    lane_steps: jax.Array  # () int32 steps computed in this run's lane, active or not
    failed_episode: jax.Array  # () int32 first episode with a non-finite loss/params, or -1
    active: jax.Array  # () bool still learning
    metrics: jax.Array  # (max_episodes, len(METRICS)) float32, NaN until written
    constraints_in_flight: jax.Array  # (n_envs, len(CONSTRAINTS)) int32 counts so far
    constraints: jax.Array  # (max_episodes, len(CONSTRAINTS)) float32, NaN until written


class Trainer(NamedTuple):
    """The pure functions of one compiled program (see ``make_train``)."""

    init: Callable[[chex.PRNGKey, RunSpec], TrainState]
    step: Callable[..., TrainState]  # (state, spec, axis_name=None)
    run_chunk: Callable[..., TrainState]  # (states, specs, n_steps, tile=None)
    train: Callable[[chex.PRNGKey, RunSpec], TrainState]
    network: QNetwork
    max_episodes: int


# --------------------------------------------------------------------------- program


class Program(NamedTuple):
    """The static pieces of one training program, passed to its pure functions."""

    network: QNetwork  # the online network (and the acting policy)
    target_network: QNetwork  # the same network, for the TD target's forward pass
    buffer: buffer.Buffer
    n_envs: int  # parallel environments of a run
    max_episodes: int  # length of the per-episode metric arrays
    obs_dim: int
    learner: str = "central"  # "central", or "iql" / "vdn" (a head of 5 moves per robot)
    prioritised: bool = False  # prioritised replay (carryjax.learn.per)
    batch_size: int = 0  # minibatch rows (prioritised replay draws them itself)
    eps_carry: bool = False  # epsilon carried over between stages, not reset


class Acted(NamedTuple):
    """One vector step of a run's ``n_envs`` environments (``act``)."""

    cells: jax.Array  # (n_envs, 2, 2) int32 [env, robot, (x, y)] cells before the step
    q: jax.Array  # (n_envs, A) float32 Q(s_t, .) of the online network
    actions: jax.Array  # (n_envs,) int32
    env_state: env.EnvState  # after the step; reset where an episode ended
    reward: jax.Array  # (n_envs,) float32
    terminated: jax.Array  # (n_envs,) bool success, or a failure when the carry can fail
    truncated: jax.Array  # (n_envs,) bool cut at max_steps
    final_cells: jax.Array  # (n_envs, 2, 2) cells after the step, before any reset


class Stored(NamedTuple):
    """The buffer after ``store``, its minibatch, and whether the run learns from it."""

    buffer: buffer.BufferState
    batch: buffer.Transition  # leaves [batch_size, ...]
    do_update: jax.Array  # () bool active, with at least learning_starts transitions
    per_idx: jax.Array | None = None  # (batch_size,) int32 slots drawn (prioritised)
    per_weights: jax.Array | None = None  # (batch_size,) float32 importance weights


class Learned(NamedTuple):
    """The weights and counters after ``learn``."""

    params: Any
    target_params: Any
    opt_state: Any
    updates: jax.Array  # () int32 gradient updates in this stage
    failed_episode: jax.Array  # () int32
    buffer: buffer.BufferState | None = None  # with new priorities (prioritised), else None


class Recorded(NamedTuple):
    """The episode bookkeeping after ``record_episodes``."""

    episodes_in_flight: Episodes  # fresh where an episode ended
    metrics: jax.Array  # (max_episodes, len(METRICS)) float32
    env_steps: jax.Array  # () int32
    n_recorded: jax.Array  # () int32 episodes recorded in this step
    stage_episodes: jax.Array  # () int32
    stage_steps: jax.Array  # (n_stages,) int32
    constraints_in_flight: jax.Array  # (n_envs, len(CONSTRAINTS)) int32, fresh where ended
    constraints: jax.Array  # (max_episodes, len(CONSTRAINTS)) float32


def make_train(cfg: config.TrainConfig, max_episodes: int | None = None) -> Trainer:
    """Build the pure functions of one training program.

    Args:
      cfg: fixes the static shape (see ``Static``); its traced numbers come in the
        ``RunSpec`` given to each function, so one program serves many configs.
      max_episodes: length of the per-episode metric arrays (default: the config's
        total budget; a sweep passes the largest budget of its group).
    """
    config.validate(cfg)
    static = static_of(cfg)
    if static.learner == "central":
        network = QNetwork(n_actions=env.num_actions(static.action_set), hidden=static.hidden)
    else:  # one head of moves per robot on the paper's torso
        network = QNetwork(n_actions=2 * env.N_MOVES, hidden=static.hidden, heads=2)
    program = Program(
        network=network,
        # The TD target's forward pass: the same network and bits, compiled faster.
        target_network=network.clone(activation=opaque_relu),
        buffer=buffer.make_buffer(
            static.capacity, static.batch_size, prioritised=static.prioritised
        ),
        n_envs=static.n_envs,
        max_episodes=int(max_episodes or cfg.total_episodes),
        obs_dim=2 * (3 + static.n_obstacles),
        learner=static.learner,
        prioritised=static.prioritised,
        batch_size=static.batch_size,
        eps_carry=static.eps_carry,
    )
    return Trainer(
        init=partial(init, program),
        step=partial(step, program),
        run_chunk=partial(run_chunk, program),
        train=partial(train, program),
        network=network,
        max_episodes=program.max_episodes,
    )


def optimizer(spec: RunSpec) -> optax.GradientTransformation:
    # Built inside the trace so the learning rate is a traced per-run number.
    # Flattened: Adam on one vector instead of six small arrays is fewer XLA ops.
    return optax.flatten(optax.adam(spec.lr))


def _check_spec(spec: RunSpec) -> int:
    """Checks a run's ``RunSpec`` (no run axis) at trace time: shapes and dtypes only,
    nothing computed. Returns the program's stage count.

    Raises:
      AssertionError: (chex) naming the field and its shape or dtype.
    """
    chex.assert_rank(spec.episodes, 1, custom_message="RunSpec.episodes")
    n_stages = spec.episodes.shape[0]
    per_stage = {
        "start": ((n_stages, 2, 2), jnp.int32),
        "max_steps": ((n_stages,), jnp.int32),
        "episodes": ((n_stages,), jnp.int32),
        "target_period": ((n_stages,), jnp.int32),
        "v_start": ((n_stages,), jnp.float32),
        "optimal_steps": ((n_stages,), jnp.int32),
        "lr": ((), jnp.float32),
        "revised": ((), jnp.bool_),
        "eps_start": ((), jnp.float32),
        "eps_end": ((), jnp.float32),
        "eps_fraction": ((), jnp.float32),
        "learning_starts": ((), jnp.int32),
    }
    for name, (shape, dtype) in per_stage.items():
        x = getattr(spec, name)
        chex.assert_shape(x, shape, custom_message=f"RunSpec.{name}")
        chex.assert_type(x, dtype, custom_message=f"RunSpec.{name}")
    chex.assert_rank(spec.v_star, 4, custom_message="RunSpec.v_star (nx, ny, nx, ny)")
    return n_stages


def _check_state(program: Program, state: TrainState, n_stages: int) -> None:
    """Checks one run's ``TrainState`` (no run axis) against ``program`` at trace time:
    shapes and dtypes only, nothing computed (the buffer's are ``buffer.add``'s and
    ``sample``'s to check, which know its capacity).

    Raises:
      AssertionError: (chex) naming the field and its shape or dtype.
    """
    n_envs, n_episodes = program.n_envs, program.max_episodes
    counter = ((), jnp.int32)
    layout = {
        "key": ((2,), jnp.uint32),
        "stage": counter,
        "stage_episodes": counter,
        "stage_steps": ((n_stages,), jnp.int32),
        "episodes": counter,
        "updates": counter,
        "total_updates": counter,
        "env_steps": counter,
        "lane_steps": counter,
        "failed_episode": counter,
        "active": ((), jnp.bool_),
        "metrics": ((n_episodes, len(METRICS)), jnp.float32),
        "constraints_in_flight": ((n_envs, len(CONSTRAINTS)), jnp.int32),
        "constraints": ((n_episodes, len(CONSTRAINTS)), jnp.float32),
    }
    for name, (shape, dtype) in layout.items():
        x = getattr(state, name)
        chex.assert_shape(x, shape, custom_message=f"TrainState.{name}")
        chex.assert_type(x, dtype, custom_message=f"TrainState.{name}")
    for name in ("env_state", "episodes_in_flight"):  # a leading (n_envs,) on every leaf
        chex.assert_tree_shape_prefix(
            getattr(state, name), (n_envs,), custom_message=f"TrainState.{name} (n_envs,)"
        )
    chex.assert_shape(state.env_state.cells, (n_envs, 2, 2), custom_message="EnvState.cells")
    chex.assert_type(state.env_state.cells, jnp.int32, custom_message="EnvState.cells")
    chex.assert_trees_all_equal_shapes_and_dtypes(
        state.params, state.target_params, custom_message="TrainState.target_params"
    )


def init(program: Program, key: chex.PRNGKey, spec: RunSpec) -> TrainState:
    """A run's first state: fresh weights from ``key``, every env at stage 0's start."""
    _check_spec(spec)
    net_key, run_key = jax.random.split(key)
    start_key = None
    if spec.start_table is not None:  # a drawn start; a fixed one draws nothing
        run_key, start_key = jax.random.split(run_key)
    params = program.network.init(net_key, jnp.zeros((program.obs_dim,), jnp.float32))
    return TrainState(
        params=params,
        target_params=params,
        opt_state=optimizer(spec).init(params),
        buffer=program.buffer.init(),
        env_state=runspec.start_envs(spec, jnp.int32(0), program.n_envs, start_key),
        episodes_in_flight=fresh_episodes(program.n_envs),
        key=run_key,
        stage=jnp.int32(0),
        stage_episodes=jnp.int32(0),
        stage_steps=jnp.zeros(spec.episodes.shape, jnp.int32),
        episodes=jnp.int32(0),
        updates=jnp.int32(0),
        total_updates=jnp.int32(0),
        env_steps=jnp.int32(0),
        lane_steps=jnp.int32(0),
        failed_episode=jnp.int32(-1),
        active=spec.episodes[0] > 0,
        metrics=jnp.full((program.max_episodes, len(METRICS)), jnp.nan, jnp.float32),
        constraints_in_flight=jnp.zeros((program.n_envs, len(CONSTRAINTS)), jnp.int32),
        constraints=jnp.full((program.max_episodes, len(CONSTRAINTS)), jnp.nan, jnp.float32),
    )


def estimated_value(program: Program, q: jax.Array) -> jax.Array:
    """`[..., A] -> [...]` the learner's estimate of V(s) from the network's values: the
    maximum (central), or ``dqn.factored_max_q`` of the heads (IQL, VDN)."""
    if program.learner == "central":
        return q.max(axis=-1)
    return dqn.factored_max_q(program.learner, networks.split_heads(q, program.network.heads))


def step(
    program: Program, state: TrainState, spec: RunSpec, axis_name: str | None = None
) -> TrainState:
    """One vector step of ``n_envs`` environments and one gradient update, one run.

    A step in which the run does not learn (its buffer holds fewer than
    ``learning_starts`` transitions: the first steps of a stage) leaves out the loss,
    its gradient and Adam. Vmapped over runs with ``axis_name`` (the vmap's), the update
    is left out where no run of the vmap learns: a ``lax.cond`` on a predicate shared by
    the runs stays a branch under vmap (not both sides and a select).
    """
    _check_state(program, state, _check_spec(spec))  # at trace time: nothing computed
    # One split per step for every subkey (carryjax.env.rng: the words of jax.random.split).
    n_envs = program.n_envs
    keys = rng.split(state.key, 2 + 2 * n_envs)
    key, sample_key = keys[0], keys[1]
    act_keys, env_keys = keys[2 : 2 + n_envs], keys[2 + n_envs :]
    stage = jnp.minimum(state.stage, runspec.last_stage(spec))
    env_params = runspec.stage_env(spec, stage)
    budget = spec.episodes[stage]
    acted = act(program, state, spec, env_params, stage, act_keys, env_keys)
    stored = store(program, state, spec, acted, sample_key)
    if axis_name is None:
        any_learns = stored.do_update
    else:
        any_learns = jax.lax.psum(stored.do_update.astype(jnp.int32), axis_name) > 0
    learned = learn(program, state, spec, env_params, stage, stored, any_learns)
    recorded = record_episodes(program, state, spec, env_params, stage, budget, acted)
    return advance_stage(program, state, spec, key, acted, stored, learned, recorded)


def act(
    program: Program,
    state: TrainState,
    spec: RunSpec,
    env_params: env.EnvParams,
    stage: jax.Array,
    act_keys: jax.Array,
    env_keys: jax.Array,
) -> Acted:
    """Epsilon-greedy actions of the online network and one step of every environment.

    Args:
      stage: `[]` int32 the current stage (epsilon's schedule: ``runspec.progress``).
      act_keys, env_keys: `[n_envs, 2]` uint32 keys of the actions and of the slip noise.
    """
    cells = state.env_state.cells  # (n_envs, 2, 2)
    obs = jax.vmap(env.observation, (0, None))(cells, env_params)
    q = program.network.apply(state.params, obs)  # (n_envs, A)
    if program.eps_carry:  # the first stage's schedule, counted on the whole run
        done, horizon = runspec.progress(spec, 0, state.episodes, state.env_steps)
    else:
        done, horizon = runspec.progress(
            spec, stage, state.stage_episodes, state.stage_steps[stage]
        )
    eps = dqn.epsilon(done, horizon, spec.eps_start, spec.eps_end, spec.eps_fraction)
    if program.learner == "central":
        actions = jax.vmap(dqn.epsilon_greedy, (0, 0, None))(act_keys, q, eps)
    else:  # each robot epsilon-greedy on its head, both moving at once
        heads = networks.split_heads(q, program.network.heads)
        moves = jax.vmap(dqn.epsilon_greedy_heads, (0, 0, None))(act_keys, heads, eps)
        actions = networks.joint_action(moves, env.N_MOVES)
    _, env_state, reward, terminated, truncated, info = jax.vmap(
        env.step_autoreset, (0, 0, 0, None)
    )(env_keys, state.env_state, actions, env_params)
    return Acted(
        cells, q, actions, env_state, reward, terminated, truncated, info["final_state"].cells
    )


def store(
    program: Program, state: TrainState, spec: RunSpec, acted: Acted, sample_key: jax.Array
) -> Stored:
    """The step's transitions into the buffer, and a minibatch drawn from it."""
    transitions = buffer.to_transition(
        acted.cells, acted.actions, acted.reward, acted.final_cells, acted.terminated
    )
    success = None
    if spec.env.fail:  # a failure terminates too, but is no success for revised sampling
        success = acted.terminated & ~jax.vmap(env.is_failure, (0, None))(
            acted.final_cells, spec.env
        )
    buf = program.buffer.add(state.buffer, transitions, success)
    do_update = state.active & (buf.size >= spec.learning_starts)
    if program.prioritised:  # proportional draws, importance weights at the annealed beta
        batch, idx, prob = buffer.sample_prioritised(buf, sample_key, program.batch_size)
        stage = jnp.minimum(state.stage, runspec.last_stage(spec))
        progress = runspec.progress(spec, stage, state.stage_episodes, state.stage_steps[stage])
        beta = per.beta_at(spec.per.beta, *progress)
        return Stored(buf, batch, do_update, idx, per.weights(prob, buf.size, beta))
    batch = program.buffer.sample(buf, sample_key, spec.success_k)
    return Stored(buf, batch, do_update)


def learn(
    program: Program,
    state: TrainState,
    spec: RunSpec,
    env_params: env.EnvParams,
    stage: jax.Array,
    stored: Stored,
    any_learns: jax.Array,
) -> Learned:
    """One Adam step on the TD loss of ``stored.batch`` where ``stored.do_update``, then
    the periodic target copy.

    ``any_learns`` (`[]` bool, shared by the runs of a vmap) decides whether the update is
    computed at all; a run that does not learn keeps its weights either way.
    """
    do_update = stored.do_update
    loss_fn = partial(losses.td_loss, program.network, program.target_network)
    if program.learner != "central":
        loss_fn = partial(
            losses.factored_td_loss, program.learner, program.network, program.target_network
        )
    grad_fn = jax.value_and_grad(loss_fn)
    if program.prioritised:  # the weighted loss, and each row's TD error for its priority
        grad_fn = jax.value_and_grad(partial(loss_fn, weights=stored.per_weights), has_aux=True)

    def update(params, target_params, opt_state, batch):
        loss, grads = grad_fn(params, target_params, batch, env_params)
        param_updates, new_opt_state = optimizer(spec).update(grads, opt_state, params)
        new_params = optax.apply_updates(params, param_updates)
        # Selected here, a run of the tile that does not learn yet keeps its weights
        # in the same fused loops that update the others.
        return (
            loss,  # with prioritised replay: (loss, td)
            _where_tree(do_update, new_params, params),
            _where_tree(do_update, new_opt_state, opt_state),
        )

    def skip(params, target_params, opt_state, batch):
        zero = jnp.zeros((), jnp.float32)
        if program.prioritised:
            return (zero, jnp.zeros(batch.reward.shape, jnp.float32)), params, opt_state
        return zero, params, opt_state

    loss, params, opt_state = jax.lax.cond(
        any_learns, update, skip, state.params, state.target_params, state.opt_state, stored.batch
    )
    buf = None
    if program.prioritised:
        loss, td = loss
        buf = buffer.update_priorities(stored.buffer, stored.per_idx, td, spec.per, do_update)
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
    return Learned(params, target_params, opt_state, updates, failed_episode, buf)


def record_episodes(
    program: Program,
    state: TrainState,
    spec: RunSpec,
    env_params: env.EnvParams,
    stage: jax.Array,
    budget: jax.Array,
    acted: Acted,
) -> Recorded:
    """The step added to the episodes in flight; a row of ``METRICS`` written for each
    episode that ended within the stage's budget (in env order), then a fresh episode."""
    n_envs = program.n_envs
    ep = state.episodes_in_flight
    max_q = estimated_value(program, acted.q)
    v = optimal.lookup(spec.v_star, acted.cells, env_params)
    on_map = jnp.isfinite(v)
    reward = acted.reward
    ep = Episodes(
        ret=ep.ret + reward,
        disc_ret=ep.disc_ret + ep.disc * reward,
        disc=ep.disc * env_params.discount,
        length=ep.length + 1,
        sum_max_q=ep.sum_max_q + max_q,
        sum_over=ep.sum_over + jnp.where(on_map, max_q - v, 0.0),
        n_over=ep.n_over + on_map.astype(jnp.int32),
    )
    flags = jax.vmap(optimal.constraint_flags, (0, None))(acted.final_cells, env_params)
    counts = state.constraints_in_flight + flags.astype(jnp.int32)  # (n_envs, 4)
    success = acted.terminated
    if env_params.fail:
        success = acted.terminated & ~flags[:, CONSTRAINTS.index("drops")]
    done = acted.terminated | acted.truncated
    rank = jnp.cumsum(done) - 1
    record = state.active & done & (state.stage_episodes + rank < budget)
    slot = jnp.where(record, state.episodes + rank, program.max_episodes)  # out of range: dropped
    env_steps = state.env_steps + n_envs * state.active.astype(jnp.int32)
    stage_steps = state.stage_steps.at[stage].add(n_envs * state.active.astype(jnp.int32))
    rows = jnp.stack(  # (n_envs, len(METRICS)), in METRICS order
        [
            ep.disc_ret,
            ep.ret,
            ep.length.astype(jnp.float32),
            success.astype(jnp.float32),
            ep.sum_max_q / ep.length,
            ep.sum_over / jnp.maximum(ep.n_over, 1) + jnp.where(ep.n_over > 0, 0.0, jnp.nan),
            jnp.full(n_envs, stage, jnp.float32),
            jnp.full(n_envs, env_steps, jnp.float32),
        ],
        axis=-1,
    )
    metrics = state.metrics.at[slot].set(rows, mode="drop")
    constraints = state.constraints.at[slot].set(counts.astype(jnp.float32), mode="drop")
    ep = _where_tree(done, fresh_episodes(n_envs), ep)
    counts = jnp.where(done[:, None], 0, counts)
    n_recorded = jnp.sum(record).astype(jnp.int32)
    stage_episodes = state.stage_episodes + n_recorded
    return Recorded(
        ep, metrics, env_steps, n_recorded, stage_episodes, stage_steps, counts, constraints
    )


def advance_stage(
    program: Program,
    state: TrainState,
    spec: RunSpec,
    key: jax.Array,
    acted: Acted,
    stored: Stored,
    learned: Learned,
    recorded: Recorded,
) -> TrainState:
    """The next state: on to the next stage once this one's budget is spent
    (``runspec.stage_over``: at the very step, episodes in flight left unrecorded;
    weights carried over; buffer, epsilon, Adam and episodes afresh), inactive once the
    last stage is done or the run failed.

    Args:
      key: the run's key for the next step.
    """
    switch, next_stage, still = runspec.advance(
        spec, state.stage, state.active, recorded.stage_episodes, recorded.stage_steps
    )
    still = still & (learned.failed_episode < 0)
    on_switch = partial(_where_tree, switch)
    params, n_envs = learned.params, program.n_envs
    start_key = None
    if spec.start_table is not None:  # a drawn start; a fixed one draws nothing
        key, start_key = jax.random.split(key)
    return TrainState(
        params=params,
        target_params=on_switch(params, learned.target_params),
        opt_state=on_switch(optimizer(spec).init(params), learned.opt_state),
        buffer=buffer.clear_where(
            switch, stored.buffer if learned.buffer is None else learned.buffer
        ),
        env_state=on_switch(
            runspec.start_envs(spec, next_stage, n_envs, start_key), acted.env_state
        ),
        episodes_in_flight=on_switch(fresh_episodes(n_envs), recorded.episodes_in_flight),
        key=key,
        stage=next_stage,
        stage_episodes=jnp.where(switch, 0, recorded.stage_episodes),
        stage_steps=recorded.stage_steps,
        episodes=state.episodes + recorded.n_recorded,
        updates=jnp.where(switch, 0, learned.updates),
        total_updates=state.total_updates + stored.do_update.astype(jnp.int32),
        env_steps=recorded.env_steps,
        lane_steps=state.lane_steps + 1,
        failed_episode=learned.failed_episode,
        active=still,
        metrics=recorded.metrics,
        constraints_in_flight=jnp.where(switch, 0, recorded.constraints_in_flight),
        constraints=recorded.constraints,
    )


def run_chunk(
    program: Program,
    states: TrainState,
    specs: RunSpec,
    n_steps: jax.Array,
    tile: int | None = None,
    start: int = 0,
    count: int | None = None,
) -> TrainState:
    """Up to ``n_steps`` lockstep steps of a stack of runs (leading axis), stopping
    early once no run is active. The vmap is inside the loop, so finished runs cost
    a masked step but never a copy of their buffers.

    With ``tile``, ``count`` tiles of ``tile`` runs from slot ``start`` on (default: the
    whole stack, a multiple of ``tile`` runs) are stepped one tile after another, each
    until its own runs are done, so a tile with no active run costs nothing; the other
    slots are left as they are. ``fit`` places the active runs in the tiles it steps
    (``carryjax.run.tiles``). A run's numbers do not depend on the tiling: its arithmetic
    is the same at every vmap size (tests/test_reliability.py).
    """
    vstep = jax.vmap(partial(step, program, axis_name=_TILE_AXIS), axis_name=_TILE_AXIS)

    def steps(s: TrainState, sp: RunSpec) -> TrainState:
        def cond(carry):
            i, s = carry
            return (i < n_steps) & jnp.any(s.active)

        def body(carry):
            i, s = carry
            return i + 1, vstep(s, sp)

        return jax.lax.while_loop(cond, body, (jnp.int32(0), s))[1]

    # At trace time (nothing computed): one run axis on every leaf of states and specs;
    # ``step`` checks each run's shapes.
    chex.assert_rank(states.active, 1, custom_message="TrainState.active of a stack of runs")
    n_runs = states.active.shape[0]
    chex.assert_tree_shape_prefix(states, (n_runs,), custom_message="TrainState (runs,)")
    chex.assert_tree_shape_prefix(specs, (n_runs,), custom_message="RunSpec (runs,)")
    chex.assert_shape(n_steps, (), custom_message="n_steps")
    chex.assert_type(n_steps, int, custom_message="n_steps")
    if tile is None or (tile >= n_runs and start == 0):
        return steps(states, specs)
    if count is None:
        if n_runs % tile:
            raise ValueError(f"tile={tile} does not divide the {n_runs} runs")
        count = n_runs // tile
    if start + tile * count > n_runs:
        raise ValueError(f"{count} tiles of {tile} from slot {start} exceed the {n_runs} runs")

    def one_tile(t, states):
        first = start + t * tile
        s = steps(
            *jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, first, tile), (states, specs))
        )
        return jax.tree.map(
            lambda x, y: jax.lax.dynamic_update_slice_in_dim(x, y, first, 0), states, s
        )

    return jax.lax.fori_loop(0, count, one_tile, states)


def train(program: Program, key: chex.PRNGKey, spec: RunSpec) -> TrainState:
    """A whole run, start to end of budget, in one call (jit and vmap it)."""
    state = init(program, key, spec)
    return jax.lax.while_loop(lambda s: s.active, lambda s: step(program, s, spec), state)


_TILE_AXIS = "tile"  # the vmap over the runs of a tile (shard_map's mesh axis is "runs")


def _where_tree(pred: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where the scalar ``pred`` holds, else ``old``, leaf by leaf (``pred`` may
    also be `[n]` against leaves of leading axis ``n``)."""
    return jax.tree.map(lambda n, o: jnp.where(pred, n, o), new, old)
