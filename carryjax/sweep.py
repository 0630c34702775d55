"""The paper's ablation grid as declarative sweeps, run as a handful of jitted programs.

    python -m carryjax.sweep sweeps/paper.toml [--out runs/paper] [--distributed]

A sweep file names ablations; each ablation names arms; an arm is the sweep's ``[base]``
overrides plus its own, applied to ``TrainConfig()`` (keys as in ``--set``). Arms that
come out identical (e.g. "hard, random sampling" is both the sampling ablation's
baseline and the curriculum ablation's "normal") run once. Arms whose programs have the
same static shape (``train.Static``) form a group and run as one program vmapped over
arms x seeds, sharded over every JAX device; with ``--distributed`` over every process
of a ``jax.distributed`` cluster too.

Results, under ``runs/<sweep>/``:
  sweep.json             the grid: ablations, arm directories, groups, wall times
  <arm>/results.npz      arrays [seed, episode], [seed, chunk, stage], [seed, stage], [seed]
  <arm>/params.npz       final network weights, [seed, ...] per layer
  <arm>/run.json         config, seeds, versions, devices, compile and run wall times
A killed sweep resumes from its last chunk: rerun the same command.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # before jax starts: both CPU cores as two devices
    os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import argparse
import dataclasses
import hashlib
import importlib.metadata
import platform
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from carryjax import config as C
from carryjax import io

SWEEP_KEYS = ("name", "seeds", "base", "ablation")
ABLATION_KEYS = ("name", "claim", "arms")


@dataclasses.dataclass(frozen=True)
class Arm:
    key: str  # directory name under runs/<sweep>/
    config: C.TrainConfig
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


def _arm_key(config: C.TrainConfig) -> str:
    """Readable and unique: the four ablated factors, plus a hash of everything."""
    digest = hashlib.sha256(repr(dataclasses.asdict(config)).encode()).hexdigest()[:6]
    e = config.env
    return f"{config.schedule}-{e.bounds}-{config.dqn.sampling}-{e.action_set}-{digest}"


def _check_keys(table: dict, allowed: tuple[str, ...], where: str) -> None:
    import difflib

    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise C.ConfigError(f"{where}{key}: unknown key{hint}")


def parse_sweep(text: str, source: str = "<sweep>") -> Sweep:
    """A ``Sweep`` from TOML text; every arm's config is validated.

    Raises:
      ConfigError: one line naming the key (``ablation[name].arms.label.key``) at fault.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise C.ConfigError(f"{source}: not valid TOML ({err})") from None
    _check_keys(raw, SWEEP_KEYS, "")
    name = raw.get("name")
    if not isinstance(name, str) or not name or "/" in name:
        raise C.ConfigError("name: must be a non-empty string without '/'")
    seeds = raw.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise C.ConfigError(f"seeds: must be an integer >= 1, got {seeds!r}")
    base = raw.get("base", {})
    if not isinstance(base, dict):
        raise C.ConfigError("base: must be a table of overrides")
    try:
        C.apply_overrides(C.TrainConfig(), dict(base))
    except C.ConfigError as err:
        raise C.ConfigError(f"base.{err}") from None
    tables = raw.get("ablation", [])
    if not isinstance(tables, list) or not tables:
        raise C.ConfigError("ablation: need at least one [[ablation]] table")

    arms: dict[str, Arm] = {}
    ablations = []
    for i, table in enumerate(tables):
        if not isinstance(table, dict):
            raise C.ConfigError(f"ablation[{i}]: must be a table, as in [[ablation]]")
        where = f"ablation[{table.get('name', i)}]."
        _check_keys(table, ABLATION_KEYS, where)
        if not isinstance(table.get("name"), str):
            raise C.ConfigError(f"{where}name: must be a string")
        arm_tables = table.get("arms", {})
        if not isinstance(arm_tables, dict) or not arm_tables:
            raise C.ConfigError(f"{where}arms: need at least one arm")
        labels = {}
        for label, overrides in arm_tables.items():
            if not isinstance(overrides, dict):
                raise C.ConfigError(f"{where}arms.{label}: must be a table of overrides")
            merged = {**base, **overrides}
            try:
                config = C.apply_overrides(C.TrainConfig(), merged)
            except C.ConfigError as err:
                raise C.ConfigError(f"{where}arms.{label}.{err}") from None
            key = _arm_key(config)
            seen = arms.get(key)
            names = (seen.labels if seen else ()) + ((table["name"], label),)
            arms[key] = Arm(key=key, config=config, overrides=merged, labels=names)
            labels[label] = key
        ablations.append(Ablation(table["name"], str(table.get("claim", "")), labels))
    return Sweep(name, tuple(range(seeds)), arms, tuple(ablations), text)


