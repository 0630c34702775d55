"""A run's files, written and read back in one place.

Writing: ``write_results(directory, config, result, rows, seeds, run_metadata(...))``
writes ``results.npz`` (arrays ``[seed, ...]``), ``params.npz`` (final weights, one array
per layer) and ``run.json`` (config, seeds, versions, devices, machine), each atomically
(``carryjax.run.io``).

Reading: ``load_results(runs/paper)`` reads the directory ``python -m carryjax sweep``
writes and returns one ``ArmData`` per arm, with every seed whose training went
non-finite (``failed_episode >= 0``) removed and a printed note for each. Every array of
an arm's results.npz and params.npz is checked against its run.json first
(``check_results``, ``check_params``): a file of the wrong shape raises ``WrongShape``
naming the file, the array and both shapes, never loads; ``load_params`` reads an arm's
weights so checked.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib.metadata
import os
import platform
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import traverse_util

from carryjax.env import optimal
from carryjax.learn import config, runspec, train
from carryjax.run import io

if TYPE_CHECKING:  # the annotation only: fit does not need results, nor results fit
    from carryjax.run.fit import FitResult

VERSIONS = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "carryjax")


def versions(names: Sequence[str] = VERSIONS) -> dict[str, str]:
    """The Python version and each installed package's ("not installed" if absent)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


CPUINFO = Path("/proc/cpuinfo")


def cpu_model(cpuinfo: Path = CPUINFO) -> str:
    """The CPU's model name (Linux), else what ``platform`` knows."""
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


# /proc/cpuinfo's fields that tell apart CPUs sold under one model name: a cloud host's
# "AMD EPYC" has been CPUs of several generations, up to four times apart on our code.
_CPU_ID_FIELDS = ("cpu family", "model", "stepping", "cache size")


def cpu_id(cpuinfo: Path = CPUINFO) -> str:
    """The CPU's model name with its family, model, stepping and cache size (Linux), so
    that a rate or timing measured on one CPU is not reused on another of the same
    name; elsewhere ``cpu_model()``."""
    fields: dict[str, str] = {}
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            name, _, value = line.partition(":")
            if name.strip() in (*_CPU_ID_FIELDS, "model name"):  # the first processor's
                fields.setdefault(name.strip(), value.strip())
    except OSError:
        pass
    model = fields.get("model name") or cpu_model(cpuinfo)
    extra = ", ".join(f"{k} {fields[k]}" for k in _CPU_ID_FIELDS if k in fields)
    return f"{model} ({extra})" if extra else model


def measured_here(machine: dict[str, Any]) -> bool:
    """Whether a report's ``machine`` (``machine()``, or a bench report's) names this CPU:
    its ``cpu_id``, which reports from before it lack."""
    return machine.get("cpu_id") == cpu_id()


def machine() -> dict[str, Any]:
    """The CPU model and its ``cpu_id``, the core count and the platform string."""
    return {"cpu": cpu_model(), "cpu_id": cpu_id(), "cores": os.cpu_count(),
            "platform": platform.platform()}  # fmt: skip


def run_metadata(
    cfg: config.TrainConfig, seeds: Sequence[int], overrides: Any, devices: list[str]
) -> dict[str, Any]:
    """What a run.json records so the run can be rerun: config, seeds, versions, devices."""
    return {
        "config": dataclasses.asdict(cfg),
        "overrides": overrides,
        "seeds": list(seeds),
        "versions": versions(),
        "devices": devices,
        "processes": jax.process_count(),
        "machine": machine(),
    }


