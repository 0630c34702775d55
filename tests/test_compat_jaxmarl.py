"""Tests for ``carryjax.compat.jaxmarl``: carryjax's numbers, and JaxMARL's own wrappers
(``LogWrapper``, ``CTRolloutManager``) run vmapped and jitted on the env (skipped when
jaxmarl, an optional extra, is not installed)."""

from __future__ import annotations

import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")

from jax.experimental import checkify  # noqa: E402
from jaxmarl.wrappers.baselines import CTRolloutManager, LogWrapper  # noqa: E402

from carryjax import env  # noqa: E402
from carryjax.compat.jaxmarl import AGENTS, CarryMultiAgentEnv  # noqa: E402

N_ENVS, N_STEPS, MAX_STEPS = 8, 50, 12


def random_moves(adapter, key, n: int) -> dict:
    keys = jax.random.split(key, len(AGENTS))
    return {
        a: jax.vmap(adapter.action_space(a).sample)(jax.random.split(k, n))
        for a, k in zip(AGENTS, keys, strict=True)
    }


def test_multi_agent_env__step_is_carryjaxs_joint_step_with_jaxmarls_reset():
    adapter = CarryMultiAgentEnv("hard", max_steps=3, slip=0.3)
    params = adapter.params
    key = jax.random.PRNGKey(0)
    obs, state = adapter.reset(key)
    for i, moves in enumerate(((3, 0), (1, 4), (2, 2), (0, 0))):
        k = jax.random.fold_in(key, i)
        actions = dict(zip(AGENTS, map(jnp.int32, moves), strict=True))
        obs, new_state, rewards, dones, infos = adapter.step(k, state, actions)
        step_key, _ = jax.random.split(k)  # JaxMARL's step: (step, reset) keys
        ref = env.step(step_key, state, 5 * moves[0] + moves[1], params)
        for agent in AGENTS:
            assert rewards[agent] == ref[2] and dones[agent] == (ref[3] | ref[4])
        assert dones["__all__"] == (ref[3] | ref[4]) and infos["truncated"] == ref[4]
        want_cells = params.start if bool(dones["__all__"]) else ref[1].cells
        np.testing.assert_array_equal(new_state.cells, want_cells)
        np.testing.assert_array_equal(obs["robot_1"], env.observation(want_cells, params))
        state = new_state
    assert adapter.action_space("robot_1").n == 5 and adapter.num_agents == 2
    with pytest.raises(ValueError, match="action_set"):
        CarryMultiAgentEnv("easy", action_set="reduced")


