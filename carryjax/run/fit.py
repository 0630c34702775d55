"""The host runner: many runs in lockstep, one compiled program, sharded over devices.

    result = fit(configs, seeds)          # one config and one seed per run
    result.metrics["discounted_return"]   # [run, episode]

``fit`` places the runs in slots over the devices, cut into tiles (``carryjax.run.tiles``),
compiles the chunk of ``train.Trainer.run_chunk`` for the tiles it steps, resumes from a
checkpoint if there is one, and then alternates a jitted chunk with plain Python: greedy
evaluation (``carryjax.learn.evaluate``), the progress bar, checkpoints
(``carryjax.run.checkpoint``) and choosing the next chunk's tiles: as runs finish, the ones
still active are moved into the cheapest tiles that hold them (a tile costs about its
width whatever its active runs) when that makes the chunk cheaper. Results do not depend
on the tile, the device count or the layout.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from carryjax.learn import config, evaluate, records, runspec, train
from carryjax.run import cache, tiles
from carryjax.run.checkpoint import (
    fingerprint_of,
    read_checkpoint,
    restore_checkpoint,
    save_checkpoint,
    to_host,
)
from carryjax.run.progress import bar as progress_bar

_RUN_AXIS = "run"  # the vmap over a device's runs in the all-starts rate (the mesh's is "runs")
TILE = tiles.TILE  # most runs stepped together in one vmap; see ``fit``'s ``tile``
_EVAL_KEYS = ("greedy_return", "greedy_fraction", "greedy_success", "greedy_steps", "env_steps")


@dataclasses.dataclass
class FitResult:
    """Results of ``fit`` as plain numpy arrays, one row per run."""

    metrics: dict[str, np.ndarray]  # name -> [run, episode]
    evals: dict[str, np.ndarray]  # name -> [run, chunk, stage]; plus "env_steps" [run, chunk]
    final: dict[str, np.ndarray]  # name -> [run, stage] greedy eval of the final weights
    all_starts_success: np.ndarray  # [run]
    failed_episode: np.ndarray  # [run] -1, or the episode where training became non-finite
    finished_at: np.ndarray  # [run] seconds from the start of the run loop to its end
    env_steps: np.ndarray  # [run]
    updates: np.ndarray  # [run]
    compile_seconds: float  # every program's compile or load (init, chunks, evaluation,
    # all starts: ``_Compiler``) and the run inputs' (``cache.CompileTime``)
    run_seconds: float
    chunks: int
    moves: int  # times the active runs were moved into fewer tiles between chunks
    lane_steps: int  # run-steps computed, masked and idle lanes of busy tiles included
    tile_widths: list[int]  # [chunk] the widest tile each chunk stepped
    params: Any  # final network parameters, leaves [run, ...]
    # records.CONSTRAINTS: name -> [run, episode], per-episode counts beside ``metrics``
    constraints: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    stage_env_steps: np.ndarray | None = None  # [run, stage] env steps spent in each stage


# ------------------------------------------------------------------- slots and chunks


Segment = tuple[int, int, int]  # (tile width, first slot, tiles): ``tiles.Plan.segments``


class _Compiler:
    """A fit's programs lowered and compiled for their arguments (loaded from JAX's
    persistent cache when it is on), and the seconds all its compiles took, with
    ``seconds`` to start from."""

    def __init__(self, seconds: float = 0.0) -> None:
        self.seconds = seconds

    def compiled(self, program: Callable, args: tuple) -> Callable:
        t0 = time.perf_counter()
        out = program.lower(*args).compile()
        self.seconds += time.perf_counter() - t0
        return out


class _Chunks:
    """The chunk programs of one fit by segment of tiles, each compiled by ``compiler``
    when first needed."""

    def __init__(
        self, program_of: Callable[[Segment], Callable], n_steps: jax.Array, compiler: _Compiler
    ) -> None:
        self._program_of, self._n_steps, self._compiler = program_of, n_steps, compiler
        self._compiled: dict[Segment, Callable] = {}

    def compiled(self, segment: Segment, states: Any, specs: Any) -> Callable:
        if segment not in self._compiled:
            self._compiled[segment] = self._compiler.compiled(
                self._program_of(segment), (states, specs, self._n_steps)
            )
        return self._compiled[segment]

    def __call__(self, segments: Sequence[Segment], states: Any, specs: Any) -> Any:
        """One chunk: the segments' programs one after another."""
        for segment in segments:
            states = self.compiled(segment, states, specs)(states, specs, self._n_steps)
        return states


