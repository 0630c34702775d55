"""carryjax's environment as a gymnax ``Environment`` (needs ``gymnax``, an optional extra).

    from carryjax.compat.gymnax import CarryEnv
    env = CarryEnv("hard")
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

``CarryEnv.step`` is gymnax 1.0's auto-resetting step and is ``carryjax.env.step_autoreset``
itself: termination is success, truncation is the step limit reached without success,
and the final observation stays in ``info["final_observation"]``. ``step_env``,
``reset_env``, ``is_terminated`` and ``is_truncated`` are there for code that calls
gymnax's hooks directly.

Actions are not checked (a traced value cannot be checked for free): an index out of
range is another move, as ``carryjax.env.step`` says (joint 99: both robots STOP;
docs/task.md, "What may surprise you" (f)). ``CarryEnv(task, checked=True)`` checks every
action, for debugging: called from Python, ``step`` raises ``checkify.JaxRuntimeError`` (a
``ValueError``), "action 99 is not in Discrete(25): expected an integer in [0, 25)
(`check` failed)"; inside your own ``jit``/``scan`` (a gymnax training loop), wrap that in
``jax.experimental.checkify.checkify`` and call ``err.throw()``.

``LegacyCarryEnv`` returns the pre-1.0 five values ``(obs, state, reward, done, info)``
with ``done = terminated | truncated``, which gymnax-based libraries written before
gymnax 1.0 expect (rejax 0.1.3 among them). Such a library sees a truncation as a
terminal state, unlike carryjax's trainer, which bootstraps through it (docs/task.md).
"""

from __future__ import annotations

from functools import partial
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from carryjax import env
from carryjax.compat import observation_bounds
from carryjax.env import optimal, tasks


@struct.dataclass
class EnvParams:
    """gymnax-side parameters: carryjax's ``EnvParams`` plus the name gymnax reads."""

    env: env.EnvParams

    @property
    def max_steps_in_episode(self) -> jax.Array | int:
        """`[]` the step limit, under the name gymnax and its users read."""
        return self.env.max_steps