def write_results(
    directory: Path,
    cfg: config.TrainConfig,
    result: FitResult,
    rows: slice,
    seeds: Sequence[int],
    meta: dict,
) -> None:
    """Runs ``rows`` of a ``FitResult``, all of one config, as plain files in ``directory``:
    results.npz (arrays ``[seed, ...]``), params.npz (final weights) and run.json.

    Per-stage arrays keep the config's own stages (``runspec.Static.n_stages`` columns;
    ``stage_env_steps``, the env steps spent in each stage, one per stage it has), so an
    arm's files do not depend on the stage count of the group it ran in."""
    n_episodes, n_stages = cfg.total_episodes, runspec.static_of(cfg).n_stages
    arrays: dict[str, np.ndarray] = {"seeds": np.asarray(seeds)}
    for k, v in result.metrics.items():
        arrays[f"metrics_{k}"] = v[rows, :n_episodes]
    for k, v in result.constraints.items():
        arrays[f"constraints_{k}"] = v[rows, :n_episodes]
    for k, v in result.evals.items():
        arrays[f"eval_{k}"] = v[rows] if v.ndim < 3 else v[rows, :, :n_stages]
    for k, v in result.final.items():
        arrays[f"final_{k}"] = v[rows, :n_stages]
    for k in ("all_starts_success", "failed_episode", "finished_at", "env_steps", "updates"):
        arrays[k] = getattr(result, k)[rows]
    if result.stage_env_steps is not None:
        arrays["stage_env_steps"] = result.stage_env_steps[rows, : len(cfg.stages)]
    io.atomic_savez(directory / "results.npz", arrays)
    flat = traverse_util.flatten_dict(result.params, sep="/")
    io.atomic_savez(directory / "params.npz", {k: v[rows] for k, v in flat.items()})
    io.atomic_write_json(directory / "run.json", meta)


# ---------------------------------------------------------------- reading a sweep

# The ablations in the paper's order, with each one's arms as the paper lists them.
ABLATIONS = {
    "bounds": ("penalty", "clamp"),
    "sampling": ("random", "revised"),
    "curriculum": ("curriculum", "normal"),
    "actions": ("joint", "reduced"),
    "combined": ("combined",),
}
# Arm colours in arm order: matplotlib's tab10 by name, so no module here imports it.
PALETTE = (
    "tab:blue",
    "tab:orange",
    "tab:green",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:gray",
    "tab:olive",
    "tab:cyan",
)
REQUIRED = (
    "seeds",
    "failed_episode",
    "env_steps",
    "all_starts_success",
    "eval_greedy_fraction",
    "eval_env_steps",
    "final_greedy_fraction",
    "final_greedy_success",
    "final_greedy_steps",
    "final_optimal_steps",
    *(
        f"metrics_{k}"
        for k in ("discounted_return", "success", "mean_max_q", "mean_overestimation", "env_steps")
    ),
)


class MissingResults(RuntimeError):
    """The results directory is missing or incomplete; the message is one line."""


class OldRunError(MissingResults):
    """A run.json written by another carryjax: its config's fields are not this one's
    (its arm's name and fingerprint hash every field, so it can be neither resumed nor
    named as this code names it); the message is one line naming the file."""


class WrongShape(MissingResults, io.CorruptFileError):
    """An arm's results.npz or params.npz is whole but does not fit the arm's run.json:
    an array of another shape than its seeds, its config's stages and episodes, its
    evaluation chunks or its network give, or weights other than its network's; the
    message is one line naming the file, the array and both shapes, e.g.
    ``runs/x/arm/results.npz: all_starts_success has shape (1,), expected (3,) (one per
    seed)``. Both a ``MissingResults`` (``figures`` and ``report`` exit 2) and an
    ``io.CorruptFileError``."""


RERUN = "rerun the sweep into a new directory"


def check_run_config(path: Path | str, run: dict) -> None:
    """Raise ``OldRunError`` unless the ``config`` of a run.json (``run``, read from
    ``path``) has exactly the fields of this carryjax's ``TrainConfig``.

    Raises:
      OldRunError: e.g. ``runs/x/arm/run.json: written by an older carryjax (config
        lacks dqn.foo); rerun the sweep into a new directory``.
    """
    written = run.get("config") if isinstance(run, dict) else None
    if not isinstance(written, dict):
        raise OldRunError(f"{path}: written by an older carryjax (no config); {RERUN}")
    lacks, unknown = _field_diff(dataclasses.asdict(config.TrainConfig()), written, "")
    if lacks:
        raise OldRunError(
            f"{path}: written by an older carryjax (config lacks {_names(lacks)}); {RERUN}"
        )
    if unknown:
        raise OldRunError(
            f"{path}: written by another carryjax (config has {_names(unknown)}, unknown "
            f"here); {RERUN}"
        )


