"""Random words, uniform floats and bounded integers for the training step.

JAX's samplers cost the step twice on CPU. ``jax.random.randint`` makes three threefry
calls (a split and two draws) where ``uniform`` makes one, and XLA lowers each threefry
call on CPU to a rolled while loop of about sixty small ops that runs op by op, whatever
the size of its output.

So the trainer draws with this module (the environment's slip noise aside, see
``carryjax.env.carry._executed_action``). ``split`` and ``bits`` compute the very words of
``jax.random.split`` and ``jax.random.bits`` (threefry-2x32, JAX's default key layout)
as straight-line ``jax.numpy`` ops that XLA fuses into one loop over the words. Each
consumer draws every word it needs in one ``bits`` call and maps words to numbers with
JAX's own formulas:

    words = rng.bits(key, (2, batch))
    idx = rng.randint(words[0], words[1], size)                  # minibatch indices
    action = rng.replace_uniformly(rng.bits(key, (3,)), eps, greedy, n_actions)

``randint`` reduces words with ``urem``, an exact remainder by float32 reciprocal,
because XLA on CPU divides integers one lane at a time.

``uniform`` and ``randint`` return exactly what ``jax.random.uniform`` and
``jax.random.randint`` return when those draw the same words, and ``bits``/``split``
return exactly JAX's words (tests/test_rng.py), so the numbers have the distributions,
and the bias, of JAX's. Keys are raw ``uint32[2]`` keys (``jax.random.PRNGKey``) or
typed threefry keys; any other key, or ``jax_threefry_partitionable=False``, is handed
to ``jax.random`` itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_ONE_BITS = np.array(1.0, np.float32).view(np.uint32)
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))  # threefry-2x32's, as in JAX
_PARITY = np.uint32(0x1BD11BDA)


def threefry2x32(k1: jax.Array, k2: jax.Array, x1: jax.Array, x2: jax.Array):
    """The threefry-2x32 hash (20 rounds) of counter words ``x1, x2`` under the key
    ``k1, k2``, all uint32 and broadcastable; JAX's ``threefry2x32`` primitive, unrolled."""

    def rotate_left(x, d):
        return jax.lax.shift_left(x, np.uint32(d)) | jax.lax.shift_right_logical(
            x, np.uint32(32 - d)
        )

    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = x1 ^ rotate_left(x2, r)
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def _key_words(key: jax.Array) -> jax.Array | None:
    """``uint32[2]`` data of a raw or typed threefry key; None where JAX must draw."""
    if not jax.config.jax_threefry_partitionable:
        return None
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if str(jax.random.key_impl(key)) != "threefry2x32":
            return None
        key = jax.random.key_data(key)
    if key.shape != (2,) or key.dtype != jnp.uint32:
        raise ValueError(f"expected one uint32[2] PRNG key, got {key.dtype}{list(key.shape)}")
    return key


def _hash_iota(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    # JAX's counters for n < 2**32 words: a 64-bit iota, high word 0, low word 0..n-1.
    lower = jnp.arange(n, dtype=jnp.uint32)
    return threefry2x32(key[0], key[1], jnp.zeros_like(lower), lower)


def _once(words: jax.Array) -> jax.Array:
    # Integer ops are cheap to XLA, so it fuses the whole hash into each consumer of the
    # words and computes it again in every one; one array behind a barrier curbs that.
    return jax.lax.optimization_barrier(words)


def bits(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """uint32 words of ``shape``: exactly ``jax.random.bits(key, shape, jnp.uint32)``."""
    words = _key_words(key)
    if words is None:
        return jax.random.bits(key, shape, jnp.uint32)
    first, second = _hash_iota(words, int(np.prod(shape, dtype=np.int64)))
    return _once(first ^ second).reshape(shape)


def split(key: jax.Array, num: int = 2) -> jax.Array:
    """``num`` new keys: exactly ``jax.random.split(key, num)`` (same type as ``key``)."""
    words = _key_words(key)
    if words is None:
        return jax.random.split(key, num)
    new = _once(jnp.stack(_hash_iota(words, num), axis=-1))
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    return jax.random.wrap_key_data(new) if typed else new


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
    if isinstance(maxval, (int, np.integer)):
        span = np.uint32(max(int(maxval), 1))  # a constant: see ``urem``
    else:
        maxval = jnp.asarray(maxval, jnp.int32)
        span = jnp.where(maxval <= 0, 1, maxval).astype(jnp.uint32)
    multiplier = urem(jnp.uint32(1 << 16), span)
    multiplier = urem(multiplier * multiplier, span)
    offset = urem(higher, span) * multiplier + urem(lower, span)
    return urem(offset, span).astype(jnp.int32)


# Shrinks 1/d by more than the five float32 roundings of a quotient estimate (each at
# most 2**-24 relative), so that the estimate never exceeds the true quotient.
_UNDER = np.float32(1.0 - 2.0**-20)


def urem(x: jax.Array, d: jax.Array) -> jax.Array:
    """``x % d`` for uint32 ``x`` and ``d >= 1``: exactly ``jax.lax.rem``, without an
    integer division. XLA on CPU runs a uint32 ``rem`` one lane at a time, a scalar
    division each, and a minibatch's indices take three each.

    Twice ``r -= floor(r * (1/d)') * d``, with the float32 reciprocal shrunk by
    ``_UNDER``: the quotient estimate is never too large, so ``r`` stays in ``[0, x]``
    and no product wraps. The first pass leaves ``r < 2d + 5,400``, the second
    ``r < 2d``, and one conditional subtraction of ``d`` finishes (tests/test_rng.py:
    edge words, and divisors up to 2**32 - 1).

    A Python or numpy integer ``d`` goes to ``jax.lax.rem``: XLA divides by a constant
    with a multiply and shifts, cheaper still (the environment's slip draws divide by
    the action count so)."""
    x = jnp.asarray(x, jnp.uint32)
    if isinstance(d, (int, np.integer)):
        return jax.lax.rem(x, jnp.uint32(d))
    d = jnp.asarray(d, jnp.uint32)
    reciprocal = (1.0 / d.astype(jnp.float32)) * _UNDER

    def reduce(r):
        quotient = jnp.floor(r.astype(jnp.float32) * reciprocal).astype(jnp.uint32)
        return r - quotient * d

    r = reduce(reduce(x))
    return jnp.where(r >= d, r - d, r)


def replace_uniformly(
    words: jax.Array, p: jax.Array | float, value: jax.Array, n: int
) -> jax.Array:
    """`[]` int32: ``value``, replaced with probability ``p`` by an integer uniform in
    ``[0, n)``, from three uint32 ``words`` (epsilon-greedy acting, slip noise)."""
    replaced = uniform(words[0]) < p
    return jnp.where(replaced, randint(words[1], words[2], n), jnp.asarray(value, jnp.int32))