def load_sweep(path: Path | str) -> Sweep:
    path = Path(path)
    if not path.is_file():
        raise C.ConfigError(f"{path}: no such sweep file")
    return parse_sweep(path.read_text(), str(path))


def groups(sweep: Sweep) -> list[list[Arm]]:
    """Arms whose programs share a static shape, in first-seen order: one compile each."""
    from carryjax.train import static_of

    by_static: dict[Any, list[Arm]] = {}
    for arm in sweep.arms.values():
        by_static.setdefault(static_of(arm.config), []).append(arm)
    return list(by_static.values())


# ------------------------------------------------------------------------- running


def _versions() -> dict[str, str]:
    names = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "carryjax")
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def cpu_model() -> str:
    """The CPU's model name (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _machine() -> dict[str, Any]:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform()}


def _fingerprint(arm: Arm, seeds: tuple[int, ...]) -> str:
    from carryjax.train import fingerprint_of

    return fingerprint_of([arm.config] * len(seeds), seeds)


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


def write_results(
    directory: Path, config: C.TrainConfig, result, rows: slice, seeds, meta: dict
) -> None:
    """Runs ``rows`` of a ``FitResult``, all of one config, as plain files in ``directory``:
    results.npz (arrays ``[seed, ...]``), params.npz (final weights) and run.json."""
    from flax import traverse_util

    n_episodes = config.total_episodes
    arrays: dict[str, np.ndarray] = {"seeds": np.asarray(seeds)}
    for k, v in result.metrics.items():
        arrays[f"metrics_{k}"] = v[rows, :n_episodes]
    for k, v in result.evals.items():
        arrays[f"eval_{k}"] = v[rows]
    for k, v in result.final.items():
        arrays[f"final_{k}"] = v[rows]
    for k in ("all_starts_success", "failed_episode", "finished_at", "env_steps", "updates"):
        arrays[k] = getattr(result, k)[rows]
    io.atomic_savez(directory / "results.npz", arrays)
    flat = traverse_util.flatten_dict(result.params, sep="/")
    io.atomic_savez(directory / "params.npz", {k: v[rows] for k, v in flat.items()})
    io.atomic_write_json(directory / "run.json", meta)


def run_metadata(config: C.TrainConfig, seeds, overrides, devices) -> dict[str, Any]:
    """What a run.json records so the run can be rerun: config, seeds, versions, devices."""
    import jax

    return {
        "config": dataclasses.asdict(config),
        "overrides": overrides,
        "seeds": list(seeds),
        "versions": _versions(),
        "devices": devices,
        "processes": jax.process_count(),
        "machine": _machine(),
    }


def run_sweep(
    sweep: Sweep,
    out: Path | str,
    *,
    devices=None,
    progress: bool = True,
    on_chunk=None,
    checkpoint_every: float = 30.0,
) -> dict[str, Any]:
    """Run every group not already done, write results, return the sweep's summary."""
    import jax

    from carryjax.train import fit

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = sweep.seeds
    device_names = [str(d) for d in (devices or jax.devices())]
    arm_groups = groups(sweep)
    summary_groups = []
    is_writer = jax.process_index() == 0
    if is_writer:
        io.remove_stale_temps(out)  # left by a writer killed mid-write; never read
    t_sweep = time.perf_counter()
    for g, arms in enumerate(arm_groups):
        names = ", ".join(a.key.rsplit("-", 1)[0] for a in arms)
        entry = {"arms": [a.key for a in arms]}
        checkpoint = out / ".checkpoints" / f"group-{g}.npz"
        if all(_arm_done(out, a, seeds) for a in arms):
            if is_writer:  # killed after its results were written, before this unlink
                checkpoint.unlink(missing_ok=True)
            entry.update(io.load_json(out / arms[0].key / "run.json")["group"])
            summary_groups.append(entry)
            print(f"group {g + 1}/{len(arm_groups)} already done: {names}", file=sys.stderr)
            continue
        configs = [a.config for a in arms for _ in seeds]
        run_seeds = [s for _ in arms for s in seeds]
        if checkpoint.exists():
            io.load_npz(checkpoint)  # a damaged checkpoint is named before a compile
        label = f"group {g + 1}/{len(arm_groups)} [{len(configs)} runs]" if progress else False
        t0 = time.perf_counter()
        result = fit(
            configs, run_seeds, checkpoint=checkpoint, devices=devices, progress=label,
            on_chunk=on_chunk, checkpoint_every=checkpoint_every,
        )  # fmt: skip
        group_meta = {
            "index": g,
            "compile_seconds": result.compile_seconds,
            "run_seconds": result.run_seconds,
            "wall_seconds": time.perf_counter() - t0,
            "chunks": result.chunks,
            "runs": len(configs),
            "lockstep_steps": int(np.max(result.env_steps)) // arms[0].config.n_envs,
            # Run-steps computed (idle lanes of busy tiles included): with run_seconds,
            # the cost of one run-step of this program (Fig. 9's wall time).
            "lane_steps": result.lane_steps,
            "moves": result.moves,
        }
        entry.update(group_meta)
        summary_groups.append(entry)
        if is_writer:
            for i, arm in enumerate(arms):
                rows = slice(i * len(seeds), (i + 1) * len(seeds))
                meta = {
                    "arm": arm.key,
                    "labels": [list(x) for x in arm.labels],
                    "fingerprint": _fingerprint(arm, seeds),
                    "group": group_meta,
                    "arm_wall_seconds": float(np.max(result.finished_at[rows])),
                    **run_metadata(arm.config, seeds, arm.overrides, device_names),
                }
                write_results(out / arm.key, arm.config, result, rows, seeds, meta)
            checkpoint.unlink(missing_ok=True)
        _report_failures(arms, seeds, result)
    summary = {
        "name": sweep.name,
        "seeds": list(seeds),
        "source": sweep.source,
        "ablations": [dataclasses.asdict(a) for a in sweep.ablations],
        "arms": {k: [list(x) for x in a.labels] for k, a in sweep.arms.items()},
        "groups": summary_groups,
        "wall_seconds": time.perf_counter() - t_sweep,
        "versions": _versions(),
        "devices": device_names,
        "machine": _machine(),
    }
    if is_writer:
        io.atomic_write_json(out / "sweep.json", summary)
    return summary


