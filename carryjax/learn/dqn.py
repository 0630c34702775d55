"""DQN 2015 pieces (paper Algorithm 1): TD loss, epsilon schedule, target copies.

Written for one example and vmapped by the caller, with rlax's time-indexed names:
``q_tm1`` are the values at the transition's first state, ``q_t`` the target network's
values at its second, ``discount_t`` is ``gamma`` or 0 when the episode terminated.
A truncated episode is not terminal, so it bootstraps (``discount_t = gamma``).

The factorised learners (``config.DQNConfig.learner``) have values per robot, ``q``
`[H, M]` (H robots of M moves each), and act with both robots at once:

- IQL: each robot its own TD error on the team reward, ``r_t + discount_t * max q_t[i]
  - q_tm1[i, a_tm1[i]]`` (``iql_td``), the other robot part of its environment;
- VDN: ``Q(s, a) = sum_i q[i, a_i]``, one TD error with the target on the sum of the
  per-robot maxima (``vdn_td``).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp

from carryjax.env import rng


def q_learning_td(
    q_tm1: jax.Array, a_tm1: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array
) -> jax.Array:
    """TD error ``r_t + discount_t * max_a q_t[a] - q_tm1[a_tm1]`` for one transition.

    Args:
      q_tm1: `[A]` online values at the first state.
      a_tm1: `[]` int action taken.
      r_t: `[]` reward.
      discount_t: `[]` 0 on termination, else gamma.
      q_t: `[A]` target-network values at the next state.

    Returns:
      `[]` TD error; the target is held fixed (no gradient through ``q_t``).
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [1, 0, 0, 0, 1])
    return _td_of_taken(q_tm1[a_tm1], r_t, discount_t, q_t)


def _td_of_taken(qa_tm1, r_t, discount_t, q_t):
    """``q_learning_td`` from the taken action's value ``qa_tm1 = q_tm1[a_tm1]``."""
    target = jax.lax.stop_gradient(r_t + discount_t * jnp.max(q_t))
    return target - qa_tm1


def squared_td_loss(
    q_tm1: jax.Array, a_tm1: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array
) -> jax.Array:
    """Mean squared TD error over a batch (the paper's loss ``(y - Q)^2``).

    Args:
      q_tm1, q_t: `[B, A]`; a_tm1, r_t, discount_t: `[B]`.

    Returns:
      `[]` mean of the squared TD errors.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [2, 1, 1, 1, 2])
    qa_tm1 = jnp.take_along_axis(q_tm1, a_tm1[:, None], axis=1)[:, 0]
    return squared_td_loss_of_taken(qa_tm1, r_t, discount_t, q_t)


def squared_td_loss_of_taken(
    qa_tm1: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array
) -> jax.Array:
    """``squared_td_loss`` from the online values of the taken actions alone,
    ``qa_tm1[i] = q_tm1[i, a_tm1[i]]`` (``QNetwork(obs, actions)``): the same bits.

    Args:
      qa_tm1, r_t, discount_t: `[B]`; q_t: `[B, A]`.

    Returns:
      `[]` mean of the squared TD errors.
    """
    chex.assert_rank([qa_tm1, r_t, discount_t, q_t], [1, 1, 1, 2])
    return jnp.mean(jax.vmap(_td_of_taken)(qa_tm1, r_t, discount_t, q_t) ** 2)


def epsilon(
    episode: jax.Array,
    budget: jax.Array,
    eps_start: jax.Array | float = 1.0,
    eps_end: jax.Array | float = 0.1,
    fraction: jax.Array | float = 0.1,
) -> jax.Array:
    """Exploration rate: ``eps_start -> eps_end`` linearly over ``fraction * budget`` episodes.

    Args:
      episode: `[]` episodes already finished in this stage.
      budget: `[]` the stage's episode budget.

    Returns:
      `[]` float32 epsilon (1.0, 0.55, 0.1, 0.1 at 0%, 5%, 10%, 50% with the defaults).
    """
    horizon = jnp.maximum(fraction * budget, 1e-9)
    progress = jnp.clip(episode / horizon, 0.0, 1.0)
    return (eps_start + progress * (eps_end - eps_start)).astype(jnp.float32)


def epsilon_greedy(key: chex.PRNGKey, q: jax.Array, eps: jax.Array) -> jax.Array:
    """`[]` int32 action: uniform with probability ``eps``, else ``argmax q`` (`q`: `[A]`).

    One ``carryjax.env.rng.bits`` call draws the three words it needs."""
    return rng.replace_uniformly(rng.bits(key, (3,)), eps, jnp.argmax(q), q.shape[-1])


def epsilon_greedy_heads(key: chex.PRNGKey, q: jax.Array, eps: jax.Array) -> jax.Array:
    """`[H]` int32 moves, each robot's on its own: uniform with probability ``eps``, else
    the argmax of its head (``q``: `[H, M]`). One ``carryjax.env.rng.bits`` call draws the
    three words each robot needs."""
    chex.assert_rank(q, 2)
    words = rng.bits(key, (q.shape[0], 3))
    greedy = jnp.argmax(q, axis=-1)
    return jax.vmap(rng.replace_uniformly, (0, None, 0, None))(words, eps, greedy, q.shape[-1])


def iql_td(
    q_tm1: jax.Array, a_tm1: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array
) -> jax.Array:
    """Independent Q-learning: each robot's TD error on the team reward.

    Args:
      q_tm1: `[H, M]` online values per robot at the first state.
      a_tm1: `[H]` int moves taken.
      r_t, discount_t: `[]` the team reward and discount.
      q_t: `[H, M]` target-network values per robot at the next state.

    Returns:
      `[H]` TD errors ``r_t + discount_t * max q_t[i] - q_tm1[i, a_tm1[i]]``.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [2, 1, 0, 0, 2])
    qa_tm1 = jnp.take_along_axis(q_tm1, a_tm1[:, None], axis=1)[:, 0]
    target = jax.lax.stop_gradient(r_t + discount_t * jnp.max(q_t, axis=-1))
    return target - qa_tm1