def _field_diff(want: dict, have: dict, where: str) -> tuple[list[str], list[str]]:
    """The dotted keys of ``want`` that ``have`` lacks (a whole section by its name) and
    those of ``have`` that ``want`` does not know, section by section."""
    lacks, unknown = [], []
    for key, value in want.items():
        if key not in have:
            lacks.append(f"{where}{key}")
        elif isinstance(value, dict):
            if not isinstance(have[key], dict):
                lacks.append(f"{where}{key}")  # a section written as a plain value
                continue
            sub_lacks, sub_unknown = _field_diff(value, have[key], f"{where}{key}.")
            lacks, unknown = lacks + sub_lacks, unknown + sub_unknown
    unknown += [f"{where}{key}" for key in have if key not in want]
    return lacks, unknown


def _names(keys: list[str], most: int = 3) -> str:
    """``keys`` joined, the first ``most`` of them and how many more."""
    shown = ", ".join(keys[:most])
    return shown if len(keys) <= most else f"{shown} and {len(keys) - most} more"


@dataclasses.dataclass
class ArmData:
    """One arm's results, its failed seeds already removed."""

    key: str  # directory name
    labels: list[tuple[str, str]]  # (ablation, label) pairs that name it
    config: config.TrainConfig
    run: dict  # run.json
    results: dict[str, np.ndarray]  # results.npz, rows = kept seeds
    kept: np.ndarray  # [S] bool, over the seeds in results.npz as written
    excluded: list[tuple[int, int]]  # (seed, episode where training went non-finite)
    v_start: np.ndarray  # [n_stages] exact V* at each stage's start
    color: str  # the arm's colour in every figure (a matplotlib colour name)

    @property
    def seeds(self) -> np.ndarray:
        return self.results["seeds"]

    @property
    def stage_names(self) -> tuple[str, ...]:
        return self.config.stage_names

    @property
    def step_budgets(self) -> bool:
        """Whether a stage has an env-step budget (then its episodes vary by seed)."""
        return any(s.env_steps > 0 for s in self.config.stages)

    def stage_index(self, task: str) -> int:
        return self.stage_names.index(task)

    def stage_episodes(self, stage: int) -> slice:
        """The episode columns of one stage: its budget's (with step budgets, up to the
        most any stage can record: ``metric`` then picks each seed's own)."""
        stages = self.config.stages
        budgets = [min(s.episodes, s.env_steps) if s.env_steps else s.episodes for s in stages]
        return slice(sum(budgets[:stage]), sum(budgets[: stage + 1]))

    def metric(self, name: str, stage: int) -> np.ndarray:
        """`[S, E_stage]` per-episode metric of one stage. With step budgets a seed's
        stage holds fewer episodes than its budget: its rows come first, NaN after."""
        values = self.results[f"metrics_{name}"].astype(np.float64)
        if not self.step_budgets:
            return values[:, self.stage_episodes(stage)]
        in_stage = self.results["metrics_stage"] == stage  # [S, E]
        width = self.stage_episodes(stage).stop - self.stage_episodes(stage).start
        out = np.full((values.shape[0], width), np.nan)
        for i, (row, keep) in enumerate(zip(values, in_stage, strict=True)):
            out[i, : keep.sum()] = row[keep]
        return out

    def name(self, ablation: str | None = None) -> str:
        """The arm's label in ``ablation``, or every label it has, with its schedule."""
        if ablation is not None:
            for abl, label in self.labels:
                if abl == ablation:
                    return label
        labels = list(dict.fromkeys(label for _, label in self.labels)) or [self.key]
        task = " → ".join(self.stage_names)
        return f"{' = '.join(labels)} ({task})"


