"""A sweep's parts fitted in worker processes: a process pool here, Ray across machines.

    fitted = workers.fit_groups(jobs, n_workers=2, bar=bar)                # this machine
    fitted = workers.fit_groups(jobs, n_workers=8, backend="ray")          # a Ray cluster
    fitted.results[g], fitted.part_workers[g]   # {group: FitResult}, the worker of each part
    workers.at_once([task, ...])  # fits in threads of this process, the rest stopped on a failure

Why processes: XLA:CPU gives a process at least one pool thread per device, and a
program whose device cannot fill them keeps them all busy anyway (one run stepped alone
on one of two devices held 1.9 cores for one core's work). A sweep's groups end in tails
of a few slow runs, so in one process those tails take the cores from the groups still
running. Each worker here has one CPU device and ``PJRT_NPROC=1``, one pool thread: the
pool's initializer sets them (``worker_env``) before the worker's JAX starts a backend.

Each group's runs are dealt to parts in turn (run ``i`` to part ``i mod p``, ``p`` the
fewer of the workers and the group's seeds, so every part holds some of each arm), and
every group's parts wait in one queue, the largest first (``part_queue``), taken by
whichever worker is free: ``concurrent.futures.ProcessPoolExecutor`` (spawn) on this
machine, or Ray tasks of one CPU each (``backend="ray"``, on the cluster of
``RAY_ADDRESS``, else a local one). A worker fits one part at a time; ``merge`` puts a
group's parts back in run order. A run's numbers do not depend on its neighbours, tile,
device or worker (``carryjax.run.fit``), so they are the bits of the one-process sweep.

What survives a kill: each part checkpoints on its own as it runs
(``group-<g>-part-<k>-of-<p>.npz``, where the worker runs), and the driver writes each
finished part's result beside them as it arrives (``...-of-<p>.done.pkl``, atomically),
so a rerun with the same number of workers fits only the parts not finished, from their
last checkpoints.
"""

from __future__ import annotations

import concurrent.futures as concurrent_futures
import dataclasses
import multiprocessing
import os
import pickle
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from carryjax.learn import runspec
from carryjax.run import cache, checkpoint, fit, io

BACKENDS = ("local", "ray")


@dataclasses.dataclass(frozen=True)
class GroupJob:
    """One group's fit, as the sweep would call ``fit.fit`` on it in its own process."""

    index: int
    configs: tuple  # config.TrainConfig per run
    seeds: tuple[int, ...]  # per run
    n_arm_seeds: int  # seeds per arm: the most parts the group is split into
    checkpoint_dir: Path | None
    checkpoint_every: float
    max_episodes: int | None = None  # the metric arrays' length (None: the largest budget)


@dataclasses.dataclass(frozen=True)
class Part:
    """What a worker fits of one group: runs ``k::p`` of it."""

    group: int
    k: int
    p: int
    configs: tuple
    seeds: tuple[int, ...]
    n_stages: int
    max_episodes: int
    checkpoint: Path | None
    checkpoint_every: float


class Stopped(Exception):
    """A fit (a task of ``at_once``, or a part in a pool worker) stopped because another
    failed or the caller was interrupted."""


def at_once(tasks: Sequence[Callable[[Callable[[], None]], Any]], n_threads: int = 0) -> list:
    """``task(check)`` for every task, ``n_threads`` at a time (0: all at once), their results
    in order. Once a task fails or the caller is interrupted, ``check()`` raises
    ``Stopped``, so the others end at their next call of it (a fit: after its chunk's
    checkpoint). Raises the first failure that is not a ``Stopped``."""
    stop = threading.Event()

    def check() -> None:
        if stop.is_set():
            raise Stopped

    pool = concurrent_futures.ThreadPoolExecutor(n_threads or len(tasks) or 1, "task")
    futures = [pool.submit(task, check) for task in tasks]
    try:
        concurrent_futures.wait(futures, return_when=concurrent_futures.FIRST_EXCEPTION)
    finally:
        if not all(f.done() and f.exception() is None for f in futures):
            stop.set()
        concurrent_futures.wait(futures)
        pool.shutdown()
    errors = [f.exception() for f in futures if f.exception() is not None]
    failures = [e for e in errors if not isinstance(e, Stopped)]
    if errors:
        raise (failures or errors)[0]
    return [f.result() for f in futures]


