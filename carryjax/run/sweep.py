"""The paper's ablation grid as declarative sweeps, run as a handful of jitted programs.

    python -m carryjax sweep sweeps/paper.toml [--out runs/paper] [--workers N]
    RAY_ADDRESS=auto python -m carryjax sweep sweeps/paper.toml --backend ray

A sweep file names ablations; each ablation names arms; an arm is the sweep's ``[base]``
overrides plus its own, applied to ``TrainConfig()`` (keys as in ``--set``). Arms that
come out identical (e.g. "hard, random sampling" is both the sampling ablation's
baseline and the curriculum ablation's "normal") run once. Arms whose programs have the
same static shape (``runspec.Static``) form a group and run as one program vmapped over
arms x seeds. On a CPU host every group's runs are cut in parts that worker processes,
one per core, each with one device and one XLA thread, take from one queue as they
become free (``carryjax.run.workers``, ``--workers``: a process pool here, or Ray tasks
across a cluster with ``--backend ray``): a worker compiles its next part while the
others run, and no core idles while a part waits. With ``--workers 0`` (and on other
backends) the groups run in this process at once, a thread each, sharded over every JAX
device, and with ``--distributed`` over every process of a ``jax.distributed`` cluster,
one group after another.
The schedule changes the wall time only; every run's numbers are the same bits as in a
sweep run group by group (``--sequential``).

Results, under ``runs/<sweep>/``:
  sweep.json             the grid: ablations, arm directories, groups, wall times
  <arm>/results.npz      arrays [seed, episode], [seed, chunk, stage], [seed, stage], [seed]
  <arm>/params.npz       final network weights, [seed, ...] per layer
  <arm>/run.json         config, seeds, versions, devices, compile and run wall times
A killed sweep resumes from its last chunk: rerun the same command. A directory an
older carryjax wrote (a run.json whose config lacks a field, has one unknown here, or
names its arm otherwise: arm names hash every field) is refused, exit 2, before
anything is written: rerun the sweep into a new directory.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import jax
import numpy as np

from carryjax.learn import config, curriculum, runspec
from carryjax.run import cache, checkpoint, fit, io, results, utilisation, workers
from carryjax.run.progress import SWEEP_SMOOTHING
from carryjax.run.progress import bar as progress_bar
from carryjax.run.workers import at_once, default_workers, pays_off

SWEEP_KEYS = ("name", "seeds", "first_seed", "plan", "base", "ablation")
ABLATION_KEYS = ("name", "claim", "arms")


@dataclasses.dataclass(frozen=True)
class Arm:
    key: str  # directory name under runs/<sweep>/
    config: config.TrainConfig
    overrides: dict[str, Any]  # base + the arm's own, as written in the sweep file
    labels: tuple[tuple[str, str], ...]  # (ablation, arm label) pairs that name it


@dataclasses.dataclass(frozen=True)
class Ablation:
    name: str
    claim: str
    arms: dict[str, str]  # label -> arm key, in the file's order


@dataclasses.dataclass(frozen=True)
class Sweep:
    name: str
    seeds: tuple[int, ...]
    arms: dict[str, Arm]  # key -> Arm, in first-seen order
    ablations: tuple[Ablation, ...]
    source: str  # the sweep file's text, kept with the results
    # The analysis plan the sweep is judged under (a file beside the sweep file), and its
    # SHA-256 when the sweep was read: recorded in sweep.json.
    plan: Path | None = None
    plan_sha256: str | None = None


def _arm_key(cfg: config.TrainConfig) -> str:
    """Readable and unique: the four ablated factors, plus a hash of every field of the
    config (``dataclasses.asdict``: a field added to ``TrainConfig`` renames every arm)."""
    digest = hashlib.sha256(repr(dataclasses.asdict(cfg)).encode()).hexdigest()[:6]
    e = cfg.env
    return f"{cfg.schedule}-{e.bounds}-{cfg.dqn.sampling}-{e.action_set}-{digest}"


def _check_keys(table: dict, allowed: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in allowed:
            hint = config._did_you_mean(key, list(allowed))
            raise config.ConfigError(f"{where}{key}: unknown key{hint}")


def parse_sweep(text: str, source: str = "<sweep>") -> Sweep:
    """A ``Sweep`` from TOML text; every arm's config is validated.

    Raises:
      ConfigError: one line naming the key (``ablation[name].arms.label.key``) at fault.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise config.ConfigError(f"{source}: not valid TOML ({err})") from None
    _check_keys(raw, SWEEP_KEYS, "")
    name = raw.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise config.ConfigError("name: must be a non-empty string without '/'")
    seeds = raw.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise config.ConfigError(f"seeds: must be an integer >= 1, got {seeds!r}")
    first = raw.get("first_seed", 0)  # seeds first_seed .. first_seed + seeds - 1
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise config.ConfigError(f"first_seed: must be an integer >= 0, got {first!r}")
    plan, plan_sha = raw.get("plan"), None
    if plan is not None:
        if not isinstance(plan, str) or not plan:
            raise config.ConfigError(f"plan: must be a file name, got {plan!r}")
        plan = Path(source).parent / plan
        if not plan.is_file():
            raise config.ConfigError(f"plan: {plan}: no such plan file")
        plan_sha = io.file_sha256(plan)
    base = raw.get("base", {})
    if not isinstance(base, dict):
        raise config.ConfigError("base: must be a table of overrides")
    try:
        config.apply_overrides(config.TrainConfig(), dict(base))
    except config.ConfigError as err:
        raise config.ConfigError(f"base.{err}") from None
    tables = raw.get("ablation", [])
    if not isinstance(tables, list) or not tables:
        raise config.ConfigError("ablation: need at least one [[ablation]] table")

    arms: dict[str, Arm] = {}
    ablations = []
    for i, table in enumerate(tables):
        if not isinstance(table, dict):
            raise config.ConfigError(f"ablation[{i}]: must be a table, as in [[ablation]]")
        where = f"ablation[{table.get('name', i)}]."
        _check_keys(table, ABLATION_KEYS, where)
        if not isinstance(table.get("name"), str):
            raise config.ConfigError(f"{where}name: must be a string")
        arm_tables = table.get("arms", {})
        if not isinstance(arm_tables, dict) or not arm_tables:
            raise config.ConfigError(f"{where}arms: need at least one arm")
        labels = {}
        for label, overrides in arm_tables.items():
            if not isinstance(overrides, dict):
                raise config.ConfigError(f"{where}arms.{label}: must be a table of overrides")
            merged = {**base, **overrides}
            try:
                # curriculum.check: a start qualifies for each band of an "auto" arm
                cfg = curriculum.check(config.apply_overrides(config.TrainConfig(), merged))
            except config.ConfigError as err:
                raise config.ConfigError(f"{where}arms.{label}.{err}") from None
            key = _arm_key(cfg)
            seen = arms.get(key)
            names = (seen.labels if seen else ()) + ((table["name"], label),)
            arms[key] = Arm(key=key, config=cfg, overrides=merged, labels=names)
            labels[label] = key
        ablations.append(Ablation(table["name"], str(table.get("claim", "")), labels))
    seed_range = tuple(range(first, first + seeds))
    return Sweep(name, seed_range, arms, tuple(ablations), text, plan, plan_sha)


