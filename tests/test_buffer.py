"""Tests for the replay buffer: ring writes, success copies, uniform and revised sampling."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax.learn import buffer


def make_batch(ids, terminated=None) -> buffer.Transition:
    """Transitions in storage dtypes whose every field derives from an integer id.

    The id is the reward; any leading shape works. ``check_rows`` recovers the id and
    checks the other fields of the same row, so a gather that mixes rows is caught.
    Built in numpy (``to_transition`` has its own test) to keep eager compiles few.
    """
    ids = np.asarray(ids, np.int64)
    cells = np.broadcast_to((ids % 43 - 14)[..., None, None], (*ids.shape, 2, 2))
    if terminated is None:
        terminated = np.zeros(ids.shape, bool)
    return buffer.Transition(
        cells=cells.astype(np.int8),
        action=(ids % 25).astype(np.int8),
        reward=ids.astype(np.float32),
        next_cells=(cells + 1).astype(np.int8),
        terminated=np.asarray(terminated, bool),
    )


def check_rows(batch: buffer.Transition) -> None:
    ids = np.asarray(batch.reward).astype(np.int64)
    cells = np.broadcast_to((ids % 43 - 14)[..., None, None], (*ids.shape, 2, 2))
    np.testing.assert_array_equal(batch.cells, cells)
    np.testing.assert_array_equal(batch.next_cells, cells + 1)
    np.testing.assert_array_equal(batch.action, ids % 25)


# The sampling tests share one buffer shape so that they share compiled programs.
SAMPLER = buffer.make_buffer(capacity=100, batch_size=50)
N_KEYS = 200  # 200 minibatches of 50: 10,000 sampled rows
_add_one = jax.jit(SAMPLER.add)
_sample_many = jax.jit(jax.vmap(SAMPLER.sample, in_axes=(None, 0, None)))


def fill(ids, terminated=None, state: buffer.BufferState | None = None) -> buffer.BufferState:
    """``SAMPLER`` state after adding ``ids`` one row at a time (one compiled add)."""
    state = SAMPLER.init() if state is None else state
    batch = make_batch(ids, terminated)
    for i in range(len(ids)):
        state = _add_one(state, jax.tree.map(lambda x, i=i: x[i : i + 1], batch))
    return state


def sample_many(state: buffer.BufferState, revised: bool, seed: int = 0) -> buffer.Transition:
    """``N_KEYS`` minibatches from one ``SAMPLER`` state: leaves `[N_KEYS, 50, ...]`."""
    keys = jax.random.split(jax.random.key(seed), N_KEYS)
    # revised is traced: both arms run the same compiled program.
    return _sample_many(state, keys, jnp.asarray(revised))


def test_add__ring_wraps_keeping_last_capacity_single_rows():
    replay = buffer.make_buffer(capacity=5, batch_size=2)
    state = replay.init()
    add = jax.jit(replay.add)
    for i in range(7):
        state = add(state, make_batch([10 + i]))
    # Rows 5 and 6 overwrote slots 0 and 1, the two oldest.
    np.testing.assert_array_equal(state.data.reward, [15, 16, 12, 13, 14])
    check_rows(state.data)
    assert int(state.pos) == 2
    assert int(state.size) == 5


def test_add__batch_across_wrap_boundary():
    replay = buffer.make_buffer(capacity=5, batch_size=2)
    state = replay.add(replay.init(), make_batch([1, 2, 3]))
    assert (int(state.pos), int(state.size)) == (3, 3)
    state = replay.add(state, make_batch([4, 5, 6]))
    np.testing.assert_array_equal(state.data.reward, [6, 2, 3, 4, 5])
    assert (int(state.pos), int(state.size)) == (1, 5)
    state = replay.add(state, make_batch([7, 8, 9]))
    np.testing.assert_array_equal(state.data.reward, [6, 7, 8, 9, 5])
    assert (int(state.pos), int(state.size)) == (4, 5)


def test_add__batch_larger_than_capacity_raises():
    replay = buffer.make_buffer(capacity=3, batch_size=1)
    with pytest.raises(ValueError, match="capacity"):
        replay.add(replay.init(), make_batch([1, 2, 3, 4]))


def test_sample__only_filled_slots_and_every_one_appears():
    added = np.arange(1, 8)  # nonzero, so an empty (all-zero) slot would show up
    batch = sample_many(fill(added), revised=False)
    rewards = np.asarray(batch.reward)
    assert rewards.size == 10_000
    assert set(np.unique(rewards)) == set(added.astype(np.float32))
    check_rows(batch)


def test_sample__revised_last_row_is_a_success_in_every_batch():
    ids = np.arange(1, 101)
    batch = sample_many(fill(ids, np.isin(ids, [20, 50, 99])), revised=True)
    terminated = np.asarray(batch.terminated)
    assert terminated.any(axis=1).all()
    assert terminated[:, -1].all()
    # The success row is drawn from the whole success ring, not one fixed slot.
    assert set(np.asarray(batch.reward[:, -1])) == {20.0, 50.0, 99.0}
    check_rows(batch)


def test_sample__random_sampling_often_misses_rare_success():
    ids = np.arange(1, 101)
    state = fill(ids, ids == 37)
    random = np.asarray(sample_many(state, revised=False).terminated)
    revised = np.asarray(sample_many(state, revised=True).terminated)
    # P(a uniform batch of 50 from 100 misses the one success) = 0.99^50 ~ 0.61: ~121 of 200.
    assert (~random.any(axis=1)).sum() > 80
    assert revised.any(axis=1).all()


def test_sample__success_draw_is_independent_of_uniform_draws():
    # Every row a success: both rings hold ids 1..100 in the same slots, so a reused
    # key would make the success row repeat a uniform row in every batch.
    state = fill(np.arange(1, 101), np.ones(100, bool))
    rewards = np.asarray(sample_many(state, revised=True).reward)
    for row in range(3):
        assert (rewards[:, row] == rewards[:, -1]).mean() < 0.1  # independent: ~0.01


def test_sample__revised_before_first_success_is_plain_uniform():
    added = np.arange(1, 8)
    batch = sample_many(fill(added), revised=True)
    assert not np.asarray(batch.terminated).any()
    assert set(np.unique(batch.reward)) <= set(added.astype(np.float32))
    # The last row, reserved for a success, falls back to a uniform draw.
    assert set(np.asarray(batch.reward[:, -1])) == set(added.astype(np.float32))
    check_rows(batch)


def test_add__copies_every_success_at_non_adjacent_rows():
    replay = buffer.make_buffer(capacity=20, batch_size=4, success_capacity=8)
    ids = np.arange(1, 9)
    state = replay.add(replay.init(), make_batch(ids, np.isin(ids, [2, 5, 7])))
    assert (int(state.success_size), int(state.success_pos)) == (3, 3)
    np.testing.assert_array_equal(state.success.reward[:3], [2, 5, 7])
    # Non-success rows are not written anywhere in the success ring.
    np.testing.assert_array_equal(state.success.reward[3:], 0)
    assert not np.asarray(state.success.terminated[3:]).any()
    ids = np.arange(9, 13)
    state = replay.add(state, make_batch(ids, np.isin(ids, [9, 12])))
    np.testing.assert_array_equal(state.success.reward[:5], [2, 5, 7, 9, 12])
    assert (int(state.success_size), int(state.success_pos)) == (5, 5)
    assert np.asarray(state.success.terminated[:5]).all()
    check_rows(jax.tree.map(lambda x: x[:5], state.success))


def test_add__success_ring_wraps():
    replay = buffer.make_buffer(capacity=20, batch_size=4, success_capacity=3)
    state = replay.init()
    for start in (1, 5, 9):
        ids = np.arange(start, start + 4)
        state = replay.add(state, make_batch(ids, ids % 2 == 0))  # two successes each
    # Successes in order: 2 4 | 6 8 | 10 12 go to slots 0 1 | 2 0 | 1 2: the last three.
    np.testing.assert_array_equal(state.success.reward, [8, 10, 12])
    assert (int(state.success_size), int(state.success_pos)) == (3, 0)


def test_add__more_successes_than_success_capacity_keeps_the_last():
    replay = buffer.make_buffer(capacity=20, batch_size=4, success_capacity=4)
    state = replay.add(replay.init(), make_batch([1]))
    state = replay.add(state, make_batch([1]))  # the main ring moves on, the success ring not
    ids = np.arange(1, 11)
    state = replay.add(state, make_batch(ids, ids >= 4))  # 7 successes: 4..10
    assert (int(state.success_size), int(state.success_pos)) == (4, 3)
    # Slots 0..3 received successes 4 5 6 7, then 8 9 10 overwrote slots 0..2.
    np.testing.assert_array_equal(state.success.reward, [8, 9, 10, 7])


def test_clear__empties_and_later_samples_only_new_data():
    ids = np.arange(1, 31)
    state = fill(ids, ids % 3 == 0)
    assert bool(SAMPLER.can_sample(state))
    state = buffer.clear(state)
    assert not bool(SAMPLER.can_sample(state))
    assert (int(state.size), int(state.pos)) == (0, 0)
    assert (int(state.success_size), int(state.success_pos)) == (0, 0)
    state = fill([100, 101, 102], state=state)
    for revised in (False, True):
        batch = sample_many(state, revised=revised)
        assert set(np.unique(batch.reward)) <= {100.0, 101.0, 102.0}
        # The old successes are gone from the success ring too.
        assert not np.asarray(batch.terminated).any()


def test_sample__empty_buffer_gives_zero_rows():
    state = buffer.clear(fill([5, 6], [True, False]))
    batch = sample_many(state, revised=True)
    chex.assert_trees_all_equal(batch, jax.tree.map(lambda x: np.zeros_like(x), batch))


def test_can_sample__false_until_min_size():
    replay = buffer.make_buffer(capacity=10, batch_size=4, min_size=3)
    state = replay.init()
    seen = []
    for i in range(4):
        seen.append(bool(replay.can_sample(state)))
        state = replay.add(state, make_batch([i + 1]))
    assert seen == [False, False, False, True]


def test_vmap__sampled_shapes_and_dtypes_over_four_runs():
    n_runs, n_envs, batch_size = 4, 3, 50
    replay = buffer.make_buffer(capacity=200, batch_size=batch_size)
    state = jax.vmap(lambda _: replay.init())(jnp.arange(n_runs))
    add = jax.jit(jax.vmap(replay.add))
    runs = np.arange(n_runs)[:, None]
    for step in range(10):
        ids = 1000 * runs + 10 * step + np.arange(n_envs) + 1  # (runs, envs)
        terminated = (step == 2) & (np.arange(n_envs) == 1) & (runs < 2)
        state = add(state, make_batch(ids, terminated))
    chex.assert_shape([state.size, state.pos, state.success_size], (n_runs,))
    np.testing.assert_array_equal(state.size, 30)
    np.testing.assert_array_equal(state.success_size, [1, 1, 0, 0])

    keys = jax.random.split(jax.random.key(1), n_runs)
    revised = jnp.array([True, False, True, False])
    batch = jax.jit(jax.vmap(replay.sample))(state, keys, revised)
    chex.assert_shape(batch.cells, (n_runs, batch_size, 2, 2))
    chex.assert_shape(batch.action, (n_runs, batch_size))
    chex.assert_shape(batch.reward, (n_runs, batch_size))
    chex.assert_shape(batch.next_cells, (n_runs, batch_size, 2, 2))
    chex.assert_shape(batch.terminated, (n_runs, batch_size))
    chex.assert_type(list(batch), [jnp.int8, jnp.int8, jnp.float32, jnp.int8, jnp.bool_])
    # Each run samples its own data only, and run 0 (revised, one success) gets it.
    np.testing.assert_array_equal(np.asarray(batch.reward) // 1000, np.broadcast_to(runs, (4, 50)))
    assert bool(batch.terminated[0, -1])
    check_rows(batch)


def test_jit__one_trace_serves_both_sampling_arms_and_matches_vmap():
    ids = np.arange(1, 21)
    state = fill(ids, ids == 7)
    sample = jax.jit(chex.assert_max_traces(SAMPLER.sample, n=1))
    keys = jax.random.split(jax.random.key(0), N_KEYS)
    for revised in (True, False, True):
        # Row k of the vmapped sampler is the jitted sampler on key k: no key mixing.
        many = sample_many(state, revised=revised)
        for k in (0, 5):
            one = sample(state, keys[k], jnp.asarray(revised))
            chex.assert_trees_all_equal(one, jax.tree.map(lambda x, k=k: x[k], many))
    replay = buffer.make_buffer(capacity=10, batch_size=2)
    add = jax.jit(chex.assert_max_traces(replay.add, n=1))
    state = replay.init()
    for start in (1, 4, 7, 10):
        state = add(state, make_batch(np.arange(start, start + 3)))
    assert (int(state.size), int(state.pos)) == (10, 2)


def test_sample__same_key_identical_different_keys_differ():
    state = fill(np.arange(1, 101))
    first = sample_many(state, revised=False, seed=0)
    chex.assert_trees_all_equal(first, sample_many(state, revised=False, seed=0))
    other = sample_many(state, revised=False, seed=1)
    assert not np.array_equal(first.reward, other.reward)
    # Minibatches within one call differ too: each key gets its own stream.
    assert not np.array_equal(first.reward[0], first.reward[1])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"capacity": 0, "batch_size": 1}, "capacity"),
        ({"capacity": 1.5, "batch_size": 1}, "capacity"),
        ({"capacity": 10, "batch_size": 0}, "batch_size"),
        ({"capacity": 10, "batch_size": 11}, "batch_size"),
        ({"capacity": 10, "batch_size": 5, "min_size": 0}, "min_size"),
        ({"capacity": 10, "batch_size": 5, "min_size": 11}, "min_size"),
        ({"capacity": 10, "batch_size": 5, "success_capacity": 0}, "success_capacity"),
        ({"capacity": 10, "batch_size": True}, "batch_size"),
    ],
)
def test_make_buffer__bad_argument_raises_naming_it(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}\b") as info:
        buffer.make_buffer(**kwargs)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("field", "shape", "dtype"),
    [
        pytest.param("cells", (2, 3, 2), np.int8, id="cells_trailing_shape"),
        pytest.param("next_cells", (2, 2), np.int8, id="next_cells_rank"),
        pytest.param("action", (2, 1), np.int8, id="action_trailing_shape"),
        pytest.param("reward", (3,), np.float32, id="batch_prefix"),
        pytest.param("cells", (2, 2, 2), np.int32, id="cells_dtype"),
        pytest.param("terminated", (2,), np.int32, id="terminated_dtype"),
    ],
)
def test_add__wrong_trailing_shape_or_dtype_raises(field, shape, dtype):
    replay = buffer.make_buffer(capacity=10, batch_size=2)
    batch = make_batch([1, 2])._replace(**{field: jnp.zeros(shape, dtype)})
    with pytest.raises(AssertionError):
        replay.add(replay.init(), batch)


def test_add__a_transition_of_the_wrong_cell_shape_raises_naming_the_field_and_shape():
    replay = buffer.make_buffer(capacity=10, batch_size=2)
    batch = make_batch([1, 2])._replace(cells=jnp.zeros((2, 3, 2), jnp.int8))
    with pytest.raises(AssertionError) as err:
        replay.add(replay.init(), batch)
    message = str(err.value)
    assert "has shape (2, 3, 2) but expected (2, 2, 2)" in message
    assert "[add: Transition.cells]" in message


def test_add__rows_of_unequal_length_raise_naming_the_leaf_and_the_batch_axis():
    replay = buffer.make_buffer(capacity=10, batch_size=2)
    batch = make_batch([1, 2])._replace(reward=jnp.zeros(3, jnp.float32))
    with pytest.raises(AssertionError, match=r"'reward'.*\(3,\) != \(2,\)"):
        replay.add(replay.init(), batch)


def test_add_and_sample__a_buffer_of_another_capacity_raises_naming_it():
    other = buffer.make_buffer(capacity=10, batch_size=2).init()
    with pytest.raises(AssertionError, match=r"BufferState\.data") as err:
        jax.eval_shape(SAMPLER.sample, other, jax.random.key(0), 0)
    assert "(10,) != (100,). [BufferState.data: leading (100,)]" in str(err.value)
    with pytest.raises(AssertionError, match=r"BufferState\.data"):
        jax.eval_shape(SAMPLER.add, other, make_batch([1]))
    few = SAMPLER.init()._replace(size=jnp.zeros(3, jnp.int32))  # counters with a run axis
    with pytest.raises(AssertionError, match=r"BufferState\.size"):
        jax.eval_shape(SAMPLER.sample, few, jax.random.key(0), 0)


def test_sample__batch_is_batch_size_rows_of_the_storage_layout():
    replay = buffer.make_buffer(capacity=16, batch_size=5, prioritised=True)
    shapes = jax.eval_shape(replay.sample, replay.init(), jax.random.key(0), 1)
    assert [x.shape for x in shapes] == [(5, 2, 2), (5,), (5,), (5, 2, 2), (5,)]
    batch, idx, prob = jax.eval_shape(
        lambda s, k: buffer.sample_prioritised(s, k, 5), replay.init(), jax.random.key(0)
    )
    assert jax.tree.map(lambda x: (x.shape, x.dtype), batch) == jax.tree.map(
        lambda x: (x.shape, x.dtype), shapes
    )
    assert idx.shape == prob.shape == (5,)


def test_to_transition__casts_to_compact_dtypes_and_keeps_batch_dims():
    cells = jnp.array([[[-14, 28], [0, 5]]] * 6, jnp.int32).reshape(2, 3, 2, 2)
    t = buffer.to_transition(cells, jnp.full((2, 3), 24), jnp.ones((2, 3)), cells, jnp.ones((2, 3)))
    chex.assert_type(list(t), [jnp.int8, jnp.int8, jnp.float32, jnp.int8, jnp.bool_])
    chex.assert_shape([t.cells, t.next_cells], (2, 3, 2, 2))
    np.testing.assert_array_equal(t.cells, cells)  # the extreme penalty-mode cells survive
    with pytest.raises(AssertionError):
        buffer.to_transition(cells[..., :1], jnp.zeros((2, 3)), 0.0, cells, jnp.zeros((2, 3)))


def test_add__success_mask_keeps_failures_out_of_the_success_ring():
    buf = buffer.make_buffer(capacity=8, batch_size=2)
    terminated = np.array([True, True, False, True])  # rows 0 and 3 succeed, 1 fails
    success = jnp.array([True, False, False, True])
    state = jax.jit(buf.add)(buf.init(), make_batch([10, 11, 12, 13], terminated), success)
    assert int(state.success_size) == 2
    np.testing.assert_array_equal(state.success.reward[:2], [10.0, 13.0])
    np.testing.assert_array_equal(state.data.terminated[:4], terminated)  # all terminal
    default = jax.jit(buf.add)(buf.init(), make_batch([10, 11, 12, 13], terminated))
    assert int(default.success_size) == 3  # without a mask: every termination


def test_sample__k_success_rows_counted_in_every_batch_one_program():
    ids = np.arange(1, 101)
    successes = [20, 50, 99]
    state = fill(ids, np.isin(ids, successes))
    sample = jax.jit(jax.vmap(chex.assert_max_traces(SAMPLER.sample, n=1), (None, 0, None)))
    keys = jax.random.split(jax.random.key(3), N_KEYS)
    counts = {}
    for k in (0, 1, 5, 50):  # k traced: one program for every dose
        batch = sample(state, keys, jnp.int32(k))
        chex.assert_shape(batch.terminated, (N_KEYS, 50))
        terminated = np.asarray(batch.terminated)
        # Counted: at least k successes in every minibatch, the last k rows all successes.
        assert (terminated.sum(axis=1) >= k).all()
        assert terminated[:, 50 - k :].all()
        counts[k] = terminated.sum(axis=1).mean()
        check_rows(batch)
        if k:  # drawn from the whole success ring
            assert set(np.asarray(batch.reward[:, 50 - k :]).ravel()) == set(map(float, successes))
    # The first 50 - k rows stay uniform: 3 successes in 100 rows, 3% of them.
    for k, mean in counts.items():
        assert abs(mean - (k + 0.03 * (50 - k))) < 0.5, (k, mean)


def test_sample__k_of_0_and_1_draw_exactly_as_random_and_revised():
    ids = np.arange(1, 101)
    state = fill(ids, np.isin(ids, [20, 50, 99]))
    for k, revised in ((0, False), (1, True)):
        as_k = _sample_many(state, jax.random.split(jax.random.key(1), N_KEYS), jnp.int32(k))
        chex.assert_trees_all_equal(as_k, sample_many(state, revised=revised, seed=1))


def test_sample__k_rows_before_first_success_are_plain_uniform():
    added = np.arange(1, 8)
    batch = _sample_many(fill(added), jax.random.split(jax.random.key(0), N_KEYS), jnp.int32(5))
    assert not np.asarray(batch.terminated).any()
    assert set(np.unique(batch.reward)) <= set(added.astype(np.float32))
