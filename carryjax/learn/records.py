"""What training records of each episode: the running sums of the episodes in flight, and
the names of the columns of ``TrainState.metrics`` and ``TrainState.constraints``.

    state = jax.jit(trainer.train)(key, spec)
    metrics_dict(np.asarray(state.metrics))["discounted_return"]   # [episode]
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from carryjax.env import optimal


@struct.dataclass
class Episodes:
    """Running sums of the episode in flight, one entry per parallel env."""

    ret: jax.Array  # (n_envs,) float32 undiscounted return
    disc_ret: jax.Array  # (n_envs,) float32 discounted return (paper's "reward sum")
    disc: jax.Array  # (n_envs,) float32 gamma^t
    length: jax.Array  # (n_envs,) int32
    sum_max_q: jax.Array  # (n_envs,) float32 sum over steps of max_a Q(s_t, a)
    sum_over: jax.Array  # (n_envs,) float32 sum of max_a Q(s_t, a) - V*(s_t)
    n_over: jax.Array  # (n_envs,) int32 steps where V*(s_t) is defined (on the map)


METRICS = (
    "discounted_return",  # paper's "discounted reward sum"
    "episode_return",
    "length",
    "success",
    "mean_max_q",  # paper's "average of maximum Q value"
    "mean_overestimation",  # mean of max_a Q(s, a) - V*(s): ours, from the exact solver
    "stage",
    "env_steps",  # environment steps of the run when the episode ended
)
# Per episode, beside METRICS in an array of their own (TrainState.constraints): the
# counts of optimal.CONSTRAINTS, from the cells after each step.
CONSTRAINTS = optimal.CONSTRAINTS


def fresh_episodes(n_envs: int) -> Episodes:
    zf = jnp.zeros(n_envs, jnp.float32)
    zi = jnp.zeros(n_envs, jnp.int32)
    return Episodes(zf, zf, jnp.ones(n_envs, jnp.float32), zi, zf, zf, zi)


def metrics_dict(metrics: np.ndarray) -> dict[str, np.ndarray]:
    """``TrainState.metrics`` `[..., episode, len(METRICS)]` as name -> `[..., episode]`."""
    return {name: metrics[..., i] for i, name in enumerate(METRICS)}


def constraints_dict(constraints: np.ndarray) -> dict[str, np.ndarray]:
    """``TrainState.constraints`` `[..., episode, len(CONSTRAINTS)]` as name -> `[..., episode]`."""
    return {name: constraints[..., i] for i, name in enumerate(CONSTRAINTS)}
