"""carryjax's environment steps per second under random actions."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from carryjax import env
from carryjax.bench import timing, workload


def make_env_rollout(
    params: env.EnvParams, n_episodes: int, n_steps: int, devices: Sequence[jax.Device]
) -> tuple[Callable, Any, Any]:
    """A jitted ``lax.scan`` of ``n_steps`` random-action ``step_autoreset`` calls over
    ``n_episodes`` episodes, the episodes split evenly over ``devices``.

    Returns:
      ``(rollout, keys, states)``: ``rollout(keys, states, params) -> (keys, states,
      reward_sums)``, keys `[n_devices, 2]`, state leaves `[n_episodes, ...]`, reward
      sums `[n_episodes]` (kept so that nothing is optimised away).
    """
    n_dev = len(devices)
    if n_episodes % n_dev:
        raise ValueError(f"n_episodes={n_episodes} is not a multiple of {n_dev} devices")
    n_actions = params.n_actions
    vstep = jax.vmap(env.step_autoreset, (0, 0, 0, None))

    def per_device(key, state, env_params):
        key = key[0]
        b = state.time.shape[0]

        def body(carry, _):
            key, state, total = carry
            key, action_key, step_key = jax.random.split(key, 3)
            actions = jax.random.randint(action_key, (b,), 0, n_actions, jnp.int32)
            _, state, reward, _, _, _ = vstep(
                jax.random.split(step_key, b), state, actions, env_params
            )
            return (key, state, total + reward), None

        init = (key, state, jnp.zeros(b, jnp.float32))
        (key, state, total), _ = jax.lax.scan(body, init, None, length=n_steps)
        return key[None], state, total

    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    spec = PartitionSpec("d")
    rollout = jax.jit(
        jax.shard_map(
            per_device,
            mesh=mesh,
            in_specs=(spec, spec, PartitionSpec()),
            out_specs=(spec, spec, spec),
            check_vma=False,  # independent episodes: nothing crosses devices
        ),
        donate_argnums=(0, 1),
    )
    _, state = env.reset(jax.random.PRNGKey(0), params)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_episodes, *x.shape)), state)
    sharding = NamedSharding(mesh, spec)
    states = jax.device_put(states, sharding)
    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(1), n_dev), sharding)
    return rollout, keys, states


def _time_rollout(
    params: env.EnvParams,
    n_episodes: int,
    devices: Sequence[jax.Device],
    sizes: workload.Sizes,
    repeats: int,
) -> dict[str, Any]:
    """Compile one rollout, warm it up, then steps/s over ``repeats`` repeats of calls
    that last at least ``sizes.env_seconds`` each."""
    n_steps = max(16, sizes.env_call_steps // n_episodes)
    rollout, keys, states = make_env_rollout(params, n_episodes, n_steps, devices)
    t0 = time.perf_counter()
    compiled = rollout.lower(keys, states, params).compile()
    compile_s = time.perf_counter() - t0
    keys, states, total = compiled(keys, states, params)  # warm-up
    total.block_until_ready()
    rates = []
    for _ in range(max(repeats, 1)):
        calls, t0 = 0, time.perf_counter()
        while True:
            keys, states, total = compiled(keys, states, params)
            total.block_until_ready()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= sizes.env_seconds:
                break
        rates.append(calls * n_steps * n_episodes / elapsed)
    return {
        "episodes": n_episodes,
        "devices": len(devices),
        "steps_per_call": n_steps * n_episodes,
        "compile_seconds": compile_s,
        "steps_per_s": timing.median(rates),
        "repeats": rates,
    }


def bench_env_steps(sizes: workload.Sizes, repeats: int) -> list[dict[str, Any]]:
    """Random-action environment steps per second for each episode count and device count."""
    params = env.make_task("hard")
    rows = []
    for n_dev in sizes.env_devices:
        devices = jax.devices()[:n_dev]
        if len(devices) < n_dev:
            continue
        for n_episodes in sizes.env_episodes:
            if n_episodes < n_dev:
                continue
            row = _time_rollout(params, n_episodes, devices, sizes, repeats)
            rows.append(row)
            timing.say(
                f"env  {n_episodes:>6} episodes  {n_dev} dev  {row['steps_per_s']:>14,.0f} steps/s"
                f"  (compile {row['compile_seconds']:.1f} s)"
            )
    return rows
