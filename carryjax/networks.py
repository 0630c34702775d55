"""The paper's Q-network (Sec. IV-E): an MLP from the observation to one value per action."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax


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
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.n_actions)(x)
