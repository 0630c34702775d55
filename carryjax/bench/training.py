"""carryjax's training updates per second: ``fit`` on the benchmark's workload."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from carryjax.bench import machine, table, timing, workload
from carryjax.run import workers
from carryjax.run.fit import TILE, fit


def _fit_once(n_seeds: int, n_dev: int, steps: int, max_episodes: int) -> dict[str, Any]:
    """One fit of ``n_seeds`` runs of ``steps`` env steps each on ``n_dev`` devices."""
    config = workload.workload_config(steps)
    result = fit(
        [config] * n_seeds,
        list(range(n_seeds)),
        devices=jax.devices()[:n_dev],
        progress=False,
        max_episodes=max_episodes,
    )
    return _fitted(steps, result)


def _fit_in_workers(n_seeds: int, n_workers: int, steps: int, max_episodes: int) -> dict:
    """One fit as a sweep on a CPU host runs one: runs ``k::n_workers`` in worker
    process ``k`` of one device and one XLA thread (``carryjax.run.workers``), all at once;
    its run seconds are the slowest worker's run loop."""
    config = workload.workload_config(steps)
    job = workers.GroupJob(
        0, (config,) * n_seeds, tuple(range(n_seeds)), n_seeds, None, 0.0, max_episodes
    )
    cache_dir = jax.config.jax_compilation_cache_dir
    fitted = workers.fit_groups([job], n_workers, cache_dir=cache_dir)
    return _fitted(steps, fitted.results[0])


def _fitted(steps: int, result: Any) -> dict[str, Any]:
    """A fit's figures: its steps, updates, run and compile seconds, rates."""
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
        "peak_rss_mib": machine.peak_rss_mib(),
    }


def _steps_for(sizes: workload.Sizes, cold: dict[str, Any], n_seeds: int) -> int:
    """Steps a run for a fit of about ``sizes.train_seconds``, whole episodes, at the
    calibration fit's rate."""
    per_run = sizes.train_seconds * cold["env_steps_per_s"] / n_seeds
    steps = int(np.clip(per_run, sizes.min_steps, sizes.max_steps))
    return max(workload.EPISODE_STEPS, steps // workload.EPISODE_STEPS * workload.EPISODE_STEPS)


def _row(n_seeds: int, n_dev: int, cold: dict, timed: list[dict]) -> dict[str, Any]:
    """The report's row of one config: medians of the timed fits (or the calibration
    fit when there are none), compile time of the calibration (cold) fit."""
    measured = timed or [cold]
    return {
        "seeds": n_seeds,
        "devices": n_dev,
        "compile_seconds": cold["compile_seconds"],
        "compile_seconds_cached": timing.median([t["compile_seconds"] for t in timed]),
        "steps_per_run": measured[0]["steps_per_run"],
        "updates_per_s": timing.median([m["updates_per_s"] for m in measured]),
        "env_steps_per_s": timing.median([m["env_steps_per_s"] for m in measured]),
        "run_seconds": [m["run_seconds"] for m in measured],
        "updates": [m["updates"] for m in measured],
        "repeats": [m["updates_per_s"] for m in measured],
        "calibration": cold,
        "peak_rss_mib": machine.peak_rss_mib(),
    }


def _max_episodes(sizes: workload.Sizes) -> int:
    """The metric arrays' length of every fit here: one program (and cache entry) a shape."""
    return sizes.max_steps // workload.EPISODE_STEPS + 1


def bench_train(sizes: workload.Sizes) -> list[dict[str, Any]]:
    """``fit`` updates per second for each seed count on one and on two devices.

    Per config: a calibration fit (cold compile; its ``compile_seconds`` is the one
    reported) picks the run length for ``train_seconds``; then ``repeats`` timed fits,
    whose programs come from the persistent compilation cache. Every fit keeps the
    same ``max_episodes`` so the program, and hence the cache entry, is the same.
    """
    max_episodes = _max_episodes(sizes)
    rows = []
    for n_dev in sizes.devices:
        if len(jax.devices()) < n_dev:
            continue
        for n_seeds in sizes.seeds:
            cold = _fit_once(n_seeds, n_dev, sizes.calibration_steps, max_episodes)
            steps = _steps_for(sizes, cold, n_seeds)
            timed = [_fit_once(n_seeds, n_dev, steps, max_episodes) for _ in range(sizes.repeats)]
            row = _row(n_seeds, n_dev, cold, timed)
            rows.append(row)
            timing.say(
                f"fit  {n_seeds:>3} seeds  {n_dev} dev  {row['updates_per_s']:>10,.0f} updates/s"
                f"  (compile {row['compile_seconds']:.1f} s, {row['steps_per_run']} steps/run)"
            )
    return rows


def bench_rate(sizes: workload.Sizes, n_dev: int) -> dict[str, Any]:
    """The full rate a sweep's utilisation divides by: ``fit`` with every lane busy and
    learning, run as a sweep runs its runs: on a CPU host in one worker process a device
    (``_fit_in_workers``; a sweep's default there), elsewhere in this process.

    Two tiles of ``TILE`` runs a device, each run ``sizes.rate_steps`` env steps long, so
    that the update runs in nearly every step: a stage's first ``learning_starts`` steps
    skip it and cost a fraction of the others, and in ``bench_train``'s shortest fits
    they are a fifth of the steps (its rows run faster than a sweep can). The median of
    ``sizes.repeats`` timed fits after one short fit that compiles (that one alone when
    ``repeats`` is 0).
    """
    n_seeds = 2 * TILE * n_dev
    in_workers = workers.pays_off()
    fit_once = _fit_in_workers if in_workers else _fit_once
    max_episodes = _max_episodes(sizes)  # bench_train's program
    first_steps = sizes.calibration_steps if sizes.repeats else sizes.rate_steps
    cold = fit_once(n_seeds, n_dev, first_steps, max_episodes)
    timed = [fit_once(n_seeds, n_dev, sizes.rate_steps, max_episodes) for _ in range(sizes.repeats)]
    row = _row(n_seeds, n_dev, cold, timed)
    row["workers"] = n_dev if in_workers else 0
    first = timed[0] if timed else cold
    row["updates_share"] = first["updates"] / first["env_steps"]
    timing.say(table.rate_line(row))
    return row
