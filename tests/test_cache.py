"""Tests for ``carryjax.cache``: every compiled program lands in the project's folder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental.compilation_cache import compilation_cache

from carryjax import cache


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