def load_sweep(path: Path | str) -> Sweep:
    path = Path(path)
    if not path.is_file():
        raise config.ConfigError(f"{path}: no such sweep file")
    return parse_sweep(path.read_text(), str(path))


def groups(sweep: Sweep) -> list[list[Arm]]:
    """Arms whose programs share a static shape, in first-seen order: one compile each."""
    by_static: dict[Any, list[Arm]] = {}
    for arm in sweep.arms.values():
        by_static.setdefault(runspec.static_of(arm.config), []).append(arm)
    return list(by_static.values())


# ------------------------------------------------------------------------- running


def _check_old_runs(sweep: Sweep, out: Path) -> None:
    """Raise ``results.OldRunError`` naming the first run.json under ``out`` that another
    carryjax wrote: its config lacks a field of this one's or has one it does not know
    (``results.check_run_config``), or it is an arm of ``sweep`` under the name an older
    carryjax gave it (names hash every field of the config since). Only the run.json
    files are read; nothing is written."""
    if not out.is_dir():
        return
    keys = {_config_json(dataclasses.asdict(a.config)): k for k, a in sweep.arms.items()}
    for meta in sorted(out.glob("*/run.json")):
        try:
            run = io.load_json(meta)
        except io.CorruptFileError:
            continue  # a damaged arm's group runs again (``_arm_done``)
        results.check_run_config(meta, run)
        name = meta.parent.name
        key = keys.get(_config_json(run["config"]))
        if run.get("arm") == name and key not in (None, name):
            raise results.OldRunError(
                f"{meta}: written by an older carryjax (arm {key} under its old name); "
                f"{results.RERUN}"
            )


