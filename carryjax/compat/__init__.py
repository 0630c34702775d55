"""Adapters that let other RL libraries train on carryjax's exact task (optional extras).

- ``carryjax.compat.gymnax``: a gymnax ``Environment`` (JAX, vmappable), for gymnax-based
  libraries such as rejax; ``LegacyCarryEnv`` has the pre-1.0 five-value ``step``.
- ``carryjax.compat.gymnasium``: a Gymnasium ``Env`` (numpy, one episode), registered as
  ``CarryJax-Easy-v0`` and ``CarryJax-Hard-v0`` when the module is imported.
- ``carryjax.compat.pettingzoo``: a PettingZoo ``ParallelEnv``, the two robots as two
  agents of 5 moves each (numpy, one episode).
- ``carryjax.compat.jaxmarl``: a JaxMARL ``MultiAgentEnv``, the same two agents in JAX
  (vmappable, jittable; JaxMARL's wrappers run on it).

None of these libraries is a dependency of carryjax: each is imported only by its own
adapter module, so ``import carryjax`` never needs them. Install them from
``requirements-extras.lock`` (``make extras``; ``make bench`` installs gymnax and
gymnasium too).

The numpy adapters (Gymnasium, PettingZoo) check every action with ``check_action`` before
it reaches JAX: a wrong one raises ``ValueError``. The JAX adapters (gymnax, JaxMARL)
cannot check a traced value for free; their ``checked=True`` mode does, with
``jax.experimental.checkify`` (``carryjax.env.checked``), and docs/task.md says what an
unchecked out-of-range action does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from carryjax import env


def observation_bounds(params: env.EnvParams) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of every observation ``env.observation`` can return for ``params``.

    Each point (robots, target, obstacles) gets the range a robot can reach: the map in
    "clamp" mode, the three-map world box in "penalty" mode. The arithmetic is the
    observation's own, in float32, so a bound equals the observation at that cell.

    Returns:
      low, high: `[obs_dim]` float32.
    """
    hi_cell = np.array([params.nx - 1, params.ny - 1], np.float32)
    lo_cell = np.zeros(2, np.float32) if params.bounds == "clamp" else -hi_cell
    if params.bounds != "clamp":
        hi_cell = 2 * hi_cell
    scale = (
        np.array([params.width, params.height], np.float32)
        if params.scale_obs
        else np.ones(2, np.float32)
    )
    n_points = env.observation_size(params) // 2

    def to_obs(cells: np.ndarray) -> np.ndarray:
        xy = np.float32(params.cell) * cells
        if params.scale_obs:
            xy = xy / scale
        return np.tile(xy.astype(np.float32), n_points)

    return to_obs(lo_cell), to_obs(hi_cell)


def check_action(action: Any, n: int, agent: str | None = None) -> int:
    """``action`` as a Python int if it is an action of ``Discrete(n)``; else ``ValueError``.

    An action is an integer in ``[0, n)``: a Python ``int`` (an ``IntEnum`` too), a NumPy
    integer of any width, or a 0-d integer array (NumPy's or JAX's). Not an action: a
    ``bool`` (Python counts it an int, and Gymnasium's ``Discrete.contains`` accepts it,
    but ``True`` passed as an action is a flag passed by mistake), a float (``2.7``, and
    ``2.0`` too: nothing is rounded), a string, ``None``, an array of another shape.

    Args:
      action: the value to check.
      n: the number of actions.
      agent: the agent the action is for, named in the message (PettingZoo's robots).

    Returns:
      The action, a Python ``int`` in ``[0, n)``.

    Raises:
      ValueError: "action 99 is not in Discrete(25): expected an integer in [0, 25)"; a
        value of another type is shown with its type, "action 2.7 (float) is not in ...",
        and an agent's is "action 7 for robot_1 is not in Discrete(5): ...".
    """
    if type(action) is int:  # the common case first: this runs at every step
        value = action
    elif isinstance(action, np.integer) or (
        isinstance(action, int) and not isinstance(action, bool)
    ):
        value = int(action)
    elif getattr(action, "shape", None) == () and getattr(
        getattr(action, "dtype", None), "kind", None
    ) in ("i", "u"):
        value = int(action)
    else:
        raise ValueError(_not_an_action(f"{_show(action)} ({_type_name(action)})", n, agent))
    if not 0 <= value < n:
        raise ValueError(_not_an_action(str(value), n, agent))
    return value


def _not_an_action(shown: str, n: int, agent: str | None) -> str:
    who = f"action {shown}" if agent is None else f"action {shown} for {agent}"
    return f"{who} is not in Discrete({n}): expected an integer in [0, {n})"


def _show(value: Any) -> str:
    """A short text of any value: numbers as printed, others as repr, 40 characters at most."""
    array = hasattr(value, "shape") and hasattr(value, "dtype")  # NumPy's, JAX's
    text = str(value) if array else repr(value)
    text = " ".join(text.split())
    return text if len(text) <= 40 else text[:37] + "..."


def _type_name(value: Any) -> str:
    """``float``, ``str``, ``int8`` (a NumPy scalar's dtype), ``ndarray of shape (2,),
    dtype int64``, ``jax.Array of shape (), dtype float32``."""
    kind = type(value)
    if isinstance(value, np.generic):
        return kind.__name__
    name = "jax.Array" if kind.__module__.startswith("jax") else kind.__name__
    shape = getattr(value, "shape", None)
    if isinstance(shape, tuple) and hasattr(value, "dtype"):
        return f"{name} of shape {shape}, dtype {value.dtype}"
    return name