@dataclasses.dataclass
class Results:
    directory: Path
    summary: dict  # sweep.json
    arms: dict[str, ArmData]  # key -> arm

    def arm(self, ablation: str, label: str) -> ArmData | None:
        for abl in self.summary["ablations"]:
            if abl["name"] == ablation and label in abl["arms"]:
                return self.arms.get(abl["arms"][label])
        return None

    def pair(self, ablation: str) -> list[ArmData] | None:
        """The ablation's arms in the paper's order, or None if one is missing or empty."""
        arms = [self.arm(ablation, label) for label in ABLATIONS[ablation]]
        if any(a is None or len(a.seeds) == 0 for a in arms):
            return None
        return arms

    @property
    def excluded(self) -> list[tuple[str, int, int]]:
        return [(a.key, s, e) for a in self.arms.values() for s, e in a.excluded]


def _require(path: Path, what: str) -> Path:
    if not path.exists():
        raise MissingResults(f"{path}: missing ({what})")
    return path


# ------------------------------------------------------------ the shapes of an arm's files

# results.npz as ``write_results`` lays it out: these arrays [seed], ``metrics_*`` and
# ``constraints_*`` [seed, episode], ``eval_env_steps`` [seed, chunk], the other
# ``eval_*`` [seed, chunk, stage], ``final_*`` [seed, stage] and ``stage_env_steps``
# [seed, stage]. Keep the two together.
PER_SEED = ("seeds", "all_starts_success", "failed_episode", "finished_at", "env_steps", "updates")


def n_chunks(arrays: dict[str, np.ndarray], run: dict) -> int:
    """The evaluation points of an arm: its run.json's (the group's ``chunks``), else the
    chunk count most of results.npz's ``eval_*`` arrays have (0 if none has one)."""
    group = run.get("group")
    recorded = group.get("chunks") if isinstance(group, dict) else None
    if isinstance(recorded, int) and not isinstance(recorded, bool):
        return recorded
    counts = collections.Counter(
        v.shape[1] for k, v in arrays.items() if k.startswith("eval_") and v.ndim >= 2
    )
    return counts.most_common(1)[0][0] if counts else 0


def expected_shape(
    name: str, cfg: config.TrainConfig, n_seeds: int, chunks: int
) -> tuple[tuple[int, ...], str] | None:
    """The shape of results.npz's array ``name`` for an arm of ``cfg`` with ``n_seeds``
    seeds and ``chunks`` evaluation points, and what its axes are; None for a name
    ``write_results`` does not write."""
    episodes, stages = cfg.total_episodes, runspec.static_of(cfg).n_stages
    if name in PER_SEED:
        return (n_seeds,), "one per seed"
    if name.startswith(("metrics_", "constraints_")):
        return (n_seeds, episodes), "seed, episode"
    if name == "eval_env_steps":
        return (n_seeds, chunks), "seed, chunk"
    if name.startswith("eval_"):
        return (n_seeds, chunks, stages), "seed, chunk, stage"
    if name.startswith("final_"):
        return (n_seeds, stages), "seed, stage"
    if name == "stage_env_steps":
        return (n_seeds, len(cfg.stages)), "seed, stage"
    return None


def check_results(
    path: Path | str, arrays: dict[str, np.ndarray], cfg: config.TrainConfig, run: dict
) -> None:
    """Raise ``WrongShape`` unless every array of an arm's results.npz (``arrays``, read
    from ``path``) has the shape its run.json gives: one row per seed of ``run["seeds"]``,
    the config's episodes and stages, and ``n_chunks`` evaluation points.

    Raises:
      WrongShape: e.g. ``runs/x/arm/results.npz: all_starts_success has shape (1,),
        expected (3,) (one per seed)``, or ``...: has an array 'x', which carryjax does
        not write``.
    """
    n_seeds, chunks = len(run["seeds"]), n_chunks(arrays, run)
    for name, array in arrays.items():
        expected = expected_shape(name, cfg, n_seeds, chunks)
        if expected is None:
            raise WrongShape(f"{path}: has an array {name!r}, which carryjax does not write")
        shape, axes = expected
        if array.shape != shape:
            raise WrongShape(f"{path}: {name} has shape {array.shape}, expected {shape} ({axes})")


