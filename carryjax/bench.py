"""Benchmark: carryjax beside the systems a researcher would use instead (issue 5).

    python -m carryjax.bench            # full run, about 10 minutes on 2 cores
    python -m carryjax.bench --quick    # tiny sizes, for a smoke test
    python -m carryjax.bench --no-peers # carryjax only

Measured in one run, on the paper's settings (MLP 16 -> 32, batch 50, one update per
environment step, one env per run, hard task):

- environment steps per second under random actions, ``env.step_autoreset`` vmapped
  over 1 / 1,024 / 16,384 episodes, on one and on two host devices;
- training updates per second of ``train.fit`` for 1, 8 and 32 seeds on one and two
  host devices, with the compile time apart from the run time;
- the same training workload in rejax (DQN, through ``carryjax.compat.gymnax``), in
  Stable-Baselines3 (DQN, through ``carryjax.compat.gymnasium``, one process per core)
  and in a plain sequential numpy DQN loop, each peer in its own process;
- the ratios carryjax / peer, the FLOPs of one update against the machine's measured
  peak (a large float32 matmul), and peak resident memory;
- the update's matrix products alone (``measure_products``: the compiled step's 13
  products, at its shapes, on a tile of runs on every device): the rate a fit would
  reach if all else in a step were free, and the fraction of it the best fit reaches.

Fixed work per run: every training workload runs ``steps`` environment steps in
episodes of ``EPISODE_STEPS`` (the hard task's start, target period and network, a
shorter step limit), so every system does the same number of updates. carryjax's runs
act uniformly at random (epsilon 1 throughout): its lockstep step computes the greedy
action and the update in every step anyway, so this costs the same as the paper's
schedule, and no run reaches the target early and leaves its batch waiting. The peers
keep the paper's schedule (1.0 -> 0.1 over the first 10% of steps); that only saves
them forward passes. Rates are updates / wall time of the whole ``steps``-step loop
(the first ``learning_starts`` steps store transitions without an update), the same
definition for every system. Medians over repeats.

Results go to ``figures/bench.json`` (atomic) and a bar chart ``figures/bench.png``.
"""

from __future__ import annotations

import os
import sys

