"""Tests for ``carryjax.learn.train``: target copies, updates, stored transitions, the chunk
loop against single steps, random draws and the network's shape, through the pure
functions of ``make_train`` and ``make_spec``. Lockstep fits are in test_fit.py.
"""

from __future__ import annotations

import re

import chex
import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import env
from carryjax.learn import config, records, runspec, train

SMALL = [
    "dqn.capacity=2000",
    "dqn.learning_starts=50",
    "chunk_steps=500",
    "easy.max_steps=200",
    "hard.max_steps=200",
]


def small(schedule: str, *extra: str) -> config.TrainConfig:
    return config.apply_overrides(config.TrainConfig(schedule=schedule), [*SMALL, *extra])


EASY = small("easy", "easy.episodes=20")


# ------------------------------------------------------------- one run, step by step

STEPPED = small(
    "easy",
    "easy.target_period=7",
    "dqn.learning_starts=10",
    "easy.max_steps=20",
    "easy.episodes=100",
)
N_STEPS = 300


@pytest.fixture(scope="module")
def stepped():
    """``N_STEPS`` jitted ``trainer.step`` calls of one run: the state after each."""
    trainer = train.make_train(STEPPED)
    spec = runspec.make_spec(STEPPED)
    step = jax.jit(trainer.step)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), spec)
    states = [state]
    for _ in range(N_STEPS):
        state = step(state, spec)
        states.append(jax.device_get(state))
    return states


def trees_equal(a, b) -> bool:
    return all(
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


@pytest.mark.slow
def test_step__target_copied_exactly_every_target_period_updates(stepped):
    copies = 0
    for state in stepped:
        updates = int(state.updates)
        same = trees_equal(state.params, state.target_params)
        if updates == 0:
            assert same, "the target starts as a copy of the online network"
        elif updates % 7 == 0:
            assert same, f"no target copy at update {updates}"
            copies += 1
        else:
            assert not same, f"target equals online at update {updates}, not a multiple of 7"
    assert copies == (N_STEPS - 10 + 1) // 7  # first update at the 10th transition


@pytest.mark.slow
def test_step__one_update_per_env_step_after_learning_starts(stepped):
    updates = np.array([int(s.updates) for s in stepped])
    env_steps = np.array([int(s.env_steps) for s in stepped])
    np.testing.assert_array_equal(env_steps, np.arange(N_STEPS + 1))
    # No update before learning_starts transitions are stored, then one per step.
    np.testing.assert_array_equal(updates, np.maximum(env_steps - 10 + 1, 0))


@pytest.mark.slow
def test_step__only_successes_are_stored_as_terminal_not_truncations(stepped):
    # SPEC: truncation is not a terminal state; the TD target must still bootstrap.
    state = stepped[-1]
    size = int(state.buffer.size)
    assert size == N_STEPS
    data = jax.tree.map(lambda x: np.asarray(x[:size]), state.buffer.data)
    params = config.env_params(STEPPED.env, STEPPED.easy)
    is_success = jax.vmap(env.is_success, (0, None))
    success = np.asarray(is_success(data.next_cells.astype(np.int32), params))
    np.testing.assert_array_equal(data.terminated, success)
    n_truncated = int(state.episodes) - int(success.sum())
    assert n_truncated >= 3, "want truncated episodes to check"


@pytest.mark.slow
def test_run_chunk__leaves_out_no_update_and_equals_the_state_step_by_step(stepped):
    # run_chunk skips the loss, gradient and Adam in steps where no run learns (here the
    # first learning_starts - 1 = 9): the states must still be those of trainer.step.
    trainer = train.make_train(STEPPED)
    spec = runspec.stack([runspec.make_spec(STEPPED)])
    first = jax.jit(jax.vmap(trainer.init))(jax.random.PRNGKey(0)[None], spec)
    chunk = jax.jit(trainer.run_chunk)
    for n_steps in (9, 10, 11, N_STEPS):
        state = jax.device_get(chunk(first, spec, n_steps))
        expected = stepped[n_steps]
        assert int(state.updates[0]) == int(expected.updates) == max(n_steps - 9, 0)
        chex.assert_trees_all_equal(jax.tree.map(lambda x: x[0], state), expected)


def _random_primitives(jaxpr) -> int:
    """``jax.random`` draws in a jaxpr (``random_bits``, ``random_split``, ``random_fold_in``
    and the ``threefry2x32`` hash), nested jaxprs (jit, vmap, custom VJPs, loops) included."""
    names = ("random_bits", "random_split", "random_fold_in", "threefry2x32")
    count = 0
    for eqn in jaxpr.eqns:
        count += eqn.primitive.name in names
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            count += _random_primitives(sub)
    return count


def test_step__makes_one_jax_random_draw_the_environments_slip_noise():
    # On CPU each threefry call of jax.random is a rolled loop of small XLA ops run one
    # by one. The step draws with carryjax.env.rng instead (JAX's words as straight-line ops
    # XLA fuses), but for the environment's slip noise: the environment is also stepped
    # over thousands of episodes at once, where JAX's loop serves better
    # (carryjax.env.carry._executed_action).
    trainer = train.make_train(STEPPED)
    spec = runspec.make_spec(STEPPED)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    assert _random_primitives(jax.make_jaxpr(trainer.step)(state, spec).jaxpr) == 1
    params = config.env_params(STEPPED.env, STEPPED.easy)
    env_state = jax.tree.map(lambda x: x[0], state.env_state)  # one of its n_envs
    env_step = jax.make_jaxpr(env.step)(state.key, env_state, 0, params).jaxpr
    assert _random_primitives(env_step) == 1


def test_make_train__network_has_one_output_per_action():
    assert train.make_train(EASY).network.n_actions == 25
    reduced = config.apply_overrides(EASY, ["env.action_set=reduced"])
    assert train.make_train(reduced).network.n_actions == 10
    assert tuple(train.make_train(EASY).network.hidden) == (16, 32)


def test_step__is_traced_once_for_two_specs_of_one_shape():
    # Traced numbers (learning rate, sampling, budgets) vary per run in one program.
    trainer = train.make_train(STEPPED)
    other = config.apply_overrides(STEPPED, ["dqn.lr=1e-2", "dqn.sampling=revised"])
    spec_a, spec_b = runspec.make_spec(STEPPED), runspec.make_spec(other)
    state = trainer.init(jax.random.PRNGKey(0), spec_a)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, spec):
        return trainer.step(state, spec)

    for spec in (spec_a, spec_b):
        jax.eval_shape(step, state, spec)


