"""Tests for ``carryjax.learn.dqn`` and ``carryjax.learn.networks``: every expected number is worked
out here in plain Python from docs/task.md's DQN table, never with the module's own helpers."""

from __future__ import annotations

from functools import partial

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax.learn import dqn
from carryjax.learn.networks import QNetwork, _pairwise_sum, opaque_relu

GAMMA = 0.98  # docs/task.md: discount

# ------------------------------------------------------------------------- epsilon

EPS_BUDGET = 500  # docs/task.md: the easy task's 500 episodes


@pytest.mark.parametrize(
    ("episode", "expected"),
    [
        (0, 1.0),  # 0% of the budget: eps_start
        (10, 1.0 - 0.9 * 10 / 50),  # 2%: a fifth of the way down the linear ramp, 0.82
        (25, 0.55),  # 5%: half way
        (50, 0.1),  # 10%: the end of the ramp
        (250, 0.1),  # 50%: held at eps_end
        (500, 0.1),  # the last episode
    ],
)
def test_epsilon__linear_over_first_ten_percent_then_held(episode, expected):
    eps = dqn.epsilon(jnp.int32(episode), jnp.int32(EPS_BUDGET))
    assert eps.dtype == jnp.float32
    assert float(eps) == pytest.approx(expected, abs=1e-6)


def test_epsilon__custom_start_end_and_fraction():
    # 0.5 -> 0.0 over 20% of 100 episodes: 0.25 after 10 episodes, 0.0 from 20 on.
    values = [
        float(dqn.epsilon(jnp.int32(e), jnp.int32(100), 0.5, 0.0, 0.2)) for e in (0, 10, 20, 60)
    ]
    np.testing.assert_allclose(values, [0.5, 0.25, 0.0, 0.0], atol=1e-6)


# ------------------------------------------------------------------------ TD error

# One transition per row. q_tm1: online values at s; q_t: target-network values at s'.
Q_TM1 = [[1.0, 2.0, 3.0], [0.5, -1.0, 4.0], [2.0, 0.0, -2.0]]
A_TM1 = [1, 2, 0]
R_T = [0.5, -1.0, 1000.0]
Q_T = [[4.0, -1.0, 2.5], [1.5, 3.0, -0.5], [7.0, 8.0, 9.0]]


def td_by_hand(row: int, discount: float) -> float:
    """``r + discount * max_a q_t[a] - q_tm1[a_tm1]`` in plain Python floats."""
    return R_T[row] + discount * max(Q_T[row]) - Q_TM1[row][A_TM1[row]]


def td_arrays(rows, discounts):
    """The fixture rows as float32 arrays for ``squared_td_loss``: `[B, A]` and `[B]`."""
    rows = list(rows)
    return (
        jnp.array([Q_TM1[i] for i in rows], jnp.float32),
        jnp.array([A_TM1[i] for i in rows], jnp.int32),
        jnp.array([R_T[i] for i in rows], jnp.float32),
        jnp.array(discounts, jnp.float32),
        jnp.array([Q_T[i] for i in rows], jnp.float32),
    )


def test_q_learning_td__terminated_target_is_the_reward():
    # Success row: discount 0, target = r = 1000, td = 1000 - q_tm1[0] = 998.
    q_tm1, a_tm1, r_t, discount_t, q_t = td_arrays([2], [0.0])
    td = dqn.q_learning_td(q_tm1[0], a_tm1[0], r_t[0], discount_t[0], q_t[0])
    assert float(td) == pytest.approx(1000.0 - 2.0)
    assert float(td) == pytest.approx(td_by_hand(2, 0.0))


def test_q_learning_td__truncated_transition_bootstraps_from_next_state():
    # Truncation is terminated=False in carryjax, so its discount_t is gamma:
    # target = 0.5 + 0.98 * max(4, -1, 2.5) = 4.42, td = 4.42 - q_tm1[1] = 2.42.
    q_tm1, a_tm1, r_t, discount_t, q_t = td_arrays([0], [GAMMA])
    td = dqn.q_learning_td(q_tm1[0], a_tm1[0], r_t[0], discount_t[0], q_t[0])
    assert float(td) == pytest.approx(0.5 + 0.98 * 4.0 - 2.0, rel=1e-6)
    assert float(td) == pytest.approx(2.42, rel=1e-6)


