"""FLOPs of one DQN update, and the ceilings a fit is measured against: the machine's
peak float32 matmul rate and the update's matrix products alone."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from carryjax.bench import timing, workload


def _layers(obs_dim: int, hidden: Sequence[int], n_actions: int) -> list[tuple[int, int]]:
    """``(in, out)`` of each dense layer of the Q-network."""
    sizes = (obs_dim, *hidden, n_actions)
    return list(zip(sizes[:-1], sizes[1:], strict=True))


def update_flops(
    obs_dim: int = workload.OBS_DIM,
    hidden: Sequence[int] = workload.HIDDEN,
    n_actions: int = workload.N_ACTIONS,
    batch: int = workload.BATCH,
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
    dense = _layers(obs_dim, hidden, n_actions)
    fwd = sum(2 * i * o + o for i, o in dense) + sum(hidden)
    bwd = sum(2 * i * o + o for i, o in dense) + sum(2 * i * o for i, o in dense[1:])
    bwd += sum(hidden)
    params = sum(i * o + o for i, o in dense)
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


def on_every_device(fn: Callable) -> tuple[Callable, Any]:
    """``fn`` jitted over every device, each on its slice of every argument's leading
    axis (``shard_map``), and the sharding that puts arguments there."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    spec = PartitionSpec("d")
    call = jax.jit(jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))
    return call, NamedSharding(mesh, spec)


def measure_peak(n: int, repeats: int = 3) -> dict[str, float]:
    """Best float32 matmul rate, GFLOP/s: numpy (its BLAS threads), jax on one device,
    and jax on every device at once (one matmul each)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n), dtype=np.float32)
    b = rng.standard_normal((n, n), dtype=np.float32)
    flops = 2.0 * n**3

    def best(fn: Callable[[], Any], work: float) -> float:
        return timing.gflops(work, min(timing.call_times(fn, repeats)[1]))

    out = {"numpy": best(lambda: a @ b, flops)}
    dot = jax.jit(jnp.dot)
    ja, jb = jax.device_put(a), jax.device_put(b)
    out["jax_1_device"] = best(lambda: dot(ja, jb).block_until_ready(), flops)
    k = len(jax.devices())
    if k > 1:
        many, sharding = on_every_device(lambda x, y: jnp.einsum("kij,kjl->kil", x, y))
        sa = jax.device_put(np.broadcast_to(a, (k, n, n)), sharding)
        sb = jax.device_put(np.broadcast_to(b, (k, n, n)), sharding)
        out[f"jax_{k}_devices"] = best(lambda: many(sa, sb).block_until_ready(), k * flops)
    out["peak"] = max(out.values())
    return out


def update_products(kernels: Sequence[jax.Array], x, x_next, obs, g_out) -> jax.Array:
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
    obs_dim: int = workload.OBS_DIM,
    hidden: Sequence[int] = workload.HIDDEN,
    n_actions: int = workload.N_ACTIONS,
    batch: int = workload.BATCH,
) -> tuple[int, int]:
    """``(count, flops)`` of the products in ``update_products`` (a multiply-add is 2)."""
    dense = _layers(obs_dim, hidden, n_actions)
    forward = sum(2 * i * o for i, o in dense)
    inner = dense[1:-1]
    flops = (2 * batch + 1) * forward + batch * forward + batch * sum(2 * i * o for i, o in inner)
    return 3 * len(dense) + len(dense) + len(inner), flops


def _products_inputs(n_runs: int) -> tuple:
    """Random kernels, batches, observation and output gradient for ``n_runs`` runs."""
    rng = np.random.default_rng(0)

    def normal(*shape):
        return rng.standard_normal((n_runs, *shape), dtype=np.float32) * 0.1

    obs_dim, batch = workload.OBS_DIM, workload.BATCH
    kernels = [normal(i, o) for i, o in _layers(obs_dim, workload.HIDDEN, workload.N_ACTIONS)]
    inputs = [normal(batch, obs_dim), normal(batch, obs_dim), normal(1, obs_dim)]
    return kernels, *inputs, normal(batch, workload.N_ACTIONS)


def measure_products(runs_per_device: int, steps: int, repeats: int) -> dict[str, Any]:
    """Updates/s of the update's matrix products alone (``update_products``), vmapped
    over ``runs_per_device`` runs on every device, ``steps`` updates a call: the rate
    ``fit`` would reach if everything else in a step cost nothing."""
    n_dev = len(jax.devices())
    n_runs = runs_per_device * n_dev

    def per_device(kernels, x, x_next, obs, g_out):
        def body(_, c):
            total = jax.vmap(update_products)(kernels, x + c[:, None, None], x_next, obs, g_out)
            return c + total * 1e-30  # each step depends on the last: nothing is hoisted

        return jax.lax.fori_loop(0, steps, body, jnp.zeros(x.shape[0], jnp.float32))

    call, sharding = on_every_device(per_device)
    args = jax.device_put(_products_inputs(n_runs), sharding)
    first, times = timing.call_times(lambda: call(*args).block_until_ready(), max(repeats, 1))
    count, flops = update_product_flops()
    rate = n_runs * steps / timing.median(times)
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
        "gflops": timing.gflops(flops * rate, 1.0),
    }
