"""Test session set-up: two host CPU devices (for sharding tests) and hypothesis limits."""

import os

# Before jax is imported anywhere: expose both CPU cores as two JAX devices.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

from hypothesis import settings  # noqa: E402

# Compilation makes the first example slow; a deadline would only measure jit.
settings.register_profile("carryjax", deadline=None, max_examples=40, derandomize=True)
settings.load_profile("carryjax")