def _report_failures(arms: list[Arm], seeds: tuple[int, ...], result) -> None:
    for i, arm in enumerate(arms):
        for j, seed in enumerate(seeds):
            episode = int(result.failed_episode[i * len(seeds) + j])
            if episode >= 0:
                print(
                    f"warning: {arm.key} seed {seed} FAILED: non-finite loss or weights at "
                    f"episode {episode}; it is marked failed and left out of the figures",
                    file=sys.stderr,
                )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax.sweep", description="Run a sweep file (see sweeps/)."
    )
    parser.add_argument("sweep", type=Path, help="e.g. sweeps/paper.toml")
    parser.add_argument("--out", type=Path, default=None, help="default: runs/<name>")
    parser.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (its settings come from the environment)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument(
        "--checkpoint-every",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="checkpoint after the first chunk, then at most this often (0: every chunk)",
    )
    args = parser.parse_args(argv)
    try:
        sweep = load_sweep(args.sweep)
    except C.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.distributed:
        import jax

        jax.distributed.initialize()
    out = args.out or Path("runs") / sweep.name
    n_groups = len(groups(sweep))
    print(
        f"sweep {sweep.name}: {len(sweep.arms)} arms x {len(sweep.seeds)} seeds in "
        f"{n_groups} programs -> {out}",
        file=sys.stderr,
    )
    try:
        summary = run_sweep(
            sweep, out, progress=not args.no_progress, checkpoint_every=args.checkpoint_every
        )
    except io.CorruptFileError as err:
        print(f"error: {err}; delete it to recompute it from the start", file=sys.stderr)
        return 2
    print(f"sweep {sweep.name} done in {summary['wall_seconds']:.1f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
