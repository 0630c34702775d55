"""carryjax's environment as a Gymnasium ``Env`` (needs ``gymnasium``, an optional extra).

Importing this module registers an id for every named task (``carryjax.env.TASKS``):
``CarryJax-Easy-v0``, ``CarryJax-Hard-v0``, ``CarryJax-LargeWall-v0``, ...:

    import gymnasium
    import carryjax.compat.gymnasium  # noqa: F401  (registers the ids)
    env = gymnasium.make("CarryJax-Hard-v0")       # or, with no import first:
    env = gymnasium.make("carryjax.compat.gymnasium:CarryJax-Hard-v0")

One environment runs one episode at a time on numpy values, for libraries that step
Python environments (Stable-Baselines3 and the like). Each step is one call of the
jitted ``carryjax.env.step``, so the numbers are carryjax's to the last bit. The env
truncates at the task's own step limit (``truncated``), so the ids are registered with
no ``TimeLimit`` wrapper of Gymnasium's.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from carryjax import env
from carryjax.compat import check_action, observation_bounds
from carryjax.env import optimal, tasks

TASK_IDS = {task: tasks.env_id(task) for task in env.TASKS}


@jax.jit
def _reset(key: jax.Array, params: env.EnvParams) -> tuple[jax.Array, env.EnvState]:
    return env.reset(key, params)


@jax.jit
def _step(
    key: jax.Array, state: env.EnvState, action: jax.Array, params: env.EnvParams
) -> tuple[jax.Array, env.EnvState, jax.Array]:
    """One env step. The next key comes back, so the host never splits keys, and the
    outcome comes back packed in one `[obs_dim + 5]` float32 array (obs, reward,
    terminated, truncated, executed action, failure; each exact in float32): one transfer."""
    key, step_key = jax.random.split(key)
    obs, state, reward, terminated, truncated, info = env.step(step_key, state, action, params)
    failure = info.get("failure", jnp.zeros((), jnp.bool_))
    tail = [reward, terminated, truncated, info["executed_action"], failure]
    tail = jnp.stack(tail).astype(jnp.float32)
    return key, state, jnp.concatenate([obs, tail])


class CarryJaxEnv(gymnasium.Env):
    """The two-robot carry task with Gymnasium's interface.

    Observations are `[2 (3 + K)]` float32 (docs/task.md order; 10 on the paper's map),
    actions ints in ``[0, n_actions)`` (checked: anything else raises ``ValueError``,
    ``carryjax.compat.check_action``), rewards floats; ``info`` holds the
    ``executed_action`` (differs from the chosen one under slip noise) and, when the
    carry can fail, ``failure`` (the termination was a drop).

    Args:
      task: a name in ``carryjax.env.TASKS``, with its start distribution.
      params: a full ``carryjax.env.EnvParams`` instead of ``task`` and ``overrides``.
      **overrides: any ``carryjax.env.EnvParams.create`` argument.
    """

    metadata = {"render_modes": []}

    def __init__(
        self, task: str = "hard", params: env.EnvParams | None = None, **overrides: Any
    ) -> None:
        params = optimal.task_params(task, **overrides) if params is None else params
        # Device arrays once, passed traced as carryjax's trainer passes them (so the
        # floats agree with it to the last bit; constants would be folded differently),
        # and not converted again on every call.
        self.params = jax.device_put(params)
        low, high = observation_bounds(params)
        self.observation_space = spaces.Box(low, high, low.shape, np.float32)
        self.action_space = spaces.Discrete(params.n_actions)
        self._n_actions = params.n_actions  # a Python int: the check compares against it
        self._obs_dim = low.shape[0]
        self._key: jax.Array | None = None
        self._state: env.EnvState | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode at the task's start (drawn, for a task with a start
        distribution); ``seed`` seeds the slip noise and the draws."""
        super().reset(seed=seed)
        if seed is not None or self._key is None:
            seed = int(self.np_random.integers(2**31)) if seed is None else seed
            self._key = jax.random.PRNGKey(seed)
        reset_key = self._key  # a fixed start draws nothing from it
        if self.params.start_table is not None:
            self._key, reset_key = jax.random.split(self._key)
        obs, self._state = _reset(reset_key, self.params)
        return np.asarray(obs), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One step of ``action``, an integer in ``[0, n_actions)``: a Python int, a NumPy
        integer or a 0-d integer array (not a bool, a float or a string).

        Raises:
          RuntimeError: called before ``reset``.
          ValueError: the action is not in ``action_space``, e.g. "action 99 is not in
            Discrete(25): expected an integer in [0, 25)".
        """
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        return self._step_index(check_action(action, self._n_actions))

    def _step_index(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """``step`` of an action already checked (the PettingZoo adapter's joint action)."""
        action = np.asarray(action, np.int32)
        self._key, self._state, packed = _step(self._key, self._state, action, self.params)
        packed = np.asarray(packed)
        obs, (reward, terminated, truncated, executed, failure) = (
            packed[: self._obs_dim],
            packed[-5:],
        )
        info = {"executed_action": int(executed)}
        if self.params.fail:
            info["failure"] = bool(failure)
        return obs, float(reward), bool(terminated), bool(truncated), info


def register() -> None:
    """Register the ``CarryJax-*-v0`` ids (idempotent; importing this module calls it)."""
    for task, env_id in TASK_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point=f"{__name__}:CarryJaxEnv", kwargs={"task": task}
            )


register()
