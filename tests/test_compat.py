"""Tests for the ``carryjax.compat`` adapters: they give carryjax's own numbers (when
gymnax / gymnasium, optional extras, are installed; skipped otherwise)."""

from __future__ import annotations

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
