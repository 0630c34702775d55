"""Tests for ``carryjax.env.optimal``: the exact value-iteration solution of the clamped MDP.

The Bellman check is independent of the solver's tables: it recomputes
``max_a [r + gamma * (1 - terminated) * V(s')]`` state by state in numpy, indexing ``V``
directly by ``[cx1, cy1, cx2, cy2]`` and getting ``s'`` and ``r`` from ``env.transition``.
"""

from __future__ import annotations

import functools
import math
from fractions import Fraction

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import env
from carryjax.env import optimal

TOL = 1e-3
GAMMA = 0.98

NON_SQUARE = env.EnvParams.create(
    width=5.0,
    height=7.0,
    target=(4.0, 1.0),
    obstacles=((1.0, 6.0),),
    start=((0.0, 0.0), (0.5, 0.0)),
)

# Every action from each of a batch of states: (N, 2, 2) x (A,) -> (N, A, ...).
transitions = jax.jit(
    jax.vmap(jax.vmap(env.transition, in_axes=(None, 0, None)), in_axes=(0, None, None))
)


@functools.cache
def solved(task: str, action_set: str = "joint", slip: float = 0.0):
    params = env.make_task(task, action_set=action_set, slip=slip)
    return params, optimal.solve(params, tol=TOL)


@functools.cache
def solved_non_square(slip: float = 0.0):
    params = NON_SQUARE.replace(slip=slip)
    return params, optimal.solve(params, tol=TOL)


def hand_terminal(cells, target_cell) -> bool:
    """SPEC: midpoint within rho = 0.5 of the target, in map units with cell 0.5."""
    (x1, y1), (x2, y2) = [(0.5 * cx, 0.5 * cy) for cx, cy in cells]
    tx, ty = 0.5 * target_cell[0], 0.5 * target_cell[1]
    return math.sqrt(((x1 + x2) / 2 - tx) ** 2 + ((y1 + y2) / 2 - ty) ** 2) <= 0.5


def terminal_mask(params: env.EnvParams) -> np.ndarray:
    """`[nx, ny, nx, ny]` bool, SPEC's success test on every lattice state (integer form)."""
    nx, ny = params.nx, params.ny
    tx, ty = np.asarray(params.target).tolist()
    x1, y1, x2, y2 = np.meshgrid(
        np.arange(nx), np.arange(ny), np.arange(nx), np.arange(ny), indexing="ij"
    )
    # |midpoint - target| <= 0.5 map units <=> |c1 + c2 - 2t| <= 2 cells.
    return (x1 + x2 - 2 * tx) ** 2 + (y1 + y2 - 2 * ty) ** 2 <= 4


# ------------------------------------------------------------------------------ shapes


@pytest.mark.parametrize(("action_set", "n_actions"), [("joint", 25), ("reduced", 10)])
def test_solve__v_and_q_shapes_are_the_lattice_and_the_action_axis(action_set, n_actions):
    _, sol = solved("easy", action_set)
    chex.assert_shape(sol.v, (15, 15, 15, 15))
    chex.assert_shape(sol.q, (15, 15, 15, 15, n_actions))
    chex.assert_type([sol.v, sol.q], jnp.float32)
    chex.assert_shape([sol.residual, sol.iterations], ())
    chex.assert_tree_all_finite((sol.v, sol.q))


def test_solve__non_square_v_has_shape_11_15_11_15():
    params, sol = solved_non_square()
    chex.assert_shape(sol.v, (11, 15, 11, 15))
    chex.assert_shape(sol.q, (11, 15, 11, 15, 25))
    assert params.lattice_shape == (11, 15, 11, 15)


# ------------------------------------------------------------------------------ Bellman


@pytest.mark.parametrize(
    ("action_set", "slip"), [("joint", 0.0), ("reduced", 0.0), ("joint", 0.1), ("reduced", 0.2)]
)
def test_solve__bellman_residual_is_below_tolerance(action_set, slip):
    _, sol = solved("easy", action_set, slip)
    assert float(sol.residual) <= TOL
    assert int(sol.iterations) > 1


