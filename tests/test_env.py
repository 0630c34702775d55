"""Tests for ``carryjax.env``: every expected number comes from docs/task.md, computed here by hand.

Expected rewards are plain Python floats (``math.sqrt`` in map units), never the env's own
helpers, so a wrong sign, radius, comparison or axis in ``env.py`` shows up as a mismatch.
"""

from __future__ import annotations

import math
import re
from functools import partial

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.experimental import checkify

from carryjax import env
from carryjax.env import optimal

# Moves, docs/task.md's order, written out again here so the tests do not trust env.MOVES.
UP, DOWN, LEFT, RIGHT, STOP = range(5)
MOVE_DELTAS = {UP: (0, 1), DOWN: (0, -1), LEFT: (-1, 0), RIGHT: (1, 0), STOP: (0, 0)}

# Compiled once per static configuration (nx, ny, bounds, action_set, scale_obs); the
# params are arguments, so traced fields (target, slip, ...) never retrace.
reset = jax.jit(env.reset)
step = jax.jit(env.step)
step_autoreset = jax.jit(env.step_autoreset)
reward_terms = jax.jit(jax.vmap(env.reward_terms, in_axes=(0, 0, None)))

KEY = jax.random.key(0)
DEFAULT = env.EnvParams.create()
PENALTY = env.EnvParams.create(bounds="penalty")
# The non-square check: nx = 11 cells along x, ny = 15 along y.
NON_SQUARE = env.EnvParams.create(
    width=5.0,
    height=7.0,
    target=(4.0, 1.0),
    obstacles=((1.0, 6.0),),
    start=((0.0, 0.0), (0.5, 0.0)),
)

# float32 rewards against float64 hand values: potentials are ~1 and scaled by 100, so a
# few float32 ulps of a potential (6e-8 each) give up to ~1e-5 absolute error in shaping.
RTOL, ATOL = 1e-6, 2e-5


def joint(a1: int, a2: int) -> int:
    return 5 * a1 + a2


def make_state(cells, time: int = 0) -> env.EnvState:
    return env.EnvState(cells=jnp.array(cells, jnp.int32), time=jnp.int32(time))


def do_step(cells, action: int, params: env.EnvParams = DEFAULT, time: int = 0):
    return step(KEY, make_state(cells, time), jnp.int32(action), params)


def step_cells(cells, action: int, params: env.EnvParams = DEFAULT) -> list[list[int]]:
    return np.asarray(do_step(cells, action, params)[1].cells).tolist()


def midpoint_distance(cells, target=(6.0, 6.0), cell=0.5) -> float:
    """docs/task.md's d: distance in map units from the robots' midpoint to the target."""
    (x1, y1), (x2, y2) = [(cell * cx, cell * cy) for cx, cy in cells]
    return math.sqrt(((x1 + x2) / 2 - target[0]) ** 2 + ((y1 + y2) / 2 - target[1]) ** 2)


def hand_shaping(cells, next_cells, target=(6.0, 6.0), rho=0.5) -> float:
    potential = lambda c: 1.0 / max(midpoint_distance(c, target), rho)
    return 100.0 * (potential(next_cells) - potential(cells))


def hand_reward(
    cells,
    next_cells,
    *,
    target=(6.0, 6.0),
    obstacles=((4.0, 5.0), (3.0, 3.0)),
    size=(7.0, 7.0),
    penalty_bounds=False,
    cell=0.5,
) -> float:
    """docs/task.md's reward, in map units and Python floats."""
    if midpoint_distance(next_cells, target, cell) <= 0.5:
        return 1000.0
    points = [(cell * cx, cell * cy) for cx, cy in next_cells]
    reward = hand_shaping(cells, next_cells, target)
    sep = math.sqrt((points[0][0] - points[1][0]) ** 2 + (points[0][1] - points[1][1]) ** 2)
    if sep > 2.0:
        reward += -2.0 * sep
    if any(
        math.sqrt((x - ox) ** 2 + (y - oy) ** 2) <= 0.5 for x, y in points for ox, oy in obstacles
    ):
        reward += -1.0
    off = any(not (0.0 <= x <= size[0] and 0.0 <= y <= size[1]) for x, y in points)
    if penalty_bounds and off:
        reward += -50.0
    return reward


# ------------------------------------------------------------------- shapes and dtypes


def assert_step_output(out, batch: tuple[int, ...] = (), obs_size: int = 10) -> None:
    obs, state, reward, terminated, truncated, info = out
    chex.assert_shape(obs, batch + (obs_size,))
    chex.assert_type(obs, jnp.float32)
    chex.assert_shape(state.cells, batch + (2, 2))
    chex.assert_type(state.cells, jnp.int32)
    chex.assert_shape(state.time, batch)
    chex.assert_type(state.time, jnp.int32)
    chex.assert_shape([reward, terminated, truncated, info["discount"]], batch)
    chex.assert_type(reward, jnp.float32)
    chex.assert_type([terminated, truncated], bool)
    chex.assert_type(info["executed_action"], jnp.int32)


def test_reset__obs_and_state_shapes_and_dtypes():
    obs, state = reset(KEY, DEFAULT)
    chex.assert_shape(obs, (10,))
    chex.assert_type(obs, jnp.float32)
    chex.assert_shape(state.cells, (2, 2))
    chex.assert_type(state.cells, jnp.int32)
    chex.assert_shape(state.time, ())
    chex.assert_type(state.time, jnp.int32)
    assert env.observation_size(DEFAULT) == 10


def test_reset__state_is_the_task_start_at_time_zero():
    for task, start in (("easy", [[4, 10], [6, 12]]), ("hard", [[4, 8], [4, 10]])):
        _, state = reset(KEY, env.make_task(task))
        assert np.asarray(state.cells).tolist() == start
        assert int(state.time) == 0


def test_step__single_output_shapes_and_dtypes():
    _, state = reset(KEY, DEFAULT)
    assert_step_output(step(KEY, state, jnp.int32(7), DEFAULT))


def test_step__vmapped_over_1024_episodes_shapes_and_dtypes():
    n = 1024
    keys = jax.random.split(KEY, n)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, DEFAULT)
    actions = jax.random.randint(KEY, (n,), 0, DEFAULT.n_actions, jnp.int32)
    out = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, states, actions, DEFAULT)
    assert_step_output(out, batch=(n,))


def test_step_autoreset__vmapped_shapes_and_dtypes_with_final_obs_and_state():
    n = 1024
    keys = jax.random.split(KEY, n)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, DEFAULT)
    actions = jax.random.randint(KEY, (n,), 0, DEFAULT.n_actions, jnp.int32)
    vstep = jax.jit(jax.vmap(env.step_autoreset, in_axes=(0, 0, 0, None)))
    out = vstep(keys, states, actions, DEFAULT)
    assert_step_output(out, batch=(n,))
    info = out[5]
    chex.assert_shape(info["final_obs"], (n, 10))
    chex.assert_type(info["final_obs"], jnp.float32)
    chex.assert_shape(info["final_state"].cells, (n, 2, 2))
    chex.assert_type(info["final_state"].cells, jnp.int32)
    chex.assert_shape(info["final_state"].time, (n,))
    # Single-episode form too.
    single = step_autoreset(KEY, make_state([[4, 10], [6, 12]]), jnp.int32(0), DEFAULT)
    assert_step_output(single)
    chex.assert_shape(single[5]["final_obs"], (10,))
    chex.assert_shape(single[5]["final_state"].cells, (2, 2))