def test_init__state_shapes():
    trainer = train.make_train(STEPPED, max_episodes=40)
    spec = runspec.make_spec(STEPPED)
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), spec)
    n_envs = STEPPED.n_envs
    chex.assert_shape(state.metrics, (40, len(records.METRICS)))
    chex.assert_shape(state.env_state.cells, (n_envs, 2, 2))
    chex.assert_shape(state.episodes_in_flight.ret, (n_envs,))
    assert state.buffer.data.cells.shape == (STEPPED.dqn.capacity, 2, 2)
    assert state.stage.shape == () and state.stage.dtype == jnp.int32


# ------------------------------------------- shapes and dtypes, checked at trace time

THREE_ENVS = config.apply_overrides(EASY, ["n_envs=3"])
THREE_STAGES = small("auto", "auto.stages=2", "auto.episodes=5")  # band, band, hard


def _shapes(cfg: config.TrainConfig, max_episodes: int | None = None):
    """The trainer, and the shapes of a first state and the spec of ``cfg`` (no compile)."""
    trainer = train.make_train(cfg, max_episodes=max_episodes)
    spec = runspec.make_spec(cfg)
    return trainer, jax.eval_shape(trainer.init, jax.random.PRNGKey(0), spec), spec


WRONG_STATES = [
    pytest.param(
        lambda: _shapes(THREE_ENVS, 40)[1],
        "TrainState.constraints_in_flight",
        "(3, 4)",
        id="n_envs",
    ),
    pytest.param(lambda: _shapes(EASY, 60)[1], "TrainState.metrics", "(60, 8)", id="episodes"),
    pytest.param(
        lambda: _shapes(EASY)[1].replace(key=jax.ShapeDtypeStruct((), jax.random.key(0).dtype)),
        "TrainState.key",
        "()",
        id="typed-key",
    ),
    pytest.param(
        lambda: _shapes(EASY)[1].replace(active=jax.ShapeDtypeStruct((), jnp.int32)),
        "TrainState.active",
        "int32",
        id="active-dtype",
    ),
    pytest.param(
        lambda: _shapes(EASY)[1].replace(stage_steps=jax.ShapeDtypeStruct((3,), jnp.int32)),
        "TrainState.stage_steps",
        "(3,)",
        id="stage-count",
    ),
]


