"""Tests for the ``carryjax.compat`` adapters: they give carryjax's own numbers (when
gymnax / gymnasium, optional extras, are installed; skipped otherwise)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import env
from carryjax.env import tasks

# ----------------------------------------------------------------- gymnax adapter


def test_gymnax_adapter__step_is_carryjax_step_autoreset():
    pytest.importorskip("gymnax")
    from carryjax.compat.gymnax import CarryEnv, LegacyCarryEnv

    adapter = CarryEnv("hard", max_steps=3, slip=0.3)
    params = adapter.default_params
    key = jax.random.PRNGKey(0)
    obs, state = adapter.reset(key, params)
    obs_ref, state_ref = env.reset(key, params.env)
    np.testing.assert_array_equal(obs, obs_ref)
    step_ref = jax.jit(env.step_autoreset)
    for i in range(8):  # crosses two truncations
        k = jax.random.fold_in(key, i)
        action = jnp.int32(i % adapter.num_actions)
        got = adapter.step(k, state, action, params)
        want = step_ref(k, state_ref, action, params.env)
        for a, b in zip(got[:5], want[:5], strict=True):
            jax.tree.map(np.testing.assert_array_equal, a, b)
        np.testing.assert_array_equal(got[5]["final_observation"], want[5]["final_obs"])
        state, state_ref = got[1], want[1]
    legacy = LegacyCarryEnv("hard", max_steps=1)
    out = legacy.step(key, state, jnp.int32(0), legacy.default_params)
    assert len(out) == 5 and bool(out[3])  # done = truncated at the one-step limit
    assert adapter.action_space(params).n == 25
    assert adapter.observation_space(params).shape == (10,)
    assert adapter.name == "CarryJax-Hard-v0"


def test_gymnax_adapter__vmaps_over_episodes():
    pytest.importorskip("gymnax")
    from carryjax.compat.gymnax import CarryEnv

    adapter = CarryEnv("easy")
    params = adapter.default_params
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    obs, state = jax.vmap(adapter.reset, (0, None))(keys, params)
    actions = jnp.arange(4, dtype=jnp.int32)
    obs, state, reward, terminated, truncated, _ = jax.vmap(adapter.step, (0, 0, 0, None))(
        keys, state, actions, params
    )
    assert obs.shape == (4, 10) and reward.shape == (4,) and state.cells.shape == (4, 2, 2)


def test_gymnax_adapter__checked_step_is_the_step_and_raises_on_an_action_out_of_range():
    pytest.importorskip("gymnax")
    from jax.experimental import checkify

    from carryjax.compat.gymnax import CarryEnv, LegacyCarryEnv

    for cls in (CarryEnv, LegacyCarryEnv):
        plain, checked = (cls("hard", checked=c, max_steps=3, slip=0.3) for c in (False, True))
        key = jax.random.PRNGKey(4)
        _, state = plain.reset(key, plain.default_params)
        for a in (0, 12, 24):
            got = checked.step(key, state, jnp.int32(a), checked.default_params)
            jax.tree.map(np.testing.assert_array_equal, got, plain.step(key, state, jnp.int32(a)))
        message = re.escape("action 25 is not in Discrete(25): expected an integer in [0, 25)")
        with pytest.raises(ValueError, match=message):
            checked.step(key, state, jnp.int32(25))
        # Unchecked, 25 runs as 20 (robot 1 STOP, robot 2 UP): docs/task.md (f).
        unchecked = (plain.step(key, state, jnp.int32(a))[1].cells for a in (25, 20))
        np.testing.assert_array_equal(*unchecked)

    # Inside a user's jitted loop: the error comes out through checkify.
    def rollout(actions):
        def body(state, a):
            out = checked.step(key, state, a)
            return out[1], out[2]

        return jax.lax.scan(body, state, actions)

    error, _ = checkify.checkify(jax.jit(rollout))(jnp.array([1, 2, 3], jnp.int32))
    assert error.get() is None
    error, _ = checkify.checkify(jax.jit(rollout))(jnp.array([1, 99, 3], jnp.int32))
    with pytest.raises(ValueError, match=re.escape("action 99 is not in Discrete(25)")):
        error.throw()


# -------------------------------------------------------------- gymnasium adapter


def test_gymnasium_adapter__registered_and_passes_the_env_checker():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from carryjax.compat.gymnasium import CarryJaxEnv

    for env_id in ("CarryJax-Easy-v0", "CarryJax-Hard-v0"):
        assert env_id in gymnasium.registry
    check_env(gymnasium.make("CarryJax-Easy-v0").unwrapped, skip_render_check=True)
    adapter = gymnasium.make("CarryJax-Hard-v0")
    assert adapter.unwrapped.params.max_steps == 10_000
    assert isinstance(adapter.unwrapped, CarryJaxEnv)


def test_gymnasium_adapter__episode_matches_carryjax_env():
    pytest.importorskip("gymnasium")
    from carryjax.compat.gymnasium import CarryJaxEnv

    adapter = CarryJaxEnv("hard", max_steps=4, slip=0.5)
    obs, _ = adapter.reset(seed=0)
    # The reference: carryjax's jitted step with the same key stream (one split a step).
    params = jax.device_put(env.make_task("hard", max_steps=4, slip=0.5))
    step = jax.jit(env.step)
    key = jax.random.PRNGKey(0)
    ref_obs, state = jax.jit(env.reset)(key, params)
    np.testing.assert_array_equal(obs, ref_obs)
    assert adapter.observation_space.contains(obs)
    truncated = False
    for action in (3, 3, 0, 24):
        obs, reward, terminated, truncated, info = adapter.step(action)
        key, step_key = jax.random.split(key)
        ref_obs, state, ref_reward, ref_term, ref_trunc, ref_info = step(
            step_key, state, jnp.int32(action), params
        )
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == float(ref_reward) and terminated == bool(ref_term)
        assert truncated == bool(ref_trunc)
        assert info["executed_action"] == int(ref_info["executed_action"])
        assert adapter.observation_space.contains(obs)
    assert truncated  # the task's own step limit, no Gymnasium TimeLimit wrapper


def test_gymnasium_adapter__an_action_outside_its_space_is_a_value_error():
    pytest.importorskip("gymnasium")
    from carryjax.compat.gymnasium import CarryJaxEnv

    adapter = CarryJaxEnv("hard")
    adapter.reset(seed=0)
    words = "is not in Discrete(25): expected an integer in [0, 25)"
    for action, shown in (
        (99, "99"),
        (-1, "-1"),
        (25, "25"),
        (np.int8(-3), "-3"),
        (2.7, "2.7 (float)"),
        (2.0, "2.0 (float)"),
        (True, "True (bool)"),
        ("3", "'3' (str)"),
        (None, "None (NoneType)"),
        (np.array([3]), "[3] (ndarray of shape (1,), dtype int64)"),
    ):
        state = adapter._state
        with pytest.raises(ValueError, match=f"^{re.escape(f'action {shown} {words}')}$"):
            adapter.step(action)
        assert adapter._state is state  # nothing ran
    for action in (3, np.int64(3), np.uint8(3), np.array(3, np.int16)):
        assert adapter.step(action)[4]["executed_action"] == 3
    reduced = CarryJaxEnv("easy", action_set="reduced")
    reduced.reset(seed=0)
    words = "action 10 is not in Discrete(10): expected an integer in [0, 10)"
    with pytest.raises(ValueError, match=f"^{re.escape(words)}$"):
        reduced.step(10)


@pytest.mark.parametrize(
    "task",
    # The paper's two tasks in the fast tier; the other 11 (each its own compiles, and
    # large_band's start distribution, V* on the 29 x 29 lattice) in the slow one and CI.
    [t if t in ("easy", "hard") else pytest.param(t, marks=pytest.mark.slow) for t in env.TASKS],
)
def test_gymnasium_adapter__every_task_passes_the_env_checker(task):
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import carryjax.compat.gymnasium  # noqa: F401  (registers the ids)

    check_env(gymnasium.make(tasks.env_id(task)).unwrapped, skip_render_check=True)


# ------------------------------------------------------------------ the task family


@pytest.mark.slow
def test_gymnax_adapter__every_task_with_failures_and_drawn_starts():
    pytest.importorskip("gymnax")
    from carryjax.compat.gymnax import CarryEnv

    wall = CarryEnv("large_wall")
    assert wall.name == "CarryJax-LargeWall-v0"
    assert wall.observation_space(wall.default_params).shape == (2 * (3 + 13),)
    key = jax.random.PRNGKey(2)
    _, state = wall.reset(key, wall.default_params)
    # Robot 1 DOWN, robot 2 UP, three times: beyond the separation limit, a drop.
    for _ in range(3):
        _, state, reward, terminated, truncated, info = wall.step(
            key, state, jnp.int32(5 * 1 + 0), wall.default_params
        )
        if bool(terminated):
            break
    assert bool(terminated) and bool(info["failure"]) and float(reward) == -100.0
    drawn = CarryEnv("random")
    keys = jax.random.split(key, 8)
    _, states = jax.vmap(drawn.reset, (0, None))(keys, drawn.default_params)
    assert len({tuple(c.reshape(-1)) for c in np.asarray(states.cells)}) > 1


def test_gymnasium_adapter__registers_every_task_and_reports_drops():
    gymnasium = pytest.importorskip("gymnasium")
    for name in env.TASKS:
        assert tasks.env_id(name) in gymnasium.registry
    adapter = gymnasium.make("CarryJax-Fragile-v0").unwrapped
    adapter.reset(seed=0)
    _, reward, terminated, truncated, info = adapter.step(5 * 1 + 0)
    assert not terminated and not info["failure"]
    _, reward, terminated, truncated, info = adapter.step(5 * 1 + 0)
    assert terminated and info["failure"] and reward == -100.0 and not truncated
    drawn = gymnasium.make("CarryJax-Random-v0").unwrapped
    starts = {tuple(drawn.reset(seed=s)[0][:4]) for s in range(6)}
    assert len(starts) > 1
