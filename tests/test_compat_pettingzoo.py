"""Tests for ``carryjax.compat.pettingzoo``: PettingZoo's own checks (``parallel_api_test``,
``parallel_seed_test``, ``api_test`` of the AEC conversion) on every task, the messages of
bad actions, and the numbers of carryjax's env (skipped when pettingzoo, an optional extra,
is not installed)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test  # noqa: E402
from pettingzoo.utils.conversions import parallel_to_aec  # noqa: E402

from carryjax import env  # noqa: E402
from carryjax.compat.pettingzoo import AGENTS, CarryParallelEnv  # noqa: E402


@pytest.mark.parametrize(("task", "max_steps"), [("easy", 40), ("hard", None)])
def test_parallel_env__passes_pettingzoos_parallel_api_test(task, max_steps, capsys):
    overrides = {} if max_steps is None else {"max_steps": max_steps}
    parallel_api_test(CarryParallelEnv(task, **overrides), num_cycles=200)
    assert "Passed Parallel API test" in capsys.readouterr().out


def test_parallel_env__joint_step_team_reward_and_carryjax_numbers():
    adapter = CarryParallelEnv("hard", max_steps=3, slip=0.1)
    obs, infos = adapter.reset(seed=0)
    assert set(obs) == set(infos) == set(AGENTS) and adapter.agents == list(AGENTS)
    params = jax.device_put(env.make_task("hard", max_steps=3, slip=0.1))
    step = jax.jit(env.step)
    key = jax.random.PRNGKey(0)  # the Gymnasium adapter's stream: one split a step
    _, state = env.reset(key, params)
    for moves in ((3, 0), (1, 4), (2, 2)):
        obs, rewards, terms, truncs, infos = adapter.step(dict(zip(AGENTS, moves, strict=True)))
        key, step_key = jax.random.split(key)
        ref_obs, state, reward, term, trunc, _ = step(
            step_key, state, jnp.int32(5 * moves[0] + moves[1]), params
        )
        for agent in AGENTS:
            np.testing.assert_array_equal(obs[agent], ref_obs)
            assert rewards[agent] == float(reward)  # the team reward to both
            assert terms[agent] == bool(term) and truncs[agent] == bool(trunc)
        np.testing.assert_array_equal(adapter.state(), ref_obs)
    assert truncs["robot_1"] and adapter.agents == []  # the task's own step limit
    with pytest.raises(RuntimeError, match="reset"):
        adapter.step(dict.fromkeys(AGENTS, 0))
    assert adapter.action_space("robot_2").n == 5
    assert adapter.observation_space("robot_1").shape == (10,)


def test_parallel_env__rejects_the_reduced_action_set():
    with pytest.raises(ValueError, match="action_set"):
        CarryParallelEnv("easy", action_set="reduced")


@pytest.mark.parametrize(
    "task",  # the paper's two in the fast tier, the other 11 in the slow one and CI
    [t if t in ("easy", "hard") else pytest.param(t, marks=pytest.mark.slow) for t in env.TASKS],
)
def test_parallel_env__every_task_passes_pettingzoos_api_and_seed_tests(task, capsys):
    parallel_api_test(CarryParallelEnv(task), num_cycles=100)
    parallel_seed_test(lambda: CarryParallelEnv(task, slip=0.2), num_cycles=100)
    api_test(parallel_to_aec(CarryParallelEnv(task)), num_cycles=100)
    out = capsys.readouterr().out
    assert "Passed Parallel API test" in out and "Passed API test" in out


def test_parallel_env__bad_actions_are_value_errors_naming_the_agent_value_and_range():
    adapter = CarryParallelEnv("hard")
    adapter.reset(seed=0)
    live = "['robot_1', 'robot_2']"
    for actions, message in (
        (
            {"robot_1": 7, "robot_2": 0},
            "action 7 for robot_1 is not in Discrete(5): expected an integer in [0, 5)",
        ),
        (
            {"robot_1": 0, "robot_2": -1},
            "action -1 for robot_2 is not in Discrete(5): expected an integer in [0, 5)",
        ),
        (
            {"robot_1": 1.0, "robot_2": 0},
            "action 1.0 (float) for robot_1 is not in Discrete(5): expected an integer in [0, 5)",
        ),
        (
            {"robot_1": 1},
            f"actions lack robot_2: expected one action for each live agent, {live}",
        ),
        (
            {"robot_1": 1, "robot_2": 0, "robot_3": 2},
            f"actions name 'robot_3', not a live agent: expected exactly the live agents {live}",
        ),
        (
            [1, 0],
            f"actions of type list are not a dict: expected one action for each live agent, {live}",
        ),
    ):
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            adapter.step(actions)
    assert adapter.agents == list(AGENTS)  # nothing ran
    adapter.step({"robot_1": np.int64(1), "robot_2": np.array(4, np.uint8)})