def test_q_learning_td__ordinary_transition_uses_max_of_next_values():
    # target = -1 + 0.98 * 3 = 1.94, td = 1.94 - q_tm1[2] = 1.94 - 4 = -2.06.
    q_tm1, a_tm1, r_t, discount_t, q_t = td_arrays([1], [GAMMA])
    td = dqn.q_learning_td(q_tm1[0], a_tm1[0], r_t[0], discount_t[0], q_t[0])
    assert float(td) == pytest.approx(-2.06, rel=1e-6)


def test_squared_td_loss__truncated_single_transition_equals_hand_value():
    loss = dqn.squared_td_loss(*td_arrays([0], [GAMMA]))
    assert float(loss) == pytest.approx(2.42**2, rel=1e-6)


def test_squared_td_loss__terminated_single_transition_ignores_next_values():
    # With discount 0 the (large) next values must not enter the loss at all.
    loss = dqn.squared_td_loss(*td_arrays([2], [0.0]))
    assert float(loss) == pytest.approx(998.0**2, rel=1e-6)


def test_squared_td_loss__is_mean_of_squared_td_errors_over_batch():
    discounts = [GAMMA, GAMMA, 0.0]  # truncated, ordinary, terminated
    loss = dqn.squared_td_loss(*td_arrays(range(3), discounts))
    expected = sum(td_by_hand(i, d) ** 2 for i, d in enumerate(discounts)) / 3
    assert float(loss) == pytest.approx(expected, rel=1e-6)


def test_squared_td_loss__no_gradient_through_next_values():
    args = td_arrays(range(3), [GAMMA, GAMMA, 0.0])
    grad_q_t = jax.grad(dqn.squared_td_loss, argnums=4)(*args)
    np.testing.assert_array_equal(grad_q_t, np.zeros((3, 3), np.float32))
    grad_r = jax.grad(dqn.squared_td_loss, argnums=2)(*args)
    np.testing.assert_array_equal(grad_r, np.zeros(3, np.float32))


def test_squared_td_loss_of_taken__same_loss_and_gradient_bits_as_squared_td_loss():
    q_tm1, a_tm1, r_t, discount_t, q_t = td_arrays(range(3), [GAMMA, GAMMA, 0.0])
    qa_tm1 = jnp.take_along_axis(q_tm1, a_tm1[:, None], axis=1)[:, 0]
    loss, grad = jax.value_and_grad(dqn.squared_td_loss_of_taken)(qa_tm1, r_t, discount_t, q_t)
    ref_loss, ref_grad = jax.value_and_grad(dqn.squared_td_loss)(q_tm1, a_tm1, r_t, discount_t, q_t)
    np.testing.assert_array_equal(loss, ref_loss)
    np.testing.assert_array_equal(grad, jnp.take_along_axis(ref_grad, a_tm1[:, None], axis=1)[:, 0])
    grad_q_t = jax.grad(dqn.squared_td_loss_of_taken, argnums=3)(qa_tm1, r_t, discount_t, q_t)
    np.testing.assert_array_equal(grad_q_t, np.zeros((3, 3), np.float32))


def test_squared_td_loss__gradient_only_at_taken_action():
    # d/dq_tm1[b, a_b] of mean_b (y_b - q_tm1[b, a_b])^2 = -2 td_b / B; 0 elsewhere.
    discounts = [GAMMA, GAMMA, 0.0]
    grad = jax.grad(dqn.squared_td_loss, argnums=0)(*td_arrays(range(3), discounts))
    expected = np.zeros((3, 3))
    for i, d in enumerate(discounts):
        expected[i, A_TM1[i]] = -2.0 * td_by_hand(i, d) / 3
    np.testing.assert_allclose(grad, expected, rtol=1e-5)


