"""What the best schedule could make of a finished sweep: its tiles replayed on the host.

    python -m carryjax.bench.schedule runs/paper [--overhead LANES]

Each group of a sweep is replayed chunk by chunk as ``fit`` stepped it: the same slots,
tiles and moves (``carryjax.run.tiles``), from the lockstep steps each run took (its
environment steps over ``n_envs``). The replay gives every chunk's tile-steps on every
device, so it reproduces the lane-steps and the chunk count the sweep recorded, and it
prices them with a tile-step's cost: its lanes plus ``overhead`` lanes of fixed work
(default ``tiles.OVERHEAD``, the cost model ``fit`` moves runs by).

A sweep run in worker processes (``carryjax.run.workers``, the default on a CPU host; its
devices are named "... of worker W") is replayed as it ran: each group's runs ``k::p``
a part, each part a fit on its worker's one device, and the part's tile-steps counted
on that worker.

The printed bound is the runs' lockstep steps priced at full width (every lane of
8-run tiles busy) over the lane-steps the replay priced: the utilisation a sweep would
reach with these tiles if its devices never waited and every lane-step cost what it
costs in a program running alone. With workers, the split's bound is that bound times
the workers' balance (their mean priced load over the largest): the utilisation if no
worker ever waited for another but the last one ran alone to its end. A measured
utilisation below these is lost to programs slowing each other down or to work outside
the run loop; the bounds move only with the tiles and the split, that is with how
differently long the runs are. Both are counts, not timings: the same on any machine.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from carryjax.run import fit, io, tiles, workers

FULL_WIDTH = fit.TILE
_WORKER_DEVICE = re.compile(r" of worker \d+$")  # sweep.run_sweep's names with workers


def replay(steps: np.ndarray, chunk_steps: int, n_dev: int, tile: int = fit.TILE) -> dict:
    """``fit``'s tiles for runs of the given lockstep steps, chunk by chunk.

    Args:
      steps: `[run]` lockstep steps each run took (environment steps / ``n_envs``).
      chunk_steps: lockstep steps of a chunk (the least ``chunk_steps`` of the runs).
      n_dev: devices the runs were sharded over.

    Returns:
      ``chunks``, ``lane_steps`` (idle lanes of busy tiles included), ``moves``,
      ``tile_steps`` (width -> tile-steps over every device) and ``device_lanes``
      (`[chunk, device]` lane-steps, each tile priced at its width).
    """
    steps = np.asarray(steps, np.int64)
    plan = tiles.plan(len(steps), n_dev, tile)
    left = np.zeros(plan.n_slots, np.int64)
    left[: len(steps)] = steps  # the pads take no step
    order = tiles.layout(left > 0, plan)
    tile_steps: Counter[int] = Counter()
    device_lanes, moves = [], 0
    while (left > 0).any():
        in_slots = left[order].reshape(n_dev, -1)
        lanes, taken = np.zeros(n_dev, np.int64), np.zeros_like(in_slots)
        for start, width in zip(plan.starts, plan.widths, strict=True):
            tile_left = in_slots[:, start : start + width]
            stepped = np.minimum(tile_left.max(-1), chunk_steps)  # [device]
            tile_steps[width] += int(stepped.sum())
            lanes += stepped * width
            taken[:, start : start + width] = np.minimum(stepped[:, None], tile_left)
        device_lanes.append(lanes)
        left[order] -= taken.reshape(-1)
        if (left > 0).any():
            packed = tiles.next_layout(left > 0, order, plan)
            if packed is not None:
                order, moves = packed, moves + 1
    device_lanes = np.asarray(device_lanes, np.int64).reshape(-1, n_dev)
    return {
        "chunks": len(device_lanes),
        "lane_steps": int(device_lanes.sum()),
        "moves": moves,
        "tile_steps": {w: n for w, n in sorted(tile_steps.items()) if n},
        "device_lanes": device_lanes,
    }


def replay_parts(
    steps: np.ndarray,
    chunk_steps: int,
    n_workers: int,
    n_arm_seeds: int,
    group: int,
    part_workers: list[int] | None = None,
) -> dict:
    """A group fitted in ``n_workers`` worker processes (``carryjax.run.workers.part_queue``): runs
    ``k::p`` a part, each part ``replay``-ed on one device, counted on the worker that
    fitted it (``part_workers[k]``, as sweep.json records it; sweeps recorded before it
    dealt part ``k`` of group ``g`` to worker ``(g + k) mod n_workers``).

    Returns:
      The group's ``chunks`` (the most of any part), ``lane_steps``, ``moves`` and
      ``tile_steps`` (their sums), as ``workers.merge`` records them, and
      ``worker_tile_steps``: worker -> width -> tile-steps of the parts it fitted.
    """
    p = workers.n_parts(n_workers, n_arm_seeds)
    parts = [replay(np.asarray(steps)[k::p], chunk_steps, n_dev=1) for k in range(p)]
    total: Counter[int] = Counter()
    per_worker: dict[int, Counter[int]] = {}
    for k, part in enumerate(parts):
        total.update(part["tile_steps"])
        w = part_workers[k] if part_workers is not None else (group + k) % n_workers
        per_worker.setdefault(w, Counter()).update(part["tile_steps"])
    return {
        "chunks": max(part["chunks"] for part in parts),
        "lane_steps": sum(part["lane_steps"] for part in parts),
        "moves": sum(part["moves"] for part in parts),
        "tile_steps": dict(sorted(total.items())),
        "worker_tile_steps": {w: dict(sorted(c.items())) for w, c in sorted(per_worker.items())},
    }


def n_workers_of(devices: list[str]) -> int:
    """The worker processes a sweep ran in, from its devices' names; 0: one process."""
    if devices and all(_WORKER_DEVICE.search(d) for d in devices):
        return len(devices)
    return 0