if __name__ == "__main__" and "--worker" not in sys.argv[1:]:
    # Before jax starts: both CPU cores as two devices (a worker, one peer process,
    # keeps jax's default single device). Other XLA flags the caller set are kept.
    os.environ["XLA_FLAGS"] = " ".join(
        [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
        + ["--xla_force_host_platform_device_count=2"]
    )

import argparse
import dataclasses
import importlib.metadata
import json
import platform
import resource
import shutil
import statistics
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from carryjax import config as C
from carryjax import env as E
from carryjax import io

EPISODE_STEPS = 50  # step limit of a benchmark episode (hard task's start and target)
# The paper's settings, from the defaults every peer is measured against (config.py).
_DQN, _ENV = C.DQNConfig(), C.EnvConfig()
OBS_DIM = 2 * (3 + len(_ENV.obstacles))
N_ACTIONS = E.num_actions(_ENV.action_set)
HIDDEN = _DQN.hidden
BATCH = _DQN.batch_size
CAPACITY = _DQN.capacity
LEARNING_STARTS = _DQN.learning_starts
TARGET_PERIOD = C.HARD.target_period
LR = _DQN.lr
GAMMA = _ENV.discount
EPS_START, EPS_END, EPS_FRACTION = _DQN.eps_start, _DQN.eps_end, _DQN.eps_fraction
SCHEMA = 1


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much to measure. ``FULL`` is ``make bench``; ``QUICK`` is a smoke test."""

    env_episodes: tuple[int, ...] = (1, 1_024, 16_384)
    env_devices: tuple[int, ...] = (1, 2)
    env_call_steps: int = 2**20  # env steps (episodes x scan length) per jitted call
    env_seconds: float = 1.0  # per repeat
    seeds: tuple[int, ...] = (1, 8, 32)
    devices: tuple[int, ...] = (1, 2)
    calibration_steps: int = 3_000  # per run, first (cold-compile) fit of a config
    train_seconds: float = 3.0  # target length of a timed fit
    min_steps: int = 5_000  # per run: updates are >= 80% of the steps
    max_steps: int = 100_000  # per run
    repeats: int = 3  # timed fits after the calibration fit (0: report the calibration)
    peak_n: int = 4_096  # square matmul for the machine's peak
    floor_steps: int = 5_000  # per timed call of the matrix products alone
    floor_repeats: int = 5
    peer_steps: int = 5_000
    peer_repeats: int = 3
    rejax_seeds_per_process: int = 4
    rejax_vmap_repeats: int = 3
    peer_timeout: float = 900.0


FULL = Sizes()
QUICK = Sizes(
    env_episodes=(1_024,),
    env_devices=(1,),
    env_call_steps=2**12,
    env_seconds=0.1,
    seeds=(2,),
    devices=(2,),
    calibration_steps=1_500,
    train_seconds=0.5,
    min_steps=1_500,
    max_steps=1_500,
    repeats=0,
    peak_n=256,
    floor_steps=20,
    floor_repeats=1,
    peer_steps=1_500,
    peer_repeats=1,
    rejax_seeds_per_process=2,
    rejax_vmap_repeats=1,
    peer_timeout=300.0,
)


# --------------------------------------------------------------------------- helpers


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB.

    Linux's ``VmHWM``, which starts afresh at ``exec``; ``getrusage``'s ``ru_maxrss``
    does not (a child started by ``subprocess`` inherits the high-water mark of the
    parent it was forked from), so it serves only where ``/proc`` is missing.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def _nanmax(values: Sequence[float]) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return max(finite) if finite else float("nan")


def _json_clean(obj: Any) -> Any:
    """``obj`` with every non-finite float as ``None``: strict JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: _json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_clean(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def _versions(names: Sequence[str]) -> dict[str, str]:
    found = {}
    for name in names:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return found


CORE_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "numpy")
PEER_PACKAGES = ("rejax", "gymnax", "distrax", "gymnasium", "stable-baselines3", "torch")


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, Python, package versions, JAX devices, git commit."""
    from carryjax.sweep import cpu_model

    cpu = cpu_model()
    mem_gib = float("nan")
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem_gib = int(line.split()[1]) / 2**20
    except OSError:
        pass
    commit = ""
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    blas = ""
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]["name"]
    except (KeyError, TypeError):
        pass
    return {
        "cpu_model": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(mem_gib, 1),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy_blas": blas,
        "jax_devices": [str(d) for d in jax.devices()],
        "versions": _versions(CORE_PACKAGES),
        "git_commit": commit,
        # Other programs on the machine slow every number down: say how busy it was.
        "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else [],
    }


# ---------------------------------------------------------------------------- FLOPs


def _layers(obs_dim: int, hidden: Sequence[int], n_actions: int) -> list[tuple[int, int]]:
    """``(in, out)`` of each dense layer of the Q-network."""
    sizes = (obs_dim, *hidden, n_actions)
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def update_flops(
    obs_dim: int = OBS_DIM,
    hidden: Sequence[int] = HIDDEN,
    n_actions: int = N_ACTIONS,
    batch: int = BATCH,
) -> dict[str, int]:
    """Floating-point operations of one DQN update, counted by hand (a multiply-add is 2).

    Forward per example: each dense layer ``2 * in * out`` plus ``out`` bias adds, plus
    one ReLU per hidden unit. Backward: weight gradients ``2 * in * out`` and bias
    gradients ``out`` for every layer, input gradients ``2 * in * out`` for every layer
    but the first (the observation needs none), one ReLU mask per hidden unit. One
    update = online forward and backward on the batch, target forward on the batch,
    and one forward for the action of the environment step. The optimiser (Adam,
    about 12 operations per parameter) and the TD arithmetic are listed apart.

    Returns:
      ``forward``, ``backward``, ``target_forward``, ``act_forward``, ``network``
      (their sum: the count used for the peak fraction), ``adam``, ``params``.
    """
    layers = _layers(obs_dim, hidden, n_actions)
    fwd = sum(2 * i * o + o for i, o in layers) + sum(hidden)
    bwd = sum(2 * i * o + o for i, o in layers) + sum(2 * i * o for i, o in layers[1:])
    bwd += sum(hidden)
    params = sum(i * o + o for i, o in layers)
    out = {
        "forward": batch * fwd,
        "backward": batch * bwd,
        "target_forward": batch * fwd,
        "act_forward": fwd,
    }
    out["network"] = sum(out.values())
    out["adam"] = 12 * params
    out["params"] = params
    return out


def _gflops(flops: float, seconds: float) -> float:
    return flops / seconds / 1e9


def _call_times(fn: Callable[[], Any], repeats: int) -> tuple[float, list[float]]:
    """Seconds of a first call of ``fn`` (compiling, for a jitted one) and of ``repeats``
    more; ``fn`` blocks until its result is ready."""
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return first, times


def _on_every_device(fn: Callable) -> tuple[Callable, Any]:
    """``fn`` jitted over every device, each on its slice of every argument's leading
    axis (``shard_map``), and the sharding that puts arguments there."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    call = jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=P("d"), out_specs=P("d"), check_vma=False))
    return call, NamedSharding(mesh, P("d"))


def measure_peak(n: int, repeats: int = 3) -> dict[str, float]:
    """Best float32 matmul rate, GFLOP/s: numpy (its BLAS threads), jax on one device,
    and jax on every device at once (one matmul each)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    flops = 2.0 * n**3

    def best(fn: Callable[[], Any], work: float) -> float:
        return _gflops(work, min(_call_times(fn, repeats)[1]))

    out = {"numpy": best(lambda: a @ b, flops)}
    dot = jax.jit(jnp.dot)
    ja, jb = jax.device_put(a), jax.device_put(b)
    out["jax_1_device"] = best(lambda: dot(ja, jb).block_until_ready(), flops)
    k = len(jax.devices())
    if k > 1:
        many, sharding = _on_every_device(lambda x, y: jnp.einsum("kij,kjl->kil", x, y))
        sa = jax.device_put(np.broadcast_to(a, (k, n, n)), sharding)
        sb = jax.device_put(np.broadcast_to(b, (k, n, n)), sharding)
        out[f"jax_{k}_devices"] = best(lambda: many(sa, sb).block_until_ready(), k * flops)
    out["peak"] = max(out.values())
    return out


def _update_products(kernels: Sequence[jax.Array], x, x_next, obs, g_out) -> jax.Array:
    """The matrix products of one run's DQN update, as ``train.step`` lowers them, and
    nothing else (no bias, ReLU, loss, optimiser, environment or replay): the online
    network's forward products on the batch ``x``, the target network's on ``x_next``,
    the acting forward on one observation ``obs``; one weight gradient per layer and one
    input gradient per layer but the first (the observation needs none) and the last
    (``networks.dense_taken`` gathers it). Transposed operands are made behind an
    optimisation barrier, as ``networks.dense``'s backward pass does. Returns a scalar
    that depends on every product."""
    bar = jax.lax.optimization_barrier

    def forward(h):
        acts = [h]
        for kernel in kernels:
            h = h @ kernel
            acts.append(h)
        return acts

    acts = forward(x)
    total = acts[-1].sum() + forward(x_next)[-1].sum() + forward(obs)[-1].sum()
    g_rows = g_out
    for i in reversed(range(len(kernels))):
        (x_t,) = bar((acts[i].T,))
        total += (x_t @ g_rows).sum()  # weight gradient of layer i
        if i == len(kernels) - 1:
            g_rows = acts[i] * g_rows[:, :1]  # its input gradient is a gather, no product
        elif i > 0:
            (kernel_t,) = bar((kernels[i].T,))
            g_rows = g_rows @ kernel_t  # input gradient of layer i
    return total


def update_product_flops(
    obs_dim: int = OBS_DIM,
    hidden: Sequence[int] = HIDDEN,
    n_actions: int = N_ACTIONS,
    batch: int = BATCH,
) -> tuple[int, int]:
    """``(count, flops)`` of the products in ``_update_products`` (a multiply-add is 2)."""
    layers = _layers(obs_dim, hidden, n_actions)
    forward = sum(2 * i * o for i, o in layers)
    inner = layers[1:-1]
    flops = (2 * batch + 1) * forward + batch * forward + batch * sum(2 * i * o for i, o in inner)
    return 3 * len(layers) + len(layers) + len(inner), flops


def measure_products(runs_per_device: int, steps: int, repeats: int) -> dict[str, Any]:
    """Updates/s of the update's matrix products alone (``_update_products``), vmapped
    over ``runs_per_device`` runs on every device, ``steps`` updates a call: the rate
    ``fit`` would reach if everything else in a step cost nothing."""
    n_dev = len(jax.devices())
    n_runs = runs_per_device * n_dev
    rng = np.random.default_rng(0)

    def normal(*shape):
        return rng.standard_normal((n_runs, *shape), dtype=np.float32) * 0.1

    kernels = [normal(i, o) for i, o in _layers(OBS_DIM, HIDDEN, N_ACTIONS)]
    inputs = [normal(BATCH, OBS_DIM), normal(BATCH, OBS_DIM), normal(1, OBS_DIM)]
    g_out = normal(BATCH, N_ACTIONS)

    def per_device(kernels, x, x_next, obs, g_out):
        def body(_, c):
            total = jax.vmap(_update_products)(kernels, x + c[:, None, None], x_next, obs, g_out)
            return c + total * 1e-30  # each step depends on the last: nothing is hoisted

        return jax.lax.fori_loop(0, steps, body, jnp.zeros(x.shape[0], jnp.float32))

    call, sharding = _on_every_device(per_device)
    args = jax.device_put((kernels, *inputs, g_out), sharding)
    first, times = _call_times(lambda: call(*args).block_until_ready(), max(repeats, 1))
    count, flops = update_product_flops()
    rate = n_runs * steps / _median(times)
    return {
        "runs_per_device": runs_per_device,
        "devices": n_dev,
        "steps_per_call": steps,
        "products_per_update": count,
        "flops_per_update": flops,
        "first_call_seconds": first,
        "repeats": [n_runs * steps / t for t in times],
        "updates_per_s": rate,
        "us_per_update_per_device": 1e6 * n_dev / rate,
        "gflops": _gflops(flops * rate, 1.0),
    }


# ------------------------------------------------------------- environment steps/s


def make_env_rollout(
    params: E.EnvParams, n_episodes: int, n_steps: int, devices: Sequence[jax.Device]
) -> tuple[Callable, Any, Any]:
    """A jitted ``lax.scan`` of ``n_steps`` random-action ``step_autoreset`` calls over
    ``n_episodes`` episodes, the episodes split evenly over ``devices``.

    Returns:
      ``(rollout, keys, states)``: ``rollout(keys, states, params) -> (keys, states,
      reward_sums)``, keys `[n_devices, 2]`, state leaves `[n_episodes, ...]`, reward
      sums `[n_episodes]` (kept so that nothing is optimised away).
    """
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    n_dev = len(devices)
    if n_episodes % n_dev:
        raise ValueError(f"n_episodes={n_episodes} is not a multiple of {n_dev} devices")
    n_actions = params.n_actions
    vstep = jax.vmap(E.step_autoreset, (0, 0, 0, None))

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
    rollout = jax.jit(
        jax.shard_map(
            per_device,
            mesh=mesh,
            in_specs=(P("d"), P("d"), P()),
            out_specs=(P("d"), P("d"), P("d")),
            check_vma=False,  # independent episodes: nothing crosses devices
        ),
        donate_argnums=(0, 1),
    )
    _, state = E.reset(jax.random.PRNGKey(0), params)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_episodes, *x.shape)), state)
    sharding = NamedSharding(mesh, P("d"))
    states = jax.device_put(states, sharding)
    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(1), n_dev), sharding)
    return rollout, keys, states


def bench_env_steps(sizes: Sizes, repeats: int) -> list[dict[str, Any]]:
    """Random-action environment steps per second for each episode count and device count."""
    params = E.make_task("hard")
    rows = []
    for n_dev in sizes.env_devices:
        devices = jax.devices()[:n_dev]
        if len(devices) < n_dev:
            continue
        for n_episodes in sizes.env_episodes:
            if n_episodes < n_dev:
                continue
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
            rows.append(
                {
                    "episodes": n_episodes,
                    "devices": n_dev,
                    "steps_per_call": n_steps * n_episodes,
                    "compile_seconds": compile_s,
                    "steps_per_s": _median(rates),
                    "repeats": rates,
                }
            )
            _say(
                f"env  {n_episodes:>6} episodes  {n_dev} dev  {_median(rates):>14,.0f} steps/s"
                f"  (compile {compile_s:.1f} s)"
            )
    return rows


# ------------------------------------------------------------------ carryjax training


def workload_config(steps: int) -> C.TrainConfig:
    """The benchmark's training run: paper settings, hard task, ``steps`` env steps."""
    overrides = {
        "schedule": "hard",
        "n_envs": 1,
        "dqn.hidden": HIDDEN,
        "dqn.batch_size": BATCH,
        "dqn.capacity": CAPACITY,
        "dqn.learning_starts": LEARNING_STARTS,
        "dqn.lr": LR,
        "dqn.eps_start": 1.0,
        "dqn.eps_end": 1.0,
        "env.discount": GAMMA,
        "hard.max_steps": EPISODE_STEPS,
        "hard.episodes": max(1, steps // EPISODE_STEPS),
        "hard.target_period": TARGET_PERIOD,
    }
    return C.apply_overrides(C.TrainConfig(), overrides)


def _fit_once(n_seeds: int, n_dev: int, steps: int, max_episodes: int) -> dict[str, Any]:
    from carryjax import train as T

    config = workload_config(steps)
    result = T.fit(
        [config] * n_seeds,
        list(range(n_seeds)),
        devices=jax.devices()[:n_dev],
        progress=False,
        max_episodes=max_episodes,
    )
    updates = int(np.sum(result.updates))
    env_steps = int(np.sum(result.env_steps))
    return {
        "steps_per_run": steps,
        "updates": updates,
        "env_steps": env_steps,
        "run_seconds": result.run_seconds,
        "compile_seconds": result.compile_seconds,
        "updates_per_s": updates / result.run_seconds,
        "env_steps_per_s": env_steps / result.run_seconds,
        "peak_rss_mib": peak_rss_mib(),
    }


def bench_train(sizes: Sizes) -> list[dict[str, Any]]:
    """``fit`` updates per second for each seed count on one and on two devices.

    Per config: a calibration fit (cold compile; its ``compile_seconds`` is the one
    reported) picks the run length for ``train_seconds``; then ``repeats`` timed fits,
    whose programs come from the persistent compilation cache. Every fit keeps the
    same ``max_episodes`` so the program, and hence the cache entry, is the same.
    """
    max_episodes = sizes.max_steps // EPISODE_STEPS + 1
    rows = []
    for n_dev in sizes.devices:
        if len(jax.devices()) < n_dev:
            continue
        for n_seeds in sizes.seeds:
            cold = _fit_once(n_seeds, n_dev, sizes.calibration_steps, max_episodes)
            per_run = sizes.train_seconds * cold["env_steps_per_s"] / n_seeds
            steps = int(np.clip(per_run, sizes.min_steps, sizes.max_steps))
            steps = max(EPISODE_STEPS, steps // EPISODE_STEPS * EPISODE_STEPS)
            timed = [_fit_once(n_seeds, n_dev, steps, max_episodes) for _ in range(sizes.repeats)]
            measured = timed or [cold]
            row = {
                "seeds": n_seeds,
                "devices": n_dev,
                "compile_seconds": cold["compile_seconds"],
                "compile_seconds_cached": _median([t["compile_seconds"] for t in timed]),
                "steps_per_run": measured[0]["steps_per_run"],
                "updates_per_s": _median([m["updates_per_s"] for m in measured]),
                "env_steps_per_s": _median([m["env_steps_per_s"] for m in measured]),
                "run_seconds": [m["run_seconds"] for m in measured],
                "updates": [m["updates"] for m in measured],
                "repeats": [m["updates_per_s"] for m in measured],
                "calibration": cold,
                "peak_rss_mib": peak_rss_mib(),
            }
            rows.append(row)
            _say(
                f"fit  {n_seeds:>3} seeds  {n_dev} dev  {row['updates_per_s']:>10,.0f} updates/s"
                f"  (compile {row['compile_seconds']:.1f} s, {row['steps_per_run']} steps/run)"
            )
    return rows


# ------------------------------------------------------------ numpy reference DQN


def _np_init(rng: np.random.Generator, sizes: Sequence[int]) -> list[np.ndarray]:
    """LeCun-normal weights and zero biases (flax's defaults): ``[W1, b1, W2, b2, ...]``."""
    params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        w = rng.standard_normal((fan_in, fan_out)).astype(np.float32) / np.sqrt(fan_in)
        params += [w.astype(np.float32), np.zeros(fan_out, np.float32)]
    return params


def _np_forward(params: list[np.ndarray], x: np.ndarray) -> list[np.ndarray]:
    """Activations of every layer for `[B, obs_dim]` input; the last is Q `[B, A]`."""
    acts = [x]
    n_layers = len(params) // 2
    for k in range(n_layers):
        z = acts[-1] @ params[2 * k] + params[2 * k + 1]
        acts.append(np.maximum(z, 0.0) if k < n_layers - 1 else z)
    return acts


def _np_grads(params: list[np.ndarray], acts: list[np.ndarray], dq: np.ndarray) -> list:
    """Backward pass: gradients of every parameter given ``dL/dQ`` `[B, A]`."""
    grads: list[np.ndarray] = [None] * len(params)  # type: ignore[list-item]
    delta = dq
    for k in reversed(range(len(params) // 2)):
        grads[2 * k] = acts[k].T @ delta
        grads[2 * k + 1] = delta.sum(axis=0)
        if k > 0:
            delta = (delta @ params[2 * k].T) * (acts[k] > 0)
    return grads


def numpy_dqn(env: Any, steps: int, seed: int) -> dict[str, Any]:
    """The paper's Algorithm 1 as a plain sequential loop: numpy MLP, Adam, one env,
    uniform replay. ``env`` is a Gymnasium-style env with `[obs_dim]` observations.

    Returns:
      ``updates`` and ``seconds`` (wall time of the ``steps``-step loop).
    """
    rng = np.random.default_rng(seed)
    obs_dim = env.observation_space.shape[0]
    n_actions = env.action_space.n
    params = _np_init(rng, (obs_dim, *HIDDEN, n_actions))
    target = [p.copy() for p in params]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    b1, b2, adam_eps = 0.9, 0.999, 1e-8
    buf_obs = np.zeros((CAPACITY, obs_dim), np.float32)
    buf_next = np.zeros((CAPACITY, obs_dim), np.float32)
    buf_act = np.zeros(CAPACITY, np.int64)
    buf_rew = np.zeros(CAPACITY, np.float32)
    buf_term = np.zeros(CAPACITY, np.float32)
    size = pos = updates = 0
    rows = np.arange(BATCH)
    horizon = EPS_FRACTION * steps
    obs, _ = env.reset(seed=seed)
    t0, cpu0 = time.perf_counter(), time.process_time()
    for t in range(steps):
        eps = EPS_START + min(t / horizon, 1.0) * (EPS_END - EPS_START)
        if rng.random() < eps:
            action = int(rng.integers(n_actions))
        else:
            action = int(np.argmax(_np_forward(params, obs[None])[-1]))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buf_obs[pos], buf_act[pos], buf_rew[pos] = obs, action, reward
        buf_next[pos], buf_term[pos] = next_obs, float(terminated)
        pos, size = (pos + 1) % CAPACITY, min(size + 1, CAPACITY)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if size < LEARNING_STARTS:
            continue
        idx = rng.integers(0, size, BATCH)
        acts = _np_forward(params, buf_obs[idx])
        q_next = _np_forward(target, buf_next[idx])[-1].max(axis=1)
        y = buf_rew[idx] + GAMMA * (1.0 - buf_term[idx]) * q_next
        td = y - acts[-1][rows, buf_act[idx]]
        dq = np.zeros_like(acts[-1])
        dq[rows, buf_act[idx]] = -2.0 * td / BATCH  # d mean(td^2) / d q_tm1[a]
        updates += 1
        for k, g in enumerate(_np_grads(params, acts, dq)):
            m[k] = b1 * m[k] + (1 - b1) * g
            v[k] = b2 * v[k] + (1 - b2) * g * g
            m_hat = m[k] / (1 - b1**updates)
            v_hat = v[k] / (1 - b2**updates)
            params[k] = params[k] - LR * m_hat / (np.sqrt(v_hat) + adam_eps)
        if updates % TARGET_PERIOD == 0:
            target = [p.copy() for p in params]
    return {
        "updates": updates,
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - cpu0,
    }


# ------------------------------------------------------------------- peer workers


def _worker_numpy(args: argparse.Namespace) -> dict[str, Any]:
    from carryjax.compat.gymnasium import CarryJaxEnv

    runs = []
    for r in range(args.repeats):
        env = CarryJaxEnv("hard", max_steps=EPISODE_STEPS)
        runs.append(numpy_dqn(env, args.steps, args.seed + r))
    return {"runs": runs}


def _worker_sb3(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)  # one process per core
    from stable_baselines3 import DQN

    from carryjax.compat.gymnasium import CarryJaxEnv

    runs, setup = [], []
    for r in range(args.repeats):
        t0 = time.perf_counter()
        model = DQN(
            "MlpPolicy",
            CarryJaxEnv("hard", max_steps=EPISODE_STEPS),
            learning_rate=LR,
            buffer_size=CAPACITY,
            learning_starts=LEARNING_STARTS,
            batch_size=BATCH,
            gamma=GAMMA,
            train_freq=1,
            gradient_steps=1,
            target_update_interval=TARGET_PERIOD,
            exploration_fraction=EPS_FRACTION,
            exploration_initial_eps=EPS_START,
            exploration_final_eps=EPS_END,
            policy_kwargs={"net_arch": list(HIDDEN)},
            device="cpu",
            seed=args.seed + r,
            verbose=0,
        )
        setup.append(time.perf_counter() - t0)
        t0, cpu0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=args.steps)
        runs.append(
            {
                "updates": int(model._n_updates),
                "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - cpu0,
            }
        )
    return {"runs": runs, "setup_seconds": setup, "torch_threads": torch.get_num_threads()}


def _worker_rejax(args: argparse.Namespace) -> dict[str, Any]:
    from flax import linen as nn
    from rejax import DQN
    from rejax.networks import DiscreteQNetwork, EpsilonGreedyPolicy

    from carryjax.compat.gymnax import LegacyCarryEnv

    class PaperDQN(DQN):
        """rejax's DQN with the paper's network (rejax fixes 64 x 64 swish otherwise)."""

        @classmethod
        def create_agent(cls, config, env, env_params):
            n = env.action_space(env_params).n
            policy = EpsilonGreedyPolicy(DiscreteQNetwork)
            return {"agent": policy(hidden_layer_sizes=HIDDEN, action_dim=n, activation=nn.relu)}

    env = LegacyCarryEnv("hard", max_steps=EPISODE_STEPS)
    algo = PaperDQN.create(
        env=env,
        env_params=env.default_params,
        total_timesteps=args.steps,
        eval_freq=args.steps,
        skip_initial_evaluation=True,
        num_envs=1,
        buffer_size=CAPACITY,
        fill_buffer=LEARNING_STARTS,
        batch_size=BATCH,
        learning_rate=LR,
        gamma=GAMMA,
        eps_start=EPS_START,
        eps_end=EPS_END,
        exploration_fraction=EPS_FRACTION,
        target_update_freq=TARGET_PERIOD,
        polyak=0.0,  # hard copies
        ddqn=False,  # DQN 2015, as the paper
        num_epochs=1,  # one update per env step
    )
    # rejax evaluates 128 greedy episodes per eval; the benchmark times training only.
    algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    train = jax.jit(jax.vmap(algo.train))
    t0 = time.perf_counter()
    compiled = train.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    # rejax updates when global_step > fill_buffer, before each iteration's step.
    per_seed = max(0, args.steps - LEARNING_STARTS - 1)
    runs = []
    for _ in range(args.repeats):
        t0, cpu0 = time.perf_counter(), time.process_time()
        ts, _ = compiled(keys)
        jax.block_until_ready(ts)
        runs.append(
            {
                "updates": per_seed * args.seeds,
                "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - cpu0,
            }
        )
    steps_done = np.asarray(ts.global_step).tolist()
    return {"runs": runs, "compile_seconds": compile_s, "global_step": steps_done}


WORKERS = {"numpy": _worker_numpy, "sb3": _worker_sb3, "rejax": _worker_rejax}


def run_worker(args: argparse.Namespace) -> int:
    """Entry point of one peer process: measure, then write a JSON report."""
    t0 = time.perf_counter()
    report = WORKERS[args.worker](args)
    report.update(
        kind=args.worker,
        seeds=args.seeds,
        steps=args.steps,
        seed=args.seed,
        seconds_total=time.perf_counter() - t0,
        peak_rss_mib=peak_rss_mib(),
        versions=_versions(CORE_PACKAGES + PEER_PACKAGES),
    )
    io.atomic_write_json(args.worker_out, report)
    return 0


def _worker_env() -> dict[str, str]:
    """The environment for a peer: jax's default single device, no forced devices."""
    env = dict(os.environ)
    flags = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f)
    if flags:
        env["XLA_FLAGS"] = flags
    else:
        env.pop("XLA_FLAGS", None)
    return env


def launch_peers(
    kind: str,
    n_procs: int,
    *,
    steps: int,
    seeds: int,
    repeats: int,
    python: str,
    timeout: float,
    workdir: Path,
) -> dict[str, Any]:
    """``n_procs`` peer processes started together (as many as cores: one per core,
    placed by the OS), each ``seeds`` seeds. The rate of repeat ``r`` is the sum of the
    processes' rates in their repeat ``r``.

    Returns:
      ``updates_per_s`` (median over repeats of the summed rate), ``repeats``,
      per-process ``processes`` reports (with each one's ``peak_rss_mib``), or
      ``error`` when a process failed.
    """
    procs = []
    for p in range(n_procs):
        out = workdir / f"{kind}-{n_procs}x{seeds}-{p}.json"
        log = open(workdir / f"{kind}-{n_procs}x{seeds}-{p}.log", "w")  # noqa: SIM115
        cmd = [python, "-m", "carryjax.bench", "--worker", kind, "--worker-out", str(out)]
        cmd += ["--steps", str(steps), "--seeds", str(seeds), "--seed", str(1000 * p)]
        cmd += ["--repeats", str(repeats)]
        procs.append((subprocess.Popen(cmd, stdout=log, stderr=log, env=_worker_env()), out, log))
    reports, errors = [], []
    deadline = time.monotonic() + timeout
    for proc, out, log in procs:
        try:
            code = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            code = "timeout"
        log.close()
        if code == 0 and out.exists():
            reports.append(json.loads(out.read_text()))
        else:
            tail = Path(log.name).read_text().strip().splitlines()[-3:]
            errors.append(f"exit {code}: {' | '.join(tail)}")
    result: dict[str, Any] = {"processes_n": n_procs, "seeds_per_process": seeds}
    if errors:
        result["error"] = "; ".join(errors)
        return result
    per_repeat = [
        sum(r["runs"][i]["updates"] / r["runs"][i]["seconds"] for r in reports)
        for i in range(min(len(r["runs"]) for r in reports))
    ]
    result.update(
        updates_per_s=_median(per_repeat),
        repeats=per_repeat,
        steps_per_seed=steps,
        processes=reports,
        peak_rss_mib=max(r["peak_rss_mib"] for r in reports),
    )
    return result


def bench_peers(sizes: Sizes, python: str) -> dict[str, Any]:
    """Every peer on the same workload, each in its own process(es), one after another."""
    plan = [
        ("numpy", "numpy_1_process", 1, 1, sizes.peer_repeats),
        ("rejax", "rejax_1_seed", 1, 1, sizes.peer_repeats),
        ("rejax", "rejax_2_processes", 2, sizes.rejax_seeds_per_process, sizes.rejax_vmap_repeats),
        ("sb3", "sb3_1_process", 1, 1, sizes.peer_repeats),
        ("sb3", "sb3_2_processes", 2, 1, sizes.peer_repeats),
    ]
    peers: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="carryjax-bench-") as tmp:
        for kind, name, n_procs, seeds, repeats in plan:
            t0 = time.perf_counter()
            peers[name] = launch_peers(
                kind,
                n_procs,
                steps=sizes.peer_steps,
                seeds=seeds,
                repeats=repeats,
                python=python,
                timeout=sizes.peer_timeout,
                workdir=Path(tmp),
            )
            peers[name]["wall_seconds"] = time.perf_counter() - t0
            rate = peers[name].get("updates_per_s")
            shown = f"{rate:>10,.0f} updates/s" if rate else f"FAILED {peers[name]['error']}"
            _say(f"peer {name:<18} {shown}")
    return peers


# ---------------------------------------------------------------------- summary


def _train_rate(train: list[dict], seeds: int, devices: int | None = None) -> float:
    rates = [
        r["updates_per_s"]
        for r in train
        if r["seeds"] == seeds and (devices is None or r["devices"] == devices)
    ]
    return max(rates) if rates else float("nan")


def ratios(train: list[dict], peers: dict[str, Any]) -> dict[str, float]:
    """carryjax / peer: same seed count where both have it, and best against best."""

    def peer(name: str) -> float:
        return peers.get(name, {}).get("updates_per_s", float("nan"))

    best = max((r["updates_per_s"] for r in train), default=float("nan"))
    one = _train_rate(train, 1)
    eight = _train_rate(train, 8)
    sb3_best = _nanmax([peer("sb3_1_process"), peer("sb3_2_processes")])
    rejax_best = _nanmax([peer("rejax_1_seed"), peer("rejax_2_processes")])
    return {
        "numpy_1_seed": one / peer("numpy_1_process"),
        "rejax_1_seed": one / peer("rejax_1_seed"),
        "sb3_1_seed": one / peer("sb3_1_process"),
        "rejax_8_seeds": eight / peer("rejax_2_processes"),
        "best_vs_numpy": best / peer("numpy_1_process"),
        "best_vs_rejax_best": best / rejax_best,
        "best_vs_sb3_best": best / sb3_best,
    }


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def format_table(report: dict[str, Any]) -> str:
    """The report as a plain-text table (what ``make bench`` prints)."""
    m = report["machine"]
    lines = [
        f"carryjax benchmark  {m['cpu_model']}, {m['cores']} cores, {m['memory_gib']} GiB, "
        f"jax {m['versions'].get('jax', '?')}, {len(m['jax_devices'])} host devices",
        f"workload: hard task, MLP {HIDDEN[0]}->{HIDDEN[1]}, batch {BATCH}, 1 update/step, "
        f"1 env/run, episodes of {EPISODE_STEPS} steps",
        "",
        "environment steps/s (random actions, step_autoreset)",
        f"  {'episodes':>9} {'devices':>7} {'steps/s':>15} {'compile s':>10}",
    ]
    for r in report["env_steps"]:
        lines.append(
            f"  {r['episodes']:>9,} {r['devices']:>7} {r['steps_per_s']:>15,.0f} "
            f"{r['compile_seconds']:>10.1f}"
        )
    lines += [
        "",
        "carryjax training (train.fit)",
        f"  {'seeds':>5} {'devices':>7} {'updates/s':>12} {'compile s':>10} {'steps/run':>9} "
        f"{'GFLOP/s':>8} {'peak RSS MiB':>12}",
    ]
    flops = report["flops"]["per_update"]["network"]
    for r in report["train"]:
        lines.append(
            f"  {r['seeds']:>5} {r['devices']:>7} {r['updates_per_s']:>12,.0f} "
            f"{r['compile_seconds']:>10.1f} {r['steps_per_run']:>9,} "
            f"{_gflops(flops * r['updates_per_s'], 1.0):>8.2f} {r['peak_rss_mib']:>12,.0f}"
        )
    if report["peers"]:
        lines += ["", "peers (same workload)", f"  {'system':<20} {'updates/s':>12} {'RSS MiB':>9}"]
        for name, p in report["peers"].items():
            if "updates_per_s" in p:
                lines.append(
                    f"  {name:<20} {p['updates_per_s']:>12,.1f} {p['peak_rss_mib']:>9,.0f}"
                )
            elif "error" in p:
                lines.append(f"  {name:<20} failed: {p['error'][:60]}")
        lines += ["", "ratios carryjax / peer"]
        for name, value in report["ratios"].items():
            lines.append(f"  {name:<22} " + (f"{value:>10,.1f}x" if value is not None else "n/a"))
    f = report["flops"]
    peak = f["peak_gflops"]
    lines += [
        "",
        f"FLOPs per update {f['per_update']['network']:,} "
        f"(network; Adam {f['per_update']['adam']:,} more)",
        "peak float32 matmul GFLOP/s: "
        + ", ".join(f"{k} {v:.1f}" for k, v in peak.items() if k != "peak"),
        f"best carryjax {f['achieved_gflops']:.2f} GFLOP/s = {100 * f['fraction_of_peak']:.3f}% "
        f"of peak {peak['peak']:.1f}",
    ]
    products = f.get("products_alone")
    if products:
        lines.append(
            f"the update's {products['products_per_update']} matrix products alone "
            f"({products['runs_per_device']} runs a device, {products['devices']} devices): "
            f"{products['updates_per_s']:,.0f} updates/s, {products['gflops']:.1f} GFLOP/s; "
            f"best carryjax is {100 * f['fraction_of_products_alone']:.0f}% of that"
        )
    lines += [
        f"peak RSS of this process {report['memory']['main_peak_rss_mib']:,.0f} MiB; "
        f"total {report['total_seconds']:.0f} s",
        "load average (1 min) at start {:.2f}, at end {:.2f} ({} cores)".format(
            (m.get("load_average_at_start") or [float("nan")])[0],
            (report.get("load_average_at_end") or [float("nan")])[0],
            m["cores"],
        ),
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- main


def run(sizes: Sizes, *, peers: bool, python: str, quick: bool) -> dict[str, Any]:
    """Measure everything in ``sizes``; returns the report written to JSON."""
    t_start = time.perf_counter()
    cache_dir = tempfile.mkdtemp(prefix="carryjax-bench-cache-")
    # A fresh cache: the first fit of each program compiles cold (the compile time we
    # report); the repeats of the same program load it instead of compiling again.
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        machine = machine_info()
        flops = update_flops()
        peak = measure_peak(sizes.peak_n)
        _say(f"peak matmul {peak['peak']:.1f} GFLOP/s")
        env_rows = bench_env_steps(sizes, sizes.repeats)
        train_rows = bench_train(sizes)
        from carryjax import train as T

        products = measure_products(T.TILE, sizes.floor_steps, sizes.floor_repeats)
        _say(
            f"matrix products alone  {products['updates_per_s']:>10,.0f} updates/s"
            f"  ({products['us_per_update_per_device']:.2f} us an update on a device)"
        )
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)
    main_rss = peak_rss_mib()
    peer_rows = bench_peers(sizes, python) if peers else {}
    best = max((r["updates_per_s"] for r in train_rows), default=float("nan"))
    achieved = _gflops(flops["network"] * best, 1.0)
    report = {
        "schema": SCHEMA,
        "quick": quick,
        "machine": machine,
        "settings": {
            "task": "hard",
            "hidden": list(HIDDEN),
            "batch_size": BATCH,
            "updates_per_step": 1,
            "n_envs": 1,
            "capacity": CAPACITY,
            "learning_starts": LEARNING_STARTS,
            "target_period": TARGET_PERIOD,
            "episode_steps": EPISODE_STEPS,
            "peer_steps_per_seed": sizes.peer_steps,
            "sizes": dataclasses.asdict(sizes),
        },
        "env_steps": env_rows,
        "train": train_rows,
        "peers": peer_rows,
        "ratios": ratios(train_rows, peer_rows) if peers else {},
        "flops": {
            "per_update": flops,
            "peak_gflops": peak,
            "achieved_gflops": achieved,
            "fraction_of_peak": achieved / peak["peak"],
            "products_alone": products,
            "fraction_of_products_alone": best / products["updates_per_s"],
        },
        "memory": {
            "main_peak_rss_mib": main_rss,
            "peers_peak_rss_mib": {
                k: v["peak_rss_mib"] for k, v in peer_rows.items() if "peak_rss_mib" in v
            },
        },
        "total_seconds": time.perf_counter() - t_start,
        "load_average_at_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else [],
    }
    return report


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax.bench", description="carryjax speed against its peers."
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    parser.add_argument("--no-peers", action="store_true", help="measure carryjax only")
    parser.add_argument("--out", type=Path, default=Path("figures/bench.json"))
    parser.add_argument("--png", type=Path, default=None, help="default: --out as .png")
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument(
        "--peer-python", default=sys.executable, help="interpreter with the bench extras"
    )
    # Internal: one peer process.
    parser.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    parser.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, default=FULL.peer_steps, help=argparse.SUPPRESS)
    parser.add_argument("--seeds", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--repeats", type=int, default=1, help=argparse.SUPPRESS)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.worker:
        return run_worker(args)
    sizes = QUICK if args.quick else FULL
    report = run(sizes, peers=not args.no_peers, python=args.peer_python, quick=args.quick)
    report = _json_clean(report)
    io.atomic_write_json(args.out, report)
    if not args.no_plot:
        from carryjax import figures  # plotting lives in figures.py

        figures.bench_chart(report, args.png or args.out.with_suffix(".png"))
    print(format_table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