def test_squared_td_loss__rejects_unbatched_inputs():
    q_tm1, a_tm1, r_t, discount_t, q_t = td_arrays([0], [GAMMA])
    with pytest.raises(AssertionError):
        dqn.squared_td_loss(q_tm1[0], a_tm1[0], r_t[0], discount_t[0], q_t[0])


# ------------------------------------------------------------------- target copies


def test_periodic_target__copies_exactly_at_positive_multiples_of_period():
    online = {"w": jnp.ones((2, 3)), "b": jnp.full((3,), 2.0)}
    target = {"w": jnp.zeros((2, 3)), "b": jnp.zeros((3,))}
    copied = []
    for updates in range(0, 31):
        out = dqn.periodic_target(online, target, jnp.int32(updates), jnp.int32(7))
        same = [bool(jnp.array_equal(out[k], online[k])) for k in online]
        kept = [bool(jnp.array_equal(out[k], target[k])) for k in target]
        assert all(same) or all(kept), "a copy must move every leaf at once"
        if all(same):
            copied.append(updates)
    assert copied == [7, 14, 21, 28]


def test_periodic_target__period_one_copies_every_update_but_never_at_zero():
    online, target = jnp.ones(4), jnp.zeros(4)
    copy = lambda u: dqn.periodic_target(online, target, jnp.int32(u), jnp.int32(1))
    outs = [bool(jnp.array_equal(copy(u), online)) for u in range(5)]
    assert outs == [False, True, True, True, True]


# ----------------------------------------------------------------- epsilon-greedy

N_KEYS = 5_000
Q_25 = jnp.arange(25, dtype=jnp.float32).at[7].set(100.0)  # argmax 7


def greedy_actions(q: jax.Array, eps: float) -> np.ndarray:
    keys = jax.random.split(jax.random.key(0), N_KEYS)
    return np.asarray(jax.vmap(dqn.epsilon_greedy, (0, None, None))(keys, q, jnp.float32(eps)))


def test_epsilon_greedy__eps_zero_is_argmax():
    actions = greedy_actions(Q_25, 0.0)
    assert actions.dtype == np.int32
    np.testing.assert_array_equal(actions, 7)


@pytest.mark.parametrize("n_actions", [25, 10])
def test_epsilon_greedy__eps_one_is_uniform_over_all_actions(n_actions):
    q = Q_25[:n_actions]
    counts = np.bincount(greedy_actions(q, 1.0), minlength=n_actions)
    assert counts.size == n_actions, "an action outside [0, n_actions)"
    expected = N_KEYS / n_actions
    # Binomial sd is sqrt(N p (1-p)) <= 0.2 * expected here; 5 sd bounds never trip.
    sd = np.sqrt(N_KEYS * (1 / n_actions) * (1 - 1 / n_actions))
    assert np.all(np.abs(counts - expected) < 5 * sd), counts


def test_epsilon_greedy__intermediate_eps_explores_that_often():
    # eps = 0.3: the argmax is taken 0.7 + 0.3 / 25 of the time.
    frac = np.mean(greedy_actions(Q_25, 0.3) == 7)
    assert frac == pytest.approx(0.7 + 0.3 / 25, abs=0.03)


# ------------------------------------------------------------------------ network


@pytest.mark.parametrize("n_actions", [25, 10])
def test_q_network__output_shape_for_a_batch_and_one_observation(n_actions):
    net = QNetwork(n_actions=n_actions)
    params = net.init(jax.random.key(0), jnp.zeros((10,), jnp.float32))
    obs = jax.random.uniform(jax.random.key(1), (7, 10))
    chex.assert_shape(net.apply(params, obs), (7, n_actions))
    chex.assert_shape(net.apply(params, obs[0]), (n_actions,))


@pytest.mark.parametrize("n_actions", [25, 10])
def test_q_network__hidden_widths_are_16_then_32(n_actions):
    params = QNetwork(n_actions=n_actions).init(jax.random.key(0), jnp.zeros((10,)))["params"]
    shapes = {name: (p["kernel"].shape, p["bias"].shape) for name, p in params.items()}
    assert shapes == {
        "Dense_0": ((10, 16), (16,)),
        "Dense_1": ((16, 32), (32,)),
        "Dense_2": ((32, n_actions), (n_actions,)),
    }