def priced(tile_steps: dict[int, int], overhead: float = tiles.OVERHEAD) -> float:
    """Tile-steps priced in lane-steps: each its width plus ``overhead``."""
    return float(sum(n * (w + overhead) for w, n in tile_steps.items()))


def sweep_schedule(run_dir: Path | str, overhead: float = tiles.OVERHEAD) -> dict[str, Any]:
    """Every group of a finished sweep replayed, and the sweep's bounds: the tiles'
    (``bound``) and, for a sweep run in worker processes, the split's
    (``bound_workers``: ``bound`` x ``balance``, from each worker's priced lane-steps
    ``worker_priced``; None for a sweep in one process).

    Raises:
      io.CorruptFileError: sweep.json or an arm's files are unreadable.
      FileNotFoundError: the directory holds no finished sweep.
    """
    run_dir = Path(run_dir)
    if not (run_dir / "sweep.json").is_file():
        raise FileNotFoundError(f"{run_dir}: no sweep.json (run the sweep first)")
    summary = io.load_json(run_dir / "sweep.json")
    n_workers = n_workers_of(summary.get("devices", []))
    groups, lockstep = [], 0
    loads: Counter[int] = Counter()  # worker -> priced lane-steps
    # The arms' files as written: ``results.load_results`` leaves failed seeds out, and
    # every run took its steps.
    for entry in summary["groups"]:
        metas = [io.load_json(run_dir / key / "run.json") for key in entry["arms"]]
        runs = [io.load_npz(run_dir / key / "results.npz")["env_steps"] for key in entry["arms"]]
        n_envs = {m["config"]["n_envs"] for m in metas}.pop()
        chunk_steps = min(m["config"]["chunk_steps"] for m in metas)
        steps = np.concatenate(runs).astype(np.int64)
        run_steps = steps // n_envs
        lockstep += int(run_steps.sum())
        if n_workers:
            result = replay_parts(
                run_steps, chunk_steps, n_workers, len(summary["seeds"]), entry["index"],
                entry.get("part_workers"),
            )  # fmt: skip
            for w, tile_steps in result["worker_tile_steps"].items():
                loads[w] += priced(tile_steps, overhead)
        else:
            result = replay(run_steps, chunk_steps, len(metas[0]["devices"]))
        result.update(
            index=entry["index"],
            runs=len(steps),
            arms=entry["arms"],
            recorded={k: entry.get(k) for k in ("chunks", "lane_steps", "moves")},
            env_steps=int(steps.sum()),
            priced=priced(result["tile_steps"], overhead),
        )
        groups.append(result)
    cost = sum(g["priced"] for g in groups)
    full = lockstep * (FULL_WIDTH + overhead) / FULL_WIDTH  # a lane-step per lockstep step
    bound = full / cost if cost else None
    worker_priced = [loads[w] for w in range(n_workers)]
    balance = None
    if n_workers and max(worker_priced) > 0:
        balance = sum(worker_priced) / n_workers / max(worker_priced)
    return {
        "groups": groups,
        "env_steps": sum(g["env_steps"] for g in groups),
        "lockstep_steps": lockstep,
        "priced": cost,
        "bound": bound,
        "worker_priced": worker_priced,
        "balance": balance,
        "bound_workers": None if balance is None or bound is None else bound * balance,
        "measured": summary.get("utilisation"),
        "overhead": overhead,
    }


