"""Tests for ``carryjax.rng``: from the same words, the same numbers as JAX's own samplers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import rng

KEYS = [jax.random.PRNGKey(seed) for seed in (0, 1, 12345)]


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("shape", [(), (7,), (3, 50)])
def test_uniform__equals_jax_random_uniform_on_the_same_words(key, shape):
    words = jax.random.bits(key, shape, jnp.uint32)
    got = rng.uniform(words)
    assert got.dtype == jnp.float32 and got.shape == shape
    np.testing.assert_array_equal(got, jax.random.uniform(key, shape))


def test_uniform__spans_zero_to_one_exclusive():
    words = jnp.array([0, 0xFFFFFFFF, 1 << 31], jnp.uint32)
    np.testing.assert_array_equal(rng.uniform(words), [0.0, 1.0 - 2.0**-23, 0.5])


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("maxval", [1, 2, 25, 1_000, 100_000, 2**31 - 1])
def test_randint__equals_jax_random_randint_on_the_same_words(key, maxval):
    # jax.random.randint splits its key: the first half's words are the higher bits.
    first, second = jax.random.split(key)
    shape = (64,)
    higher = jax.random.bits(first, shape, jnp.uint32)
    lower = jax.random.bits(second, shape, jnp.uint32)
    got = rng.randint(higher, lower, maxval)
    assert got.dtype == jnp.int32
    np.testing.assert_array_equal(got, jax.random.randint(key, shape, 0, maxval, jnp.int32))


def test_randint__traced_bounds_under_vmap_and_empty_range_gives_zero():
    words = jax.random.bits(jax.random.PRNGKey(3), (2, 4, 1_000), jnp.uint32)
    bounds = jnp.array([0, 1, 3, 7], jnp.int32)
    got = jax.jit(jax.vmap(rng.randint))(words[0], words[1], bounds)
    assert got.shape == (4, 1_000)
    np.testing.assert_array_equal(got[0], 0)  # maxval 0: JAX's randint returns minval
    np.testing.assert_array_equal(got[1], 0)
    for row, bound in zip(np.asarray(got[2:]), (3, 7), strict=True):
        assert set(np.unique(row)) == set(range(bound))


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_replace_uniformly__keeps_the_value_or_draws_from_its_own_words(key, p):
    keys = jax.random.split(key, 256)
    got = jax.vmap(rng.replace_uniformly, (0, None, None, None))(keys, p, jnp.int32(30), 25)
    words = jax.vmap(lambda k: jax.random.bits(k, (3,), jnp.uint32))(keys)
    replaced = np.asarray(rng.uniform(words[:, 0]) < p)
    drawn = rng.randint(words[:, 1], words[:, 2], 25)
    np.testing.assert_array_equal(got, np.where(replaced, drawn, 30))
    # 30 lies outside [0, 25): kept and drawn values cannot be confused.
    assert (got == 30).sum() == (~replaced).sum()
    expected_replaced = {0.0: (0, 0), 0.3: (1, 255), 1.0: (256, 256)}[p]
    assert expected_replaced[0] <= replaced.sum() <= expected_replaced[1]