def vdn_td(
    q_tm1: jax.Array, a_tm1: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_t: jax.Array
) -> jax.Array:
    """Value decomposition: the TD error of ``Q(s, a) = sum_i q[i, a_i]``.

    Args: as ``iql_td``.

    Returns:
      `[]` ``r_t + discount_t * sum_i max q_t[i] - sum_i q_tm1[i, a_tm1[i]]``.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [2, 1, 0, 0, 2])
    qa_tm1 = jnp.take_along_axis(q_tm1, a_tm1[:, None], axis=1)[:, 0]
    target = jax.lax.stop_gradient(r_t + discount_t * jnp.sum(jnp.max(q_t, axis=-1)))
    return target - jnp.sum(qa_tm1)


def squared_factored_loss(
    learner: str,
    q_tm1: jax.Array,
    a_tm1: jax.Array,
    r_t: jax.Array,
    discount_t: jax.Array,
    q_t: jax.Array,
) -> jax.Array:
    """The batch loss of a factorised learner: the mean over the batch of the squared
    VDN TD error (``"vdn"``), or of the sum over robots of the squared IQL TD errors
    (``"iql"``: each robot its own DQN loss, the torso shared).

    Args:
      q_tm1, q_t: `[B, H, M]`; a_tm1: `[B, H]`; r_t, discount_t: `[B]`.

    Returns:
      `[]` the loss.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t], [3, 2, 1, 1, 3])
    if learner == "vdn":
        return jnp.mean(jax.vmap(vdn_td)(q_tm1, a_tm1, r_t, discount_t, q_t) ** 2)
    if learner == "iql":
        td = jax.vmap(iql_td)(q_tm1, a_tm1, r_t, discount_t, q_t)
        return jnp.mean(jnp.sum(td**2, axis=-1))
    raise ValueError(f"learner={learner!r} is not a factorised learner ('iql' or 'vdn')")


def factored_max_q(learner: str, q: jax.Array) -> jax.Array:
    """`[..., H, M] -> [...]` a factorised learner's estimate of ``V(s)``, compared with the
    exact V*: VDN's joint maximum ``sum_i max q[i]``; for IQL, where each robot's
    ``max q[i]`` estimates the team's value on its own, their mean."""
    per_robot = jnp.max(q, axis=-1)
    return jnp.sum(per_robot, -1) if learner == "vdn" else jnp.mean(per_robot, -1)


def periodic_target(online: Any, target: Any, updates: jax.Array, period: jax.Array) -> Any:
    """Hard copy ``target <- online`` when ``updates`` is a positive multiple of ``period``."""
    copy = (updates > 0) & (updates % period == 0)
    return jax.tree.map(lambda o, t: jnp.where(copy, o, t), online, target)