def format_schedule(report: dict[str, Any]) -> str:
    lines = [
        f"{'group':>5}  {'runs':>4}  {'chunks':>6}  {'lane-steps':>11}  {'env steps':>11}  "
        f"{'priced':>11}  tile-steps by width",
    ]
    for g in report["groups"]:
        widths = ", ".join(f"{w}: {n:,}" for w, n in g["tile_steps"].items())
        lines.append(
            f"{g['index']:>5}  {g['runs']:>4}  "
            f"{g['chunks']:>6}  {g['lane_steps']:>11,}  {g['env_steps']:>11,}  "
            f"{g['priced']:>11,.0f}  {widths}"
        )
        rec = g["recorded"]
        if rec["lane_steps"] is not None and (rec["lane_steps"], rec["chunks"]) != (
            g["lane_steps"],
            g["chunks"],
        ):
            lines.append(
                f"       the sweep recorded {rec['chunks']} chunks, {rec['lane_steps']:,} "
                "lane-steps: it was not run with fit's tiles of today"
            )
    measured = report["measured"]
    lines.append(
        f"bound {report['bound']:.0%}: {report['lockstep_steps']:,} run-steps at full width "
        f"over {report['priced']:,.0f} priced lane-steps (overhead {report['overhead']} lanes "
        "a tile-step)" + (f"; the sweep measured {measured:.0%}" if measured is not None else "")
    )
    if report["balance"] is not None:
        loads = ", ".join(f"{w}: {x:,.0f}" for w, x in enumerate(report["worker_priced"]))
        lines.append(
            f"workers' priced lane-steps {loads}: balance {report['balance']:.3f}, the "
            f"split's bound {report['bound_workers']:.0%} (no worker waiting for another)"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m carryjax.bench.schedule",
        description="Replay a finished sweep's tiles: the utilisation its best schedule reaches.",
    )
    parser.add_argument("runs", type=Path, help="a sweep's output directory, e.g. runs/paper")
    parser.add_argument(
        "--overhead",
        type=float,
        default=tiles.OVERHEAD,
        help=f"a tile-step's fixed work, in lanes (default {tiles.OVERHEAD})",
    )
    args = parser.parse_args(argv)
    if args.overhead < 0:
        print(f"error: --overhead must be >= 0, got {args.overhead}", file=sys.stderr)
        return 2
    try:
        report = sweep_schedule(args.runs, args.overhead)
    except (FileNotFoundError, io.CorruptFileError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_schedule(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