def _config_json(cfg: dict[str, Any]) -> str:
    """A config as run.json holds it (tuples as lists), as one comparable string."""
    return json.dumps(cfg, sort_keys=True)


def _fingerprint(arm: Arm, seeds: tuple[int, ...]) -> str:
    return checkpoint.fingerprint_of([arm.config] * len(seeds), seeds)


def _arm_done(out: Path, arm: Arm, seeds: tuple[int, ...]) -> bool:
    """Whether the arm's files are all there, whole, and of this config and seed set.

    Every file is read back in full: a truncated or corrupt one is named on the console
    and its group is run again (results are deterministic, so the rerun rewrites the
    same numbers), never counted as done.
    """
    meta, *arrays = (out / arm.key / n for n in ("run.json", "results.npz", "params.npz"))
    if not all(f.is_file() for f in (meta, *arrays)):
        return False
    try:
        if io.load_json(meta).get("fingerprint") != _fingerprint(arm, seeds):
            return False
        for f in arrays:
            io.load_npz(f)
    except io.CorruptFileError as err:
        print(f"warning: {err}; running its group again", file=sys.stderr)
        return False
    return True


def run_sweep(
    sweep: Sweep,
    out: Path | str,
    *,
    devices=None,
    progress: bool = True,
    on_chunk=None,
    checkpoint_every: float = 30.0,
    concurrent: bool = True,
    workers: int = 0,
    backend: str = "local",
) -> dict[str, Any]:
    """Run every group not already done, write results, return the sweep's summary.

    Args:
      concurrent: run the groups at once, a thread each (one after another if False,
        and always under ``jax.distributed``, where every process must make its
        collectives in one order).
      workers: if above 0, the runs are fitted in this many worker processes of one CPU
        device each (``carryjax.run.workers``; ``devices`` and ``concurrent`` then play no
        part), with the same bits; 0 fits them in this process.
      backend: where the worker processes run: "local" (a process pool on this machine)
        or "ray" (Ray tasks on ``RAY_ADDRESS``'s cluster, else a local Ray instance).
    """
    out = Path(out)
    _check_old_runs(sweep, out)  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    if workers > 0:  # each worker's device is its process's only CPU device
        device_names = [f"{jax.devices('cpu')[0]} of worker {w}" for w in range(workers)]
    else:
        device_names = [str(d) for d in (devices or jax.devices())]
    arm_groups = groups(sweep)
    if jax.process_index() == 0:
        io.remove_stale_temps(out)  # left by a writer killed mid-write; never read
    t_sweep, cpu_start = time.perf_counter(), utilisation.cpu_seconds()
    unit, total = fit.progress_total(
        [a.config for arms in arm_groups for a in arms for _ in sweep.seeds]
    )
    shown = progress_bar(total, sweep.name, unit, enabled=bool(progress), smoothing=SWEEP_SMOOTHING)
    bar = _SharedBar(shown, unit)

    def run(g: int, arms: list[Arm], check: Callable[[], None]) -> dict[str, Any]:
        def chunk_done(n: int) -> None:
            check()  # another group failed or the sweep was interrupted: stop here
            if on_chunk is not None:
                on_chunk(n)

        label = f"group {g + 1}/{len(arm_groups)}"
        return _run_group(
            sweep, out, g, arms, label, device_names, devices=devices, progress=bar,
            on_chunk=chunk_done, checkpoint_every=checkpoint_every,
        )  # fmt: skip

    try:  # a failed group or Ctrl-C: the others stop after their next checkpoint
        if workers > 0:
            if jax.process_count() > 1:
                raise ValueError("workers: worker processes need a single-process sweep")
            summary_groups = _run_in_workers(
                sweep, out, arm_groups, device_names, bar=bar, on_chunk=on_chunk,
                checkpoint_every=checkpoint_every, backend=backend,
            )  # fmt: skip
        else:
            n_threads = len(arm_groups) if concurrent and jax.process_count() == 1 else 1
            tasks = [partial(run, g, arms) for g, arms in enumerate(arm_groups)]
            summary_groups = at_once(tasks, n_threads)
    finally:
        bar.close()
    wall = time.perf_counter() - t_sweep
    summary = {
        "name": sweep.name,
        "seeds": list(sweep.seeds),
        "source": sweep.source,
        "ablations": [dataclasses.asdict(a) for a in sweep.ablations],
        "arms": {k: [list(x) for x in a.labels] for k, a in sweep.arms.items()},
        "groups": summary_groups,
        "wall_seconds": wall,
        **utilisation.of(summary_groups),
        **utilisation.cpu_busy(utilisation.cpu_seconds() - cpu_start, wall, default_workers()),
        "versions": results.versions(),
        "devices": device_names,
        "machine": results.machine(),
    }
    if sweep.plan is not None:
        summary |= {"plan": str(sweep.plan), "plan_sha256": sweep.plan_sha256}
    if jax.process_index() == 0:
        io.atomic_write_json(out / "sweep.json", summary)
    return summary