def test_solve__rejects_a_non_positive_tolerance():
    with pytest.raises(ValueError, match="tol"):
        optimal.solve(env.make_task("easy"), tol=0.0)


def assert_bellman_equation_holds(params: env.EnvParams, sol, n_states: int = 300, seed: int = 0):
    """Recompute the Bellman backup independently at random states and compare with sol."""
    nx, ny = params.nx, params.ny
    rng = np.random.default_rng(seed)
    cells = np.stack([rng.integers(0, nx, (n_states, 2)), rng.integers(0, ny, (n_states, 2))], -1)
    # Include the start and a state next to the target.
    tx, ty = np.asarray(params.target).tolist()
    cells[0] = np.asarray(params.start)
    cells[1] = [[tx - 1, ty - 1], [tx + 2, ty]]
    cells[2] = [[tx, ty], [tx, ty]]
    next_cells, reward, terminated = jax.tree.map(
        np.asarray, transitions(jnp.asarray(cells, jnp.int32), jnp.arange(params.n_actions), params)
    )
    v, q = np.asarray(sol.v, np.float64), np.asarray(sol.q, np.float64)
    slip, gamma = float(params.slip), float(params.discount)
    bound = float(sol.residual) * gamma + 1e-3  # float32 near 1000 has spacing 6e-5
    for i, c in enumerate(cells.tolist()):
        index = (c[0][0], c[0][1], c[1][0], c[1][1])
        if hand_terminal(c, (tx, ty)):
            assert v[index] == 0.0, index
            continue
        q0 = np.array(
            [
                float(reward[i, a])
                + gamma * (1.0 - float(terminated[i, a])) * v[tuple(next_cells[i, a].reshape(-1))]
                for a in range(params.n_actions)
            ]
        )
        # With probability slip the executed action is uniform over the action set.
        q_expected = (1.0 - slip) * q0 + slip * q0.mean()
        np.testing.assert_allclose(q[index], q_expected, rtol=0, atol=bound, err_msg=str(index))
        np.testing.assert_allclose(
            v[index], q_expected.max(), rtol=0, atol=bound, err_msg=str(index)
        )


@pytest.mark.parametrize(
    ("action_set", "slip"), [("joint", 0.0), ("reduced", 0.0), ("joint", 0.1), ("reduced", 0.2)]
)
def test_solve__v_satisfies_the_bellman_equation_at_random_states(action_set, slip):
    params, sol = solved("easy", action_set, slip)
    assert_bellman_equation_holds(params, sol)


def test_solve__non_square_v_satisfies_the_bellman_equation_at_random_states():
    params, sol = solved_non_square()
    assert_bellman_equation_holds(params, sol, seed=1)
    params, sol = solved_non_square(slip=0.1)
    assert_bellman_equation_holds(params, sol, seed=2)


@pytest.mark.parametrize("which", ["joint", "reduced", "non_square"])
def test_solve__v_is_zero_on_every_terminal_state(which):
    params, sol = solved_non_square() if which == "non_square" else solved("easy", which)
    mask = terminal_mask(params)
    assert mask.sum() > 0
    v = np.asarray(sol.v)
    np.testing.assert_array_equal(v[mask], 0.0)
    # And nowhere else: every non-terminal state is worth something (shaping or +1000).
    assert np.all(v[~mask] != 0.0)


def test_solve__v_is_the_greedy_max_of_q():
    _, sol = solved("hard")
    np.testing.assert_allclose(np.asarray(sol.q).max(-1), np.asarray(sol.v), rtol=0, atol=TOL)


# ------------------------------------------------------------------------ greedy paths


