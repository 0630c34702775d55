"""Tests for ``carryjax.run.cache``: every compiled program lands in the project's folder, a
program lowered once runs from its exported form with the same bits, and a kept result
is read back instead of computed again, and the compiles JAX reports are counted by thread."""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

from carryjax.learn import config
from carryjax.run import cache, fit


def test_enable__a_tiny_quick_program_is_written_to_the_folder(tmp_path, compile_cache):
    folder = tmp_path / "cache"
    try:
        assert cache.enable(folder) == folder.resolve()
        compilation_cache.reset_cache()
        jax.jit(lambda x: x * 3.0 + 1.0).lower(jnp.ones(7)).compile()
        assert any(folder.iterdir()), "the compiled program was not cached"
    finally:
        cache.enable(compile_cache)  # the session's cache again
        compilation_cache.reset_cache()


def test_enable__the_environment_variable_picks_the_folder(tmp_path, monkeypatch, compile_cache):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "elsewhere"))
    try:
        assert cache.enable() == (tmp_path / "elsewhere").resolve()
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()


def _fit():
    cfg = config.apply_overrides(
        config.TrainConfig(schedule="easy"),
        ["dqn.capacity=500", "dqn.learning_starts=20", "chunk_steps=100", "easy.max_steps=50",
         "easy.episodes=6"],
    )  # fmt: skip
    return fit.fit([cfg, cfg], [0, 1], max_episodes=8, progress=False)


@pytest.mark.slow
def test_compiled__programs_from_their_exported_form_give_the_bits_of_a_direct_lowering(
    tmp_path, monkeypatch, compile_cache
):
    folder = tmp_path / "cache"
    computed = []  # each fit's run inputs computed (not read back from kept/)
    run_inputs = fit._run_inputs
    monkeypatch.setattr(fit, "_run_inputs", lambda *a: computed.append(1) or run_inputs(*a))
    try:
        cache.enable(folder)
        compilation_cache.reset_cache()
        first = _fit()  # lowers its programs and keeps them under lowered/
        assert list((folder / "lowered").glob("*.jaxexport")), "no lowered program kept"
        counts = [len(computed)]

        def no_lowering(*args, **kwargs):
            raise AssertionError("a program was lowered again")

        with monkeypatch.context() as patched:
            patched.setattr(jax.export, "export", no_lowering)
            second = _fit()
        counts.append(len(computed))
        jax.config.update("jax_compilation_cache_dir", None)  # the cache off: lowered directly
        direct = _fit()
        counts.append(len(computed))
    finally:
        cache.enable(compile_cache)  # the session's cache again
        compilation_cache.reset_cache()
    assert counts == [1, 1, 2], "run inputs: computed, read back, computed with the cache off"
    for other in (second, direct):
        for name in first.metrics:
            np.testing.assert_array_equal(first.metrics[name], other.metrics[name], name)
        for a, b in zip(jax.tree.leaves(first.params), jax.tree.leaves(other.params), strict=True):
            np.testing.assert_array_equal(a, b)


def test_compiled__another_key_is_another_program(tmp_path, compile_cache):
    folder = tmp_path / "cache"
    try:
        cache.enable(folder)
        double = jax.jit(lambda x, k: x * k, donate_argnums=0)
        args = (jnp.ones(3), jnp.float32(2.0))
        np.testing.assert_array_equal(cache.compiled(double, args, key="a")(*args), 2.0)
        cache.compiled(double, args, key="b")
        cache.compiled(double, args, key="a")
        assert len(list((folder / "lowered").glob("*.jaxexport"))) == 2
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()


def test_compiled__a_program_not_donating_returns_its_own_structure_from_the_file(
    tmp_path, monkeypatch, compile_cache
):
    folder = tmp_path / "cache"
    stats = jax.jit(lambda x, k: {"sum": jnp.sum(x) * k, "max": jnp.max(x)})
    x, k = jnp.arange(4.0), jnp.float32(3.0)
    try:
        cache.enable(folder)
        first = cache.compiled(stats, (x, k), key="stats", donate=False)(x, k)

        def no_lowering(*args, **kwargs):
            raise AssertionError("the program was lowered again")

        monkeypatch.setattr(jax.export, "export", no_lowering)
        again = cache.compiled(stats, (x, k), key="stats", donate=False)(x, k)
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()
    assert first == {"sum": 18.0, "max": 3.0}
    assert sorted(again) == ["max", "sum"]
    assert (float(again["sum"]), float(again["max"])) == (18.0, 3.0)
    np.testing.assert_array_equal(x, [0.0, 1.0, 2.0, 3.0])  # not donated: still readable


def test_kept__computed_once_then_read_back_by_key(tmp_path, compile_cache):
    calls = []

    def make(value):
        def run():
            calls.append(value)
            return {"v": np.full(3, value, np.float32), "n": value}

        return run

    folder = tmp_path / "cache"
    try:
        cache.enable(folder)
        first = cache.kept("a", make(1.5))
        again = cache.kept("a", make(99.0))  # the same key: read back, not computed
        other = cache.kept("b", make(2.0))
        jax.config.update("jax_compilation_cache_dir", None)  # the cache off: always computed
        off = [cache.kept("a", make(7.0)), cache.kept("a", make(8.0))]
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()
    assert calls == [1.5, 2.0, 7.0, 8.0]
    np.testing.assert_array_equal(again["v"], first["v"])
    assert again["n"] == 1.5 and other["n"] == 2.0 and [o["n"] for o in off] == [7.0, 8.0]
    assert len(list((folder / "kept").glob("*.pkl"))) == 2


def test_compile_time__counts_this_threads_compiles_inside_the_block_only():
    x = jnp.ones(3)
    with cache.CompileTime() as compiling:
        jax.block_until_ready(jax.jit(lambda v: v * 3.0 + 1.0)(x))
    inside = compiling.seconds
    assert inside > 0
    jax.block_until_ready(jax.jit(lambda v: v * 5.0 - 2.0)(x))  # after the block
    assert compiling.seconds == inside
    with cache.CompileTime() as elsewhere:  # a compile in another thread
        thread = threading.Thread(target=lambda: jax.jit(lambda v: v - 7.0)(x).block_until_ready())
        thread.start()
        thread.join()
    assert elsewhere.seconds == 0.0
