"""Test session set-up: two host CPU devices (for sharding tests) and hypothesis limits."""

import os

# Before jax is imported anywhere: expose both CPU cores as two JAX devices.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# Compilation makes the first example slow; a deadline would only measure jit.
settings.register_profile("carryjax", deadline=None, max_examples=40, derandomize=True)
settings.load_profile("carryjax")


@pytest.fixture(scope="session", autouse=True)
def _compilation_cache(tmp_path_factory):
    """One persistent XLA cache for the session: test files that build programs of the
    same shape (most use tiny configs of one shape) compile each program once."""
    jax.config.update("jax_compilation_cache_dir", str(tmp_path_factory.mktemp("jax_cache")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    from jax.experimental.compilation_cache import compilation_cache

    compilation_cache.reset_cache()  # in case anything compiled before this fixture ran
    yield
