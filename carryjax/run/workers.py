"""A sweep's runs over worker processes of one CPU device and one XLA thread each.

    fitted = workers.fit_groups(jobs, n_workers=2, bar=bar)  # in the sweep's process
    fitted.results[g], fitted.part_workers[g]                 # {group: FitResult}, who ran
    python -m carryjax.run.workers JOB_FILE RESULT_FILE            # what each worker runs
    workers.at_once([task, ...])  # fits in threads, the rest stopped when one fails

Why processes: XLA:CPU gives a process at least one pool thread per device, and a
program whose device cannot fill them keeps them all busy anyway (one run stepped alone
on one of two devices held 1.9 cores for one core's work). A sweep's groups end in tails
of a few slow runs, so in one process those tails take the cores from the groups still
running. A worker started here has one CPU device and ``PJRT_NPROC=1``: one pool thread.

Each group's runs are dealt to parts in turn (run ``i`` to part ``i mod p``, ``p`` the
fewer of the workers and the group's seeds, so every part holds some of each arm), and
every group's parts wait in one queue, the largest first (``part_queue``). A worker asks for
the next part when it has none, fits it (``fit.fit``, with the group's stage count and
episode length) and asks again, so no worker idles while a part waits, and the parts
that run long leave the short ones to the other workers. A worker fits one part at a
time: as threads on its one pool thread, its parts took more CPU for the same chunks
(in the paper grid twice the system time, 2 to 7% more CPU seconds). ``merge`` puts a
group's parts back in run order. A run's numbers do not depend on its neighbours, tile,
device or worker (``carryjax.run.fit``), so they are the bits of the one-process sweep. Each
part checkpoints on its own (``group-<g>-part-<k>-of-<p>.npz``), whichever worker fits
it; a killed sweep resumes from them when rerun with the same number of workers.
"""

from __future__ import annotations

import concurrent.futures as concurrent_futures
import dataclasses
import os
import pickle
import queue
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from carryjax.learn import runspec
from carryjax.run import cache, fit, io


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
class _Part:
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


@dataclasses.dataclass(frozen=True)
class _WorkerJob:
    parts: tuple[_Part, ...]
    unit: str  # what the progress bar counts ("step" or "ep")
    cache_dir: str | None  # JAX's persistent compilation cache, as the parent's


class Stopped(Exception):
    """A task of ``at_once`` stopped because another failed or the caller was interrupted."""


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


def part_queue(jobs: Sequence[GroupJob], n_workers: int) -> list[_Part]:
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
            parts.append(_Part(
                job.index, k, p, tuple(job.configs[k::p]), tuple(job.seeds[k::p]),
                n_stages, max_episodes, ckpt, job.checkpoint_every,
            ))  # fmt: skip
    return sorted(parts, key=lambda part: -len(part.seeds))  # stable: ties keep their order


class _Dispenser:
    """The queue's parts handed out one at a time, to whichever worker asks first."""

    def __init__(self, parts: Sequence[_Part]) -> None:
        self._parts, self._next, self._lock = list(parts), 0, threading.Lock()
        self.workers: dict[tuple[int, int], int] = {}  # (group, k) -> the worker fitting it

    def take(self, worker: int) -> int | None:
        """The index in the queue of ``worker``'s next part, or None once all are taken."""
        with self._lock:
            if self._next == len(self._parts):
                return None
            i, self._next = self._next, self._next + 1
            self.workers[self._parts[i].group, self._parts[i].k] = worker
            return i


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


class Fitted(NamedTuple):
    """What ``fit_groups`` returns."""

    results: dict[int, Any]  # group -> its fit.FitResult, the parts merged
    part_workers: dict[int, list[int]]  # group -> [k] the worker that fitted part k
    part_compile_seconds: dict[int, list[float]]  # group -> [k] part k's compile seconds


