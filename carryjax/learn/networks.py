"""The paper's Q-network (Sec. IV-E): an MLP from the observation to one value per action.

A factorised network (``heads=2``: the IQL and VDN learners) has the same MLP torso and
one block of outputs per robot, `[..., 2 * 5]`; ``split_heads`` reshapes them to
`[..., 2, 5]` and ``greedy`` turns any network's outputs into the env's action index
(``5 * a1 + a2`` for two heads: each robot's best move, both at once).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def _pairwise_sum(rows: jax.Array) -> jax.Array:
    """Sum over the leading axis in a fixed pairwise order of element-wise adds.

    XLA on CPU lowers a reduction over the batch axis (``g.sum(0)``) with a loop order
    that depends on how many runs are vmapped on a device, so a run's weights would
    differ in their last bits between device layouts; element-wise adds in a fixed order
    give the same bits at every vmap size (tests/test_reliability.py).

    The order is that of the rows padded with zero rows to a power of two and halved
    until one is left, without the padding: at each level the rows above the largest
    power of two below ``n`` are added to the first rows, and the others pass up as
    they are (``x + 0`` is ``x``, but for the sign of a zero, which Adam's moments do
    not keep: the same weights as summing a padded copy, without making the copy)."""
    while rows.shape[0] > 1:
        n = rows.shape[0]
        half = 1 << ((n - 1).bit_length() - 1)  # the largest power of two below n
        rows = jnp.concatenate([rows[: n - half] + rows[half:], rows[n - half : half]])
    return rows[0]


@jax.custom_vjp
def dense(x: jax.Array, kernel: jax.Array, bias: jax.Array) -> jax.Array:
    """``x @ kernel + bias`` (flax's Dense, same bits forward) with a hand-written VJP.

    The backward pass hands XLA its products in the plain ``[m, k] @ [k, n]`` form, the
    transposes made explicit (an optimisation barrier keeps XLA from folding them back
    into the dot): autodiff's ``x^T g`` contracts both operands over their major axis,
    which XLA on CPU lowers to a loop of small Eigen products, slower at the paper's
    sizes. The bias gradient is a pairwise sum (``_pairwise_sum``).
    """
    return x @ kernel + bias


def _dense_fwd(x, kernel, bias):
    return dense(x, kernel, bias), (x, kernel)


def _dense_bwd(res, g):
    x, kernel = res
    (kernel_t,) = jax.lax.optimization_barrier((kernel.T,))
    return g @ kernel_t, *_weight_grads(x, g)


def _weight_grads(x, g):
    """The kernel and bias gradients of ``dense`` for rows ``x`` and cotangents ``g``."""
    rows_x = x.reshape(-1, x.shape[-1])
    rows_g = g.reshape(-1, g.shape[-1])
    (rows_x_t,) = jax.lax.optimization_barrier((rows_x.T,))
    return rows_x_t @ rows_g, _pairwise_sum(rows_g)


dense.defvjp(_dense_fwd, _dense_bwd)


@jax.custom_vjp
def dense_taken(x: jax.Array, kernel: jax.Array, bias: jax.Array, columns: jax.Array) -> jax.Array:
    """``(x @ kernel + bias)[i, columns[i]]``: one output per row `[M, K] -> [M]`, with
    ``dense``'s bits forward and backward and one product fewer in the backward pass.

    The cotangent of a column gather is one-hot in each row, so ``dense``'s input
    gradient ``g @ kernel.T`` sums one product and zeros: it is the gathered column
    ``g[i] * kernel[:, columns[i]]``, bit for bit, at no product's cost. The kernel
    gradient stays ``dense``'s product (its sums over rows round as the product's do),
    the bias gradient ``dense``'s pairwise sum.
    """
    return jnp.take_along_axis(dense(x, kernel, bias), columns[:, None], axis=1)[:, 0]


def _dense_taken_fwd(x, kernel, bias, columns):
    return dense_taken(x, kernel, bias, columns), (x, kernel, columns)


def _dense_taken_bwd(res, g):
    x, kernel, columns = res
    rows = jnp.arange(x.shape[0])
    g_out = jnp.zeros((x.shape[0], kernel.shape[1]), g.dtype).at[rows, columns].set(g)
    d_x = g[:, None] * kernel.T[columns]
    return d_x, *_weight_grads(x, g_out), None


dense_taken.defvjp(_dense_taken_fwd, _dense_taken_bwd)


@jax.custom_jvp
def opaque_relu(x: jax.Array) -> jax.Array:
    """``jax.nn.relu`` (same values, same gradient) against a zero that XLA cannot see
    is constant, for a forward pass without a gradient (the TD target's).

    XLA hands such a pass to YNNPACK as one fusion and materialises each zero operand as
    a tensor, written afresh every step; an opaque scalar zero is passed as it is. The
    online network, whose ReLUs XLA fuses itself, keeps ``nn.relu``."""
    return jnp.maximum(x, jax.lax.optimization_barrier(jnp.zeros((), x.dtype)))


opaque_relu.defjvps(lambda g, ans, x: jax.lax.select(x > 0, g, jnp.zeros_like(g)))


class Dense(nn.Module):
    """``flax.linen.Dense`` (same parameters, initialisers and forward bits) computed by
    ``dense``, whose gradient is layout-independent and faster on CPU."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array, columns: jax.Array | None = None) -> jax.Array:
        """`[..., K] -> [..., features]`; with integer ``columns`` `[...]`, only those
        outputs `[...]` (``dense_taken``: the same bits, a cheaper gradient)."""
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        if columns is None:
            return dense(x, kernel, bias)
        rows = x.reshape(-1, x.shape[-1])
        taken = dense_taken(rows, kernel, bias, columns.reshape(-1).astype(jnp.int32))
        return taken.reshape(columns.shape)


class QNetwork(nn.Module):
    """MLP ``obs -> hidden... -> n_actions`` with ReLU (paper: widths 16 and 32);
    ``activation`` may be any function with ``nn.relu``'s values (``opaque_relu``).
    ``heads`` > 1 reads the outputs as that many equal blocks, one per robot (the torso
    and the output layer are the same; ``split_heads``, ``greedy``).

    Call on one observation `[obs_dim]` or a batch `[..., obs_dim]`; returns
    `[..., n_actions]` action values, or with ``actions`` `[...]` the value of each
    observation's action `[...]`: the same bits as indexing the full values, and the
    gradient a TD loss needs at a lower cost (``dense_taken``).
    """

    n_actions: int
    hidden: Sequence[int] = (16, 32)
    activation: Callable[[jax.Array], jax.Array] = nn.relu
    heads: int = 1

    @nn.compact
    def __call__(self, obs: jax.Array, actions: jax.Array | None = None) -> jax.Array:
        x = obs
        for width in self.hidden:
            x = self.activation(Dense(width)(x))
        return Dense(self.n_actions)(x, actions)


def split_heads(q: jax.Array, heads: int) -> jax.Array:
    """`[..., heads * M] -> [..., heads, M]`: a factorised network's values per robot."""
    return q.reshape(*q.shape[:-1], heads, q.shape[-1] // heads)


def joint_action(moves: jax.Array, n_moves: int) -> jax.Array:
    """`[..., H]` per-robot moves -> `[...]` int32 joint index ``sum_i moves[i] * M^(H-1-i)``
    (``5 * a1 + a2`` for two robots of ``n_moves = 5``: the env's joint action)."""
    heads = moves.shape[-1]
    weights = jnp.asarray([n_moves ** (heads - 1 - i) for i in range(heads)], jnp.int32)
    return jnp.sum(moves.astype(jnp.int32) * weights, axis=-1)


def greedy(q: jax.Array, heads: int = 1) -> jax.Array:
    """`[..., A] -> [...]` int32 greedy action: the argmax of one head; with several heads
    each head's argmax, combined by ``joint_action``."""
    if heads == 1:
        return jnp.argmax(q, axis=-1).astype(jnp.int32)
    per_head = split_heads(q, heads)
    return joint_action(jnp.argmax(per_head, axis=-1), per_head.shape[-1])
