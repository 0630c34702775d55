"""Test session set-up: two host CPU devices (for sharding tests), hypothesis limits, and
the smoke sweep's results for the analysis tests."""

import os
from pathlib import Path

# Before jax is imported anywhere: expose both CPU cores as two JAX devices.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import pytest  # noqa: E402
import smoke  # noqa: E402
from hypothesis import settings  # noqa: E402

from carryjax.run import cache  # noqa: E402

# Compilation makes the first example slow; a deadline would only measure jit.
settings.register_profile("carryjax", deadline=None, max_examples=40, derandomize=True)
settings.load_profile("carryjax")


@pytest.fixture(scope="session", autouse=True)
def compile_cache() -> Path:
    """The project's persistent XLA cache (``carryjax.run.cache``, ``.cache/jax``) for the
    session and the CLI subprocesses it starts: most tests build programs of one tiny
    shape, so each program compiles once, and a second session compiles nothing."""
    from jax.experimental.compilation_cache import compilation_cache

    path = cache.enable(Path(__file__).resolve().parent.parent / cache.DEFAULT)
    compilation_cache.reset_cache()  # in case anything compiled before this fixture ran
    yield path


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> Path:
    """A copy of the smoke sweep's results for one test module (swept once a session)."""
    return smoke.run_smoke_sweep(tmp_path_factory.mktemp("smoke") / "runs")
