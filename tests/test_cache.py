"""Tests for ``carryjax.run.cache``: every compiled program lands in the project's folder
(the environment variable picks another), and the compiles JAX reports are counted by
thread."""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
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