@pytest.mark.parametrize(
    ("task", "action_set", "steps"),
    [("easy", "joint", 8), ("hard", "joint", 11), ("easy", "reduced", 14), ("hard", "reduced", 20)],
)
def test_greedy_rollout__optimal_path_length(task, action_set, steps):
    params, sol = solved(task, action_set)
    roll = optimal.greedy_rollout(sol.q, params)
    assert int(roll.steps) == steps
    path = np.asarray(roll.cells)
    target = np.asarray(params.target).tolist()
    assert path[0].tolist() == np.asarray(params.start).tolist()
    assert hand_terminal(path[steps].tolist(), target)
    assert not any(hand_terminal(p.tolist(), target) for p in path[:steps])
    actions = np.asarray(roll.actions)
    assert np.all(actions[:steps] >= 0) and np.all(actions[:steps] < params.n_actions)
    assert np.all(actions[steps:] == -1)


@pytest.mark.parametrize(
    ("task", "action_set"),
    [("easy", "joint"), ("hard", "joint"), ("easy", "reduced"), ("hard", "reduced")],
)
def test_greedy_rollout__discounted_return_equals_v_at_start(task, action_set):
    params, sol = solved(task, action_set)
    roll = optimal.greedy_rollout(sol.q, params)
    v_start = float(optimal.value_at_start(sol, params))
    np.testing.assert_allclose(float(roll.discounted_return), v_start, rtol=1e-4)
    # The return is the discounted sum of the path's own rewards, ending in +1000.
    rewards = np.asarray(roll.rewards, np.float64)
    n = int(roll.steps)
    assert rewards[n - 1] == 1000.0 and np.all(rewards[n:] == 0.0)
    manual = sum(GAMMA**t * r for t, r in enumerate(rewards[:n]))
    np.testing.assert_allclose(manual, v_start, rtol=1e-4)


def test_greedy_rollout__replays_in_env_step_with_the_same_cells_and_rewards():
    params, sol = solved("hard")
    roll = optimal.greedy_rollout(sol.q, params)
    _, state = env.reset(jax.random.key(0), params)
    step = jax.jit(env.step)
    for t in range(int(roll.steps)):
        _, state, reward, terminated, _, _ = step(jax.random.key(t), state, roll.actions[t], params)
        assert np.asarray(state.cells).tolist() == np.asarray(roll.cells[t + 1]).tolist()
        assert float(reward) == float(roll.rewards[t])
        assert bool(terminated) == (t + 1 == int(roll.steps))


def test_greedy_rollout__from_a_terminal_start_takes_zero_steps():
    params, sol = solved("easy")
    roll = optimal.greedy_rollout(sol.q, params, start=jnp.array([[12, 12], [12, 12]], jnp.int32))
    assert int(roll.steps) == 0
    assert float(roll.discounted_return) == 0.0
    assert np.all(np.asarray(roll.actions) == -1)


def test_greedy_rollout__non_square_map_reaches_the_off_centre_target():
    params, sol = solved_non_square()
    roll = optimal.greedy_rollout(sol.q, params)
    n = int(roll.steps)
    assert n > 0
    final = np.asarray(roll.cells[n]).tolist()
    assert hand_terminal(final, (8, 2))
    path = np.asarray(roll.cells)
    assert path[..., 0].max() <= 10 and path[..., 1].max() <= 14 and path.min() >= 0
    v_start = float(optimal.value_at_start(sol, params))
    np.testing.assert_allclose(float(roll.discounted_return), v_start, rtol=1e-4)


# -------------------------------------------------------------------------------- slip


@pytest.mark.parametrize("task", ["easy", "hard"])
def test_solve__slip_strictly_lowers_v_at_the_start(task):
    params, sol = solved(task)
    slip_params, slip_sol = solved(task, "joint", 0.1)
    v = float(optimal.value_at_start(sol, params))
    v_slip = float(optimal.value_at_start(slip_sol, slip_params))
    assert v_slip < v - 1.0, (v_slip, v)


# ----------------------------------------------------------------- lookup and start


def test_value_at_start__is_v_at_the_task_start_cells():
    params, sol = solved("easy")
    assert float(optimal.value_at_start(sol, params)) == float(sol.v[4, 10, 6, 12])
    params, sol = solved("hard")
    assert float(optimal.value_at_start(sol, params)) == float(sol.v[4, 8, 4, 10])


