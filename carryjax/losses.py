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

from carryjax import buffer, dqn, env, networks
from carryjax.networks import QNetwork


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
    observe = jax.vmap(env.observation, (0, None))
    obs_tm1 = observe(batch.cells.astype(jnp.int32), env_params)
    qa_tm1 = network.apply(params, obs_tm1, batch.action.astype(jnp.int32))
    q_t = target_network.apply(
        target_params, observe(batch.next_cells.astype(jnp.int32), env_params)
    )
    discount_t = jnp.where(batch.terminated, 0.0, env_params.discount)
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
    observe = lambda c: jax.vmap(env.observation, (0, None))(c.astype(jnp.int32), env_params)
    q_tm1 = networks.split_heads(network.apply(params, observe(batch.cells)), network.heads)
    q_t = target_network.apply(target_params, observe(batch.next_cells))
    moves = jax.vmap(env.action_moves, (0, None))(batch.action.astype(jnp.int32), "joint")
    discount_t = jnp.where(batch.terminated, 0.0, env_params.discount)
    q_t = networks.split_heads(q_t, network.heads)
    return dqn.squared_factored_loss(learner, q_tm1, moves, batch.reward, discount_t, q_t)