class _SharedBar:
    """One progress bar for the whole sweep, advanced by every group's thread."""

    def __init__(self, bar: Any, unit: str) -> None:
        self._bar, self._lock = bar, threading.Lock()
        self.unit = unit  # what the groups count into it ("step" or "ep")

    def update(self, n: int) -> None:
        with self._lock:
            self._bar.update(n)

    def close(self) -> None:
        self._bar.close()


def _run_group(
    sweep: Sweep,
    out: Path,
    g: int,
    arms: list[Arm],
    label: str,
    device_names: list[str],
    **fit_options: Any,
) -> dict[str, Any]:
    """Fit one group's runs (arms x seeds) unless its results are all there, write each
    arm's files, and return the group's entry of sweep.json."""
    checkpoint_file = out / ".checkpoints" / f"group-{g}.npz"
    done = _done_entry(sweep, out, arms, label, _checkpoints_of(out, g))
    if done is not None:
        return done
    configs, run_seeds = _group_runs(sweep, arms)
    if checkpoint_file.exists():
        io.load_npz(checkpoint_file)  # a damaged checkpoint is named before a compile
    t0 = time.perf_counter()
    result = fit.fit(configs, run_seeds, checkpoint=checkpoint_file, **fit_options)
    wall = time.perf_counter() - t0
    return _record_group(sweep, out, g, arms, result, wall, device_names, _checkpoints_of(out, g))