def test_step__compiles_once_for_new_actions_states_and_traced_params():
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def counted_step(key, state, action, params):
        return env.step(key, state, action, params)

    variants = [
        DEFAULT,
        env.EnvParams.create(target=(1.0, 2.5)),
        env.EnvParams.create(slip=0.3),
        env.EnvParams.create(obstacles=((0.5, 0.5), (6.5, 1.0)), start=((0.0, 0.0), (1.0, 1.0))),
        env.EnvParams.create(task="hard", discount=0.5, reach_radius=1.0, shaping_scale=3.0),
        env.EnvParams.create(max_separation=1.0, obstacle_radius=1.5, out_of_map_penalty=7.0),
    ]
    cells = [[[4, 10], [6, 12]], [[0, 0], [14, 14]], [[7, 7], [7, 8]]]
    for i, params in enumerate(variants):
        for j, c in enumerate(cells):
            out = counted_step(
                jax.random.key(i * 10 + j), make_state(c, time=i + j), jnp.int32(3 * i + j), params
            )
            jax.block_until_ready(out)
    assert counted_step._cache_size() == 1

    # The guard itself can fire: a static field (the action set) must retrace.
    with pytest.raises(AssertionError):
        counted_step(
            KEY, make_state(cells[0]), jnp.int32(0), env.EnvParams.create(action_set="reduced")
        )
    chex.clear_trace_counter()


# -------------------------------------------------------------------- action decoding


def test_step__joint_action_decodes_to_five_a1_plus_a2():
    cells = [[5, 5], [9, 9]]
    for a1 in range(5):
        for a2 in range(5):
            (dx1, dy1), (dx2, dy2) = MOVE_DELTAS[a1], MOVE_DELTAS[a2]
            expected = [[5 + dx1, 5 + dy1], [9 + dx2, 9 + dy2]]
            assert step_cells(cells, 5 * a1 + a2) == expected, (a1, a2)


def test_step__reduced_action_moves_one_robot_and_stops_the_other():
    params = env.EnvParams.create(action_set="reduced")
    assert params.n_actions == 10
    cells = [[5, 5], [9, 9]]
    for a in range(10):
        if a < 5:
            dx, dy = MOVE_DELTAS[a]
            expected = [[5 + dx, 5 + dy], [9, 9]]
        else:
            dx, dy = MOVE_DELTAS[a - 5]
            expected = [[5, 5], [9 + dx, 9 + dy]]
        assert step_cells(cells, a, params) == expected, a


def test_step__time_counts_steps():
    _, state, *_ = do_step([[5, 5], [6, 5]], joint(STOP, STOP), time=41)
    assert int(state.time) == 42


# --------------------------------------------------------------------------- rewards


def test_step__success_reward_is_exactly_1000():
    # Default target (6, 6) = cell (12, 12); both robots step UP so the midpoint lands on it.
    cells, action = [[11, 11], [13, 11]], joint(UP, UP)
    assert midpoint_distance([[11, 12], [13, 12]]) == 0.0
    _, state, reward, terminated, truncated, info = do_step(cells, action)
    assert bool(terminated) and not bool(truncated)
    assert float(reward) == 1000.0
    assert float(info["discount"]) == 0.0


def test_step__success_ignores_obstacle_and_separation_penalties():
    # Obstacle on robot 1's landing cell (5, 7), robots 5 cells = 2.5 apart, midpoint within
    # 0.25 of the target (3.5, 3.5): still exactly +1000 and nothing else.
    params = env.EnvParams.create(target=(3.5, 3.5), obstacles=((2.5, 3.5), (0.0, 0.0)))
    cells, action = [[4, 7], [10, 7]], joint(RIGHT, STOP)
    next_cells = [[5, 7], [10, 7]]
    assert midpoint_distance(next_cells, (3.5, 3.5)) == 0.25
    _, state, reward, terminated, *_ = do_step(cells, action, params)
    assert np.asarray(state.cells).tolist() == next_cells
    assert bool(terminated)
    assert float(reward) == 1000.0


def test_step__success_off_the_map_in_penalty_mode_is_exactly_1000():
    params = env.EnvParams.create(target=(0.0, 3.5), bounds="penalty")
    _, state, reward, terminated, *_ = do_step([[0, 7], [1, 7]], joint(LEFT, STOP), params)
    assert np.asarray(state.cells).tolist() == [[-1, 7], [1, 7]]
    assert bool(terminated)
    assert float(reward) == 1000.0


def test_step__reach_boundary_is_inclusive_at_rho():
    # Midpoint (5.5, 6.0): d' = 0.5 exactly, which is <= rho: success.
    _, _, reward, terminated, *_ = do_step([[10, 11], [12, 11]], joint(UP, UP))
    assert midpoint_distance([[10, 12], [12, 12]]) == 0.5
    assert bool(terminated) and float(reward) == 1000.0
    # Midpoint (5.5, 5.75): d' = sqrt(0.3125) > rho: no success, shaping only.
    cells, next_cells = [[10, 10], [12, 11]], [[10, 11], [12, 12]]
    _, state, reward, terminated, *_ = do_step(cells, joint(UP, UP))
    assert np.asarray(state.cells).tolist() == next_cells
    assert not bool(terminated)
    d, d_next = math.sqrt(0.5**2 + 0.75**2), math.sqrt(0.5**2 + 0.25**2)
    expected = 100.0 * (1.0 / d_next - 1.0 / d)
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)


def test_step__potential_shaping_reward():
    # Easy start, both robots UP: midpoint (2.5, 5.5) -> (2.5, 6.0); target (6, 6).
    _, _, reward, terminated, *_ = do_step([[4, 10], [6, 12]], joint(UP, UP))
    d = math.sqrt(3.5**2 + 0.5**2)
    d_next = 3.5
    expected = 100.0 * (1.0 / max(d_next, 0.5) - 1.0 / max(d, 0.5))
    assert not bool(terminated)
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)
    assert float(reward) > 0  # moving closer pays


def test_step__potential_shaping_is_negative_moving_away():
    _, _, reward, *_ = do_step([[4, 10], [6, 12]], joint(DOWN, LEFT))
    # midpoint (2.5, 5.5) -> (2.25, 5.25)
    d, d_next = math.sqrt(3.5**2 + 0.5**2), math.sqrt(3.75**2 + 0.75**2)
    np.testing.assert_allclose(float(reward), 100.0 * (1 / d_next - 1 / d), rtol=RTOL, atol=ATOL)
    assert float(reward) < 0


def test_step__potential_shaping_clips_the_start_distance_at_rho():
    # Start midpoint 0.25 from the target (d < rho, clipped to 0.5); both robots LEFT.
    cells, next_cells = [[11, 12], [12, 12]], [[10, 12], [11, 12]]
    assert midpoint_distance(cells) == 0.25
    assert midpoint_distance(next_cells) == 0.75
    _, state, reward, terminated, *_ = do_step(cells, joint(LEFT, LEFT))
    assert np.asarray(state.cells).tolist() == next_cells
    assert not bool(terminated)
    expected = 100.0 * (1.0 / 0.75 - 1.0 / 0.5)
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)