def fit_groups(
    jobs: Sequence[GroupJob],
    n_workers: int,
    *,
    bar: Any = None,
    on_chunk: Callable[[int], None] | None = None,
    cache_dir: str | None = None,
) -> Fitted:
    """Fit every job's runs over ``n_workers`` worker processes, the parts of
    ``part_queue`` handed to whichever worker asks first.

    Args:
      bar: advanced by the workers' progress: anything with ``update(n)`` and a ``unit``,
        what it counts ("step" or "ep", ``fit.progress_total``); None: no progress.
      on_chunk: called with a part's chunk number after each of its chunks; if it raises,
        every worker is stopped (their checkpoints stay) and the exception is raised here.

    Raises:
      The first exception a worker's fit raised (the others are stopped), or
      RuntimeError naming a worker that died without a result.
    """
    parts = part_queue(jobs, n_workers)
    dispenser = _Dispenser(parts)
    unit = bar.unit if bar is not None else "ep"  # what the workers count, if anyone reads it
    with tempfile.TemporaryDirectory(prefix="carryjax-workers-") as tmp:
        procs, readers, failures = [], [], []
        lock = threading.Lock()

        def read(w: int, proc: subprocess.Popen) -> None:
            for line in proc.stdout:
                kind, _, value = line.strip().partition(" ")
                try:
                    if kind == "next":  # the worker is free: its next part, or the end
                        i = dispenser.take(w)
                        proc.stdin.write("end\n" if i is None else f"part {i}\n")
                        proc.stdin.flush()
                    elif kind == "progress" and bar is not None:
                        with lock:
                            bar.update(int(value))
                    elif kind == "chunk" and on_chunk is not None:
                        on_chunk(int(value))
                except OSError:  # the worker died as it asked: its exit code tells
                    break
                except BaseException as err:  # noqa: BLE001 (re-raised by fit_groups)
                    failures.append(err)
                    _stop(procs)
                    return
            if proc.wait() != 0:  # a failed worker: the others stop too (checkpoints stay)
                _stop(procs)

        try:
            job_file = Path(tmp) / "job.pkl"  # every worker's: the whole queue
            job_file.write_bytes(pickle.dumps(_WorkerJob(tuple(parts), unit, cache_dir)))
            for w in range(min(n_workers, len(parts))):
                result = Path(tmp) / f"result-{w}.pkl"
                proc = subprocess.Popen(
                    [sys.executable, "-m", "carryjax.run.workers", str(job_file), str(result)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=worker_env(),
                )  # fmt: skip
                procs.append((proc, result))
                readers.append(threading.Thread(target=read, args=(w, proc), daemon=True))
                readers[-1].start()
            for t in readers:
                t.join()
            for proc, _ in procs:
                proc.wait()
        except BaseException:  # Ctrl-C: stop the workers, keep their checkpoints
            _stop(procs)
            raise
        if failures:
            raise failures[0]
        outs = [pickle.loads(path.read_bytes()) if path.is_file() else None for _, path in procs]
        errors = [out["error"] for out in outs if out is not None and "error" in out]
        if errors:  # a worker's own error first: the others were stopped because of it
            raise errors[0]
        for w, ((proc, _), out) in enumerate(zip(procs, outs, strict=True)):
            if out is None:
                raise RuntimeError(
                    f"sweep worker {w} exited with code {proc.returncode} and no result; "
                    "its checkpoints are kept: rerun the sweep to resume"
                )
        results: dict[int, list[Any]] = {}
        for out in outs:
            for part, result in out["parts"]:
                results.setdefault(part.group, [None] * part.p)[part.k] = result
    part_workers = {
        g: [dispenser.workers[g, k] for k in range(len(rs))] for g, rs in results.items()
    }
    compiles = {g: [r.compile_seconds for r in rs] for g, rs in results.items()}
    return Fitted({g: merge(rs) for g, rs in results.items()}, part_workers, compiles)


def _stop(procs: list) -> None:
    for proc, _ in procs:
        if proc.poll() is None:
            proc.terminate()
        if proc.stdin is not None:
            proc.stdin.close()


# -------------------------------------------------------------------- the worker side


class _PipeBar:
    """The progress bar of a worker's fits: counts written to stdout for the parent."""

    def __init__(self, unit: str) -> None:
        self.unit, self._lock = unit, threading.Lock()

    def update(self, n: int) -> None:
        if n:
            self.emit(f"progress {n}")

    def emit(self, line: str) -> None:
        with self._lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()


def _run(job: _WorkerJob, take: Callable[[], int | None], bar: _PipeBar) -> list[tuple[_Part, Any]]:
    """Fit the parts ``take()`` names (indices into ``job.parts``), one at a time, until
    it says None."""
    if job.cache_dir:
        cache.enable(job.cache_dir)
    fitted = []
    while (i := take()) is not None:
        part = job.parts[i]
        fitted.append((part, fit.fit(
            part.configs, part.seeds, checkpoint=part.checkpoint, progress=bar,
            max_episodes=part.max_episodes, on_chunk=lambda n: bar.emit(f"chunk {n}"),
            checkpoint_every=part.checkpoint_every, n_stages=part.n_stages,
        )))  # fmt: skip
    return fitted


def _parent_lines() -> queue.Queue:
    """The parent's answers on stdin, line by line. Its end (the pipe closed: the sweep's
    process ended, however it ended) ends this worker (the parts' last checkpoints stay
    for a resume)."""
    lines: queue.Queue = queue.Queue()

    def read() -> None:
        for line in sys.stdin:
            lines.put(line.strip())
        os._exit(3)

    threading.Thread(target=read, daemon=True).start()
    return lines


def main(argv: list[str]) -> int:
    """``argv``: the job file, and the file to pickle ``{"parts": [(part, FitResult)]}``
    or ``{"error": exception}`` into."""
    lines = _parent_lines()
    job: _WorkerJob = pickle.loads(Path(argv[0]).read_bytes())
    bar = _PipeBar(job.unit)

    def take() -> int | None:
        bar.emit("next")
        kind, _, value = lines.get().partition(" ")
        return int(value) if kind == "part" else None

    try:
        out = {"parts": _run(job, take, bar)}
        code = 0
    except Exception as err:  # noqa: BLE001 (raised again in the parent)
        out, code = {"error": err}, 1
    try:
        data = pickle.dumps(out)
    except Exception:  # noqa: BLE001 (an exception that does not pickle: its message)
        err = out["error"]
        data = pickle.dumps({"error": RuntimeError(f"{type(err).__name__}: {err}")})
    io.atomic_write_bytes(Path(argv[1]), data)
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