def test_log_wrapper__vmapped_jitted_loop_logs_each_episodes_team_return():
    wrapped = LogWrapper(CarryMultiAgentEnv("easy", max_steps=MAX_STEPS))

    @jax.jit
    def rollout(key):
        reset_key, key = jax.random.split(key)
        _, state = jax.vmap(wrapped.reset)(jax.random.split(reset_key, N_ENVS))

        def body(carry, _):
            key, state = carry
            key, act_key, step_key = jax.random.split(key, 3)
            actions = random_moves(wrapped, act_key, N_ENVS)
            _, state, rewards, dones, info = jax.vmap(wrapped.step)(
                jax.random.split(step_key, N_ENVS), state, actions
            )
            return (key, state), (rewards["robot_1"], dones["__all__"], info)

        return jax.lax.scan(body, (key, state), length=N_STEPS)[1]

    rewards, dones, info = jax.device_get(rollout(jax.random.PRNGKey(1)))
    chex.assert_shape(info["returned_episode_returns"], (N_STEPS, N_ENVS, len(AGENTS)))
    assert dones.sum() >= N_ENVS * (N_STEPS // MAX_STEPS)  # every env ended episodes
    for e in range(N_ENVS):
        ends = np.flatnonzero(dones[:, e])
        starts = np.concatenate([[0], ends[:-1] + 1])
        for s, t in zip(starts, ends, strict=True):
            logged = info["returned_episode_returns"][t, e]
            np.testing.assert_allclose(logged, rewards[s : t + 1, e].sum(), rtol=1e-5)
            assert info["returned_episode_lengths"][t, e, 0] == t - s + 1


def test_ct_rollout_manager__batched_jitted_steps_with_global_state_and_reward():
    manager = CTRolloutManager(CarryMultiAgentEnv("easy", max_steps=MAX_STEPS), N_ENVS)
    manager.global_reward = lambda r: r["robot_1"]  # the team reward, not the agents' sum

    @jax.jit
    def rollout(key):
        reset_key, key = jax.random.split(key)
        obs, state = manager.batch_reset(reset_key)

        def body(carry, _):
            key, state = carry
            key, act_key, step_key = jax.random.split(key, 3)
            actions = random_moves(manager, act_key, N_ENVS)
            obs, state, rewards, dones, _ = manager.batch_step(step_key, state, actions)
            return (key, state), (obs, rewards, dones)

        return obs, jax.lax.scan(body, (key, state), length=N_STEPS)[1]

    first, (obs, rewards, dones) = jax.device_get(rollout(jax.random.PRNGKey(2)))
    chex.assert_shape(first["__all__"], (N_ENVS, 2 * 10))  # both agents' observations
    chex.assert_shape(obs["robot_1"], (N_STEPS, N_ENVS, 10 + len(AGENTS)))  # + agent id
    np.testing.assert_array_equal(rewards["__all__"], rewards["robot_1"])
    np.testing.assert_array_equal(rewards["robot_1"], rewards["robot_2"])
    assert dones["__all__"].any() and np.isfinite(rewards["__all__"]).all()


def test_multi_agent_env__checked_step_is_the_step_and_raises_naming_the_agent():
    plain, checked = (CarryMultiAgentEnv("hard", checked=c, max_steps=3) for c in (False, True))
    key = jax.random.PRNGKey(5)
    _, state = plain.reset(key)
    for moves in ((3, 0), (4, 4), (0, 2)):
        actions = dict(zip(AGENTS, map(jnp.int32, moves), strict=True))
        jax.tree.map(
            np.testing.assert_array_equal,
            checked.step(key, state, actions),
            plain.step(key, state, actions),
        )
    words = "is not in Discrete(5): expected an integer in [0, 5) (`check` failed)"
    for moves, shown in (((7, 0), "7 for robot_1"), ((0, -1), "-1 for robot_2")):
        actions = dict(zip(AGENTS, map(jnp.int32, moves), strict=True))
        with pytest.raises(ValueError, match=re.escape(f"action {shown} {words}")):
            checked.step(key, state, actions)
    # The dict's keys are checked as the step is traced, checked or not.
    for adapter in (plain, checked):
        with pytest.raises(ValueError, match="^actions lack robot_2: expected one action"):
            adapter.step(key, state, {"robot_1": jnp.int32(0)})


def test_log_wrapper__checked_env_in_a_jitted_loop_raises_through_checkify():
    wrapped = LogWrapper(CarryMultiAgentEnv("easy", checked=True, max_steps=MAX_STEPS))

    def rollout(moves):
        _, state = wrapped.reset(jax.random.PRNGKey(6))

        def body(state, move):
            actions = {"robot_1": move, "robot_2": jnp.int32(4)}
            _, state, rewards, _, _ = wrapped.step(jax.random.PRNGKey(7), state, actions)
            return state, rewards["robot_1"]

        return jax.lax.scan(body, state, moves)[1]

    run = checkify.checkify(jax.jit(rollout))
    error, rewards = run(jnp.array([3, 3, 0, 1], jnp.int32))
    assert error.get() is None and rewards.shape == (4,)
    error, _ = run(jnp.array([3, 3, 5, 1], jnp.int32))
    with pytest.raises(ValueError, match=re.escape("action 5 for robot_1 is not in Discrete(5)")):
        error.throw()