def test_step__separation_penalty_when_more_than_two_apart():
    # Opposite moves keep the midpoint, so shaping is 0; 5 cells apart = 2.5 > 2.
    _, state, reward, *_ = do_step([[3, 2], [6, 2]], joint(LEFT, RIGHT))
    assert np.asarray(state.cells).tolist() == [[2, 2], [7, 2]]
    np.testing.assert_allclose(float(reward), -2.0 * 2.5, rtol=RTOL, atol=ATOL)


def test_step__separation_penalty_on_a_diagonal():
    # (3, 3) cells apart: sep' = sqrt(1.5^2 + 1.5^2) = 2.1213 > 2.
    _, state, reward, *_ = do_step([[3, 1], [5, 3]], joint(DOWN, RIGHT))
    assert np.asarray(state.cells).tolist() == [[3, 0], [6, 3]]
    expected = hand_shaping([[3, 1], [5, 3]], [[3, 0], [6, 3]]) - 2.0 * math.sqrt(1.5**2 + 1.5**2)
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)


def test_step__no_separation_penalty_at_exactly_two():
    # 4 cells apart = 2.0, not > 2: no penalty, and shaping is 0.
    _, state, reward, *_ = do_step([[3, 2], [5, 2]], joint(LEFT, RIGHT))
    assert np.asarray(state.cells).tolist() == [[2, 2], [6, 2]]
    assert float(reward) == 0.0


def test_step__obstacle_penalty_at_exactly_one_cell():
    # Robot 1 lands at (5, 6), 0.5 from obstacle (3, 3) = cell (6, 6): within radius (<=).
    _, state, reward, *_ = do_step([[4, 6], [8, 4]], joint(RIGHT, LEFT))
    assert np.asarray(state.cells).tolist() == [[5, 6], [7, 4]]
    np.testing.assert_allclose(float(reward), -1.0, rtol=RTOL, atol=ATOL)


def test_step__no_obstacle_penalty_on_the_diagonal_neighbour():
    # (5, 5) is sqrt(2) cells = 0.707 from obstacle cell (6, 6): outside radius 0.5.
    _, state, reward, *_ = do_step([[4, 5], [8, 5]], joint(RIGHT, LEFT))
    assert np.asarray(state.cells).tolist() == [[5, 5], [7, 5]]
    assert float(reward) == 0.0


def test_step__obstacle_penalty_for_robot_two_on_the_first_obstacle():
    # Robot 2 lands on obstacle (4, 5) = cell (8, 10).
    _, state, reward, *_ = do_step([[6, 10], [7, 10]], joint(LEFT, RIGHT))
    assert np.asarray(state.cells).tolist() == [[5, 10], [8, 10]]
    np.testing.assert_allclose(float(reward), -1.0, rtol=RTOL, atol=ATOL)


def test_step__obstacle_penalty_counts_once_when_both_robots_are_near():
    # Robot 1 next to obstacle cell (6, 6), robot 2 next to (8, 10): -1, not -2.
    _, state, reward, *_ = do_step([[6, 8], [8, 8]], joint(DOWN, UP))
    assert np.asarray(state.cells).tolist() == [[6, 7], [8, 9]]
    np.testing.assert_allclose(float(reward), -1.0, rtol=RTOL, atol=ATOL)


def test_step__penalties_add_up():
    # Separation 2.5 and robot 2 on obstacle cell (8, 10), midpoint unchanged.
    _, state, reward, *_ = do_step([[4, 10], [7, 10]], joint(LEFT, RIGHT))
    assert np.asarray(state.cells).tolist() == [[3, 10], [8, 10]]
    np.testing.assert_allclose(float(reward), -2.0 * 2.5 - 1.0, rtol=RTOL, atol=ATOL)


def test_step__out_of_map_penalty_in_penalty_mode():
    # Robot 1 steps off the left edge, robot 2 right: midpoint unchanged, 4 cells apart.
    _, state, reward, *_ = do_step([[0, 5], [2, 5]], joint(LEFT, RIGHT), PENALTY)
    assert np.asarray(state.cells).tolist() == [[-1, 5], [3, 5]]
    np.testing.assert_allclose(float(reward), -50.0, rtol=RTOL, atol=ATOL)


def test_step__out_of_map_penalty_counts_once_for_both_robots_off_the_top():
    _, state, reward, *_ = do_step([[3, 14], [5, 14]], joint(UP, UP), PENALTY)
    assert np.asarray(state.cells).tolist() == [[3, 15], [5, 15]]
    expected = hand_shaping([[3, 14], [5, 14]], [[3, 15], [5, 15]]) - 50.0
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)


def test_step__no_out_of_map_penalty_on_the_edge_in_penalty_mode():
    # Cells 0 and 14 are on the map (x = 0 and x = 7).
    _, state, reward, *_ = do_step([[1, 5], [13, 5]], joint(LEFT, RIGHT), PENALTY)
    assert np.asarray(state.cells).tolist() == [[0, 5], [14, 5]]
    np.testing.assert_allclose(float(reward), -2.0 * 7.0, rtol=RTOL, atol=ATOL)


def test_step__no_out_of_map_penalty_in_clamp_mode():
    # Same move as the penalty-mode test: robot 1 is clamped at x = 0, no -50.
    cells = [[0, 5], [2, 5]]
    _, state, reward, *_ = do_step(cells, joint(LEFT, RIGHT), DEFAULT)
    assert np.asarray(state.cells).tolist() == [[0, 5], [3, 5]]
    expected = hand_shaping(cells, [[0, 5], [3, 5]])
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)
    assert float(reward) > -50.0 + 1.0


# ------------------------------------------------------------------------------ bounds


@pytest.mark.parametrize(
    ("cells", "action", "expected"),
    [
        pytest.param([[0, 5], [5, 5]], joint(LEFT, UP), [[0, 5], [5, 6]], id="left"),
        pytest.param([[14, 5], [5, 5]], joint(RIGHT, DOWN), [[14, 5], [5, 4]], id="right"),
        pytest.param([[5, 0], [5, 5]], joint(DOWN, LEFT), [[5, 0], [4, 5]], id="bottom"),
        pytest.param([[5, 14], [5, 5]], joint(UP, RIGHT), [[5, 14], [6, 5]], id="top"),
        pytest.param([[5, 5], [0, 0]], joint(STOP, LEFT), [[5, 5], [0, 0]], id="robot2-left"),
        pytest.param([[5, 5], [14, 14]], joint(STOP, UP), [[5, 5], [14, 14]], id="robot2-top"),
    ],
)
def test_step__off_map_move_is_clamped_at_each_edge(cells, action, expected):
    assert step_cells(cells, action, DEFAULT) == expected