_PARAM_SHAPES: dict[runspec.Static, dict[str, tuple[int, ...]]] = {}


def param_shapes(cfg: config.TrainConfig) -> dict[str, tuple[int, ...]]:
    """The weights of the network ``cfg`` trains (``train.init``'s ``params``), one
    run's, by their key in params.npz (``"params/Dense_0/kernel"``): shapes only, traced
    (``jax.eval_shape``), never computed; cached by the program's ``runspec.Static``."""
    static = runspec.static_of(cfg)
    if static not in _PARAM_SHAPES:
        trainer, spec = train.make_train(cfg), runspec.make_spec(cfg)
        key = jax.ShapeDtypeStruct((2,), jnp.uint32)
        tree = jax.eval_shape(lambda k: trainer.init(k, spec).params, key)  # train.init's own
        flat = traverse_util.flatten_dict(tree, sep="/")
        _PARAM_SHAPES[static] = {k: tuple(v.shape) for k, v in flat.items()}
    return _PARAM_SHAPES[static]


def check_params(
    path: Path | str, flat: dict[str, np.ndarray], cfg: config.TrainConfig, n_seeds: int
) -> None:
    """Raise ``WrongShape`` unless an arm's params.npz (``flat``, read from ``path``) holds
    exactly the weights of the network ``cfg`` trains, each ``[seed, ...]`` over
    ``n_seeds`` seeds.

    Raises:
      WrongShape: e.g. ``runs/x/arm/params.npz: params/Dense_0/kernel has shape (2, 10,
        17), expected (2, 10, 16) (one per seed of the network's (10, 16))``, or ``...:
        lacks params/Dense_2/bias of the arm's network``.
    """
    want = param_shapes(cfg)
    lacks = [k for k in want if k not in flat]
    if lacks:
        raise WrongShape(f"{path}: lacks {_names(lacks)} of the arm's network")
    extra = [k for k in flat if k not in want]
    if extra:
        raise WrongShape(f"{path}: has {_names(extra)}, not a weight of the arm's network")
    for key, array in flat.items():
        shape = (n_seeds, *want[key])
        if array.shape != shape:
            raise WrongShape(
                f"{path}: {key} has shape {array.shape}, expected {shape} (one per seed of "
                f"the network's {want[key]})"
            )


def load_params(directory: Path | str, arm: ArmData) -> Any:
    """The final weights of an arm's kept seeds (``ArmData.kept``), leaves ``[seed, ...]``,
    from ``directory / arm.key / "params.npz"``, checked against the arm's network.

    Raises:
      WrongShape: the file does not hold the arm's network's weights (``check_params``).
      MissingResults: the file is missing, truncated or corrupt.
    """
    path = Path(directory) / arm.key / "params.npz"
    try:
        flat = io.load_npz(_require(path, "the arm's final weights"))
    except io.CorruptFileError as err:
        raise MissingResults(str(err)) from None
    check_params(path, flat, arm.config, len(arm.kept))
    return traverse_util.unflatten_dict({k: v[arm.kept] for k, v in flat.items()}, sep="/")


