"""The learners' minibatch losses on stored transitions.

A transition stores lattice cells, not observations (``buffer.Transition``), so each loss
first observes the cells under the stage's ``env.EnvParams``, then computes DQN's TD
error (``td_loss``, the central learner, optionally importance-weighted for prioritised
replay) or the IQL / VDN error of a network with a head of 5 moves per robot
(``factored_td_loss``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from carryjax import env
from carryjax.learn import buffer, dqn, networks
from carryjax.learn.networks import QNetwork


def _observed(
    batch: buffer.Transition, env_params: env.EnvParams
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The minibatch's observations before and after, `[batch_size, obs]` each, and its
    discounts `[batch_size]` (0 where the transition terminated)."""
    observe = jax.vmap(env.observation, (0, None))
    obs_tm1 = observe(batch.cells.astype(jnp.int32), env_params)
    obs_t = observe(batch.next_cells.astype(jnp.int32), env_params)
    return obs_tm1, obs_t, jnp.where(batch.terminated, 0.0, env_params.discount)


def td_loss(
    network: QNetwork,
    target_network: QNetwork,
    params: Any,
    target_params: Any,
    batch: buffer.Transition,
    env_params: env.EnvParams,
    weights: jax.Array | None = None,
) -> Any:
    """`[]` mean squared TD error of a minibatch (``batch`` leaves `[batch_size, ...]`);
    with ``weights`` (`[batch_size]`), ``(mean of weights * td^2, td)``."""
    obs_tm1, obs_t, discount_t = _observed(batch, env_params)
    qa_tm1 = network.apply(params, obs_tm1, batch.action.astype(jnp.int32))
    q_t = target_network.apply(target_params, obs_t)
    if weights is None:
        return dqn.squared_td_loss_of_taken(qa_tm1, batch.reward, discount_t, q_t)
    td = jax.vmap(dqn._td_of_taken)(qa_tm1, batch.reward, discount_t, q_t)
    return jnp.mean(weights * td**2), td


def factored_td_loss(
    learner: str,
    network: QNetwork,
    target_network: QNetwork,
    params: Any,
    target_params: Any,
    batch: buffer.Transition,
    env_params: env.EnvParams,
) -> jax.Array:
    """`[]` the IQL or VDN loss of a minibatch (``dqn.squared_factored_loss``): the
    stored joint actions split into the robots' moves, the values into their heads."""
    obs_tm1, obs_t, discount_t = _observed(batch, env_params)
    q_tm1 = networks.split_heads(network.apply(params, obs_tm1), network.heads)
    q_t = target_network.apply(target_params, obs_t)
    moves = jax.vmap(env.action_moves, (0, None))(batch.action.astype(jnp.int32), "joint")
    q_t = networks.split_heads(q_t, network.heads)
    return dqn.squared_factored_loss(learner, q_tm1, moves, batch.reward, discount_t, q_t)
