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
"""

from __future__ import annotations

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