def load_results(directory: Path | str) -> Results:
    """Read a sweep's results; drop every seed whose training went non-finite.

    Raises:
      WrongShape: an array of an arm's results.npz or params.npz has another shape than
        the arm's run.json gives (``check_results``, ``check_params``); one line naming
        the file, the array, its shape and the one expected.
      MissingResults: the directory, ``sweep.json`` or an arm's files are missing,
        unreadable or lack an array; one line naming it.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise MissingResults(
            f"{directory}: no such results directory (run `python -m carryjax sweep` first)"
        )
    hint = "the sweep has not finished: rerun python -m carryjax sweep"
    try:
        summary = io.load_json(_require(directory / "sweep.json", hint))
        for field in ("name", "seeds", "ablations", "arms", "groups"):
            if field not in summary:
                raise MissingResults(f"{directory / 'sweep.json'}: lacks {field!r}")
        arms: dict[str, ArmData] = {}
        for key in _arm_order(summary):
            color = PALETTE[len(arms) % len(PALETTE)]
            arms[key] = _load_arm(directory / key, key, summary, color, hint)
    except WrongShape:
        raise
    except io.CorruptFileError as err:
        raise MissingResults(str(err)) from None
    except (KeyError, TypeError) as err:
        raise MissingResults(f"{directory}: malformed results ({err!r})") from None
    except config.ConfigError as err:
        raise MissingResults(f"{directory}: an arm's overrides no longer apply ({err})") from None
    return Results(directory, summary, arms)


def _load_arm(arm_dir: Path, key: str, summary: dict, color: str, hint: str) -> ArmData:
    """One arm's files, its failed seeds removed (each with a note on stderr)."""
    run = io.load_json(_require(arm_dir / "run.json", hint))
    check_run_config(arm_dir / "run.json", run)
    results = io.load_npz(_require(arm_dir / "results.npz", hint))
    for name in REQUIRED:
        if name not in results:
            raise MissingResults(f"{arm_dir / 'results.npz'}: lacks {name!r}")
    params = io.load_npz(_require(arm_dir / "params.npz", hint))
    train_config = config.apply_overrides(config.TrainConfig(), dict(run["overrides"]))
    check_results(arm_dir / "results.npz", results, train_config, run)
    check_params(arm_dir / "params.npz", params, train_config, len(run["seeds"]))
    failed = results["failed_episode"]
    kept = failed < 0
    excluded = [(int(s), int(e)) for s, e in zip(results["seeds"], failed, strict=True)]
    excluded = [(s, e) for s, e in excluded if e >= 0]
    for seed, episode in excluded:
        print(
            f"note: excluding {key} seed {seed}: training went non-finite at episode {episode}",
            file=sys.stderr,
        )
    n_seeds = len(results["seeds"])
    results = {k: (v[kept] if v.ndim and v.shape[0] == n_seeds else v) for k, v in results.items()}
    v_start = np.array([_v_start(train_config, stage) for stage in train_config.stages])
    return ArmData(
        key=key,
        labels=[tuple(x) for x in summary["arms"][key]],
        config=train_config,
        run=run,
        results=results,
        kept=kept,
        excluded=excluded,
        v_start=v_start,
        color=color,
    )


def exact_solution(train_config: config.TrainConfig) -> optimal.Solution:
    """The exact solution of a config's geometry (``optimal.solution``, cached)."""
    return optimal.solution(config.env_params(train_config.env, train_config.stages[0]))


def _v_start(train_config: config.TrainConfig, stage: config.StageConfig) -> float:
    """Exact V* at a stage's start (the number ``runspec.make_spec`` measures against)."""
    env_params = config.env_params(train_config.env, stage)
    return float(optimal.value_at_start(exact_solution(train_config), env_params))


def _arm_order(summary: dict) -> list[str]:
    """Arm keys in the paper's ablation order, so every figure gives an arm one colour."""
    order = []
    by_name = {a["name"]: a for a in summary["ablations"]}
    names = [n for n in ABLATIONS if n in by_name] + [n for n in by_name if n not in ABLATIONS]
    for name in names:
        arms = by_name[name]["arms"]
        labels = [x for x in ABLATIONS.get(name, ()) if x in arms] + sorted(
            x for x in arms if x not in ABLATIONS.get(name, ())
        )
        order += [arms[label] for label in labels]
    order += list(summary["arms"])
    return list(dict.fromkeys(order))