class CarryEnv(environment.Environment):
    """The two-robot carry task (``carryjax.env``) behind gymnax 1.0's interface.

    The state is ``carryjax.env.EnvState`` (``cells`` `[2, 2]` int32, ``time`` `[]`
    int32); observations are `[2 (3 + K)]` float32 (K obstacles; 10 on the paper's
    map), actions `[]` int in ``[0, num_actions)``.

    Args:
      task: a name in ``carryjax.env.TASKS`` (the paper's "easy" and "hard", and the
        family of harder ones), with its start distribution (``optimal.task_params``).
      checked: check every action of ``step`` (``carryjax.env.checked``), for debugging;
        the unchecked step (the default) does not (module docstring).
      **overrides: any ``carryjax.env.EnvParams.create`` argument (``action_set``,
        ``bounds``, ``slip``, ``max_steps``, ...); they fix ``default_params``.
    """

    def __init__(self, task: str = "hard", checked: bool = False, **overrides: Any) -> None:
        super().__init__()
        self.task = task
        self.checked = checked
        self._default = EnvParams(env=optimal.task_params(task, **overrides))
        self._checked_step = env.checked(self._check_and_step) if checked else None

    @property
    def default_params(self) -> EnvParams:
        return self._default

    def step(
        self,
        key: chex.PRNGKey,
        state: env.EnvState,
        action: jax.Array,
        params: EnvParams | None = None,
    ) -> tuple[jax.Array, env.EnvState, jax.Array, jax.Array, jax.Array, dict]:
        """Auto-resetting step: ``carryjax.env.step_autoreset`` itself, so the two agree
        by construction, with gymnax 1.0's ``info`` keys (``"final_observation"``,
        ``"terminated"``, ``"truncated"``) beside carryjax's (``"discount"``,
        ``"executed_action"``). Jitted.

        ``action`` is `[]` int in ``[0, num_actions)``, unchecked unless the env was made
        with ``checked=True`` (then an action out of range raises ``ValueError``, "action
        99 is not in Discrete(25): expected an integer in [0, 25) (`check` failed)")."""
        if self.checked:
            return self._checked_step(key, state, action, params)
        return self._step(key, state, action, params)

    def _check_and_step(
        self, key: chex.PRNGKey, state: env.EnvState, action: jax.Array, params: EnvParams | None
    ) -> tuple:
        """``_step`` after ``carryjax.env.check_action`` (the body ``checked`` runs)."""
        env.check_action(action, (self.default_params if params is None else params).env)
        return self._step(key, state, action, params)

    @partial(jax.jit, static_argnames=("self",))
    def _step(
        self,
        key: chex.PRNGKey,
        state: env.EnvState,
        action: jax.Array,
        params: EnvParams | None = None,
    ) -> tuple[jax.Array, env.EnvState, jax.Array, jax.Array, jax.Array, dict]:
        """``step``, unchecked."""
        params = self.default_params if params is None else params
        obs, state, reward, terminated, truncated, info = env.step_autoreset(
            key, state, action, params.env
        )
        out = {
            "discount": info["discount"],
            "executed_action": info["executed_action"],
            "terminated": terminated,
            "truncated": truncated,
            "final_observation": info["final_obs"],
        }
        if "failure" in info:  # the carry can fail: a termination may be a drop
            out["failure"] = info["failure"]
        return obs, state, reward, terminated, truncated, out

    def step_env(
        self, key: chex.PRNGKey, state: env.EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, env.EnvState, jax.Array, jax.Array, dict]:
        obs, next_state, reward, terminated, _, info = env.step(key, state, action, params.env)
        return obs, next_state, reward, terminated, info

    def reset_env(self, key: chex.PRNGKey, params: EnvParams) -> tuple[jax.Array, env.EnvState]:
        return env.reset(key, params.env)

    def get_obs(self, state: env.EnvState, params: EnvParams | None = None, key=None) -> jax.Array:
        params = self.default_params if params is None else params
        return env.observation(state.cells, params.env)

    def is_terminated(self, state: env.EnvState, params: EnvParams) -> jax.Array:
        """`[]` bool success (or failure, when the carry can fail): the episode ends and
        the TD target does not bootstrap."""
        return env.is_terminal(state.cells, params.env)

    def is_truncated(self, state: env.EnvState, params: EnvParams) -> jax.Array:
        """`[]` bool: the step limit is reached and the step did not succeed (as
        ``carryjax.env.step``: a success on the last step is a termination only)."""
        return (state.time >= params.env.max_steps) & ~self.is_terminated(state, params)

    @property
    def name(self) -> str:
        return tasks.env_id(self.task)

    @property
    def num_actions(self) -> int:
        return self.default_params.env.n_actions

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        params = self.default_params if params is None else params
        return spaces.Discrete(params.env.n_actions)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        params = self.default_params if params is None else params
        low, high = observation_bounds(params.env)
        return spaces.Box(jnp.asarray(low), jnp.asarray(high), low.shape, jnp.float32)

    def state_space(self, params: EnvParams | None = None) -> spaces.Dict:
        params = self.default_params if params is None else params
        lo, hi = (0, max(params.env.nx, params.env.ny) - 1)
        if params.env.bounds != "clamp":
            lo, hi = -hi, 2 * hi
        return spaces.Dict(
            {
                "cells": spaces.Box(lo, hi, (2, 2), jnp.int32),
                "time": spaces.Discrete(int(params.env.max_steps) + 1),
            }
        )


class LegacyCarryEnv(CarryEnv):
    """``CarryEnv`` with the pre-1.0 gymnax step: ``(obs, state, reward, done, info)``.

    ``done`` is ``terminated | truncated``; both parts stay in ``info`` (``"terminated"``,
    ``"truncated"``), with the pre-reset ``"final_observation"``. ``checked=True`` checks
    the actions as ``CarryEnv``'s does.
    """

    @partial(jax.jit, static_argnames=("self",))
    def _step(
        self,
        key: chex.PRNGKey,
        state: env.EnvState,
        action: jax.Array,
        params: EnvParams | None = None,
    ) -> tuple[jax.Array, env.EnvState, jax.Array, jax.Array, dict]:
        obs, state, reward, terminated, truncated, info = super()._step(key, state, action, params)
        return obs, state, reward, terminated | truncated, info
