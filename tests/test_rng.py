"""Tests for ``carryjax.env.rng``: from the same words, the same numbers as JAX's own samplers."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax.env import rng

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
@pytest.mark.parametrize("bound", [int, jnp.int32], ids=["constant", "array"])
def test_randint__equals_jax_random_randint_on_the_same_words(key, maxval, bound):
    # jax.random.randint splits its key: the first half's words are the higher bits.
    # A constant bound divides with lax.rem, an array bound with urem.
    first, second = jax.random.split(key)
    shape = (64,)
    higher = jax.random.bits(first, shape, jnp.uint32)
    lower = jax.random.bits(second, shape, jnp.uint32)
    got = rng.randint(higher, lower, bound(maxval))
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


def _urem_cases() -> tuple[np.ndarray, np.ndarray]:
    """Words and divisors where a quotient estimate is likeliest off: every divisor
    below 3,000, powers of two and their neighbours, random ones up to 2**32 - 1; words
    at 0 and 2**32 - 1, at multiples of the divisor and just below them."""
    gen = np.random.default_rng(7)
    powers = 2 ** np.arange(33, dtype=np.uint64)
    divisors = np.unique(
        np.concatenate(
            [np.arange(1, 3_000), powers, powers - 1, powers + 1, gen.integers(1, 2**32, 4_000)]
        )
    )
    divisors = divisors[(divisors >= 1) & (divisors < 2**32)][:, None]
    top = (2**32 - 1) // divisors  # the largest quotient a word can have
    edges = np.array([0, 1, 2**24 + 1, 2**31, 2**32 - 1], np.uint64)
    words = np.concatenate(
        [
            gen.integers(0, 2**32, (len(divisors), 64), dtype=np.uint64),
            np.broadcast_to(edges, (len(divisors), len(edges))),
            top * divisors,
            top * divisors - 1,
            np.minimum(top * divisors + divisors - 1, 2**32 - 1),
            gen.integers(0, top + 1, (len(divisors), 8)) * divisors,
        ],
        axis=1,
    )
    return words.astype(np.uint32), divisors.astype(np.uint32)


def test_urem__equals_the_integer_remainder_for_all_uint32_divisors():
    words, divisors = _urem_cases()
    got = jax.jit(rng.urem)(words, divisors)
    assert got.dtype == jnp.uint32
    np.testing.assert_array_equal(got, words % divisors)


def test_urem__scalar_divisor_under_vmap_equals_lax_rem():
    words = jax.random.bits(jax.random.PRNGKey(4), (3, 512), jnp.uint32)
    divisors = jnp.array([1, 1_000, 99_999], jnp.uint32)
    got = jax.vmap(rng.urem)(words, divisors)
    np.testing.assert_array_equal(got, jax.lax.rem(words, divisors[:, None]))


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_replace_uniformly__keeps_the_value_or_draws_from_its_own_words(key, p):
    keys = jax.random.split(key, 256)
    words = jax.vmap(lambda k: jax.random.bits(k, (3,), jnp.uint32))(keys)
    got = jax.vmap(rng.replace_uniformly, (0, None, None, None))(words, p, jnp.int32(30), 25)
    replaced = np.asarray(rng.uniform(words[:, 0]) < p)
    drawn = rng.randint(words[:, 1], words[:, 2], 25)
    np.testing.assert_array_equal(got, np.where(replaced, drawn, 30))
    # 30 lies outside [0, 25): kept and drawn values cannot be confused.
    assert (got == 30).sum() == (~replaced).sum()
    expected_replaced = {0.0: (0, 0), 0.3: (1, 255), 1.0: (256, 256)}[p]
    assert expected_replaced[0] <= replaced.sum() <= expected_replaced[1]


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("shape", [(), (1,), (3,), (2, 51), (7, 5), (4_097,)])
def test_bits__equals_jax_random_bits(key, shape):
    got = jax.jit(rng.bits, static_argnums=1)(key, shape)
    assert got.dtype == jnp.uint32 and got.shape == shape
    np.testing.assert_array_equal(got, jax.random.bits(key, shape, jnp.uint32))


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize("num", [1, 2, 4, 7])
def test_split__equals_jax_random_split(key, num):
    got = jax.jit(rng.split, static_argnums=1)(key, num)
    assert got.dtype == jnp.uint32 and got.shape == (num, 2)
    np.testing.assert_array_equal(got, jax.random.split(key, num))


@pytest.mark.slow
def test_bits_and_split__vmapped_over_keys_and_typed_keys_match_jax():
    keys = jax.random.split(jax.random.PRNGKey(9), 16)
    np.testing.assert_array_equal(
        jax.jit(jax.vmap(lambda k: rng.bits(k, (2, 51))))(keys),
        jax.vmap(lambda k: jax.random.bits(k, (2, 51), jnp.uint32))(keys),
    )
    np.testing.assert_array_equal(
        jax.vmap(lambda k: rng.split(k, 4))(keys), jax.vmap(lambda k: jax.random.split(k, 4))(keys)
    )
    typed = jax.random.key(5)
    np.testing.assert_array_equal(rng.bits(typed, (6,)), jax.random.bits(typed, (6,), jnp.uint32))
    np.testing.assert_array_equal(
        jax.random.key_data(rng.split(typed, 3)), jax.random.key_data(jax.random.split(typed, 3))
    )


def test_bits__other_key_impls_and_layouts_are_left_to_jax():
    philox = jax.random.key(5, impl="philox4x32")
    np.testing.assert_array_equal(rng.bits(philox, (6,)), jax.random.bits(philox, (6,), jnp.uint32))
    with pytest.raises(ValueError, match="one uint32\\[2\\] PRNG key"):
        rng.bits(jnp.zeros((3,), jnp.uint32), (2,))
    key = KEYS[1]
    with jax.threefry_partitionable(False):
        np.testing.assert_array_equal(rng.bits(key, (5,)), jax.random.bits(key, (5,), jnp.uint32))


def test_threefry2x32__known_answer():
    # The Threefry-2x32 (20 rounds) test vector of Salmon et al., as in JAX's own tests.
    k = np.uint32(0x13198A2E), np.uint32(0x03707344)
    x = np.uint32(0x243F6A88), np.uint32(0x85A308D3)
    got = rng.threefry2x32(*map(jnp.asarray, (*k, *x)))
    assert [int(w) for w in got] == [0xC4923A9C, 0x483DF7A0]