def test_lookup__matches_direct_indexing_on_a_non_square_map():
    params, sol = solved_non_square()
    rng = np.random.default_rng(3)
    cells = np.stack([rng.integers(0, 11, (64, 2)), rng.integers(0, 15, (64, 2))], -1)
    got = np.asarray(optimal.lookup(sol.v, jnp.asarray(cells, jnp.int32), params))
    v = np.asarray(sol.v)
    expected = [v[c[0, 0], c[0, 1], c[1, 0], c[1, 1]] for c in cells]
    np.testing.assert_array_equal(got, expected)
    q_got = np.asarray(optimal.lookup(sol.q, jnp.asarray(cells, jnp.int32), params))
    chex.assert_shape(q_got, (64, 25))
    np.testing.assert_array_equal(q_got[5], np.asarray(sol.q)[tuple(cells[5].reshape(-1))])


@pytest.mark.parametrize(
    "cells",
    [
        pytest.param([[-1, 3], [4, 4]], id="robot1-left"),
        pytest.param([[11, 3], [4, 4]], id="robot1-right"),
        pytest.param([[3, -1], [4, 4]], id="robot1-bottom"),
        pytest.param([[3, 15], [4, 4]], id="robot1-top"),
        pytest.param([[3, 3], [11, 14]], id="robot2-right"),
        pytest.param([[3, 3], [4, 15]], id="robot2-top"),
        pytest.param([[-5, 30], [20, -3]], id="both-far"),
    ],
)
def test_lookup__is_nan_for_off_map_cells(cells):
    params, sol = solved_non_square()
    c = jnp.array(cells, jnp.int32)
    assert np.isnan(float(optimal.lookup(sol.v, c, params)))
    q = np.asarray(optimal.lookup(sol.q, c, params))
    chex.assert_shape(q, (25,))
    assert np.all(np.isnan(q))


def test_lookup__is_finite_on_the_non_square_map_edges():
    # cy = 11..14 is on an 11 x 15 map even though cx = 11 is not.
    params, sol = solved_non_square()
    for cells in ([[10, 14], [0, 0]], [[0, 11], [10, 12]], [[0, 0], [10, 14]]):
        value = float(optimal.lookup(sol.v, jnp.array(cells, jnp.int32), params))
        (a, b), (c, d) = cells
        assert value == float(sol.v[a, b, c, d])


def test_solve__penalty_params_are_solved_on_the_clamped_lattice():
    params, sol = solved("easy")
    penalty = env.make_task("easy", bounds="penalty")
    penalty_sol = optimal.solve(penalty, tol=TOL)
    np.testing.assert_array_equal(np.asarray(penalty_sol.v), np.asarray(sol.v))
    assert float(optimal.value_at_start(penalty_sol, penalty)) == float(
        optimal.value_at_start(sol, params)
    )


# ------------------------------------------------------------------ cached solution


def test_solution__one_solve_per_geometry():
    params = env.make_task("easy")
    first = optimal.solution(params)
    # Start, step limit, observation scaling and bounds mode do not change V*.
    assert optimal.solution(env.make_task("hard")) is first
    assert optimal.solution(params.replace(scale_obs=False)) is first
    assert optimal.solution(env.make_task("easy", bounds="penalty")) is first
    chex.assert_trees_all_equal(first, optimal.solve(params))
    # Anything that changes V* gets its own.
    assert optimal.solution(env.make_task("easy", slip=0.1)) is not first
    assert optimal.solution(env.make_task("easy", target=(5.5, 6.0))) is not first
    assert optimal.solution(NON_SQUARE) is not first
    assert optimal.solution(params, tol=1e-2) is not first


# ----------------------------------------------------------------- rollout of a policy


def table_policy(actions: jax.Array, params: env.EnvParams):
    """The policy that looks its action up in a flat `[S]` table."""
    return lambda cells: actions[optimal.state_index(cells, params)]