@pytest.mark.parametrize(
    ("cells", "action", "expected"),
    [
        pytest.param([[0, 5], [5, 5]], joint(LEFT, UP), [[-1, 5], [5, 6]], id="left"),
        pytest.param([[14, 5], [5, 5]], joint(RIGHT, DOWN), [[15, 5], [5, 4]], id="right"),
        pytest.param([[5, 0], [5, 5]], joint(DOWN, LEFT), [[5, -1], [4, 5]], id="bottom"),
        pytest.param([[5, 14], [5, 5]], joint(UP, RIGHT), [[5, 15], [6, 5]], id="top"),
        # The world box is -(nx-1)..2(nx-1) = -14..28 per axis.
        pytest.param([[-14, 5], [28, 5]], joint(LEFT, RIGHT), [[-14, 5], [28, 5]], id="box-x"),
        pytest.param([[5, -14], [5, 28]], joint(DOWN, UP), [[5, -14], [5, 28]], id="box-y"),
        pytest.param([[-13, 5], [27, 5]], joint(LEFT, RIGHT), [[-14, 5], [28, 5]], id="to-box"),
    ],
)
def test_step__penalty_mode_leaves_the_map_and_clips_to_the_world_box(cells, action, expected):
    assert step_cells(cells, action, PENALTY) == expected


def test_step__penalty_mode_world_box_is_per_axis_on_a_non_square_map():
    params = NON_SQUARE.replace(bounds="penalty")
    # x: -(11-1)..2(11-1) = -10..20; y: -14..28.
    assert step_cells([[-10, 20], [20, 28]], joint(LEFT, UP), params) == [[-10, 20], [20, 28]]
    assert step_cells([[20, -14], [19, 27]], joint(RIGHT, UP), params) == [[20, -14], [19, 28]]
    assert step_cells([[20, -14], [0, 0]], joint(DOWN, STOP), params) == [[20, -14], [0, 0]]
    assert step_cells([[19, 21], [0, 0]], joint(RIGHT, STOP), params) == [[20, 21], [0, 0]]


# -------------------------------------------------------------------- non-square map


def test_create__non_square_map_has_nx_11_and_ny_15():
    assert (NON_SQUARE.nx, NON_SQUARE.ny) == (11, 15)
    assert NON_SQUARE.lattice_shape == (11, 15, 11, 15)
    assert np.asarray(NON_SQUARE.target).tolist() == [8, 2]


def test_step__non_square_map_clamps_x_at_10_and_y_at_14():
    p = NON_SQUARE
    # x reaches 10 and stops there; y keeps going past 10 up to 14.
    assert step_cells([[9, 12], [3, 13]], joint(RIGHT, UP), p) == [[10, 12], [3, 14]]
    assert step_cells([[10, 12], [3, 14]], joint(RIGHT, UP), p) == [[10, 12], [3, 14]]
    assert step_cells([[10, 10], [10, 11]], joint(UP, UP), p) == [[10, 11], [10, 12]]
    assert step_cells([[10, 14], [0, 0]], joint(UP, LEFT), p) == [[10, 14], [0, 0]]


def test_observation__non_square_map_divides_x_by_width_and_y_by_height():
    obs, _ = reset(KEY, NON_SQUARE)
    expected = [0.0, 0.0, 0.5 / 5, 0.0, 4.0 / 5, 1.0 / 7, 1.0 / 5, 6.0 / 7]
    np.testing.assert_allclose(np.asarray(obs), expected, rtol=RTOL)
    obs, *_ = do_step([[10, 14], [3, 1]], joint(STOP, STOP), NON_SQUARE)
    expected = [5.0 / 5, 7.0 / 7, 1.5 / 5, 0.5 / 7, 4.0 / 5, 1.0 / 7, 1.0 / 5, 6.0 / 7]
    np.testing.assert_allclose(np.asarray(obs), expected, rtol=RTOL)


def test_step__non_square_map_reaching_the_off_centre_target_terminates():
    # Target (4, 1) = cell (8, 2). Robot 1 RIGHT puts the midpoint at (3.5, 1): d' = 0.5.
    cells = [[4, 2], [9, 2]]
    assert midpoint_distance([[5, 2], [9, 2]], (4.0, 1.0)) == 0.5
    _, _, reward, terminated, *_ = do_step(cells, joint(RIGHT, STOP), NON_SQUARE)
    assert bool(terminated) and float(reward) == 1000.0
    # The transposed point, cell (2, 8), is not the target.
    _, _, reward, terminated, *_ = do_step([[2, 7], [2, 8]], joint(UP, STOP), NON_SQUARE)
    assert not bool(terminated)
    expected = hand_reward(
        [[2, 7], [2, 8]], [[2, 8], [2, 8]], target=(4.0, 1.0), obstacles=((1.0, 6.0),), size=(5, 7)
    )
    np.testing.assert_allclose(float(reward), expected, rtol=RTOL, atol=ATOL)


# -------------------------------------------------------------------------- observation


def test_observation__order_and_scaling_at_the_easy_start():
    obs, _ = reset(KEY, env.make_task("easy"))
    # [x1, y1, x2, y2, xt, yt, xo1, yo1, xo2, yo2] / 7
    raw = [2.0, 5.0, 3.0, 6.0, 6.0, 6.0, 4.0, 5.0, 3.0, 3.0]
    np.testing.assert_allclose(np.asarray(obs), [v / 7.0 for v in raw], rtol=RTOL)


def test_observation__raw_positions_without_scaling():
    obs, _ = reset(KEY, env.make_task("hard", scale_obs=False))
    raw = [2.0, 4.0, 2.0, 5.0, 6.0, 6.0, 4.0, 5.0, 3.0, 3.0]
    np.testing.assert_allclose(np.asarray(obs), raw, rtol=RTOL)


def test_observation__follows_the_step_and_a_custom_target_and_obstacles():
    params = env.EnvParams.create(
        width=7.0,
        height=5.0,
        target=(1.5, 4.5),
        obstacles=((0.5, 1.0), (6.5, 2.0)),
        start=((0.0, 0.0), (0.5, 0.0)),
        scale_obs=False,
    )
    obs, *_ = do_step([[1, 2], [13, 9]], joint(RIGHT, DOWN), params)
    raw = [1.0, 1.0, 6.5, 4.0, 1.5, 4.5, 0.5, 1.0, 6.5, 2.0]
    np.testing.assert_allclose(np.asarray(obs), raw, rtol=RTOL)
    obs, *_ = do_step([[1, 2], [13, 9]], joint(RIGHT, DOWN), params.replace(scale_obs=True))
    scaled = [v / (7.0 if i % 2 == 0 else 5.0) for i, v in enumerate(raw)]
    np.testing.assert_allclose(np.asarray(obs), scaled, rtol=RTOL)


# ------------------------------------------------------------------ property tests

N_SCAN = 30


def _make_rollout(step_fn):
    """Jitted ``step_fn`` over a fixed-length action sequence; returns per-step outputs."""

    @jax.jit
    def rollout(key, state, actions, params):
        def body(state, inputs):
            k, a = inputs
            obs, next_state, reward, terminated, truncated, info = step_fn(k, state, a, params)
            out = (state.cells, info.get("final_state", next_state), reward, terminated, truncated)
            return next_state, out + (next_state,)

        keys = jax.random.split(key, actions.shape[0])
        _, outs = jax.lax.scan(body, state, (keys, actions))
        return outs

    return rollout


rollout = _make_rollout(env.step)
rollout_autoreset = _make_rollout(env.step_autoreset)

cell_xy = st.tuples(st.integers(0, 14), st.integers(0, 14))
near_target = st.tuples(st.integers(9, 14), st.integers(9, 14))
start_cells = st.one_of(st.tuples(cell_xy, cell_xy), st.tuples(near_target, near_target))


