"""Uniform floats and bounded integers from raw threefry words, one draw per function.

On CPU, XLA lowers each threefry call to a rolled while loop of about sixty small ops,
whatever the size of its output, and ``jax.random.randint`` makes three calls (a split
and two draws) where ``uniform`` makes one. A training step made 19 of them. Each
function of the step now draws every word it needs with one ``jax.random.bits`` call
and maps the words to numbers with JAX's own formulas:

    words = jax.random.bits(key, (2, batch), jnp.uint32)
    idx = rng.randint(words[0], words[1], size)              # minibatch indices
    action = rng.replace_uniformly(key, eps, greedy, n_actions)  # epsilon-greedy, slip

``uniform`` and ``randint`` return exactly what ``jax.random.uniform`` and
``jax.random.randint`` return when those draw the same words (tests/test_rng.py), so
the numbers have the distributions, and the bias, of JAX's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_ONE_BITS = np.array(1.0, np.float32).view(np.uint32)


def uniform(words: jax.Array) -> jax.Array:
    """float32 in ``[0, 1)`` from uint32 ``words`` (any shape), as ``jax.random.uniform``:
    the top 23 bits become the mantissa of a float in ``[1, 2)``, minus one."""
    mantissa = jax.lax.shift_right_logical(words, jnp.uint32(32 - 23))
    floats = jax.lax.bitcast_convert_type(mantissa | jnp.uint32(_ONE_BITS), jnp.float32) - 1.0
    return jnp.maximum(0.0, floats)


def randint(higher: jax.Array, lower: jax.Array, maxval: jax.Array | int) -> jax.Array:
    """int32 in ``[0, maxval)`` from two uint32 words per number, as ``jax.random.randint``
    with ``minval=0``: 64 random bits reduced modulo ``maxval`` (a span of 0 or less gives 0).

    Args:
      higher, lower: uint32 words of one shape; ``jax.random.randint`` draws ``higher``
        from the first key of ``split(key)`` and ``lower`` from the second.
      maxval: int32 bound, scalar or of the words' shape; may be traced.
    """
    maxval = jnp.asarray(maxval, jnp.int32)
    span = jnp.where(maxval <= 0, 1, maxval).astype(jnp.uint32)
    multiplier = jax.lax.rem(jnp.uint32(1 << 16), span)
    multiplier = jax.lax.rem(multiplier * multiplier, span)
    offset = jax.lax.rem(higher, span) * multiplier + jax.lax.rem(lower, span)
    return jax.lax.rem(offset, span).astype(jnp.int32)


def replace_uniformly(key: jax.Array, p: jax.Array | float, value: jax.Array, n: int) -> jax.Array:
    """`[]` int32: ``value``, replaced with probability ``p`` by an integer uniform in
    ``[0, n)``; one threefry call draws its three words (epsilon-greedy acting, slip)."""
    words = jax.random.bits(key, (3,), jnp.uint32)
    replaced = uniform(words[0]) < p
    return jnp.where(replaced, randint(words[1], words[2], n), jnp.asarray(value, jnp.int32))