@pytest.mark.parametrize(("task", "action_set"), [("easy", "joint"), ("hard", "reduced")])
def test_rollout__of_the_argmax_table_is_greedy_rollout_bit_for_bit(task, action_set):
    params, sol = solved(task, action_set)
    table = jnp.argmax(sol.q.reshape(-1, params.n_actions), axis=-1).astype(jnp.int32)
    run = jax.jit(lambda s: optimal.rollout(table_policy(table, params), s, params, 200))
    rng = np.random.default_rng(4)
    starts = [np.asarray(params.start), np.array([[12, 12], [12, 12]])]
    starts += list(rng.integers(0, 15, (6, 2, 2)))
    for start in starts:
        start = jnp.asarray(start, jnp.int32)
        expected = optimal.greedy_rollout(sol.q, params, start)
        chex.assert_trees_all_equal(run(start), expected)
        assert bool(expected.success) == (int(expected.steps) >= 0)


def trainer_rollout(policy, start, env_params, horizon):
    """The trainer's evaluation rollout as it was written before ``optimal.rollout``
    (train.make_train): discounted return, success, steps."""

    def body(carry, _):
        cells, done, ret, disc, steps = carry
        next_cells, reward, terminated = env.transition(cells, policy(cells), env_params)
        live = ~done
        ret = ret + jnp.where(live, disc * reward, 0.0)
        steps = steps + live.astype(jnp.int32)
        cells = jnp.where(live, next_cells, cells)
        return (cells, done | terminated, ret, disc * env_params.discount, steps), None

    done0 = env.is_success(start, env_params)
    init_carry = (start, done0, jnp.float32(0), jnp.float32(1), jnp.int32(0))
    (_, done, ret, _, steps), _ = jax.lax.scan(body, init_carry, None, length=horizon)
    return ret, done, jnp.where(done, steps, -1)


@pytest.mark.parametrize("bounds", ["clamp", "penalty"])
def test_rollout__serves_the_trainers_evaluation_bit_for_bit(bounds):
    # Random policies over many starts, vmapped as the all-starts evaluation is: the
    # return (accumulated as disc * where(live, r, 0) here, where(live, disc * r, 0)
    # there), success and steps agree in every bit.
    params = env.make_task("easy", bounds=bounds, slip=0.1)
    rng = np.random.default_rng(5)
    starts = jnp.asarray(rng.integers(0, 15, (512, 2, 2)), jnp.int32)
    hi = jnp.array([params.nx - 1, params.ny - 1], jnp.int32)

    @jax.jit
    def both(starts, table):
        # Penalty-mode cells may leave the map: look the clipped cells up.
        policy = lambda c: table[optimal.state_index(jnp.clip(c, 0, hi), params)]
        ours = jax.vmap(lambda s: optimal.rollout(policy, s, params, 60))(starts)
        theirs = jax.vmap(lambda s: trainer_rollout(policy, s, params, 60))(starts)
        return (ours.discounted_return, ours.success, ours.steps), theirs

    for seed in range(4):
        table = jax.random.randint(jax.random.key(seed), (15**4,), 0, params.n_actions)
        ours, theirs = both(starts, table)
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()  # -0.0, NaN bits too
        assert np.asarray(ours[1]).any() and not np.asarray(ours[1]).all()


def test_rollout__return_rounds_each_product_and_sum_to_float32():
    # The float32 sum of gamma^t r_t with every operation rounded, as numpy computes it;
    # a fused multiply-add would differ in the last bits (the hard start's return does).
    params, sol = solved("hard")
    roll = optimal.greedy_rollout(sol.q, params, horizon=200)
    ret, disc, gamma = np.float32(0), np.float32(1), np.float32(params.discount)
    for r in np.asarray(roll.rewards, np.float32):
        ret = np.float32(ret + np.float32(disc * r))
        disc = np.float32(disc * gamma)
    assert np.float32(roll.discounted_return).tobytes() == ret.tobytes()


# ------------------------------------------------- the task family: walls, failure, starts

WALLED = env.EnvParams.create(
    width=3.0,
    height=2.0,  # 7 x 5 cells: non-square
    target=(2.5, 1.5),
    obstacles=((1.0, 0.0), (1.0, 0.5), (1.5, 2.0)),
    max_separation=1.0,
    fail=True,
    failure_penalty=30.0,
    object_radius=0.25,
    start=((0.0, 1.5), (0.0, 2.0)),
)