@pytest.mark.parametrize(("wrong_state", "field", "shape"), WRONG_STATES)
def test_step__a_state_of_another_shape_raises_naming_the_field_and_its_shape(
    wrong_state, field, shape
):
    trainer, _, spec = _shapes(EASY, 40)
    with pytest.raises(AssertionError, match=re.escape(field)) as err:
        jax.eval_shape(trainer.step, wrong_state(), spec)
    assert shape in str(err.value)


def test_step__a_spec_of_another_stage_count_or_dtype_raises_naming_it():
    trainer, state, spec = _shapes(EASY)
    three = runspec.make_spec(THREE_STAGES)  # (3,) per-stage numbers for a 2-stage state
    with pytest.raises(AssertionError, match=re.escape("TrainState.stage_steps")):
        jax.eval_shape(trainer.step, state, three)
    as_float = spec.replace(episodes=spec.episodes.astype(jnp.float32))
    with pytest.raises(AssertionError, match=re.escape("RunSpec.episodes")):
        jax.eval_shape(trainer.step, state, as_float)


def test_run_chunk__states_of_another_run_count_than_the_specs_raise_naming_the_run_axis():
    trainer, _, spec = _shapes(EASY)
    keys = jnp.stack([jax.random.PRNGKey(0)] * 2)
    states = jax.eval_shape(jax.vmap(trainer.init), keys, runspec.stack([spec] * 2))
    with pytest.raises(AssertionError, match=re.escape("RunSpec (runs,)")) as err:
        jax.eval_shape(trainer.run_chunk, states, runspec.stack([spec] * 3), jnp.int32(5))
    assert "(3,) != (2,)" in str(err.value)
    with pytest.raises(AssertionError, match="n_steps"):
        jax.eval_shape(trainer.run_chunk, states, runspec.stack([spec] * 2), jnp.zeros(2, int))
    fits = jax.eval_shape(trainer.run_chunk, states, runspec.stack([spec] * 2), jnp.int32(5))
    assert jax.tree.structure(fits) == jax.tree.structure(states)


# ------------------------------------------------------ factorised learners (IQL, VDN)


@pytest.mark.parametrize("learner", ["iql", "vdn"])
def test_make_train__factorised_learner_has_a_head_of_five_per_robot(learner):
    cfg = config.apply_overrides(EASY, [f"dqn.learner={learner}"])
    network = train.make_train(cfg).network
    assert (network.n_actions, network.heads, tuple(network.hidden)) == (10, 2, (16, 32))
    assert runspec.static_of(cfg) != runspec.static_of(EASY)  # a program of its own


@pytest.mark.slow
def test_act__greedy_factorised_actions_move_both_robots_by_their_heads_best_moves():
    cfg = config.apply_overrides(STEPPED, ["dqn.learner=vdn", "dqn.eps_start=0", "dqn.eps_end=0"])
    trainer = train.make_train(cfg)
    spec = runspec.make_spec(cfg)
    state = trainer.init(jax.random.PRNGKey(4), spec)
    program = trainer.step.args[0]
    env_params = runspec.stage_env(spec, jnp.int32(0))
    keys = jax.random.split(jax.random.PRNGKey(5), 2)[:, None]
    act = jax.jit(lambda s, p, e, b, k1, k2: train.act(program, s, p, e, b, k1, k2))
    acted = act(state, spec, env_params, jnp.int32(0), keys[0], keys[1])
    chex.assert_shape(acted.q, (1, 10))
    best = jnp.argmax(acted.q[0].reshape(2, 5), axis=-1)
    assert int(acted.actions[0]) == 5 * int(best[0]) + int(best[1])
    moved = np.clip(np.asarray(acted.cells[0]) + env.MOVES[np.asarray(best)], 0, 14)
    np.testing.assert_array_equal(acted.final_cells[0], moved)