def _to_devices(tree: Any, sharding: jax.sharding.Sharding) -> Any:
    """Place host arrays (the same on every process) as global arrays split by ``sharding``.

    Each process fills only its own devices' shards, so this works unchanged across the
    processes of a ``jax.distributed`` cluster.
    """

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(put, tree)


def _device_mesh(devices: Sequence[jax.Device] | None) -> jax.sharding.Mesh:
    devices = list(devices or jax.devices())
    return jax.sharding.Mesh(np.array(devices), ("runs",))


@dataclasses.dataclass
class _Slots:
    """Where the runs sit: ``plan.per_device`` slots per device, the runs then idle pads."""

    sharding: NamedSharding
    n_runs: int
    plan: tiles.Plan  # each device's tiles
    order: np.ndarray | None = None  # the run in each slot (``tiles.layout``)

    @property
    def n_dev(self) -> int:
        return self.plan.n_dev

    @property
    def n_slots(self) -> int:
        return self.plan.n_slots

    def stepped(self, active: np.ndarray) -> list[Segment]:
        """The segments the next chunk steps, given `[slot]` active in run order."""
        return tiles.stepped(active[self.order], self.plan)

    def place(self, tree: Any) -> Any:
        """Host arrays in run order onto the devices in slot order."""
        return _to_devices(jax.tree.map(lambda x: np.asarray(x)[self.order], tree), self.sharding)

    def on_host(self, tree: Any, pads: bool = False) -> Any:
        """Device arrays in slot order as host arrays in run order: the runs, then (with
        ``pads``) the idle pads."""
        slots = np.argsort(self.order)[: None if pads else self.n_runs]
        return jax.tree.map(lambda x: to_host(x)[slots], tree)


# ------------------------------------------------------------------------ the fit


class _Programs(NamedTuple):
    """The jitted, sharded functions of one fit, over the slots' leading axis."""

    init: Callable  # (keys, specs) -> states
    chunk: Callable  # segment -> jitted (states, specs, n_steps) -> states, donating states
    evaluate: Callable  # (params, specs) -> name -> [slot, stage]
    all_starts: Callable  # (params, specs) -> [slot]


@dataclasses.dataclass
class _Loop:
    """What the chunk loop carries from chunk to chunk (and a checkpoint keeps)."""

    states: train.TrainState
    specs: runspec.RunSpec
    finished_at: np.ndarray  # [run] seconds, NaN while the run is active
    history: list[dict[str, np.ndarray]] = dataclasses.field(default_factory=list)
    chunk: int = 0
    elapsed_before: float = 0.0  # seconds of the run loop before a resume
    moves: int = 0
    segments: list[Segment] = dataclasses.field(default_factory=list)  # the next chunk's
    tile_widths: list[int] = dataclasses.field(default_factory=list)  # [chunk] widest stepped


