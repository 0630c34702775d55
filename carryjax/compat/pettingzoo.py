"""carryjax's task as a PettingZoo ``ParallelEnv``: the two robots as two agents (needs
``pettingzoo``, an optional extra: ``requirements-extras.lock``).

    from carryjax.compat.pettingzoo import CarryParallelEnv
    env = CarryParallelEnv("hard")
    obs, infos = env.reset(seed=0)                     # {"robot_1": [10], "robot_2": [10]}
    obs, rewards, terminations, truncations, infos = env.step({"robot_1": 3, "robot_2": 0})

Both agents move at once, each with 5 moves (UP, DOWN, LEFT, RIGHT, STOP); the step is the
environment's joint action ``5 * a1 + a2``, run by the Gymnasium adapter
(``carryjax.compat.gymnasium.CarryJaxEnv``, one jitted ``carryjax.env.step``), so the
numbers are carryjax's to the last bit. ``step`` checks the actions first: a dict with
exactly the live agents, each action an integer in ``[0, 5)``
(``carryjax.compat.check_action``); anything else raises ``ValueError`` naming the agent,
the value and the range. The task is fully observed: each agent sees the
whole `[10]` observation, and both get the team reward. An episode ends for both agents
at once (success terminates, the task's step limit truncates), after which ``agents`` is
empty, as PettingZoo's API asks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from carryjax import env
from carryjax.compat import check_action
from carryjax.compat.gymnasium import CarryJaxEnv

AGENTS = ("robot_1", "robot_2")


class CarryParallelEnv(ParallelEnv):
    """The two-robot carry task with PettingZoo's parallel interface.

    Args:
      task: "easy" or "hard", the paper's start and step limit.
      params: a full ``carryjax.env.EnvParams`` instead of ``task`` and ``overrides``.
      **overrides: any ``carryjax.env.EnvParams.create`` argument (``slip``,
        ``max_steps``, ...); the action set must stay "joint" (both robots move).

    Raises:
      ValueError: the action set is not "joint".
    """

    metadata = {"name": "carryjax_carry_v0", "render_modes": []}

    def __init__(
        self, task: str = "hard", params: env.EnvParams | None = None, **overrides: Any
    ) -> None:
        params = env.make_task(task, **overrides) if params is None else params
        if params.action_set != "joint":
            raise ValueError(
                f"action_set={params.action_set!r}: the agents move at once, use 'joint'"
            )
        self._env = CarryJaxEnv(params=params)
        self.params = self._env.params
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self.render_mode = None  # nothing renders (PettingZoo's wrappers read the attribute)
        self._observation_spaces = {a: self._env.observation_space for a in AGENTS}
        self._action_spaces = {a: spaces.Discrete(env.N_MOVES) for a in AGENTS}
        self._obs: np.ndarray | None = None

    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's space: the same object at every call (PettingZoo checks it)."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Both agents at the task's fixed start; ``seed`` seeds the slip noise and the
        action spaces' sampling."""
        self._obs, _ = self._env.reset(seed=seed, options=options)
        if seed is not None:
            for i, agent in enumerate(AGENTS):
                self._action_spaces[agent].seed(seed + i)
        self.agents = list(AGENTS)
        return self._per_agent(self._obs), {a: {} for a in AGENTS}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Both robots' moves at once: the env's joint action ``5 * a1 + a2``.

        Args:
          actions: one move for each live agent, ``{"robot_1": a1, "robot_2": a2}``, each
            an integer in ``[0, 5)`` (a Python int, a NumPy integer, a 0-d integer array).

        Raises:
          RuntimeError: called before ``reset`` or after the episode ended (both agents
            are done at once, so there is never a live agent beside a dead one).
          ValueError: ``actions`` is not a dict of exactly the live agents, or a move is
            not in the agent's space, e.g. "action 7 for robot_1 is not in Discrete(5):
            expected an integer in [0, 5)".
        """
        if not self.agents:
            raise RuntimeError("call reset() before step(): the episode has ended")
        a1, a2 = self._check_actions(actions)  # both agents are live, or neither
        self._obs, reward, terminated, truncated, info = self._env._step_index(
            env.N_MOVES * a1 + a2
        )
        rewards = {a: reward for a in AGENTS}
        terminations = {a: terminated for a in AGENTS}
        truncations = {a: truncated for a in AGENTS}
        infos = {a: dict(info) for a in AGENTS}
        obs = self._per_agent(self._obs)
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _check_actions(self, actions: Any) -> tuple[int, int]:
        """Both live agents' moves from ``actions``, checked (``step``'s ``ValueError``)."""
        r1, r2 = AGENTS
        if type(actions) is not dict and not isinstance(actions, Mapping):
            raise ValueError(
                f"actions of type {type(actions).__name__} are not a dict: expected one "
                f"action for each live agent, {self.agents}"
            )
        if len(actions) != 2 or r1 not in actions or r2 not in actions:
            self._raise_for_keys(actions)
        return (
            check_action(actions[r1], env.N_MOVES, r1),
            check_action(actions[r2], env.N_MOVES, r2),
        )

    def _raise_for_keys(self, actions: Mapping) -> None:
        """``ValueError`` naming the live agents ``actions`` lacks, else its other keys."""
        live = self.agents
        missing = [a for a in live if a not in actions]
        if missing:
            raise ValueError(
                f"actions lack {', '.join(missing)}: expected one action for each live "
                f"agent, {live}"
            )
        extra = [k for k in actions if k not in live]
        what = "not a live agent" if len(extra) == 1 else "not live agents"
        raise ValueError(
            f"actions name {', '.join(map(repr, extra))}, {what}: expected exactly the live "
            f"agents {live}"
        )

    def state(self) -> np.ndarray:
        """`[10]` float32 the global state: the observation both agents see."""
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        return self._obs.copy()

    def render(self) -> None:
        return None

    def close(self) -> None:
        pass

    def _per_agent(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs.copy() for a in AGENTS}
