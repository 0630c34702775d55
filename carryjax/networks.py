"""The paper's Q-network (Sec. IV-E): an MLP from the observation to one value per action."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


@jax.custom_vjp
def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
    """``y + bias``, whose bias gradient is a pairwise sum written out in adds.

    XLA on CPU lowers a reduction over the batch axis (``g.sum(0)``, autodiff's bias
    gradient) with a loop order that depends on how many runs are vmapped on a device,
    so a run's weights would differ in their last bits between device layouts.
    Element-wise adds in a fixed pairwise order give the same bits at every vmap size
    (tests/test_reliability.py), and cost no more than the reduction (a dot with ones,
    also layout-independent, cost 5-13% of a training step).
    """
    return y + bias


def _add_bias_fwd(y, bias):
    return y + bias, None


def _add_bias_bwd(_, g):
    rows = g.reshape(-1, g.shape[-1])
    n = rows.shape[0]
    width = 1 << max(n - 1, 0).bit_length()  # zero rows up to a power of two
    rows = jnp.pad(rows, ((0, width - n), (0, 0)))
    while rows.shape[0] > 1:
        half = rows.shape[0] // 2
        rows = rows[:half] + rows[half:]
    return g, rows[0]


add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


class Dense(nn.Module):
    """``flax.linen.Dense`` (same parameters, initialisers and forward bits) with the
    bias added by ``add_bias``."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return add_bias(x @ kernel, bias)


class QNetwork(nn.Module):
    """MLP ``obs -> hidden... -> n_actions`` with ReLU (paper: widths 16 and 32).

    Call on one observation `[obs_dim]` or a batch `[..., obs_dim]`; returns
    `[..., n_actions]` action values.
    """

    n_actions: int
    hidden: Sequence[int] = (16, 32)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs
        for width in self.hidden:
            x = nn.relu(Dense(width)(x))
        return Dense(self.n_actions)(x)
