"""Tests for ``carryjax.learn.networks``' factorised heads: ``split_heads``, ``joint_action`` and
``greedy`` (the paper's Q-network itself is tested in test_dqn.py)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

from carryjax import env
from carryjax.learn import networks


def test_split_heads__blocks_of_the_outputs_per_robot():
    q = jnp.arange(2 * 3 * 10, dtype=jnp.float32).reshape(2, 3, 10)
    heads = networks.split_heads(q, 2)
    chex.assert_shape(heads, (2, 3, 2, 5))
    np.testing.assert_array_equal(heads[..., 1, :], q[..., 5:])


def test_joint_action__is_the_envs_joint_index_of_both_moves():
    a1, a2 = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    moves = jnp.stack([a1.ravel(), a2.ravel()], axis=-1)
    joint = networks.joint_action(moves, env.N_MOVES)
    np.testing.assert_array_equal(joint, 5 * a1.ravel() + a2.ravel())
    back = jax.vmap(env.action_moves, (0, None))(joint, "joint")
    np.testing.assert_array_equal(back, moves)


def test_greedy__each_head_its_own_argmax_and_one_head_the_plain_argmax():
    q = jax.random.normal(jax.random.PRNGKey(0), (7, 10))
    got = networks.greedy(q, heads=2)
    want = 5 * jnp.argmax(q[:, :5], -1) + jnp.argmax(q[:, 5:], -1)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(networks.greedy(q), jnp.argmax(q, -1))


def test_q_network__two_heads_have_the_one_head_parameters_of_ten_outputs():
    obs = jnp.zeros((3, 10))
    factored = networks.QNetwork(n_actions=10, heads=2)
    plain = networks.QNetwork(n_actions=10)
    p1 = factored.init(jax.random.PRNGKey(1), obs)
    p2 = plain.init(jax.random.PRNGKey(1), obs)
    chex.assert_trees_all_equal(p1, p2)
    chex.assert_shape(factored.apply(p1, obs), (3, 10))