def joint_actions(max_size: int = N_SCAN, n_actions: int = 25):
    return st.lists(st.integers(0, n_actions - 1), min_size=1, max_size=max_size)


def padded(actions: list[int]) -> jax.Array:
    return jnp.array(actions + [0] * (N_SCAN - len(actions)), jnp.int32)


def reference_next(cells, action: int, lo: tuple[int, int], hi: tuple[int, int]):
    """Plain-Python joint transition with per-axis clipping to [lo, hi]."""
    moves = (MOVE_DELTAS[action // 5], MOVE_DELTAS[action % 5])
    return [
        [min(max(c[0] + m[0], lo[0]), hi[0]), min(max(c[1] + m[1], lo[1]), hi[1])]
        for c, m in zip(cells, moves, strict=True)
    ]


@settings(max_examples=30)
@given(start=start_cells, actions=joint_actions())
def test_property__clamp_mode_cells_stay_on_the_map(start, actions):
    before, after, *_ = rollout(KEY, make_state(start), padded(actions), DEFAULT)
    after = np.asarray(after.cells)[: len(actions)]
    assert after.min() >= 0 and after.max() <= 14
    cells = [list(c) for c in start]
    for t, a in enumerate(actions):
        cells = reference_next(cells, a, (0, 0), (14, 14))
        assert after[t].tolist() == cells, t


@settings(max_examples=25)
@given(
    start=st.tuples(
        st.tuples(st.integers(0, 10), st.integers(0, 14)),
        st.tuples(st.integers(0, 10), st.integers(0, 14)),
    ),
    actions=joint_actions(),
)
def test_property__non_square_clamp_mode_cells_stay_on_the_11_by_15_map(start, actions):
    _, after, *_ = rollout(KEY, make_state(start), padded(actions), NON_SQUARE)
    after = np.asarray(after.cells)[: len(actions)]
    cells = [list(c) for c in start]
    for t, a in enumerate(actions):
        cells = reference_next(cells, a, (0, 0), (10, 14))
        assert after[t].tolist() == cells, t
    assert after[..., 0].min() >= 0 and after[..., 0].max() <= 10
    assert after[..., 1].min() >= 0 and after[..., 1].max() <= 14


@settings(max_examples=30)
@given(start=start_cells, actions=joint_actions())
def test_property__penalty_mode_cells_stay_in_the_world_box(start, actions):
    # Start near a corner of the box half the time so that it is actually reached.
    start = [[c[0] * 3 - 14, c[1] * 3 - 14] for c in start]
    _, after, *_ = rollout(KEY, make_state(start), padded(actions), PENALTY)
    after = np.asarray(after.cells)[: len(actions)]
    assert after.min() >= -14 and after.max() <= 28
    cells = start
    for t, a in enumerate(actions):
        cells = reference_next(cells, a, (-14, -14), (28, 28))
        assert after[t].tolist() == cells, t


@pytest.mark.parametrize("params", [DEFAULT, PENALTY], ids=["clamp", "penalty"])
@settings(max_examples=25)
@given(start=start_cells, actions=joint_actions())
def test_property__reward_is_the_sum_of_its_terms(params, start, actions):
    n = len(actions)
    before, after, reward, terminated, _, _ = rollout(
        KEY, make_state(start), padded(actions), params
    )
    # Terms over the whole padded sequence (one compile), then cut to the real steps.
    terms = jax.tree.map(lambda x: np.asarray(x)[:n], reward_terms(before, after.cells, params))
    before, after = np.asarray(before)[:n], np.asarray(after.cells)[:n]
    reward, terminated = np.asarray(reward)[:n], np.asarray(terminated)[:n]
    np.testing.assert_array_equal(terms["success"], terminated)
    # Same float32 formula, compiled separately: equal up to an ulp.
    np.testing.assert_allclose(terms["reward"], reward, rtol=RTOL, atol=ATOL)
    shaped = terms["shaping"] + terms["separation"] + terms["obstacle"] + terms["out_of_map"]
    np.testing.assert_array_equal(reward[terminated], 1000.0)
    np.testing.assert_allclose(reward[~terminated], shaped[~terminated], rtol=RTOL, atol=ATOL)
    if params.bounds == "clamp":
        np.testing.assert_array_equal(terms["out_of_map"], 0.0)
    # And against docs/task.md's formula, computed by hand.
    for t in range(n):
        expected = hand_reward(
            before[t].tolist(),
            after[t].tolist(),
            penalty_bounds=params.bounds == "penalty",
        )
        np.testing.assert_allclose(reward[t], expected, rtol=RTOL, atol=ATOL, err_msg=str(t))


@settings(max_examples=30)
@given(
    start=st.tuples(near_target, near_target),
    actions=joint_actions(),
    max_steps=st.integers(3, 10),
)
def test_property__truncation_fires_exactly_at_max_steps_and_never_with_termination(
    start, actions, max_steps
):
    start_map = tuple((0.5 * cx, 0.5 * cy) for cx, cy in start)
    params = env.EnvParams.create(start=start_map, max_steps=max_steps)
    _, state = reset(KEY, params)
    n = len(actions)
    _, final, reward, terminated, truncated, next_state = rollout_autoreset(
        KEY, state, padded(actions), params
    )
    terminated, truncated = np.asarray(terminated[:n]), np.asarray(truncated[:n])
    final_time, next_time = np.asarray(final.time[:n]), np.asarray(next_state.time[:n])
    assert not np.any(terminated & truncated)
    elapsed = 0  # steps in the current episode, counted here
    for t in range(n):
        elapsed += 1
        assert final_time[t] == elapsed
        assert truncated[t] == (elapsed == max_steps and not terminated[t]), t
        if terminated[t] or truncated[t]:
            elapsed = 0
        assert next_time[t] == elapsed
        assert elapsed < max_steps


# ----------------------------------------------------------------------- truncation


def test_step__truncates_at_max_steps_but_keeps_bootstrapping():
    params = env.EnvParams.create(max_steps=5)
    _, state, _, terminated, truncated, info = do_step([[4, 10], [6, 12]], joint(UP, UP), params, 3)
    assert int(state.time) == 4 and not bool(truncated)
    _, state, _, terminated, truncated, info = do_step([[4, 10], [6, 12]], joint(UP, UP), params, 4)
    assert int(state.time) == 5
    assert bool(truncated) and not bool(terminated)
    np.testing.assert_allclose(float(info["discount"]), 0.98, rtol=RTOL)


def test_step__terminating_on_the_last_step_is_not_truncation():
    params = env.EnvParams.create(max_steps=5)
    _, _, reward, terminated, truncated, info = do_step(
        [[11, 11], [13, 11]], joint(UP, UP), params, time=4
    )
    assert bool(terminated) and not bool(truncated)
    assert float(reward) == 1000.0 and float(info["discount"]) == 0.0


# ------------------------------------------------------------------------------ slip


step_over_keys = jax.jit(jax.vmap(env.step, in_axes=(0, None, None, None)))


def executed_actions(params: env.EnvParams, action: int, n: int = 4000) -> np.ndarray:
    keys = jax.random.split(jax.random.key(1), n)
    info = step_over_keys(keys, make_state([[5, 5], [9, 9]]), jnp.int32(action), params)[5]
    return np.asarray(info["executed_action"])


def test_step__slip_zero_executes_the_chosen_action():
    for action in (0, 7, 24):
        executed = executed_actions(DEFAULT, action)
        assert np.all(executed == action)


def test_step__slip_one_executes_a_uniform_random_action():
    n = 4000
    executed = executed_actions(env.EnvParams.create(slip=1.0), 7, n)
    counts = np.bincount(executed, minlength=25)
    assert counts.shape == (25,) and np.all(counts > 0)
    # Uniform: 160 per action, binomial sd ~12.5; +-60 is ~5 sd.
    assert np.all(np.abs(counts - n / 25) < 60), counts
    assert abs(np.mean(executed == 7) - 1 / 25) < 0.02


def test_step__slip_one_reduced_draws_from_the_ten_reduced_actions():
    n = 4000
    executed = executed_actions(env.EnvParams.create(slip=1.0, action_set="reduced"), 2, n)
    counts = np.bincount(executed, minlength=10)
    assert counts.shape == (10,)
    assert np.all(np.abs(counts - n / 10) < 100), counts


def test_step__slip_probability_sets_the_chance_of_the_chosen_action():
    # P(executed == chosen) = (1 - slip) + slip / 25.
    executed = executed_actions(env.EnvParams.create(slip=0.3), 12)
    assert abs(np.mean(executed == 12) - (0.7 + 0.3 / 25)) < 0.04


def test_step__slipped_step_moves_by_the_executed_action():
    params = env.EnvParams.create(slip=1.0)
    cells = [[5, 5], [9, 9]]
    for i in range(10):
        _, state, *_, info = step(jax.random.key(i), make_state(cells), jnp.int32(24), params)
        a = int(info["executed_action"])
        assert np.asarray(state.cells).tolist() == reference_next(cells, a, (0, 0), (14, 14))


# ----------------------------------------------- out-of-range actions, the checked step


def documented_moves(action: int, action_set: str) -> tuple[int, int]:
    """docs/task.md, "What may surprise you" (f): the two moves any integer action makes,
    each move index wrapped once (+5) when negative, then clamped to 0..4."""

    def move(m: int) -> int:
        return min(max(m + 5 if m < 0 else m, UP), STOP)

    if action_set == "joint":
        return move(action // 5), move(action % 5)
    return (move(action), STOP) if action < 5 else (STOP, move(action - 5))


@pytest.mark.parametrize(
    ("action_set", "action", "moves"),
    [
        ("joint", 25, (STOP, UP)),
        ("joint", 99, (STOP, STOP)),
        ("joint", -1, (STOP, STOP)),
        ("joint", -7, (RIGHT, RIGHT)),
        ("joint", -26, (UP, STOP)),
        ("reduced", 10, (STOP, STOP)),
        ("reduced", 99, (STOP, STOP)),
        ("reduced", -3, (LEFT, STOP)),
        ("reduced", -6, (UP, STOP)),
    ],
)
def test_step__an_out_of_range_action_is_the_move_docs_task_md_names(action_set, action, moves):
    assert documented_moves(action, action_set) == moves
    cells = [[7, 7], [8, 7]]
    _, state, reward, *_, info = do_step(cells, action, env.EnvParams.create(action_set=action_set))
    want = [
        [c[0] + MOVE_DELTAS[m][0], c[1] + MOVE_DELTAS[m][1]]
        for c, m in zip(cells, moves, strict=True)
    ]
    assert np.asarray(state.cells).tolist() == want
    assert float(reward) == float(do_step(cells, joint(*moves))[2])
    assert int(info["executed_action"]) == action  # the raw index is reported


@settings(max_examples=40)
@given(
    action_set=st.sampled_from(env.ACTION_SETS),
    action=st.one_of(st.integers(-60, 60), st.integers(-(2**31), 2**31 - 1)),
)
def test_property__any_int32_action_moves_as_docs_task_md_says(action_set, action):
    cells = [[7, 7], [8, 7]]  # away from every edge
    got = do_step(cells, action, env.EnvParams.create(action_set=action_set))
    want = do_step(cells, joint(*documented_moves(action, action_set)))
    np.testing.assert_array_equal(got[1].cells, want[1].cells)
    assert float(got[2]) == float(want[2])


CHECKED_TASKS = {
    "hard": env.make_task("hard", slip=0.3, max_steps=3),
    "fragile": env.make_task("fragile", slip=0.3),
    "reduced": env.make_task("hard", action_set="reduced", slip=0.3, max_steps=3),
    "random": optimal.task_params("random", slip=0.3, max_steps=2),  # drawn starts
}


@pytest.mark.parametrize("name", list(CHECKED_TASKS))
def test_checked_step__a_valid_action_gives_steps_results_bit_for_bit(name):
    params = jax.device_put(CHECKED_TASKS[name])
    key = jax.random.key(3)
    _, state = reset(key, params)
    for a in range(params.n_actions):
        k = jax.random.fold_in(key, a)
        action = jnp.int32(a)
        jax.tree.map(
            np.testing.assert_array_equal,
            env.checked_step(k, state, action, params),
            step(k, state, action, params),
        )
        got = env.checked_step_autoreset(k, state, action, params)
        jax.tree.map(np.testing.assert_array_equal, got, step_autoreset(k, state, action, params))
        state = got[1]  # on through resets


@pytest.mark.parametrize(
    ("action_set", "action"),
    [("joint", 25), ("joint", 99), ("joint", -1), ("reduced", 10), ("reduced", -3)],
)
def test_checked_step__an_action_out_of_range_raises_naming_the_value_and_range(action_set, action):
    params = env.EnvParams.create(action_set=action_set)
    n = params.n_actions
    _, state = reset(KEY, params)
    message = f"action {action} is not in Discrete({n}): expected an integer in [0, {n})"
    for checked_step in (env.checked_step, env.checked_step_autoreset):
        with pytest.raises(ValueError, match=re.escape(message + " (`check` failed)")):
            checked_step(KEY, state, jnp.int32(action), params)


def test_checked_step__a_float_or_bool_action_is_refused_as_it_is_traced():
    _, state = reset(KEY, DEFAULT)
    for action, dtype in ((jnp.float32(2.0), "float32"), (jnp.bool_(True), "bool")):
        with pytest.raises(ValueError, match=f"^action of dtype {dtype} is not in Discrete"):
            env.checked_step(KEY, state, action, DEFAULT)
    with pytest.raises(ValueError, match=r"^action of shape \(2,\)"):
        env.checked_step(KEY, state, jnp.zeros(2, jnp.int32), DEFAULT)


def test_checked_step__in_a_jitted_scan_the_error_comes_out_through_checkify():
    params = env.make_task("easy", max_steps=4)

    def rollout(actions, checked):
        step_fn = env.checked_step_autoreset if checked else env.step_autoreset
        _, state = env.reset(KEY, params)

        def body(state, a):
            _, state, reward, *_ = step_fn(KEY, state, a, params)
            return state, reward

        return jax.lax.scan(body, state, actions)

    checked = checkify.checkify(jax.jit(partial(rollout, checked=True)))
    valid = jnp.array([3, 0, 24, 7, 12, 18], jnp.int32)
    error, got = checked(valid)
    assert error.get() is None
    jax.tree.map(
        np.testing.assert_array_equal, got, jax.jit(partial(rollout, checked=False))(valid)
    )
    error, _ = checked(valid.at[4].set(-5))
    with pytest.raises(ValueError, match=re.escape("action -5 is not in Discrete(25)")):
        error.throw()
    # Without checkify around it, JAX refuses to compile the check at all.
    with pytest.raises(ValueError, match="not functionalized"):
        jax.jit(partial(rollout, checked=True))(valid)


def test_step__the_default_programs_carry_no_check():
    _, state = reset(KEY, DEFAULT)
    args = (KEY, state, jnp.int32(3), DEFAULT)
    for fn in (env.step, env.step_autoreset):
        assert "check" not in str(jax.make_jaxpr(fn)(*args))
    assert "check" not in str(jax.make_jaxpr(env.transition)(state.cells, jnp.int32(3), DEFAULT))
    assert "check" in str(jax.make_jaxpr(env.checked_step.__wrapped__)(*args))  # the control


# ------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        pytest.param({"target": (7.5, 1.0)}, "target", id="target-off-right"),
        pytest.param({"target": (1.0, -0.5)}, "target", id="target-off-bottom"),
        pytest.param({"width": 5.0, "target": (6.0, 1.0)}, "target", id="target-off-narrow-map"),
        pytest.param({"target": (1.25, 1.0)}, "target", id="target-off-lattice"),
        pytest.param({"start": ((2.25, 5.0), (3.0, 6.0))}, "start", id="start-off-lattice"),
        pytest.param({"start": ((2.0, 5.0), (3.0, 7.5))}, "start", id="start-off-map"),
        pytest.param({"obstacles": ((8.0, 1.0),)}, "obstacles", id="obstacle-off-map"),
        pytest.param({"bounds": "wrap"}, "bounds", id="bounds"),
        pytest.param({"action_set": "single"}, "action_set", id="action_set"),
        pytest.param({"task": "medium"}, "task", id="task"),
        pytest.param({"slip": 1.5}, "slip", id="slip"),
        pytest.param({"max_steps": 0}, "max_steps", id="max_steps"),
    ],
)
def test_create__bad_input_raises_value_error_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        env.EnvParams.create(**kwargs)


def test_create__explicit_start_and_max_steps_override_the_task():
    params = env.make_task("hard", start=((0.0, 0.0), (0.5, 0.0)), max_steps=7)
    assert np.asarray(params.start).tolist() == [[0, 0], [1, 0]]
    assert int(params.max_steps) == 7
    assert int(env.make_task("hard").max_steps) == 10_000
    assert int(env.make_task("easy").max_steps) == 2_000


# ---------------------------------------------------------------------- auto-reset


def test_step_autoreset__after_termination_returns_the_start_and_keeps_the_final_state():
    params = env.make_task("easy")
    obs, state, reward, terminated, truncated, info = step_autoreset(
        KEY, make_state([[11, 11], [13, 11]], time=6), jnp.int32(joint(UP, UP)), params
    )
    assert bool(terminated) and not bool(truncated) and float(reward) == 1000.0
    assert np.asarray(state.cells).tolist() == [[4, 10], [6, 12]]
    assert int(state.time) == 0
    assert np.asarray(info["final_state"].cells).tolist() == [[11, 12], [13, 12]]
    assert int(info["final_state"].time) == 7
    reset_obs, _ = reset(KEY, params)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(reset_obs))
    final_raw = [5.5, 6.0, 6.5, 6.0, 6.0, 6.0, 4.0, 5.0, 3.0, 3.0]
    np.testing.assert_allclose(np.asarray(info["final_obs"]), [v / 7 for v in final_raw], rtol=RTOL)