def _run_in_workers(
    sweep: Sweep,
    out: Path,
    arm_groups: list[list[Arm]],
    device_names: list[str],
    *,
    bar: Any,
    on_chunk: Any,
    checkpoint_every: float,
    backend: str,
) -> list[dict[str, Any]]:
    """Every group not already done, over one worker process per name in
    ``device_names`` (``carryjax.run.workers``); the groups' entries of sweep.json, in order."""
    entries: dict[int, dict[str, Any]] = {}
    jobs = []
    for g, arms in enumerate(arm_groups):
        label = f"group {g + 1}/{len(arm_groups)}"
        done = _done_entry(sweep, out, arms, label, _checkpoints_of(out, g))
        if done is not None:
            entries[g] = done
            continue
        configs, run_seeds = _group_runs(sweep, arms)
        jobs.append(workers.GroupJob(g, tuple(configs), tuple(run_seeds), len(sweep.seeds),
                                     out / ".checkpoints", checkpoint_every))  # fmt: skip
    t0 = time.perf_counter()
    fitted = workers.fit_groups(
        jobs, len(device_names), bar=bar, on_chunk=on_chunk,
        cache_dir=jax.config.jax_compilation_cache_dir, backend=backend,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    for job in jobs:
        arms, ckpts = arm_groups[job.index], _checkpoints_of(out, job.index)
        entries[job.index] = _record_group(
            sweep, out, job.index, arms, fitted.results[job.index], wall, device_names, ckpts,
            parts={"part_workers": fitted.part_workers[job.index],
                   "part_compile_seconds": fitted.part_compile_seconds[job.index]},
        )  # fmt: skip
    return [entries[g] for g in range(len(arm_groups))]


def _checkpoints_of(out: Path, g: int) -> list[Path]:
    """Group ``g``'s checkpoints in either mode: the whole group's, its parts' and the
    parts' finished results (``workers.done_path``)."""
    ckpt_dir = out / ".checkpoints"
    parts = [*ckpt_dir.glob(f"group-{g}-part-*.npz"), *ckpt_dir.glob(f"group-{g}-part-*.done.pkl")]
    return [ckpt_dir / f"group-{g}.npz", *parts]


def _group_runs(sweep: Sweep, arms: list[Arm]) -> tuple[list[config.TrainConfig], list[int]]:
    """A group's runs, arm by arm, each arm's seeds in order: configs and seeds."""
    return [a.config for a in arms for _ in sweep.seeds], [s for _ in arms for s in sweep.seeds]


def _done_entry(
    sweep: Sweep, out: Path, arms: list[Arm], label: str, checkpoints: list[Path]
) -> dict[str, Any] | None:
    """The group's entry of sweep.json (its arms and its run.json's "group") if every
    arm's results are there, else None."""
    if not all(_arm_done(out, a, sweep.seeds) for a in arms):
        return None
    if jax.process_index() == 0:  # killed after its results were written, before the unlink
        for path in checkpoints:
            path.unlink(missing_ok=True)
    names = ", ".join(a.key.rsplit("-", 1)[0] for a in arms)
    print(f"{label} already done: {names}", file=sys.stderr)
    return {"arms": [a.key for a in arms], **io.load_json(out / arms[0].key / "run.json")["group"]}


def _record_group(
    sweep: Sweep,
    out: Path,
    g: int,
    arms: list[Arm],
    result: fit.FitResult,
    wall: float,
    device_names: list[str],
    checkpoints: list[Path],
    parts: dict[str, list] | None = None,
) -> dict[str, Any]:
    """Write each arm's files from the group's result, delete its checkpoints, report
    failed runs; the group's entry of sweep.json (its arms and the run.json "group"),
    with ``parts``, each part's worker and compile seconds for a sweep in workers."""
    seeds = sweep.seeds
    group_meta = {
        "index": g,
        "compile_seconds": result.compile_seconds,
        "run_seconds": result.run_seconds,
        "wall_seconds": wall,
        "chunks": result.chunks,
        "runs": len(arms) * len(seeds),
        "lockstep_steps": int(np.max(result.env_steps)) // arms[0].config.n_envs,
        # Run-steps computed (idle lanes of busy tiles included): with run_seconds,
        # the cost of one run-step of this program (Fig. 9's wall time).
        "lane_steps": result.lane_steps,
        "env_steps": int(np.sum(result.env_steps, dtype=np.int64)),
        "moves": result.moves,
    }
    group_meta.update(parts or {})
    if jax.process_index() == 0:
        for i, arm in enumerate(arms):
            rows = slice(i * len(seeds), (i + 1) * len(seeds))
            _write_arm(out, arm, seeds, result, rows, group_meta, device_names)
        for path in checkpoints:
            path.unlink(missing_ok=True)
    _report_failures(arms, seeds, result)
    return {"arms": [a.key for a in arms], **group_meta}


def _write_arm(
    out: Path,
    arm: Arm,
    seeds: tuple[int, ...],
    result: fit.FitResult,
    rows: slice,
    group_meta: dict[str, Any],
    device_names: list[str],
) -> None:
    """One arm's rows of a group's result as its files under ``out / arm.key``."""
    meta = {
        "arm": arm.key,
        "labels": [list(x) for x in arm.labels],
        "fingerprint": _fingerprint(arm, seeds),
        "group": group_meta,
        "arm_wall_seconds": float(np.max(result.finished_at[rows])),
        **results.run_metadata(arm.config, seeds, arm.overrides, device_names),
    }
    results.write_results(out / arm.key, arm.config, result, rows, seeds, meta)


def _report_failures(arms: list[Arm], seeds: tuple[int, ...], result: fit.FitResult) -> None:
    for i, arm in enumerate(arms):
        for j, seed in enumerate(seeds):
            episode = int(result.failed_episode[i * len(seeds) + j])
            if episode >= 0:
                print(
                    f"warning: {arm.key} seed {seed} FAILED: non-finite loss or weights at "
                    f"episode {episode}; it is marked failed and left out of the figures",
                    file=sys.stderr,
                )


def _parser(prog: str = "python -m carryjax sweep") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Run a sweep file (see sweeps/).")
    parser.add_argument("sweep", type=Path, help="e.g. sweeps/paper.toml")
    parser.add_argument("--out", type=Path, default=None, help="default: runs/<name>")
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (its settings come from the environment)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument(
        "--sequential", action="store_true", help="run the groups one after another"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="worker processes of one CPU device each (default: one per CPU core on a CPU "
        "host, one per CPU of the cluster with --backend ray; 0: every run in this "
        "process over its devices)",
    )
    parser.add_argument(
        "--backend",
        choices=workers.BACKENDS,
        default="local",
        help="where the worker processes run: a process pool on this machine (local) or "
        "Ray tasks on the cluster of RAY_ADDRESS, else a local Ray instance (ray)",
    )
    parser.add_argument(
        "--checkpoint-every",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="checkpoint after the first chunk, then at most this often (0: every chunk)",
    )
    return parser


def main(argv: list[str] | None = None, prog: str = "python -m carryjax sweep") -> int:
    parser = _parser(prog)
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 0:
        parser.error(f"--workers must be 0 or more, not {args.workers}")
    cache.enable()  # a repeated sweep loads its programs instead of compiling them
    try:
        sweep = load_sweep(args.sweep)
    except config.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.distributed:
        jax.distributed.initialize()
    if args.backend == "ray" and (args.distributed or args.workers == 0):
        parser.error("--backend ray runs worker processes: not with --distributed or --workers 0")
    n_workers = args.workers
    if args.backend == "ray":
        try:
            cluster = workers.ray_workers()  # connects, or says why it cannot
        except RuntimeError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        n_workers = cluster if n_workers is None else n_workers
    elif n_workers is None:
        n_workers = default_workers() if pays_off() and not args.sequential else 0
    out = args.out or Path("runs") / sweep.name
    n_groups = len(groups(sweep))
    print(
        f"sweep {sweep.name}: {len(sweep.arms)} arms x {len(sweep.seeds)} seeds in "
        f"{n_groups} programs -> {out}",
        file=sys.stderr,
    )
    try:
        summary = run_sweep(
            sweep, out, progress=not args.no_progress, checkpoint_every=args.checkpoint_every,
            concurrent=not args.sequential, workers=n_workers, backend=args.backend,
        )  # fmt: skip
    except io.CorruptFileError as err:
        print(f"error: {err}; delete it to recompute it from the start", file=sys.stderr)
        return 2
    except results.OldRunError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"sweep {sweep.name} done in {summary['wall_seconds']:.1f} s -> {out}")
    # No rate here: a sweep runs no benchmark. Its utilisation comes from its sweep.json.
    print(
        f"{utilisation.line(summary)} (utilisation: python -m carryjax bench --utilisation {out})"
    )
    return 0