def default_workers() -> int:
    """One worker per CPU core this process may run on."""
    return len(os.sched_getaffinity(0))


def pays_off() -> bool:
    """Whether runs are fitted in worker processes here by default: on a CPU host alone
    (not on a GPU host, not under ``jax.distributed``)."""
    return jax.default_backend() == "cpu" and jax.process_count() == 1


def checkpoint_path(directory: Path, group: int, k: int, p: int) -> Path:
    return directory / f"group-{group}-part-{k}-of-{p}.npz"


def n_parts(n_workers: int, n_arm_seeds: int) -> int:
    """How many parts a group is split into: one a worker, at most one an arm's seed."""
    return min(n_workers, n_arm_seeds)


def part_queue(jobs: Sequence[GroupJob], n_workers: int) -> list[Part]:
    """Every group's parts (its runs dealt to ``p = n_parts(...)`` parts, runs ``k::p``),
    in the order the workers take them: the most runs first (the longest, before any run
    has stepped), ties in group and part order. Taken in this order by whichever worker
    is free, the short parts fill in at the end (longest processing time first)."""
    parts = []
    for job in jobs:
        p = n_parts(n_workers, job.n_arm_seeds)
        n_stages = runspec.n_stages(job.configs)
        max_episodes = job.max_episodes or max(c.total_episodes for c in job.configs)
        for k in range(p):
            ckpt = job.checkpoint_dir and checkpoint_path(job.checkpoint_dir, job.index, k, p)
            parts.append(Part(
                job.index, k, p, tuple(job.configs[k::p]), tuple(job.seeds[k::p]),
                n_stages, max_episodes, ckpt, job.checkpoint_every,
            ))  # fmt: skip
    return sorted(parts, key=lambda part: -len(part.seeds))  # stable: ties keep their order


def merge(parts: Sequence[Any]) -> Any:
    """One ``fit.FitResult`` from the results of runs ``k::p`` (``parts[k]``), in run
    order. A part that ended in fewer chunks repeats its last evaluation, as its finished
    runs would in the longer fit; wall times are each part's own (compile and run: the
    slowest part's), lane-steps and moves their sum."""
    p = len(parts)
    if p == 1:
        return parts[0]

    def runs(*xs):
        out = np.empty((sum(len(x) for x in xs), *xs[0].shape[1:]), xs[0].dtype)
        for k, x in enumerate(xs):
            out[k::p] = x
        return out

    n_chunks = max(r.chunks for r in parts)

    def padded(x):  # [run, chunk, ...] with ``n_chunks`` chunks
        pad = [(0, 0), (0, n_chunks - x.shape[1])] + [(0, 0)] * (x.ndim - 2)
        return np.pad(x, pad, mode="edge")

    def field(name):
        return jax.tree.map(runs, *[getattr(r, name) for r in parts])

    widths = [r.tile_widths + [0] * (n_chunks - len(r.tile_widths)) for r in parts]
    return fit.FitResult(
        metrics=field("metrics"),
        evals={k: runs(*[padded(r.evals[k]) for r in parts]) for k in parts[0].evals},
        final=field("final"),
        all_starts_success=field("all_starts_success"),
        failed_episode=field("failed_episode"),
        finished_at=field("finished_at"),
        env_steps=field("env_steps"),
        updates=field("updates"),
        compile_seconds=max(r.compile_seconds for r in parts),
        run_seconds=max(r.run_seconds for r in parts),
        chunks=n_chunks,
        moves=sum(r.moves for r in parts),
        lane_steps=sum(r.lane_steps for r in parts),
        tile_widths=[max(w) for w in zip(*widths, strict=True)],
        params=field("params"),
        constraints=field("constraints"),
        stage_env_steps=None if parts[0].stage_env_steps is None else field("stage_env_steps"),
    )


def worker_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a worker: the caller's, with one CPU device and one XLA thread."""
    env = dict(os.environ if base is None else base)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags + ["--xla_force_host_platform_device_count=1"])
    env["PJRT_NPROC"] = "1"
    env["JAX_PLATFORMS"] = "cpu"
    return env


WORKER_VARIABLES = ("XLA_FLAGS", "PJRT_NPROC", "JAX_PLATFORMS")