def test_step_autoreset__after_truncation_returns_the_start_and_keeps_the_final_state():
    params = env.make_task("hard", max_steps=3)
    obs, state, reward, terminated, truncated, info = step_autoreset(
        KEY, make_state([[1, 1], [2, 1]], time=2), jnp.int32(joint(RIGHT, UP)), params
    )
    assert bool(truncated) and not bool(terminated)
    assert np.asarray(state.cells).tolist() == [[4, 8], [4, 10]]
    assert int(state.time) == 0
    assert np.asarray(info["final_state"].cells).tolist() == [[2, 1], [2, 2]]
    assert int(info["final_state"].time) == 3
    np.testing.assert_allclose(
        float(reward), hand_shaping([[1, 1], [2, 1]], [[2, 1], [2, 2]]), rtol=RTOL, atol=ATOL
    )
    reset_obs, _ = reset(KEY, params)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(reset_obs))
    final_raw = [1.0, 0.5, 1.0, 1.0, 6.0, 6.0, 4.0, 5.0, 3.0, 3.0]
    np.testing.assert_allclose(np.asarray(info["final_obs"]), [v / 7 for v in final_raw], rtol=RTOL)


def test_step_autoreset__does_not_reset_a_running_episode():
    params = env.make_task("easy")
    obs, state, _, terminated, truncated, info = step_autoreset(
        KEY, make_state([[1, 1], [2, 1]], time=2), jnp.int32(joint(RIGHT, UP)), params
    )
    assert not bool(terminated) and not bool(truncated)
    assert np.asarray(state.cells).tolist() == [[2, 1], [2, 2]]
    assert int(state.time) == 3
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(info["final_obs"]))


