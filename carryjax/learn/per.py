"""Proportional prioritised experience replay (Schaul et al. 2016) on a pure-JAX sum tree.

Transition ``i`` is drawn with probability ``P(i) = p_i^alpha / sum_j p_j^alpha``, its
priority ``p_i = |TD error| + eps`` from the last time it was learned from; a new
transition gets the largest priority seen so far. The bias is corrected by importance
weights ``w_i = (N * P(i))^-beta / max_batch w``, ``beta`` annealed linearly to 1 over a
stage's episode budget (``beta_at``).

The sum tree is one flat float32 array of ``2 * L`` nodes (``L`` the power of two at or
above the capacity): node 1 is the root, node ``n`` has children ``2n`` and ``2n + 1``,
and leaf ``i`` is node ``L + i``, holding ``p_i^alpha``. Setting a batch of leaves and
drawing a batch both cost ``O(batch * log capacity)``. Parents are recomputed from their
children, never updated by differences, so float error does not accumulate.

    tree = init_tree(capacity)
    tree = set_leaves(tree, slots, values)     # values = priority ** alpha
    leaves = find(tree, u)                     # u in [0, total(tree))

Every function is pure and works under ``jax.jit`` and ``jax.vmap`` over runs. A small
pure-JAX tree rather than flashbax's: flashbax's prioritised buffer stores trajectories
in its own layout (an add-batch axis, sequences), while ours is a compact ring with a
success ring, so only the tree would be reused, and it is these few lines.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
from flax import struct

from carryjax.env import rng
from carryjax.learn import config


@struct.dataclass
class PERSpec:
    """PER's traced numbers (``config.DQNConfig.per_*``)."""

    alpha: jax.Array  # () float32 priority exponent
    beta: jax.Array  # () float32 importance-weight exponent at a stage's start
    eps: jax.Array  # () float32 added to |TD error|


class PERState(NamedTuple):
    """The sum tree and the largest priority seen; a pytree, vmappable over runs."""

    tree: jax.Array  # (2 * L,) float32 node sums; leaf i at L + i holds p_i^alpha
    max_priority: jax.Array  # () float32 largest leaf p^alpha so far (1 at first)


def spec_of(dqn: config.DQNConfig) -> PERSpec:
    return PERSpec(
        alpha=jnp.float32(dqn.per_alpha),
        beta=jnp.float32(dqn.per_beta),
        eps=jnp.float32(dqn.per_eps),
    )


def n_leaves(capacity: int) -> int:
    """``L``: the power of two at or above ``capacity``."""
    return 1 << max(int(capacity) - 1, 0).bit_length()


def init_tree(capacity: int) -> jax.Array:
    """`[2 L]` float32 zeros: an empty tree of ``capacity`` leaves."""
    return jnp.zeros(2 * n_leaves(capacity), jnp.float32)


def init(capacity: int) -> PERState:
    return PERState(tree=init_tree(capacity), max_priority=jnp.ones((), jnp.float32))


def total(tree: jax.Array) -> jax.Array:
    """`[]` the sum of all leaves (the root)."""
    return tree[1]