class Fitted(NamedTuple):
    """What ``fit_groups`` returns."""

    results: dict[int, Any]  # group -> its fit.FitResult, the parts merged
    part_workers: dict[int, list[int]]  # group -> [k] the worker that fitted part k
    part_compile_seconds: dict[int, list[float]]  # group -> [k] part k's compile seconds


def done_path(part: Part) -> Path | None:
    """Where the driver keeps ``part``'s finished result: beside its checkpoint."""
    return None if part.checkpoint is None else part.checkpoint.with_suffix(".done.pkl")


def _load_done(part: Part) -> Any | None:
    """``part``'s result as the driver saved it, if it is there and of these runs."""
    path = done_path(part)
    if path is None or not path.is_file():
        return None
    saved = pickle.loads(path.read_bytes())
    if saved["fingerprint"] != checkpoint.fingerprint_of(part.configs, part.seeds):
        return None
    return saved["result"]


def _save_done(part: Part, result: Any) -> None:
    path = done_path(part)
    if path is not None:
        fingerprint = checkpoint.fingerprint_of(part.configs, part.seeds)
        io.atomic_write_bytes(path, pickle.dumps({"fingerprint": fingerprint, "result": result}))


def fit_groups(
    jobs: Sequence[GroupJob],
    n_workers: int,
    *,
    bar: Any = None,
    on_chunk: Callable[[int], None] | None = None,
    cache_dir: str | None = None,
    backend: str = "local",
) -> Fitted:
    """Fit every job's runs over ``n_workers`` workers, the parts of ``part_queue`` taken
    by whichever worker is free; parts finished by an earlier, killed call are read back.

    Args:
      bar: advanced by the workers' progress: anything with ``update(n)`` and a ``unit``,
        what it counts ("step" or "ep", ``fit.progress_total``); None: no progress.
      on_chunk: called with a part's chunk number after each of its chunks (``local``;
        Ray reports parts as they finish); if it raises, every worker is stopped (their
        checkpoints stay) and the exception is raised here.
      backend: "local" (a process pool on this machine) or "ray" (``ray_workers``).

    Raises:
      The first exception a worker's fit raised (the others are stopped), or
      RuntimeError naming a worker that died.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: {backend!r} is not one of {', '.join(BACKENDS)}")
    parts = part_queue(jobs, n_workers)
    fitted: dict[tuple[int, int], tuple[Any, int]] = {}
    todo = []
    for part in parts:
        result = _load_done(part)
        if result is None:
            todo.append(part)
        else:  # finished before a kill: its worker is unknown, counted as worker 0
            fitted[part.group, part.k] = (result, 0)
    unit = bar.unit if bar is not None else "ep"
    if todo:
        run = _fit_local if backend == "local" else _fit_ray
        run(todo, n_workers, unit, cache_dir, bar, on_chunk, fitted)
    results: dict[int, list[Any]] = {}
    workers: dict[int, list[int]] = {}
    for part in parts:  # queue order: a group's parts in k order within it
        result, worker = fitted[part.group, part.k]
        results.setdefault(part.group, [None] * part.p)[part.k] = result
        workers.setdefault(part.group, [0] * part.p)[part.k] = worker
    compiles = {g: [r.compile_seconds for r in rs] for g, rs in results.items()}
    return Fitted({g: merge(rs) for g, rs in results.items()}, workers, compiles)


# ----------------------------------------------------------------- this machine: a pool

_events: Any = None  # in a worker: the queue of (kind, value) to the driver
_stop: Any = None  # in a worker: set by the driver to stop every fit after its chunk


def _start_worker(env: dict[str, str], events: Any, stop: Any, driver: int) -> None:
    """A pool worker's initializer: one CPU device and one XLA thread (before its JAX
    starts a backend), the driver's queue and stop flag, and an end with the driver."""
    global _events, _stop
    os.environ.update({k: env[k] for k in WORKER_VARIABLES})
    jax.config.update("jax_platforms", env["JAX_PLATFORMS"])
    _events, _stop = events, stop

    def watch() -> None:  # the driver killed (kill -9 included): end, checkpoints kept
        while os.getppid() == driver:
            time.sleep(0.5)
        os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


class _QueueBar:
    """A worker's progress bar: counts sent to the driver's queue."""

    def __init__(self, unit: str) -> None:
        self.unit = unit

    def update(self, n: int) -> None:
        if n:
            _events.put(("progress", n))