@pytest.mark.slow
@pytest.mark.parametrize("learner", ["iql", "vdn"])
def test_train__factorised_learner_runs_a_whole_stage_and_learns(learner):
    cfg = config.apply_overrides(EASY, [f"dqn.learner={learner}"])
    trainer = train.make_train(cfg)
    spec = runspec.make_spec(cfg)
    first = trainer.init(jax.random.PRNGKey(0), spec)
    state = jax.jit(trainer.train)(jax.random.PRNGKey(0), spec)
    metrics = records.metrics_dict(np.asarray(state.metrics))
    assert int(state.episodes) == 20 and int(state.total_updates) > 0
    assert np.isfinite(metrics["mean_max_q"]).all() and int(state.failed_episode) == -1
    assert not trees_equal(first.params, state.params)
    # The buffer's counters are cleared when the run ends, its data stays.
    written = min(int(state.env_steps), cfg.dqn.capacity)
    actions = np.asarray(state.buffer.data.action[:written]).astype(int)
    both_move = (actions // 5 != 4) & (actions % 5 != 4)
    assert both_move.mean() > 0.3  # both robots at once, unlike the reduced action set


# ------------------------------------------------------------ a carry that can fail

FRAGILE = small(
    "hard", "hard.task=fragile", "hard.episodes=30", "dqn.learning_starts=10", "chunk_steps=200"
)


@pytest.fixture(scope="module")
def fragile_state():
    trainer = train.make_train(FRAGILE)
    spec = runspec.make_spec(FRAGILE)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(1), spec)
    states, specs = runspec.stack([state]), runspec.stack([spec])
    states = jax.jit(trainer.run_chunk)(states, specs, jnp.int32(300))
    return jax.device_get(jax.tree.map(lambda x: x[0], states)), spec


@pytest.mark.slow
def test_drop__ends_the_episode_and_is_terminal_in_the_buffer(fragile_state):
    state, spec = fragile_state
    size = int(state.buffer.size)
    data = jax.tree.map(lambda x: np.asarray(x[:size]), state.buffer.data)
    dropped = data.reward == -100.0  # the failure penalty, and nothing else gives it
    assert dropped.sum() > 0 and data.terminated[dropped].all()
    failed = jax.vmap(env.is_failure, (0, None))(data.next_cells.astype(np.int32), spec.env)
    np.testing.assert_array_equal(np.asarray(failed), dropped)
    ring = np.asarray(state.buffer.success.reward[: int(state.buffer.success_size)])
    assert (ring == 1000.0).all()  # revised sampling draws successes only


@pytest.mark.slow
def test_drop__recorded_beside_the_returns(fragile_state):
    state, _ = fragile_state
    n = int(state.episodes)
    metrics = records.metrics_dict(np.asarray(state.metrics)[None])
    counts = records.constraints_dict(np.asarray(state.constraints)[None])
    assert n > 0 and set(counts) == set(records.CONSTRAINTS)
    drops, success = counts["drops"][0, :n], metrics["success"][0, :n]
    assert drops.sum() > 0 and not (drops.astype(bool) & success.astype(bool)).any()
    truncated = metrics["length"][0, :n] == 200
    np.testing.assert_array_equal(drops + success + truncated, 1.0)  # one way to end each
    assert np.isnan(np.asarray(state.constraints)[n:]).all()


# ------------------------------------------- stages beyond two, budgets in env steps


def run_whole(cfg: config.TrainConfig, seed: int = 0) -> train.TrainState:
    """One run of ``cfg`` start to end, in one jitted call."""
    trainer = train.make_train(cfg)
    return jax.device_get(jax.jit(trainer.train)(jax.random.PRNGKey(seed), runspec.make_spec(cfg)))


# The paper's hard map (optimal path 11) as an automatic curriculum of 3 band stages.
FOUR = small("auto", "auto.stages=3", "auto.episodes=3", "hard.episodes=4", "hard.max_steps=60")


@pytest.mark.slow
def test_train__a_four_stage_run_goes_through_every_stage_in_order_with_its_budget():
    state = run_whole(FOUR)
    metrics = records.metrics_dict(np.asarray(state.metrics))
    np.testing.assert_array_equal(metrics["stage"][:13], [0] * 3 + [1] * 3 + [2] * 3 + [3] * 4)
    assert int(state.stage) == 4 and not bool(state.active) and int(state.episodes) == 13
    # each stage's env steps end at its last episode's end (budgets in episodes)
    stage_steps = np.asarray(state.stage_steps)
    ends = metrics["env_steps"][[2, 5, 8, 12]]
    np.testing.assert_array_equal(np.cumsum(stage_steps), ends)
    assert (stage_steps > 0).all() and int(state.env_steps) == stage_steps.sum()


# Stage one ends on env steps (150 of up to 40-step episodes), long before 1000 episodes.
STEPS = small(
    "curriculum",
    "easy.episodes=1000",
    "easy.env_steps=150",
    "easy.max_steps=40",
    "hard.episodes=2",
    "hard.max_steps=40",
)


