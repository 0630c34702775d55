"""The peers: numpy, Stable-Baselines3 and rejax DQN workers, each run in its own
process (``python -m carryjax.bench --worker KIND``), and the launcher that starts them."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from carryjax.bench import machine, numpy_dqn, timing, workload
from carryjax.run import io, results


def _timed_run(updates: int, t0: float, cpu0: float) -> dict[str, Any]:
    """A repeat's report: its updates and the wall and CPU seconds since ``t0``, ``cpu0``."""
    return {
        "updates": updates,
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - cpu0,
    }


def _worker_numpy(args: argparse.Namespace) -> dict[str, Any]:
    # gymnasium is an optional peer package: imported only by the worker that needs it.
    from carryjax.compat.gymnasium import CarryJaxEnv

    runs = []
    for r in range(args.repeats):
        env = CarryJaxEnv("hard", max_steps=workload.EPISODE_STEPS)
        runs.append(numpy_dqn.numpy_dqn(env, args.steps, args.seed + r))
    return {"runs": runs}


def _sb3_settings() -> dict[str, Any]:
    """Stable-Baselines3 ``DQN``'s arguments for the benchmark's workload."""
    return {
        "learning_rate": workload.LR,
        "buffer_size": workload.CAPACITY,
        "learning_starts": workload.LEARNING_STARTS,
        "batch_size": workload.BATCH,
        "gamma": workload.GAMMA,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": workload.TARGET_PERIOD,
        "exploration_fraction": workload.EPS_FRACTION,
        "exploration_initial_eps": workload.EPS_START,
        "exploration_final_eps": workload.EPS_END,
        "policy_kwargs": {"net_arch": list(workload.HIDDEN)},
        "device": "cpu",
        "verbose": 0,
    }


def _worker_sb3(args: argparse.Namespace) -> dict[str, Any]:
    import torch  # an optional peer package, as are the two below: this worker only

    torch.set_num_threads(1)  # one process per core, set before SB3 loads
    from stable_baselines3 import DQN

    from carryjax.compat.gymnasium import CarryJaxEnv

    runs, setup = [], []
    for r in range(args.repeats):
        t0 = time.perf_counter()
        env = CarryJaxEnv("hard", max_steps=workload.EPISODE_STEPS)
        model = DQN("MlpPolicy", env, seed=args.seed + r, **_sb3_settings())
        setup.append(time.perf_counter() - t0)
        t0, cpu0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=args.steps)
        runs.append(_timed_run(int(model._n_updates), t0, cpu0))
    return {"runs": runs, "setup_seconds": setup, "torch_threads": torch.get_num_threads()}


def _rejax_algo(steps: int):
    """rejax's DQN with the paper's network on the benchmark's workload, evaluation off."""
    # rejax and gymnax are optional peer packages, loaded by this worker only; so is
    # flax's linen, which only rejax's network needs.
    from flax import linen
    from rejax import DQN
    from rejax.networks import DiscreteQNetwork, EpsilonGreedyPolicy

    from carryjax.compat.gymnax import LegacyCarryEnv

    class PaperDQN(DQN):
        """rejax's DQN with the paper's network (rejax fixes 64 x 64 swish otherwise)."""

        @classmethod
        def create_agent(cls, config, env, env_params):
            n = env.action_space(env_params).n
            policy = EpsilonGreedyPolicy(DiscreteQNetwork)
            hidden = workload.HIDDEN
            return {"agent": policy(hidden_layer_sizes=hidden, action_dim=n, activation=linen.relu)}

    env = LegacyCarryEnv("hard", max_steps=workload.EPISODE_STEPS)
    algo = PaperDQN.create(
        env=env,
        env_params=env.default_params,
        total_timesteps=steps,
        eval_freq=steps,
        skip_initial_evaluation=True,
        num_envs=1,
        buffer_size=workload.CAPACITY,
        fill_buffer=workload.LEARNING_STARTS,
        batch_size=workload.BATCH,
        learning_rate=workload.LR,
        gamma=workload.GAMMA,
        eps_start=workload.EPS_START,
        eps_end=workload.EPS_END,
        exploration_fraction=workload.EPS_FRACTION,
        target_update_freq=workload.TARGET_PERIOD,
        polyak=0.0,  # hard copies
        ddqn=False,  # DQN 2015, as the paper
        num_epochs=1,  # one update per env step
    )
    # rejax evaluates 128 greedy episodes per eval; the benchmark times training only.
    return algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))


def _worker_rejax(args: argparse.Namespace) -> dict[str, Any]:
    algo = _rejax_algo(args.steps)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    train = jax.jit(jax.vmap(algo.train))
    t0 = time.perf_counter()
    compiled = train.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    # rejax updates when global_step > fill_buffer, before each iteration's step.
    per_seed = max(0, args.steps - workload.LEARNING_STARTS - 1)
    runs = []
    for _ in range(args.repeats):
        t0, cpu0 = time.perf_counter(), time.process_time()
        ts, _ = compiled(keys)
        jax.block_until_ready(ts)
        runs.append(_timed_run(per_seed * args.seeds, t0, cpu0))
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
        peak_rss_mib=machine.peak_rss_mib(),
        versions=results.versions(machine.CORE_PACKAGES + machine.PEER_PACKAGES),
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


def _start_worker(
    kind: str,
    p: int,
    n_procs: int,
    *,
    steps: int,
    seeds: int,
    repeats: int,
    python: str,
    workdir: Path,
) -> tuple[subprocess.Popen, Path, Any]:
    """Start peer process ``p``; returns ``(process, report path, open log file)``."""
    out = workdir / f"{kind}-{n_procs}x{seeds}-{p}.json"
    log = open(workdir / f"{kind}-{n_procs}x{seeds}-{p}.log", "w")  # noqa: SIM115
    cmd = [python, "-m", "carryjax.bench", "--worker", kind, "--worker-out", str(out)]
    cmd += ["--steps", str(steps), "--seeds", str(seeds), "--seed", str(1000 * p)]
    cmd += ["--repeats", str(repeats)]
    return subprocess.Popen(cmd, stdout=log, stderr=log, env=_worker_env()), out, log


def _collect(procs: list, timeout: float) -> tuple[list[dict], list[str]]:
    """Wait for every process until ``timeout`` seconds from now; their reports and,
    for each that failed, its exit and the tail of its log."""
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
    return reports, errors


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
    kw = dict(steps=steps, seeds=seeds, repeats=repeats, python=python, workdir=workdir)
    procs = [_start_worker(kind, p, n_procs, **kw) for p in range(n_procs)]
    reports, errors = _collect(procs, timeout)
    result: dict[str, Any] = {"processes_n": n_procs, "seeds_per_process": seeds}
    if errors:
        result["error"] = "; ".join(errors)
        return result
    per_repeat = [
        sum(r["runs"][i]["updates"] / r["runs"][i]["seconds"] for r in reports)
        for i in range(min(len(r["runs"]) for r in reports))
    ]
    result.update(
        updates_per_s=timing.median(per_repeat),
        repeats=per_repeat,
        steps_per_seed=steps,
        processes=reports,
        peak_rss_mib=max(r["peak_rss_mib"] for r in reports),
    )
    return result


def bench_peers(sizes: workload.Sizes, python: str) -> dict[str, Any]:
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
            timing.say(f"peer {name:<18} {shown}")
    return peers
