"""Tests for prioritised replay: the sum tree's invariants, proportional draws (a
chi-square goodness-of-fit test with a fixed key), importance weights, priorities."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from carryjax.learn import buffer, config, per, runspec, train

SPEC = per.spec_of(config.DQNConfig(per_alpha=0.7, per_beta=0.4, per_eps=1e-3))


def check_sums(tree: np.ndarray) -> None:
    """Every internal node is the sum of its two children."""
    tree = np.asarray(tree, np.float64)
    n = tree.shape[0] // 2
    nodes = np.arange(1, n)
    np.testing.assert_allclose(tree[nodes], tree[2 * nodes] + tree[2 * nodes + 1], rtol=1e-5)


@pytest.mark.parametrize("capacity", [1, 5, 16, 100])
def test_set_leaves__every_node_sums_its_children_after_repeated_batches(capacity):
    tree = per.init_tree(capacity)
    chex.assert_shape(tree, (2 * per.n_leaves(capacity),))
    assert per.n_leaves(capacity) >= capacity
    set_leaves = jax.jit(per.set_leaves)
    expect = np.zeros(per.n_leaves(capacity))
    gen = np.random.default_rng(0)
    for _ in range(20):
        slots = gen.choice(capacity, size=min(4, capacity), replace=False)
        values = gen.uniform(0, 3, size=slots.shape).astype(np.float32)
        tree = set_leaves(tree, jnp.asarray(slots), jnp.asarray(values))
        expect[slots] = values
    check_sums(tree)
    np.testing.assert_allclose(per.leaves(tree), expect, rtol=1e-6)
    np.testing.assert_allclose(per.total(tree), expect.sum(), rtol=1e-5)


def test_find__returns_the_leaf_whose_prefix_interval_holds_u():
    values = np.array([0.5, 0.0, 2.0, 1.0, 0.0, 0.25, 3.0], np.float32)
    tree = per.set_leaves(per.init_tree(7), jnp.arange(7), jnp.asarray(values))
    u = np.linspace(0, values.sum(), 500, endpoint=False).astype(np.float32)
    u = np.concatenate([u, np.cumsum(values)[:-1]])  # the edges, exact in float32
    found = np.asarray(per.find(tree, jnp.asarray(u)))
    expect = np.searchsorted(np.cumsum(values), u, side="right")
    np.testing.assert_array_equal(found, expect)
    assert not np.isin(found, [1, 4]).any()  # zero-priority leaves are never found


def test_sample__frequencies_follow_priorities_chi_square():
    size = 10
    state = per.add(per.init(16), jnp.arange(size))
    td = jnp.asarray([0.1, 0.5, 1.0, 2.0, 0.05, 3.0, 0.2, 0.7, 1.5, 0.3], jnp.float32)
    state = per.update(state, jnp.arange(size), td, SPEC, jnp.bool_(True))
    keys = jax.random.split(jax.random.key(7), 400)  # 400 minibatches of 8: 3,200 draws
    idx, prob = jax.jit(jax.vmap(per.sample, (None, 0, None, None)), static_argnums=3)(
        state, keys, jnp.int32(size), 8
    )
    chex.assert_shape([idx, prob], (400, 8))
    priority = (np.abs(np.asarray(td, np.float64)) + 1e-3) ** 0.7
    expect_p = priority / priority.sum()
    np.testing.assert_allclose(np.asarray(prob), expect_p[np.asarray(idx)], rtol=1e-5)
    counts = np.bincount(np.asarray(idx).ravel(), minlength=16)
    assert counts[size:].sum() == 0  # only filled slots
    chi2, p_value = stats.chisquare(counts[:size], expect_p * counts.sum())
    assert p_value > 0.01, (chi2, p_value)
    # and a wrong distribution, uniform, is rejected by the same test
    assert stats.chisquare(counts[:size], np.full(size, counts.sum() / size)).pvalue < 1e-6


def test_weights__match_the_formula_and_beta_anneals_to_one():
    prob = jnp.asarray([0.5, 0.1, 0.25, 0.15], jnp.float32)
    beta = jnp.float32(0.4)
    w = np.asarray(per.weights(prob, jnp.int32(4), beta))
    raw = (4 * np.asarray(prob, np.float64)) ** -0.4
    np.testing.assert_allclose(w, raw / raw.max(), rtol=1e-6)
    assert w.max() == 1.0 and w.argmin() == 0  # the likeliest draw weighs least
    betas = [float(per.beta_at(beta, jnp.int32(e), jnp.int32(100))) for e in (0, 50, 100, 200)]
    np.testing.assert_allclose(betas, [0.4, 0.7, 1.0, 1.0], rtol=1e-6)


def test_add_and_update__new_slots_at_max_priority_and_skip_keeps_the_tree():
    state = per.add(per.init(8), jnp.arange(3))
    np.testing.assert_allclose(per.leaves(state.tree)[:4], [1, 1, 1, 0])
    td = jnp.asarray([2.0, -4.0], jnp.float32)
    skipped = per.update(state, jnp.asarray([0, 1]), td, SPEC, jnp.bool_(False))
    chex.assert_trees_all_equal(skipped, state)
    state = per.update(state, jnp.asarray([0, 1]), td, SPEC, jnp.bool_(True))
    np.testing.assert_allclose(state.max_priority, 4.001**0.7, rtol=1e-6)
    np.testing.assert_allclose(per.leaves(state.tree)[:2], np.array([2.001, 4.001]) ** 0.7, 1e-5)
    state = per.add(state, jnp.asarray([3]))  # the largest priority seen
    np.testing.assert_allclose(per.leaves(state.tree)[3], 4.001**0.7, rtol=1e-5)
    check_sums(state.tree)
    assert float(per.clear(state).max_priority) == 1.0


def test_prefix__sums_leaves_below_n_and_sample_never_draws_past_size():
    values = np.arange(1, 9, dtype=np.float32)
    tree = per.set_leaves(per.init_tree(8), jnp.arange(8), jnp.asarray(values))
    for n in range(9):
        np.testing.assert_allclose(per.prefix(tree, jnp.int32(n)), values[:n].sum(), rtol=1e-6)
    # after a clear, stale leaves at and past size are never drawn
    state = per.clear(per.PERState(tree, jnp.float32(8.0)))
    keys = jax.random.split(jax.random.key(2), 50)
    idx, prob = jax.vmap(per.sample, (None, 0, None, None))(state, keys, jnp.int32(3), 8)
    assert set(np.unique(idx)) == {0, 1, 2}
    np.testing.assert_allclose(prob, values[np.asarray(idx)] / 6.0, rtol=1e-6)


def test_vmap__sampling_over_runs_draws_from_each_runs_own_tree():
    def one(slot):
        return per.add(per.init(8), jnp.asarray([slot]))

    states = jax.vmap(one)(jnp.arange(4))  # run r holds only slot r
    keys = jax.random.split(jax.random.key(0), 4)
    idx, prob = jax.vmap(per.sample, (0, 0, None, None))(states, keys, jnp.int32(8), 5)
    chex.assert_shape([idx, prob], (4, 5))
    np.testing.assert_array_equal(idx, np.repeat(np.arange(4)[:, None], 5, axis=1))
    np.testing.assert_allclose(prob, 1.0)


# ------------------------------------------------------------ in the training step

PER_RUN = config.apply_overrides(
    config.TrainConfig(schedule="curriculum"),
    [
        "dqn.sampling=prioritised",
        "dqn.capacity=300",
        "dqn.learning_starts=20",
        "easy.max_steps=30",
        "hard.max_steps=30",
        "easy.episodes=4",
        "hard.episodes=4",
    ],
)


@pytest.mark.slow
def test_train__prioritised_run_learns_and_keeps_a_consistent_tree():
    trainer = train.make_train(PER_RUN)
    spec = runspec.make_spec(PER_RUN)
    assert runspec.static_of(PER_RUN).prioritised and spec.per is not None
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), spec)
    step = jax.jit(trainer.step)
    for _ in range(60):
        state = step(state, spec)
    tree = np.asarray(state.buffer.priority.tree)
    check_sums(tree)
    filled = per.leaves(tree)[: int(state.buffer.size)]
    assert (filled > 0).all() and len(np.unique(filled)) > 5  # |TD| priorities, not all max
    assert int(state.total_updates) > 0
    final = jax.jit(trainer.train)(jax.random.PRNGKey(0), spec)
    assert int(final.episodes) == 8 and int(final.failed_episode) == -1
    assert np.isfinite(np.asarray(final.metrics)[:8]).all()


# ------------------------------------------------ epsilon carried over between stages


@pytest.mark.parametrize(("carry", "greedy"), [(False, False), (True, True)])
def test_act__carried_epsilon_starts_the_second_stage_where_the_first_left_it(carry, greedy):
    cfg = config.apply_overrides(
        PER_RUN, ["dqn.sampling=random", "dqn.eps_end=0", f"dqn.eps_carry={carry}"]
    )
    assert runspec.static_of(cfg).eps_carry is carry
    trainer = train.make_train(cfg)
    program, spec = trainer.step.args[0], runspec.make_spec(cfg)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    # the first episode of stage two, after the 4 of stage one (10% of 4: eps_end)
    state = state.replace(stage=jnp.int32(1), stage_episodes=jnp.int32(0), episodes=jnp.int32(4))
    keys = jax.random.split(jax.random.PRNGKey(1), 2 * 64)
    act = jax.jit(train.act, static_argnums=0)
    wide = program._replace(n_envs=64)
    state = state.replace(
        env_state=jax.tree.map(lambda x: jnp.repeat(x[:1], 64, 0), state.env_state)
    )
    acted = act(wide, state, spec, runspec.stage_env(spec, 1), jnp.int32(1), keys[:64], keys[64:])
    is_greedy = np.asarray(acted.actions) == np.asarray(acted.q).argmax(-1)
    assert is_greedy.all() if greedy else is_greedy.mean() < 0.5


@pytest.mark.slow
def test_store__beta_anneals_over_a_stages_step_budget_not_its_episodes():
    cfg = config.apply_overrides(PER_RUN, ["easy.env_steps=200", "easy.episodes=1000"])
    trainer = train.make_train(cfg)
    program, spec = trainer.step.args[0], runspec.make_spec(cfg)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), spec)
    step = jax.jit(trainer.step)
    for _ in range(60):  # priorities of |TD| errors, not all the same
        state = step(state, spec)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    stage = jnp.int32(0)
    acted = train.act(
        program, state, spec, runspec.stage_env(spec, stage), stage, keys[1:2], keys[2:]
    )
    weights = []
    # on episodes (999 of 1000) beta would be about 1 throughout
    for steps, beta in ((0, 0.4), (100, 0.7), (200, 1.0)):
        at = state.replace(stage_steps=jnp.array([steps, 0], jnp.int32), stage_episodes=999)
        stored = train.store(program, at, spec, acted, keys[0])
        _, _, prob = buffer.sample_prioritised(stored.buffer, keys[0], program.batch_size)
        expected = per.weights(prob, stored.buffer.size, beta)
        np.testing.assert_allclose(stored.per_weights, expected, rtol=1e-5)
        weights.append(np.asarray(stored.per_weights))
    assert not np.allclose(weights[0], weights[2])