# ------------------------------------------------------------ defaults and named tasks


def test_env_config__defaults_match_spec():
    c = env.EnvConfig()
    assert (c.width, c.height, c.cell, c.target) == (7.0, 7.0, 0.5, (6.0, 6.0))
    assert c.obstacles == ((4.0, 5.0), (3.0, 3.0))
    assert (c.reach_radius, c.max_separation, c.obstacle_radius) == (0.5, 2.0, 0.5)
    assert (c.success_reward, c.shaping_scale, c.separation_scale) == (1000.0, 100.0, 2.0)
    assert (c.obstacle_penalty, c.out_of_map_penalty) == (1.0, 50.0)
    assert (c.slip, c.discount, c.bounds, c.action_set, c.scale_obs) == (
        0.0,
        0.98,
        "clamp",
        "joint",
        True,
    )


def test_tasks__starts_and_step_limits_match_spec():
    paper = {"about": "paper (Sec. IV-D)"}
    assert env.TASKS["easy"] == env.Task(start=((2.0, 5.0), (3.0, 6.0)), max_steps=2_000, **paper)
    assert env.TASKS["hard"] == env.Task(start=((2.0, 4.0), (2.0, 5.0)), max_steps=10_000, **paper)


def test_create__is_from_config_of_the_fields_and_the_task():
    fields = {"slip": 0.25, "bounds": "penalty", "target": (5.0, 6.0)}
    made = env.EnvParams.create("hard", **fields)
    built = env.EnvParams.from_config(
        env.EnvConfig(**fields), env.TASKS["hard"].start, env.TASKS["hard"].max_steps
    )
    assert repr(made) == repr(built)
    assert repr(env.EnvParams.create()) == repr(
        env.EnvParams.from_config(env.EnvConfig(), *env.TASKS["easy"][:2])
    )


def test_create__unknown_field_raises_type_error():
    with pytest.raises(TypeError, match="radius_of_reach"):
        env.EnvParams.create(radius_of_reach=1.0)


# ------------------------------------------------------------------- start checks