def fit(
    configs: Sequence[config.TrainConfig],
    seeds: Sequence[int],
    *,
    checkpoint: Path | str | None = None,
    devices: Sequence[jax.Device] | None = None,
    progress: bool | str | Any = True,
    max_episodes: int | None = None,
    on_chunk: Callable[[int], None] | None = None,
    checkpoint_every: float = 0.0,
    tile: int | None = TILE,
    n_stages: int | None = None,
) -> FitResult:
    """Train ``len(configs)`` runs in lockstep, one compiled program, sharded over devices.

    Each device steps its runs in tiles of at most ``tile`` runs, one tile after another,
    and only the tiles holding an active run (``carryjax.run.tiles``: tiles of ``tile`` runs
    and one of each power of two below). Between chunks, once runs have finished, the
    runs still active are moved into the cheapest tiles that hold them where that makes
    the next chunk cheaper (each tile width's program compiled when first needed), so a
    finished run soon stops costing steps. Results do not depend on ``tile`` or on the
    device count (a run's arithmetic does not depend on its neighbours), only the wall
    time does.

    Args:
      configs: one config per run; all must share a ``runspec.Static`` shape.
      seeds: one integer seed per run (the run's key is ``PRNGKey(seed)``).
      checkpoint: file to write after every chunk and to resume from if it exists.
      devices: JAX devices to shard the runs over (default: all).
      progress: show a bar (``carryjax.run.progress``; a string is its label), or a bar of the
        caller's (anything with ``update(n)``), which ``fit`` advances and leaves open.
      max_episodes: length of the metric arrays (default: the largest budget).
      on_chunk: called with the chunk number after each chunk (and its checkpoint).
      checkpoint_every: seconds between checkpoints: 0 writes one after every chunk;
        otherwise after the first chunk, then once this long has passed, and at the end.
      tile: most runs stepped together in one vmap (None: all of a device's runs, no
        narrower tiles and no moving of runs between chunks).

    Returns:
      ``FitResult`` with arrays of shape [run, ...] for the given runs, in order.
    """
    _check(configs, seeds, tile)
    max_episodes = max_episodes or max(c.total_episodes for c in configs)
    trainer = train.make_train(configs[0], max_episodes=max_episodes)
    mesh = _device_mesh(devices)
    n_dev = mesh.devices.size
    plan = tiles.plan(len(configs), n_dev, tile)
    slots = _Slots(NamedSharding(mesh, P("runs")), len(configs), plan)
    with cache.CompileTime() as inputs_compile:  # many small programs
        specs_host, keys_host = _run_inputs(configs, seeds, slots.n_slots, n_stages)
    compiler = _Compiler(seconds=inputs_compile.seconds)
    evaluator = evaluate.make_evaluate(configs[0], trainer.network)
    programs = _programs(trainer, evaluator, mesh)

    # A damaged or foreign checkpoint is named before anything is compiled.
    fingerprint = fingerprint_of(configs, seeds)
    path = Path(checkpoint) if checkpoint else None
    saved = read_checkpoint(path, fingerprint) if path and path.exists() else None

    loop = _start(programs, slots, specs_host, keys_host, compiler)
    n_steps = jnp.int32(min(c.chunk_steps for c in configs))
    chunks = _Chunks(programs.chunk, n_steps, compiler)
    if saved is not None:  # before the first chunk's programs: they depend on its tiles
        _resume(loop, slots, specs_host, path, saved)
        del saved
    for segment in loop.segments:  # the first chunk's programs, before the run loop
        chunks.compiled(segment, loop.states, loop.specs)
    eval_args = (loop.states.params, loop.specs)
    eval_fn = compiler.compiled(programs.evaluate, eval_args)

    bar = _progress(progress, configs)
    before = compiler.seconds
    run_seconds = _run_chunks(
        loop, slots, specs_host, chunks, eval_fn, _Counted(bar, configs),
        path, fingerprint, checkpoint_every, on_chunk,
    )  # fmt: skip
    # Chunk programs of other tiles compile when first needed, inside the run loop.
    run_seconds -= compiler.seconds - before
    return _gather(loop, slots, specs_host, eval_fn, programs.all_starts, compiler, run_seconds)


def _check(configs: Sequence[config.TrainConfig], seeds: Sequence[int], tile: int | None) -> None:
    """Raise ``ValueError`` for runs ``fit`` cannot step together, and
    ``config.ConfigError`` for the first invalid config, before anything is compiled."""
    if len(configs) != len(seeds) or not configs:
        raise ValueError(
            f"need one seed per config, got {len(configs)} configs, {len(seeds)} seeds"
        )
    if tile is not None and tile < 1:
        raise ValueError(f"tile must be >= 1 or None, got {tile}")
    statics = {runspec.static_of(c) for c in configs}
    if len(statics) != 1:
        raise ValueError("configs differ in static shape (action set, bounds, network, ...)")
    for cfg in configs:
        config.validate(cfg)