def test_q_network__relu_between_layers():
    # With every weight -1 below the last layer and biases 0, ReLU zeroes the hidden
    # units for a positive input, so the output is the last bias alone.
    net = QNetwork(n_actions=3, hidden=(4,))
    params = net.init(jax.random.key(0), jnp.zeros((2,)))
    p = {
        "Dense_0": {"kernel": -jnp.ones((2, 4)), "bias": jnp.zeros(4)},
        "Dense_1": {"kernel": jnp.ones((4, 3)), "bias": jnp.array([1.0, 2.0, 3.0])},
    }
    assert set(p) == set(params["params"])
    out = net.apply({"params": p}, jnp.array([1.0, 2.0]))
    np.testing.assert_array_equal(out, [1.0, 2.0, 3.0])


def _flax_mlp(n_actions: int):
    """The same MLP from ``flax.linen.Dense``: the reference for ``networks.Dense``."""
    import flax.linen as nn

    class Reference(nn.Module):
        @nn.compact
        def __call__(self, x):
            x = nn.relu(nn.Dense(16)(x))
            x = nn.relu(nn.Dense(32)(x))
            return nn.Dense(n_actions)(x)

    return Reference()


@pytest.mark.parametrize(
    "batch",
    [
        (),
        (1,),
        pytest.param((3,), marks=pytest.mark.slow),
        pytest.param((50,), marks=pytest.mark.slow),
        pytest.param((64,), marks=pytest.mark.slow),
        pytest.param((4, 5), marks=pytest.mark.slow),
    ],
)
def test_q_network__same_init_and_forward_bits_as_flax_dense_and_same_gradients(batch):
    net, ref = QNetwork(n_actions=25), _flax_mlp(25)
    x = jnp.zeros((10,))
    params = net.init(jax.random.key(3), x)
    chex.assert_trees_all_equal(params, ref.init(jax.random.key(3), x))
    obs = jax.random.normal(jax.random.key(4), (*batch, 10))
    chex.assert_trees_all_equal(net.apply(params, obs), ref.apply(params, obs))

    def loss(module):
        return lambda p: jnp.sum(jnp.sin(module.apply(p, obs)))

    # The gradients are summed in other orders (plain products, pairwise bias adds).
    chex.assert_trees_all_close(
        jax.grad(loss(net))(params), jax.grad(loss(ref))(params), rtol=1e-5, atol=1e-6
    )


@pytest.mark.slow
@pytest.mark.parametrize("batch", [(), (1,), (50,), (4, 5)])
def test_q_network__taken_actions_have_the_indexed_values_and_their_gradient_bits(batch):
    # QNetwork(obs, actions) gathers the action's weight column for the input gradient
    # where the full values' gradient multiplies a one-hot cotangent by the whole kernel.
    net = QNetwork(n_actions=25)
    runs = 8  # vmapped over runs, as the trainer uses it
    params = jax.vmap(lambda k: net.init(k, jnp.zeros((10,))))(
        jax.random.split(jax.random.key(8), runs)
    )
    obs = jax.random.normal(jax.random.key(9), (runs, *batch, 10))
    actions = jax.random.randint(jax.random.key(10), (runs, *batch), 0, 25)  # repeats
    target = jax.random.normal(jax.random.key(11), (runs, *batch))

    def indexed(p, o, a):
        return jnp.take_along_axis(net.apply(p, o), a[..., None], axis=-1)[..., 0]

    def taken(p, o, a):
        return net.apply(p, o, a)

    def value_and_grad(q):
        def loss(p, o, a, t):
            return jnp.mean((t - q(p, o, a)) ** 2)

        return jax.jit(jax.vmap(lambda p, o, a, t: (q(p, o, a), jax.grad(loss)(p, o, a, t))))

    values, grads = value_and_grad(taken)(params, obs, actions, target)
    ref_values, ref_grads = value_and_grad(indexed)(params, obs, actions, target)
    chex.assert_shape(values, (runs, *batch))
    np.testing.assert_array_equal(values, ref_values)
    chex.assert_trees_all_equal(grads, ref_grads)