def test_on_obstacle__within_the_radius_of_any_obstacle():
    # Obstacles at cells (8, 10) and (6, 6); radius 0.5 map units = 1 cell.
    assert bool(env.on_obstacle(jnp.array([[8, 11], [0, 0]]), DEFAULT))
    assert bool(env.on_obstacle(jnp.array([[0, 0], [5, 6]]), DEFAULT))
    assert not bool(env.on_obstacle(jnp.array([[7, 11], [0, 0]]), DEFAULT))


def test_valid_start__is_no_obstacle_no_separation_penalty_and_no_success():
    nx, ny = NON_SQUARE.nx, NON_SQUARE.ny
    grid = np.stack(
        np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nx), np.arange(ny), indexing="ij"),
        -1,
    ).reshape(-1, 2, 2)
    got = np.asarray(jax.jit(jax.vmap(env.valid_start, (0, None)))(grid, NON_SQUARE))
    # By hand, the default radii in cells: obstacle (2, 12) within 1, separation above 4,
    # midpoint within 1 of the target (8, 2).
    obstacle = ((grid - np.array([2, 12])) ** 2).sum(-1).min(-1) <= 1
    separated = ((grid[:, 0] - grid[:, 1]) ** 2).sum(-1) > 16
    success = ((grid.sum(1) - 2 * np.array([8, 2])) ** 2).sum(-1) <= 4
    np.testing.assert_array_equal(got, ~obstacle & ~separated & ~success)
    assert 0 < got.sum() < len(got)


def test_steps_to_reach__lower_bound_per_action_set():
    assert env.steps_to_reach(env.make_task("easy")) == 7
    assert env.steps_to_reach(env.make_task("easy", action_set="reduced")) == 14
    assert env.steps_to_reach(env.make_task("hard")) <= 11  # docs/task.md: the optimum takes 11
    assert env.target_reachable(DEFAULT) and env.target_reachable(NON_SQUARE)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        pytest.param({"start": ((3.0, 3.0), (3.0, 4.0))}, "start: a robot starts", id="obstacle"),
        pytest.param({"start": ((5.5, 6.0), (6.0, 6.0))}, "start: already within", id="success"),
        pytest.param({"max_steps": 6}, "max_steps: 6 steps cannot reach target", id="too-short"),
    ],
)
def test_check_start__rejects_a_degenerate_start_naming_the_field(overrides, message):
    env.check_start(env.make_task("easy"))
    env.check_start(env.make_task("easy", max_steps=7))
    with pytest.raises(ValueError, match=message):
        env.check_start(env.make_task("easy", **overrides))


@pytest.mark.parametrize(
    "cells, expected",
    [([[0, 0], [4, 0]], False), ([[0, 0], [5, 0]], True), ([[0, 0], [3, 3]], True)],
)
def test_beyond_separation__strictly_more_than_two_map_units(cells, expected):
    params = env.EnvParams.create("easy")
    assert bool(env.beyond_separation(jnp.array(cells, jnp.int32), params)) is expected


# ------------------------------------------------- the task family: starts and failure


def test_reset__drawn_starts_are_valid_and_differ_across_keys():
    params = optimal.task_params("random")
    keys = jax.random.split(jax.random.key(3), 64)
    _, states = jax.vmap(reset, (0, None))(keys, params)
    chex.assert_shape(states.cells, (64, 2, 2))
    assert bool(jnp.all(jax.vmap(env.valid_start, (0, None))(states.cells, params)))
    assert len({tuple(c.reshape(-1)) for c in np.asarray(states.cells)}) > 32
    _, again = jax.vmap(reset, (0, None))(keys, params)
    np.testing.assert_array_equal(again.cells, states.cells)  # one key, one start
    _, fixed = jax.vmap(reset, (0, None))(keys, env.make_task("random"))
    assert (np.asarray(fixed.cells) == np.asarray(params.start)).all()  # fixed: no draw


def test_step_autoreset__drawn_start_after_an_episode_ends():
    params = optimal.task_params("random").replace(max_steps=1)
    _, state = reset(KEY, params)
    keys = jax.random.split(jax.random.key(5), 16)
    _, after, _, _, truncated, info = jax.vmap(step_autoreset, (0, None, None, None))(
        keys, state, jnp.int32(24), params
    )
    assert bool(jnp.all(truncated))
    assert len({tuple(c.reshape(-1)) for c in np.asarray(after.cells)}) > 8


def test_step__a_drop_ends_the_episode_as_a_failure():
    params = env.make_task("fragile")  # hard start (2, 4), (2, 5): robots 2 cells apart
    _, state = reset(KEY, params)
    # Robot 1 DOWN, robot 2 UP: 4 cells = 2.0 apart, at the limit; once more: beyond.
    action = jnp.int32(5 * DOWN + UP)
    _, state, reward, terminated, truncated, info = step(KEY, state, action, params)
    assert not bool(terminated) and not bool(info["failure"])
    _, state, reward, terminated, truncated, info = step(KEY, state, action, params)
    assert bool(terminated) and bool(info["failure"]) and not bool(truncated)
    assert float(reward) == -100.0 and float(info["discount"]) == 0.0
    assert not bool(env.is_success(state.cells, params))


def test_object_over_obstacle__segment_between_robots_exactly():
    params = env.make_task("hard", obstacles=((3.0, 3.0),))  # obstacle cell (6, 6)
    over = lambda cells, p=params: bool(env.object_over_obstacle(jnp.array(cells), p))
    assert over([[6, 4], [6, 8]])  # straddles it, robots 1 map unit from its centre
    assert not bool(env.on_obstacle(jnp.array([[6, 4], [6, 8]]), params))
    assert over([[5, 5], [7, 7]])  # the diagonal through the centre
    assert over([[4, 7], [8, 7]])  # 0.5 map units above the centre: on the radius
    assert not over([[4, 8], [8, 8]])  # 1.0 above
    thick = params.replace(**_object_q(0.5, params))
    assert bool(env.object_over_obstacle(jnp.array([[4, 8], [8, 8]]), thick))


def _object_q(object_radius: float, params) -> dict:
    p = env.EnvParams.create(task="hard", obstacles=((3.0, 3.0),), object_radius=object_radius)
    return {"object_num": p.object_num, "object_den": p.object_den}


def test_tasks__every_named_task_builds_and_paper_tasks_unchanged():
    for name in env.TASKS:
        params = env.make_task(name)
        env.check_start(params)
        assert (params.nx, params.ny) in {(15, 15), (29, 29)}
    assert env.TASKS["easy"].env == () and env.TASKS["hard"].env == ()
    assert env.TASKS["easy"].start == ((2.0, 5.0), (3.0, 6.0))
    assert env.TASKS["hard"].start == ((2.0, 4.0), (2.0, 5.0))
    assert (env.TASKS["easy"].max_steps, env.TASKS["hard"].max_steps) == (2_000, 10_000)
    assert env.make_task("easy").fail is False and env.make_task("easy").start_table is None


def test_cells_of_index__inverts_the_lattice_order_on_a_non_square_map():
    shape = NON_SQUARE.lattice_shape  # (11, 15, 11, 15)
    index = jnp.arange(int(np.prod(shape)))
    cells = env.cells_of_index(index, NON_SQUARE)
    expected = np.stack(np.unravel_index(np.asarray(index), shape), -1).reshape(-1, 2, 2)
    np.testing.assert_array_equal(cells, expected)