def _run_inputs(
    configs: Sequence[config.TrainConfig],
    seeds: Sequence[int],
    n_slots: int,
    n_stages: int | None = None,
) -> tuple[runspec.RunSpec, np.ndarray]:
    """The specs and keys of every slot, on the host in run order, each run padded to the
    most stages of any (``runspec.n_stages``). Slots beyond the runs hold idle pads: the
    last run with a budget of zero episodes."""
    n_runs, n_stages = len(configs), n_stages or runspec.n_stages(configs)
    specs = {cfg: runspec.make_spec(cfg, n_stages) for cfg in dict.fromkeys(configs)}
    run_specs = [specs[cfg] for cfg in configs]
    idle = run_specs[-1].replace(episodes=jnp.zeros_like(run_specs[-1].episodes))
    specs_host = jax.tree.map(np.asarray, runspec.stack(run_specs + [idle] * (n_slots - n_runs)))
    seeds_p = list(seeds) + [seeds[-1]] * (n_slots - n_runs)
    keys_host = np.stack([np.asarray(jax.random.PRNGKey(int(s))) for s in seeds_p])
    return specs_host, keys_host


def _programs(
    trainer: train.Trainer, evaluator: evaluate.Evaluator, mesh: jax.sharding.Mesh
) -> _Programs:
    # Runs are independent: no collectives, so the varying-axis checks have nothing to
    # find and would only demand casts on every loop carry.
    shard = partial(
        jax.shard_map, mesh=mesh, in_specs=P("runs"), out_specs=P("runs"), check_vma=False
    )

    def chunk(segment: tuple[int, int, int]) -> Callable:
        tile, start, count = segment
        stepped = jax.shard_map(
            partial(trainer.run_chunk, tile=tile, start=start, count=count),
            mesh=mesh,
            in_specs=(P("runs"), P("runs"), P()),
            out_specs=P("runs"),
            check_vma=False,
        )
        return jax.jit(stepped, donate_argnums=0)

    all_starts = partial(evaluator.evaluate_all_starts, axis_name=_RUN_AXIS)  # its search's loop
    return _Programs(
        init=jax.jit(shard(jax.vmap(trainer.init))),
        chunk=chunk,
        evaluate=jax.jit(shard(jax.vmap(evaluator.evaluate))),
        all_starts=jax.jit(shard(jax.vmap(all_starts, axis_name=_RUN_AXIS))),
    )


def _start(
    programs: _Programs,
    slots: _Slots,
    specs_host: runspec.RunSpec,
    keys_host: np.ndarray,
    compiler: _Compiler,
) -> _Loop:
    """Every run's first state, placed with the runs that have a budget first."""
    active = specs_host.episodes[:, 0] > 0
    slots.order = tiles.layout(active, slots.plan)
    keys, specs = slots.place(keys_host), slots.place(specs_host)
    states = compiler.compiled(programs.init, (keys, specs))(keys, specs)
    return _Loop(
        states, specs, finished_at=np.full(slots.n_runs, np.nan), segments=slots.stepped(active)
    )


def _resume(
    loop: _Loop, slots: _Slots, specs_host: runspec.RunSpec, path: Path, saved: dict
) -> None:
    """``loop`` as the checkpoint ``saved`` (from ``read_checkpoint``) left it.

    Checkpoints hold the runs alone, in run order: the pads of this layout start afresh,
    so a fit resumes on any device count or tile (results do not depend on either).
    """
    n_runs = slots.n_runs
    runs_like = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct((n_runs, *x.shape[1:]), x.dtype), loop.states
    )
    loaded, host = restore_checkpoint(path, saved, runs_like)
    fresh = slots.on_host(loop.states, pads=True)
    loaded = jax.tree.map(lambda x, f: np.concatenate([x, f[n_runs:]]), loaded, fresh)
    active = np.asarray(loaded.active)
    slots.order = tiles.layout(active, slots.plan)
    loop.states, loop.specs = slots.place(loaded), slots.place(specs_host)
    loop.segments = slots.stepped(active)
    loop.chunk = int(host["chunk"])
    loop.elapsed_before = float(host["elapsed"])
    loop.finished_at = np.asarray(host["finished_at"], np.float64)
    loop.history = [{k: host[f"eval_{k}"][i] for k in _EVAL_KEYS} for i in range(loop.chunk)]