def leaves(tree: jax.Array) -> jax.Array:
    """`[L]` the leaf values."""
    return tree[tree.shape[0] // 2 :]


def set_leaves(tree: jax.Array, slots: jax.Array, values: jax.Array) -> jax.Array:
    """The tree with leaf ``slots[b]`` set to ``values[b]`` and every ancestor recomputed.

    Args:
      tree: `[2 L]` a sum tree.
      slots: `[B]` int leaf indices in ``[0, L)``; a repeated slot takes one of its values.
      values: `[B]` non-negative float32 leaf values.

    Returns:
      `[2 L]` the new tree; ``O(B log L)`` work.
    """
    chex.assert_rank([slots, values], 1)
    n = tree.shape[0] // 2
    nodes = slots.astype(jnp.int32) + n
    tree = tree.at[nodes].set(values.astype(jnp.float32))
    for _ in range(n.bit_length() - 1):  # one level up each time, to the root
        nodes = nodes // 2
        tree = tree.at[nodes].set(tree[2 * nodes] + tree[2 * nodes + 1])
    return tree


def find(tree: jax.Array, u: jax.Array) -> jax.Array:
    """`[B]` int32 the leaf whose prefix-sum interval holds each ``u`` (`[B]`, in
    ``[0, total)``): leaf ``i`` with ``sum_{j<i} v_j <= u < sum_{j<=i} v_j``."""
    n = tree.shape[0] // 2
    node = jnp.ones(u.shape, jnp.int32)
    for _ in range(n.bit_length() - 1):
        left = tree[2 * node]
        go_right = u >= left
        u = jnp.where(go_right, u - left, u)
        node = 2 * node + go_right.astype(jnp.int32)
    return node - n


def prefix(tree: jax.Array, n: jax.Array) -> jax.Array:
    """`[]` the sum of leaves ``[0, n)``, ``0 <= n <= L``; ``O(log L)``."""
    n_leaf = tree.shape[0] // 2
    node = jnp.minimum(n, n_leaf - 1).astype(jnp.int32) + n_leaf
    acc = jnp.where(n >= n_leaf, tree[node], 0.0)  # n = L: the last leaf too
    for _ in range(n_leaf.bit_length() - 1):
        acc = acc + jnp.where(node % 2 == 1, tree[node - 1], 0.0)  # a left sibling's sum
        node = node // 2
    return acc


def sample(
    state: PERState, key: chex.PRNGKey, size: jax.Array, batch_size: int
) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional draws: one from each of ``batch_size`` equal slices of
    the total priority.

    Args:
      state: the tree of a buffer holding ``size`` transitions (leaves ``[0, size)``;
        leaves at and past ``size``, stale after ``clear``, are never drawn).
      key: a PRNG key.
      size: `[]` int32 filled slots, > 0 for meaningful draws.

    Returns:
      ``(idx, prob)``: `[batch_size]` int32 slots in ``[0, size)`` and float32 ``P(i)``.
    """
    mass = prefix(state.tree, size)
    u = jnp.arange(batch_size, dtype=jnp.float32) + rng.uniform(rng.bits(key, (batch_size,)))
    u = u * (mass / batch_size)
    # float error at a slice's edge may step past the filled leaves: clamp into them
    idx = jnp.clip(find(state.tree, u), 0, jnp.maximum(size - 1, 0))
    prob = state.tree[idx + state.tree.shape[0] // 2] / jnp.maximum(mass, 1e-30)
    return idx, prob


def weights(prob: jax.Array, size: jax.Array, beta: jax.Array) -> jax.Array:
    """`[B]` importance weights ``(size * P(i))^-beta``, divided by their batch maximum."""
    n = jnp.maximum(size, 1).astype(jnp.float32)  # finite from an empty buffer too
    w = (n * jnp.maximum(prob, 1e-30)) ** (-beta)
    return w / jnp.max(w)


def beta_at(beta0: jax.Array, episode: jax.Array, budget: jax.Array) -> jax.Array:
    """`[]` beta annealed linearly from ``beta0`` to 1 over the stage's ``budget`` episodes."""
    progress = jnp.clip(episode / jnp.maximum(budget, 1), 0.0, 1.0)
    return (beta0 + progress * (1.0 - beta0)).astype(jnp.float32)


def add(state: PERState, slots: jax.Array) -> PERState:
    """New transitions at ``slots`` (`[B]`) get the largest priority seen so far."""
    values = jnp.full(slots.shape, state.max_priority)
    return state._replace(tree=set_leaves(state.tree, slots, values))


def update(
    state: PERState, idx: jax.Array, td: jax.Array, spec: PERSpec, do: jax.Array
) -> PERState:
    """Priorities ``|td| + eps`` at the learned-from slots ``idx`` (`[B]`), where ``do``."""
    chex.assert_rank(idx, 1, custom_message="per.update: idx (B,)")  # at trace time
    chex.assert_equal_shape([idx, td], custom_message="per.update: idx and td")
    chex.assert_shape(do, (), custom_message="per.update: do")
    priority = jnp.abs(td) + spec.eps
    # the old leaves where not ``do``: a select on B values, not on the whole tree
    old = state.tree[idx + state.tree.shape[0] // 2]
    values = jnp.where(do, priority**spec.alpha, old)
    highest = jnp.where(do, jnp.max(values), 0.0)
    return PERState(
        tree=set_leaves(state.tree, idx, values),
        max_priority=jnp.maximum(state.max_priority, highest),
    )


def clear(state: PERState) -> PERState:
    """The largest priority back to 1, in O(1): the stale leaves stay but lie at or past
    the emptied buffer's ``size``, where ``sample`` never draws (a ring refills from
    slot 0, overwriting them in order)."""
    return state._replace(max_priority=jnp.ones_like(state.max_priority))