def _fit_part(part: Part, unit: str, cache_dir: str | None) -> tuple[Any, int]:
    """Fit one part in a pool worker; returns its result and the worker's process id."""
    if cache_dir:
        cache.enable(cache_dir)

    def chunk_done(n: int) -> None:
        _events.put(("chunk", n))
        if _stop.is_set():
            raise Stopped

    result = fit.fit(
        part.configs, part.seeds, checkpoint=part.checkpoint, progress=_QueueBar(unit),
        max_episodes=part.max_episodes, on_chunk=chunk_done,
        checkpoint_every=part.checkpoint_every, n_stages=part.n_stages,
    )  # fmt: skip
    return result, os.getpid()


def _fit_local(parts, n_workers, unit, cache_dir, bar, on_chunk, fitted) -> None:
    """``parts`` on a spawn-context process pool of ``n_workers``, into ``fitted``."""
    context = multiprocessing.get_context("spawn")
    events, stop = context.Queue(), context.Event()
    failures: list[BaseException] = []

    def relay() -> None:  # the workers' progress and chunks, in the driver
        while (event := events.get()) is not None:
            kind, value = event
            try:
                if kind == "progress" and bar is not None:
                    bar.update(value)
                elif kind == "chunk" and on_chunk is not None and not failures:
                    on_chunk(value)
            except BaseException as err:  # noqa: BLE001 (raised again below)
                failures.append(err)
                stop.set()

    relay_thread = threading.Thread(target=relay, daemon=True)
    relay_thread.start()
    initargs = (worker_env(), events, stop, os.getpid())
    pool = concurrent_futures.ProcessPoolExecutor(
        min(n_workers, len(parts)), mp_context=context, initializer=_start_worker,
        initargs=initargs,
    )  # fmt: skip
    pids: dict[int, int] = {}  # process id -> worker number, in order of first result
    try:
        futures = {pool.submit(_fit_part, part, unit, cache_dir): part for part in parts}
        for future in concurrent_futures.as_completed(futures):
            part = futures[future]
            try:
                result, pid = future.result()
            except concurrent_futures.process.BrokenProcessPool:
                stop.set()
                raise RuntimeError(
                    "a sweep worker died; its checkpoints are kept: rerun the sweep to resume"
                ) from None
            except Stopped:
                continue
            except BaseException:
                stop.set()
                raise
            _save_done(part, result)
            fitted[part.group, part.k] = (result, pids.setdefault(pid, len(pids)))
    except BaseException:  # Ctrl-C or a failure: the other workers stop after their chunk
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        events.put(None)
        relay_thread.join()
    if failures:
        raise failures[0]


# ------------------------------------------------------------------ many machines: Ray


def ray_workers() -> int:
    """The CPUs of the Ray cluster (``RAY_ADDRESS``, else a local instance started here)."""
    return int(_ray().cluster_resources().get("CPU", 1))


def _ray() -> Any:
    """Ray, connected (once) to ``RAY_ADDRESS``'s cluster or a local instance."""
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "backend ray: Ray is not installed (make extras, or pip install -r "
            "requirements-extras.lock)"
        ) from None
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS") or None
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray


def _fit_part_ray(part: Part, cache_dir: str | None) -> tuple[Any, str]:
    """Fit one part in a Ray task; returns its result and where it ran."""
    if cache_dir:
        cache.enable(cache_dir)
    result = fit.fit(
        part.configs, part.seeds, checkpoint=part.checkpoint, progress=False,
        max_episodes=part.max_episodes, checkpoint_every=part.checkpoint_every,
        n_stages=part.n_stages,
    )  # fmt: skip
    return result, f"{os.uname().nodename}:{os.getpid()}"


def _fit_ray(parts, n_workers, unit, cache_dir, bar, on_chunk, fitted) -> None:
    """``parts`` as Ray tasks of one CPU each, saved by the driver as they finish."""
    ray = _ray()
    env = {k: worker_env()[k] for k in WORKER_VARIABLES}
    task = ray.remote(num_cpus=1, runtime_env={"env_vars": env})(_fit_part_ray)
    pending = {task.remote(part, cache_dir): part for part in parts}
    where: dict[str, int] = {}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            part = pending.pop(done[0])
            result, worker = ray.get(done[0])
            _save_done(part, result)
            fitted[part.group, part.k] = (result, where.setdefault(worker, len(where)))
            if bar is not None:
                bar.update(fit.progress_total(part.configs)[1])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