def _run_chunks(
    loop: _Loop,
    slots: _Slots,
    specs_host: runspec.RunSpec,
    chunks: _Chunks,
    eval_fn: Callable,
    bar: Any,
    path: Path | None,
    fingerprint: str,
    checkpoint_every: float,
    on_chunk: Callable[[int], None] | None,
) -> float:
    """Chunks until no run is active, each followed by its evaluation, the progress bar,
    a checkpoint when due, ``on_chunk`` and a repacking of the tiles.

    Returns:
      Seconds of the run loop, a resumed fit's earlier ones included.
    """
    done_episodes = bar.done(loop, slots)
    bar.update(done_episodes)
    t_start = time.perf_counter() - loop.elapsed_before
    last_saved = loop.elapsed_before
    active = slots.on_host(loop.states.active, pads=True)
    while active.any():
        loop.states = chunks(loop.segments, loop.states, loop.specs)
        loop.tile_widths.append(max(width for width, _, _ in loop.segments))
        evals = slots.on_host(eval_fn(loop.states.params, loop.specs))
        evals["env_steps"] = slots.on_host(loop.states.env_steps)
        loop.history.append({k: evals[k] for k in _EVAL_KEYS})
        loop.chunk += 1
        now = time.perf_counter() - t_start
        active = slots.on_host(loop.states.active, pads=True)
        finished = ~active[: slots.n_runs] & np.isnan(loop.finished_at)
        loop.finished_at = np.where(finished, now, loop.finished_at)
        episodes = bar.done(loop, slots)
        bar.update(episodes - done_episodes)
        done_episodes = episodes
        snapshot = None  # the whole state on the host, gathered at most once a chunk
        due = loop.chunk == 1 or now - last_saved >= checkpoint_every or not active.any()
        if jax.process_count() > 1:  # clocks differ: process 0 decides for all
            due = bool(multihost_utils.broadcast_one_to_all(np.asarray(due)))
        if path is not None and due:
            last_saved = now
            snapshot = slots.on_host(loop.states, pads=True)
            _save(path, fingerprint, loop, snapshot, now, slots.n_runs)
        if on_chunk is not None:
            on_chunk(loop.chunk)
        if active.any():
            _retile(loop, slots, specs_host, active, snapshot)
    bar.close()
    return time.perf_counter() - t_start


def _save(
    path: Path, fingerprint: str, loop: _Loop, snapshot: Any, now: float, n_runs: int
) -> None:
    """A checkpoint of the runs (not the pads) of ``snapshot``, the host state in run order."""
    host = {"chunk": loop.chunk, "elapsed": now, "finished_at": loop.finished_at}
    for k in _EVAL_KEYS:
        host[f"eval_{k}"] = np.stack([h[k] for h in loop.history])
    runs_only = jax.tree.map(lambda x: x[:n_runs], snapshot)
    save_checkpoint(path, runs_only, host, fingerprint)


def _retile(
    loop: _Loop, slots: _Slots, specs_host: runspec.RunSpec, active: np.ndarray, snapshot: Any
) -> None:
    """The next chunk's tiles: the active runs moved into the cheapest tiles first where
    that makes the chunk cheaper (``tiles.next_layout``; a move copies every state).

    Args:
      active: `[slot]` bool in run order, pads included.
      snapshot: the state on the host in run order, or None to gather it here.
    """
    packed = tiles.next_layout(active, slots.order, slots.plan)
    if packed is not None:
        if snapshot is None:
            snapshot = slots.on_host(loop.states, pads=True)
        slots.order, loop.moves = packed, loop.moves + 1
        loop.states, loop.specs = slots.place(snapshot), slots.place(specs_host)
    loop.segments = slots.stepped(active)