@pytest.mark.slow
def test_opaque_relu__has_relus_values_and_gradient_and_the_same_network_bits():
    x = jnp.array([-2.0, -0.0, 0.0, 1e-30, 3.5], jnp.float32)
    np.testing.assert_array_equal(opaque_relu(x), jax.nn.relu(x))
    relu_grad = jax.vmap(jax.grad(jax.nn.relu))
    np.testing.assert_array_equal(jax.vmap(jax.grad(opaque_relu))(x), relu_grad(x))
    # The TD target's network: same parameters, same values to the bit, vmapped and jitted.
    net = QNetwork(n_actions=25)
    params = jax.vmap(lambda k: net.init(k, jnp.zeros((10,))))(
        jax.random.split(jax.random.key(12), 8)
    )
    obs = jax.random.normal(jax.random.key(13), (8, 50, 10))
    opaque = net.clone(activation=opaque_relu)
    got = jax.jit(jax.vmap(lambda p, o: opaque.apply(p, o).max(-1)))(params, obs)
    want = jax.jit(jax.vmap(lambda p, o: net.apply(p, o).max(-1)))(params, obs)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("n", [1, 2, 3, 7, 18, 50, 64, 65])
def test_pairwise_sum__is_the_tree_of_rows_padded_to_a_power_of_two(n):
    # The bias gradient's order of adds: the rows padded with zero rows to a power of
    # two, then halved; written without the padding, it must keep that tree's bits.
    rows = np.random.default_rng(n).normal(size=(n, 5)).astype(np.float32)
    width = 1 << max(n - 1, 0).bit_length()
    tree = np.concatenate([rows, np.zeros((width - n, 5), np.float32)])
    while len(tree) > 1:
        tree = tree[: len(tree) // 2] + tree[len(tree) // 2 :]
    np.testing.assert_array_equal(jax.jit(_pairwise_sum)(jnp.asarray(rows)), tree[0])


@pytest.mark.slow
def test_q_network__a_runs_gradient_has_the_same_bits_at_every_vmap_size():
    # XLA on CPU reduces g.sum(0) over [R, 50, n] in an order that depends on R (the bias
    # gradient of flax's Dense): R = 1, 2 then differ from R >= 3 in the last bits. A run's
    # weights must not depend on how many runs share its device.
    net = QNetwork(n_actions=25)
    runs = 8
    params = jax.vmap(lambda k: net.init(k, jnp.zeros((10,))))(
        jax.random.split(jax.random.key(5), runs)
    )
    obs = jax.random.normal(jax.random.key(6), (runs, 50, 10))
    target = jax.random.normal(jax.random.key(7), (runs, 50, 25))

    def grad(p, o, t):
        return jax.grad(lambda p: jnp.mean((net.apply(p, o) - t) ** 2))(p)

    vgrad = jax.jit(jax.vmap(grad))
    every = vgrad(params, obs, target)
    for size in (1, 2, 3, 4):
        first = partial(lambda n, x: x[:n], size)
        some = vgrad(*jax.tree.map(first, (params, obs, target)))
        chex.assert_trees_all_equal(some, jax.tree.map(first, every))


# ----------------------------------------------------- factorised learners (IQL, VDN)

HEADS_TM1 = jnp.array([[1.0, 2.0, 3.0, 4.0, 5.0], [10.0, 20.0, 30.0, 40.0, 50.0]])
HEADS_T = jnp.array([[0.0, 7.0, 1.0, 1.0, 1.0], [3.0, 0.0, 0.0, 0.0, 2.0]])
MOVES_TM1 = jnp.array([1, 3])


def test_iql_td__each_robot_its_own_target_on_the_team_reward():
    td = dqn.iql_td(HEADS_TM1, MOVES_TM1, jnp.float32(1.0), jnp.float32(0.5), HEADS_T)
    np.testing.assert_allclose(td, [1.0 + 0.5 * 7.0 - 2.0, 1.0 + 0.5 * 3.0 - 40.0])


def test_vdn_td__target_on_the_sum_of_the_per_robot_maxima():
    td = dqn.vdn_td(HEADS_TM1, MOVES_TM1, jnp.float32(1.0), jnp.float32(0.5), HEADS_T)
    np.testing.assert_allclose(td, 1.0 + 0.5 * (7.0 + 3.0) - (2.0 + 40.0))
    terminal = dqn.vdn_td(HEADS_TM1, MOVES_TM1, jnp.float32(1.0), jnp.float32(0.0), HEADS_T)
    np.testing.assert_allclose(terminal, 1.0 - 42.0)


def test_squared_factored_loss__vdn_mean_square_and_iql_sum_over_robots():
    batch = lambda x: jnp.stack([x, x])
    args = (batch(HEADS_TM1), batch(MOVES_TM1), jnp.ones(2), jnp.full(2, 0.5), batch(HEADS_T))
    vdn = dqn.squared_factored_loss("vdn", *args)
    iql = dqn.squared_factored_loss("iql", *args)
    np.testing.assert_allclose(vdn, (1.0 + 5.0 - 42.0) ** 2)
    np.testing.assert_allclose(iql, 2.5**2 + 37.5**2)
    with pytest.raises(ValueError, match="central"):
        dqn.squared_factored_loss("central", *args)


def test_squared_factored_loss__gradient_only_at_the_taken_moves_and_not_the_target():
    args = (jnp.ones(1), jnp.full(1, 0.5), HEADS_T[None])
    loss = lambda q: dqn.squared_factored_loss("vdn", q, MOVES_TM1[None], *args)
    grad = jax.grad(loss)(HEADS_TM1[None])
    mask = np.zeros((1, 2, 5), bool)
    mask[0, 0, 1] = mask[0, 1, 3] = True
    assert np.all(grad[mask] != 0) and np.all(grad[~mask] == 0)
    grad_t = jax.grad(
        lambda q: dqn.squared_factored_loss("iql", HEADS_TM1[None], MOVES_TM1[None], *args[:2], q)
    )(HEADS_T[None])
    assert np.all(grad_t == 0)


def test_factored_max_q__vdn_sums_and_iql_averages_the_robots_maxima():
    np.testing.assert_allclose(dqn.factored_max_q("vdn", HEADS_T), 10.0)
    np.testing.assert_allclose(dqn.factored_max_q("iql", HEADS_T), 5.0)


def test_epsilon_greedy_heads__greedy_at_zero_and_each_robot_uniform_at_one():
    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(dqn.epsilon_greedy_heads(key, HEADS_T, jnp.float32(0.0)), [1, 0])
    keys = jax.random.split(key, 4000)
    moves = jax.vmap(dqn.epsilon_greedy_heads, (0, None, None))(keys, HEADS_T, jnp.float32(1.0))
    chex.assert_shape(moves, (4000, 2))
    for robot in range(2):
        counts = np.bincount(np.asarray(moves[:, robot]), minlength=5)
        assert counts.min() > 700, counts  # about 800 each
    joint = np.asarray(5 * moves[:, 0] + moves[:, 1])
    assert len(np.unique(joint)) == 25  # the robots draw independently


def test_epsilon__carried_over_a_later_stage_goes_on_from_where_the_first_left_it():
    # Stage budgets 100 then 100: reset, stage two starts at eps_start again; carried
    # (the first stage's schedule on the run's episodes, as train.act computes it), it
    # goes on from the 100 episodes already run (held at eps_end past 10% of 100).
    reset = dqn.epsilon(jnp.int32(0), jnp.int32(100))
    carried = dqn.epsilon(jnp.int32(100), jnp.int32(100))
    np.testing.assert_allclose([reset, carried], [1.0, 0.1], rtol=1e-6)