@pytest.mark.slow
@pytest.mark.parametrize("n_envs", [1, 3])
def test_train__a_stage_with_a_step_budget_ends_at_exactly_that_many_env_steps(n_envs):
    cfg = config.apply_overrides(STEPS, [f"n_envs={n_envs}"])
    assert runspec.static_of(cfg).step_budgets
    state = run_whole(cfg, seed=2)
    metrics = records.metrics_dict(np.asarray(state.metrics))
    stage_steps = np.asarray(state.stage_steps)
    assert stage_steps[0] == 150
    first = metrics["stage"] == 0
    assert 0 < first.sum() < 1000 and (metrics["env_steps"][first] <= 150).all()
    # the episodes in flight at step 150 were left unrecorded: the last recorded one
    # ended before it, and stage two starts afresh (its first episode is its own)
    assert metrics["env_steps"][first].max() < 150
    second = np.flatnonzero(metrics["stage"] == 1)
    assert len(second) == 2
    assert metrics["length"][second[0]] * n_envs == metrics["env_steps"][second[0]] - 150
    assert int(state.env_steps) == stage_steps.sum()


@pytest.mark.slow
def test_train__a_step_budget_ends_the_run_before_its_episodes():
    cfg = small("hard", "hard.episodes=100000", "hard.env_steps=250", "hard.max_steps=30")
    state = run_whole(cfg)
    assert int(state.env_steps) == 250 and not bool(state.active)
    assert 0 < int(state.episodes) < 100000
    assert cfg.total_episodes == 250  # the metric arrays: no more episodes than env steps


def test_make_spec__step_budgets_only_in_a_program_that_has_them():
    assert runspec.make_spec(EASY).env_steps is None
    assert not runspec.static_of(EASY).step_budgets
    spec = runspec.make_spec(STEPS)
    np.testing.assert_array_equal(spec.env_steps, [150, 0])
    assert runspec.static_of(STEPS) != runspec.static_of(small("curriculum"))


def _greedy_share(cfg: config.TrainConfig, **counters) -> float:
    """The share of 64 envs' actions that are greedy at the given state counters."""
    trainer = train.make_train(cfg)
    program, spec = trainer.step.args[0], runspec.make_spec(cfg)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    state = state.replace(
        env_state=jax.tree.map(lambda x: jnp.repeat(x[:1], 64, 0), state.env_state),
        **{k: jnp.asarray(v, jnp.int32) for k, v in counters.items()},
    )
    keys = jax.random.split(jax.random.PRNGKey(1), 2 * 64)
    act = jax.jit(train.act, static_argnums=0)
    stage = jnp.int32(0)
    acted = act(program._replace(n_envs=64), state, spec, runspec.stage_env(spec, stage), stage,
                keys[:64], keys[64:])  # fmt: skip
    return float(np.mean(np.asarray(acted.actions) == np.asarray(acted.q).argmax(-1)))


@pytest.mark.slow
def test_act__epsilon_anneals_over_the_step_budget_not_the_episodes():
    cfg = small(
        "hard",
        "hard.episodes=10",
        "hard.env_steps=1000",
        "dqn.eps_fraction=0.5",
        "dqn.eps_end=0",
    )
    # all episodes done but no steps: epsilon 1 (on episodes it would be 0: greedy)
    assert _greedy_share(cfg, stage_episodes=10, stage_steps=[0, 0]) < 0.2
    # half of the budget's 50% anneal: about half greedy; past it: all greedy
    assert 0.3 < _greedy_share(cfg, stage_steps=[250, 0]) < 0.8
    assert _greedy_share(cfg, stage_steps=[500, 0]) == 1.0
    carried = config.apply_overrides(cfg, ["dqn.eps_carry=True"])  # on the run's env steps
    assert _greedy_share(carried, env_steps=500, stage_steps=[0, 0]) == 1.0


def test_progress__counts_steps_where_a_stage_has_a_step_budget_else_episodes():
    spec = runspec.make_spec(STEPS)
    done, horizon = runspec.progress(spec, jnp.int32(0), jnp.int32(7), jnp.int32(60))
    assert (int(done), int(horizon)) == (60, 150)
    done, horizon = runspec.progress(spec, jnp.int32(1), jnp.int32(7), jnp.int32(60))
    assert (int(done), int(horizon)) == (7, 2)
    over = [bool(runspec.stage_over(spec, jnp.int32(0), jnp.int32(e), jnp.int32(s)))
            for e, s in ((0, 149), (0, 150), (1000, 0))]  # fmt: skip
    assert over == [False, True, True]