def _numpy_value_iteration(p: env.EnvParams, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """V* and the terminal mask of the failing carry by plain value iteration in float64,
    every test written out again here in map units (exact fractions for the geometry)."""
    nx, ny, cell = p.nx, p.ny, Fraction(1, 2)
    target = [Fraction(int(c)) * cell for c in np.asarray(p.target)]
    obstacles = [[Fraction(int(c)) * cell for c in o] for o in np.asarray(p.obstacles)]
    rho, sep_max, r_obs = Fraction(1, 2), Fraction(1), Fraction(1, 2)
    reach = r_obs + Fraction(1, 4)  # obstacle radius + object radius

    def seg_dist2(a, b, o):
        d = [b[0] - a[0], b[1] - a[1]]
        dd = d[0] ** 2 + d[1] ** 2
        t = 0 if dd == 0 else max(0, min(1, ((o[0] - a[0]) * d[0] + (o[1] - a[1]) * d[1]) / dd))
        q = [a[0] + t * d[0] - o[0], a[1] + t * d[1] - o[1]]
        return q[0] ** 2 + q[1] ** 2

    def analyse(c):
        a, b = [[Fraction(v) * cell for v in robot] for robot in c]
        mid = [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2]
        d2 = (mid[0] - target[0]) ** 2 + (mid[1] - target[1]) ** 2
        sep2 = (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2
        touch = any(
            (r[0] - o[0]) ** 2 + (r[1] - o[1]) ** 2 <= r_obs**2 for r in (a, b) for o in obstacles
        )
        over = any(seg_dist2(a, b, o) <= reach**2 for o in obstacles)
        failed = sep2 > sep_max**2 or touch or over
        return d2 <= rho**2, failed, math.sqrt(d2), math.sqrt(sep2), touch

    shape = (nx, ny, nx, ny)
    states = list(np.ndindex(*shape))
    info = {s: analyse(((s[0], s[1]), (s[2], s[3]))) for s in states}
    deltas = [(0, 1), (0, -1), (-1, 0), (1, 0), (0, 0)]
    table = {}
    for s in states:
        for a1 in range(5):
            for a2 in range(5):
                n = (
                    min(max(s[0] + deltas[a1][0], 0), nx - 1),
                    min(max(s[1] + deltas[a1][1], 0), ny - 1),
                    min(max(s[2] + deltas[a2][0], 0), nx - 1),
                    min(max(s[3] + deltas[a2][1], 0), ny - 1),
                )
                success, failed, d1, sep1, touch = info[n]
                d0 = info[s][2]
                if failed:
                    r = -30.0
                elif success:
                    r = 1000.0
                else:
                    r = 100.0 * (1 / max(d1, 0.5) - 1 / max(d0, 0.5))
                    r += -2.0 * sep1 if sep1 > 1.0 else 0.0
                    r += -1.0 if touch else 0.0
                table[s, 5 * a1 + a2] = (n, r, success or failed)
    terminal = np.array([info[s][0] or info[s][1] for s in states]).reshape(shape)
    v = np.zeros(shape)
    while True:
        q = np.empty(shape + (25,))
        for (s, a), (n, r, end) in table.items():
            q[s + (a,)] = r + (0.0 if end else 0.98 * v[n])
        new = np.where(terminal, 0.0, q.max(-1))
        if np.max(np.abs(new - v)) < tol:
            return new, terminal
        v = new


@pytest.mark.slow
def test_solve__walls_and_failure_match_independent_numpy_value_iteration():
    # A 7 x 5 lattice (non-square), a wall of two obstacles, the carry can fail.
    expected, terminal = _numpy_value_iteration(WALLED)
    sol = optimal.solve(WALLED, tol=1e-4)
    chex.assert_shape(sol.v, (7, 5, 7, 5))
    got_terminal = jax.vmap(env.is_terminal, (0, None))(optimal.all_cells(WALLED), WALLED)
    np.testing.assert_array_equal(np.asarray(got_terminal).reshape(terminal.shape), terminal)
    assert terminal.sum() > 0 and (~terminal).sum() > 0
    # float32 values near 1000 against float64: the residual bound plus rounding
    np.testing.assert_allclose(np.asarray(sol.v), expected, atol=0.05)


@pytest.mark.slow
def test_rollout__a_failure_is_no_success():
    # Robot 1 stops, robot 2 moves RIGHT from (1, 4) onto cell (2, 4), one cell from the
    # obstacle at (1.5, 2.0) = cell (3, 4): a touch, so the carry fails on step 1.
    params = WALLED
    path = optimal.rollout(lambda c: jnp.int32(5 * 4 + 3), jnp.array([[0, 4], [1, 4]]), params, 5)
    assert int(path.steps) == -1 and not bool(path.success)
    assert int(optimal.path_constraints(path, params)[optimal.CONSTRAINTS.index("drops")]) == 1
    assert float(path.rewards[0]) == -30.0 and int(path.actions[1]) == -1


def test_path_lengths__equal_greedy_rollout_steps():
    params = env.make_task("hard")
    sol = optimal.solution(params)
    lengths = np.asarray(optimal.path_lengths(sol, params))
    for start in ([[4, 8], [4, 10]], [[0, 0], [1, 0]], [[10, 2], [10, 4]]):
        got = lengths[tuple(np.asarray(start).reshape(-1))]
        assert got == int(optimal.greedy_rollout(sol.q, params, jnp.asarray(start)).steps)
    assert lengths[4, 8, 4, 10] == 11  # SPEC: the hard start's optimum


def test_with_starts__band_holds_only_valid_starts_in_band():
    params = env.make_task("hard")
    drawn = optimal.with_starts(params, "band", (5, 6))
    n = int(drawn.n_start_table)
    chex.assert_shape(drawn.start_table, (15**4,))
    cells = env.cells_of_index(drawn.start_table[:n], params)
    assert n > 0 and bool(jnp.all(jax.vmap(env.valid_start, (0, None))(cells, params)))
    lengths = optimal.path_lengths(optimal.solution(params), params).reshape(-1)
    assert set(np.asarray(lengths[drawn.start_table[:n]]).tolist()) <= {5, 6}
    with pytest.raises(ValueError, match="starts='ring'"):
        optimal.with_starts(params, "ring")


def test_solution__one_cached_solve_per_task():
    a = optimal.solution(optimal.task_params("random"))
    assert optimal.solution(env.make_task("hard")) is a  # same geometry, other starts
    assert optimal.solution(env.make_task("fragile")) is not a


# ------------------------------------------------------- every start from one table

SMALL_MAP = dict(width=2.0, height=3.0, target=(2.0, 2.5), obstacles=((1.0, 1.0),),
                 start=((0.0, 0.0), (0.5, 0.0)))  # fmt: skip


@pytest.mark.parametrize(
    "fields",
    [
        dict(bounds="clamp"),
        dict(bounds="penalty"),
        dict(bounds="clamp", action_set="reduced"),
        dict(bounds="penalty", fail=True),
    ],
    ids=["clamp", "penalty", "reduced", "penalty-fail"],
)
@pytest.mark.parametrize("horizon", [1, 37, 200])
def test_reaches_all__the_successes_of_each_start_rolled_out_alone(fields, horizon):
    params = env.EnvParams.create(**SMALL_MAP, **fields)
    cells = optimal.box_cells(params)
    n_actions = env.num_actions(params.action_set)
    actions = jax.random.randint(jax.random.PRNGKey(horizon), (cells.shape[0],), 0, n_actions)
    starts = optimal.all_cells(params)
    table = jax.jit(optimal.reaches_all, static_argnums=3)(actions, starts, params, horizon)

    def alone(start):
        policy = lambda c: actions[optimal.box_index(c, params)]
        return optimal.reaches(policy, start, params, horizon)

    each = jax.jit(jax.vmap(alone))(starts)
    chex.assert_shape(table, (starts.shape[0],))
    np.testing.assert_array_equal(np.asarray(table), np.asarray(each))
    assert 0 < int(each.sum()) < starts.shape[0]  # both outcomes occur


@pytest.mark.parametrize(
    "fields",
    [dict(bounds="penalty"), dict(bounds="penalty", fail=True), dict(bounds="clamp")],
    ids=["penalty", "penalty-fail", "clamp"],
)
@pytest.mark.parametrize("horizon,lanes", [(1, 2048), (37, 2048), (200, 2048), (37, 7)])
def test_reaches_visited__the_successes_of_each_start_rolled_out_alone(fields, horizon, lanes):
    params = env.EnvParams.create(**SMALL_MAP, **fields)
    n_actions = env.num_actions(params.action_set)
    n_box = optimal.box_cells(params).shape[0]
    actions = jax.random.randint(jax.random.PRNGKey(horizon), (n_box,), 0, n_actions)
    policy = lambda c: actions[optimal.box_index(c, params)]
    starts = optimal.all_cells(params)
    visited = jax.jit(optimal.reaches_visited, static_argnums=(0, 3, 4))(
        policy, starts, params, horizon, lanes
    )
    each = jax.jit(jax.vmap(lambda s: optimal.reaches(policy, s, params, horizon)))(starts)
    chex.assert_shape(visited, (starts.shape[0],))
    np.testing.assert_array_equal(np.asarray(visited), np.asarray(each))
    assert 0 < int(each.sum()) < starts.shape[0]  # both outcomes occur


def test_reaches_visited__vmapped_runs_that_end_apart_each_as_alone():
    """Two policies whose searches end apart (one level against the horizon's 37),
    vmapped with the vmap's axis name: the one done first stays as it was while the
    other goes on to the end."""
    params = env.EnvParams.create(**SMALL_MAP, bounds="penalty")
    n_box, horizon = optimal.box_cells(params).shape[0], 37
    stay_move = env.N_MOVES - 1  # both robots stay: no state is new after the starts
    stay = jnp.full(n_box, stay_move * env.N_MOVES + stay_move, jnp.int32)
    roam = jax.random.randint(jax.random.PRNGKey(3), (n_box,), 0, env.num_actions("joint"))
    starts = optimal.all_cells(params)

    def one(actions):
        policy = lambda c: actions[optimal.box_index(c, params)]
        return optimal.reaches_visited(policy, starts, params, horizon, 16, axis_name="r")

    both = jax.jit(jax.vmap(one, axis_name="r"))(jnp.stack([stay, roam]))
    for actions, got in zip((stay, roam), both, strict=True):
        policy = lambda c, a=actions: a[optimal.box_index(c, params)]
        each = jax.vmap(lambda s, p=policy: optimal.reaches(p, s, params, horizon))(starts)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(each))


def test_box_cells_of__the_inverse_of_box_index():
    for bounds in ("clamp", "penalty"):
        params = env.EnvParams.create(**SMALL_MAP, bounds=bounds)
        cells = optimal.box_cells(params)
        index = optimal.box_index(cells, params)
        np.testing.assert_array_equal(optimal.box_cells_of(index, params), cells)
        chex.assert_shape(optimal.box_cells_of(index[:6].reshape(2, 3), params), (2, 3, 2, 2))


def test_box_cells__indexed_in_order_and_the_lattice_in_clamp_mode():
    for bounds, states in (("clamp", 5 * 7 * 5 * 7), ("penalty", 13 * 19 * 13 * 19)):
        params = env.EnvParams.create(**SMALL_MAP, bounds=bounds)
        cells = optimal.box_cells(params)
        chex.assert_shape(cells, (states, 2, 2))
        np.testing.assert_array_equal(optimal.box_index(cells, params), np.arange(states))
    np.testing.assert_array_equal(cells.min(axis=0), [[-4, -6], [-4, -6]])
    np.testing.assert_array_equal(cells.max(axis=0), [[8, 12], [8, 12]])
    clamp = env.EnvParams.create(**SMALL_MAP)
    np.testing.assert_array_equal(optimal.box_cells(clamp), optimal.all_cells(clamp))
