"""carryjax's task as a JaxMARL ``MultiAgentEnv``: the two robots as two agents, in JAX
(needs ``jaxmarl``, an optional extra: ``requirements-extras.lock``).

    from carryjax.compat.jaxmarl import CarryMultiAgentEnv
    env = CarryMultiAgentEnv("hard")
    obs, state = env.reset(key)                        # {"robot_1": [10], "robot_2": [10]}
    obs, state, rewards, dones, infos = env.step(key, state, {"robot_1": 3, "robot_2": 0})

JaxMARL's own wrappers run on it, vmapped and jitted: ``jaxmarl.wrappers.baselines``'
``LogWrapper`` and ``CTRolloutManager`` (the rollout manager of its Q-learning baselines).
Both agents move at once, each with 5 moves; the step is carryjax's ``env.step`` of the
joint action ``5 * a1 + a2``, so rewards and cells are carryjax's to the last bit. Each
agent sees the whole `[10]` observation and gets the team reward. ``step`` is JaxMARL's:
it splits the key, steps, and resets where ``dones["__all__"]``.

The actions dict must hold exactly the agents (checked as ``step`` is traced, at no cost:
else ``ValueError`` naming the missing or extra key). The moves themselves, traced values,
are not checked: a move out of ``[0, 5)`` is another joint action, as
``carryjax.env.step`` says (robot 1's 5: STOP; docs/task.md, "What may surprise you" (f)).
``CarryMultiAgentEnv(task, checked=True)`` checks them, for debugging: called from Python,
``step`` raises ``checkify.JaxRuntimeError`` (a ``ValueError``), "action 7 for robot_1 is
not in Discrete(5): expected an integer in [0, 5) (`check` failed)"; inside your own
``jit``/``scan`` (JaxMARL's wrappers), wrap that in ``jax.experimental.checkify.checkify``
and call ``err.throw()``.

JaxMARL's ``dones`` joins termination and truncation. carryjax's trainer bootstraps
through a truncation (docs/task.md), so both parts stay in ``infos`` (``"terminated"``,
``"truncated"``, ``"discount"``, each `[]`). ``CTRolloutManager``'s default global reward
sums the agents' rewards, twice the team reward here; set
``manager.global_reward = lambda r: r["robot_1"]`` for the team reward itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any

import chex
import jax
import jax.numpy as jnp
from jaxmarl.environments import spaces
from jaxmarl.environments.multi_agent_env import MultiAgentEnv

from carryjax import env
from carryjax.compat import observation_bounds

AGENTS = ("robot_1", "robot_2")


class CarryMultiAgentEnv(MultiAgentEnv):
    """The two-robot carry task with JaxMARL's interface.

    The state is ``carryjax.env.EnvState`` (``cells`` `[2, 2]` int32, ``time`` `[]`
    int32); observations `[10]` float32 per agent; actions `[]` int in ``[0, 5)`` per
    agent. The parameters are the env's own (JaxMARL keeps them on the env, not passed).

    Args:
      task: "easy" or "hard", the paper's start and step limit.
      params: a full ``carryjax.env.EnvParams`` instead of ``task`` and ``overrides``.
      checked: check every move of ``step`` (``carryjax.env.checked``), for debugging;
        the unchecked step (the default) does not (module docstring).
      **overrides: any ``carryjax.env.EnvParams.create`` argument; the action set must
        stay "joint" (both robots move).

    Raises:
      ValueError: the action set is not "joint".
    """

    def __init__(
        self,
        task: str = "hard",
        params: env.EnvParams | None = None,
        checked: bool = False,
        **overrides: Any,
    ) -> None:
        super().__init__(num_agents=len(AGENTS))
        params = env.make_task(task, **overrides) if params is None else params
        if params.action_set != "joint":
            raise ValueError(
                f"action_set={params.action_set!r}: the agents move at once, use 'joint'"
            )
        self.task = task
        self.params = params
        self.agents = list(AGENTS)
        low, high = observation_bounds(params)
        box = spaces.Box(jnp.asarray(low), jnp.asarray(high), low.shape, jnp.float32)
        self.observation_spaces = {a: box for a in AGENTS}
        self.action_spaces = {a: spaces.Discrete(env.N_MOVES) for a in AGENTS}
        self.checked = checked
        self._checked_step = env.checked(self._check_and_step) if checked else None

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: chex.PRNGKey) -> tuple[dict[str, jax.Array], env.EnvState]:
        _, state = env.reset(key, self.params)
        return self.get_obs(state), state

    def step(
        self,
        key: chex.PRNGKey,
        state: env.EnvState,
        actions: dict[str, jax.Array],
        reset_state: env.EnvState | None = None,
    ) -> tuple[dict, env.EnvState, dict, dict, dict]:
        """JaxMARL's step (jitted: step, then reset where ``dones["__all__"]``), its moves
        checked when the env was made with ``checked=True`` (then a move out of ``[0, 5)``
        raises ``ValueError``, "action 7 for robot_1 is not in Discrete(5): expected an
        integer in [0, 5) (`check` failed)")."""
        if self.checked:
            return self._checked_step(key, state, actions, reset_state)
        return super().step(key, state, actions, reset_state)

    def _check_and_step(
        self,
        key: chex.PRNGKey,
        state: env.EnvState,
        actions: dict[str, jax.Array],
        reset_state: env.EnvState | None,
    ) -> tuple[dict, env.EnvState, dict, dict, dict]:
        """JaxMARL's step, whose ``step_env`` checks the moves (the body ``checked`` runs)."""
        return super().step(key, state, actions, reset_state)

    def step_env(
        self, key: chex.PRNGKey, state: env.EnvState, actions: dict[str, jax.Array]
    ) -> tuple[dict, env.EnvState, dict, dict, dict]:
        """One step of both robots, no reset (``step``, JaxMARL's, resets).

        Raises:
          ValueError: ``actions`` lacks an agent or names another key (as it is traced).
        """
        _check_agents(actions)
        if self.checked:
            for agent in AGENTS:
                env.check_action(actions[agent], env.N_MOVES, agent)
        joint = env.N_MOVES * jnp.asarray(actions[AGENTS[0]], jnp.int32) + jnp.asarray(
            actions[AGENTS[1]], jnp.int32
        )
        _, state, reward, terminated, truncated, info = env.step(key, state, joint, self.params)
        done = terminated | truncated
        rewards = {a: reward for a in AGENTS}
        dones = {**{a: done for a in AGENTS}, "__all__": done}
        infos = {"terminated": terminated, "truncated": truncated, "discount": info["discount"]}
        return self.get_obs(state), state, rewards, dones, infos

    def get_obs(self, state: env.EnvState) -> dict[str, jax.Array]:
        obs = env.observation(state.cells, self.params)
        return {a: obs for a in AGENTS}

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state: env.EnvState) -> dict[str, jax.Array]:
        """Every move is always available (off-map moves are clamped)."""
        return {a: jnp.ones(env.N_MOVES, jnp.bool_) for a in AGENTS}

    @property
    def name(self) -> str:
        return f"CarryJax-{self.task.capitalize()}"

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {"robot": list(AGENTS)}


def _check_agents(actions: Any) -> None:
    """``ValueError`` unless ``actions`` is a dict of exactly the agents (trace time)."""
    if isinstance(actions, Mapping) and actions.keys() == set(AGENTS):
        return
    if not isinstance(actions, Mapping):
        what = f"of type {type(actions).__name__} are not a dict"
    elif missing := [a for a in AGENTS if a not in actions]:
        what = f"lack {', '.join(missing)}"
    else:  # in sorted order, as JAX flattens a dict
        extra = sorted(k for k in actions if k not in AGENTS)
        what = (
            f"name {', '.join(map(repr, extra))}, not {'an agent' if len(extra) == 1 else 'agents'}"
        )
    raise ValueError(f"actions {what}: expected one action for each agent, {list(AGENTS)}")