def _gather(
    loop: _Loop,
    slots: _Slots,
    specs_host: runspec.RunSpec,
    eval_fn: Callable,
    all_starts: Callable,
    compiler: _Compiler,
    run_seconds: float,
) -> FitResult:
    """The ``FitResult`` of the finished loop, in run order."""
    states, specs = loop.states, loop.specs
    finished_at = np.where(np.isnan(loop.finished_at), run_seconds, loop.finished_at)
    final = slots.on_host(eval_fn(states.params, specs))
    # The fields the result keeps, not the whole state: the buffers stay on the devices.
    runs = slots.on_host(
        {
            "metrics": states.metrics,
            "constraints": states.constraints,
            "failed_episode": states.failed_episode,
            "env_steps": states.env_steps,
            "stage_env_steps": states.stage_steps,
            "updates": states.total_updates,
            "params": states.params,
        }
    )
    history = loop.history
    success = _all_starts(all_starts, compiler, runs["params"], specs_host, slots)
    return FitResult(
        metrics=records.metrics_dict(runs["metrics"]),
        evals={k: np.stack([h[k] for h in history], axis=1) for k in _EVAL_KEYS} if history else {},
        final=final,
        all_starts_success=success,
        failed_episode=runs["failed_episode"],
        finished_at=finished_at,
        env_steps=runs["env_steps"],
        updates=runs["updates"],
        compile_seconds=compiler.seconds,
        run_seconds=run_seconds,
        chunks=loop.chunk,
        moves=loop.moves,
        lane_steps=int(to_host(states.lane_steps).astype(np.int64).sum()),
        tile_widths=loop.tile_widths,
        params=runs["params"],
        constraints=records.constraints_dict(runs["constraints"]),
        stage_env_steps=runs["stage_env_steps"],
    )


def _all_starts(
    program: Callable, compiler: _Compiler, params: Any, specs_host: runspec.RunSpec, slots: _Slots
) -> np.ndarray:
    """`[run]` the all-starts success of the runs' final weights, asked of the runs
    alone (padded to a multiple of the devices), not of every slot; ``program``
    compiled for them by the fit's ``compiler``."""
    n_runs = slots.n_runs
    n = -(-n_runs // slots.n_dev) * slots.n_dev
    take = np.minimum(np.arange(n), n_runs - 1)  # the last run again as the padding
    host = jax.tree.map(lambda x: np.asarray(x)[take], (params, specs_host))
    args = _to_devices(host, slots.sharding)
    run = compiler.compiled(program, args)
    return to_host(run(*args))[:n_runs]


def progress_total(configs: Sequence[config.TrainConfig]) -> tuple[str, int]:
    """What a progress bar over these runs counts, and its total: environment steps
    ("step") when every stage of every run has a step budget (their episodes are then
    only caps), else episodes ("ep")."""
    if all(c.step_budget for c in configs):
        return "step", sum(c.step_budget for c in configs)
    return "ep", sum(c.total_episodes for c in configs)


def _progress(progress: bool | str | Any, configs: Sequence[config.TrainConfig]):
    if hasattr(progress, "update"):  # the caller's bar: advanced here, closed by the caller
        return _Borrowed(progress)
    unit, total = progress_total(configs)
    label = progress if isinstance(progress, str) else {"step": "env steps", "ep": "episodes"}[unit]
    return progress_bar(total, label, unit, enabled=progress is not False)


class _Counted(NamedTuple):
    """A bar and what it counts (its ``unit``: "step" or "ep"), summed over the runs;
    under step budgets a finished run counts its whole budget."""

    bar: Any
    configs: Sequence[config.TrainConfig]

    def done(self, loop: _Loop, slots: _Slots) -> int:
        if getattr(self.bar, "unit", "ep") != "step":
            return int(to_host(loop.states.episodes).sum())
        budget = np.asarray([c.step_budget for c in self.configs])
        steps, active = slots.on_host((loop.states.env_steps, loop.states.active))
        return int(np.where(active, steps, budget).sum())

    def update(self, n: int) -> None:
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()


class _Borrowed(NamedTuple):
    bar: Any

    @property
    def unit(self) -> str:
        return getattr(self.bar, "unit", "ep")

    def update(self, n: int) -> None:
        self.bar.update(n)

    def close(self) -> None:
        pass
