"""The training command line: train one config over N seeds and print a summary.

    python -m carryjax train --task easy --seeds 4 [--set k=v ...] [--checkpoint f] [--out dir]

With ``--out``, the runs are written as results.npz, params.npz and run.json
(``carryjax.run.results``); with ``--checkpoint``, a killed run resumes from its last chunk.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from carryjax.learn import config
from carryjax.run import cache, fit, io, results


def main(argv: Sequence[str] | None = None, prog: str = "python -m carryjax train") -> int:
    parser = argparse.ArgumentParser(
        prog=prog, description="Train DQN on the two-robot carry task."
    )
    parser.add_argument(
        "--task", choices=config.SCHEDULES, default="hard", help="schedule of stages"
    )
    parser.add_argument("--seeds", type=int, default=1, help="number of seeds, 0..N-1")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="K=V")
    parser.add_argument("--checkpoint", type=Path, default=None, help="resume/save file")
    parser.add_argument(
        "--out", type=Path, default=None, help="directory for results.npz, params.npz, run.json"
    )
    args = parser.parse_args(argv)
    cache.enable()
    try:
        if args.seeds < 1:
            raise config.ConfigError(f"--seeds: must be >= 1, got {args.seeds}")
        cfg = config.apply_overrides(config.TrainConfig(schedule=args.task), args.overrides)
    except config.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    try:
        result = fit.fit([cfg] * len(seeds), seeds, checkpoint=args.checkpoint)
    except (io.CorruptFileError, config.ConfigError) as err:  # a band no start qualifies for
        print(f"error: {err}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    _print_summary(cfg, result, wall)
    if args.out is not None:
        overrides = [f"schedule={args.task}", *args.overrides]  # rebuilds from TrainConfig()
        meta = results.run_metadata(cfg, seeds, overrides, [str(d) for d in jax.devices()])
        meta.update(wall_seconds=wall, compile_seconds=result.compile_seconds)
        results.write_results(args.out, cfg, result, slice(None), seeds, meta)
        print(f"results in {args.out}/ (results.npz, params.npz, run.json)")
    return 0


def _print_summary(cfg: config.TrainConfig, result: fit.FitResult, wall: float) -> None:
    stages = cfg.stage_names
    lines = [f"schedule={cfg.schedule}  runs={len(result.failed_episode)}"]
    for i, name in enumerate(stages):
        frac = result.final["greedy_fraction"][:, i]
        succ = result.final["greedy_success"][:, i]
        steps = result.final["greedy_steps"][:, i]
        opt = result.final["optimal_steps"][:, i]
        lines.append(
            f"  {name}: greedy return / V*(start) = {np.array2string(frac, precision=3)}, "
            f"success {int(succ.sum())}/{len(succ)}, steps {steps.tolist()} (optimal {int(opt[0])})"
        )
    lines.append(
        f"  greedy success over all valid starts: "
        f"{np.array2string(result.all_starts_success, precision=3)}"
    )
    updates = int(result.updates.sum())
    lines.append(
        f"  wall {wall:.1f} s (compile {result.compile_seconds:.1f} s, run "
        f"{result.run_seconds:.1f} s), {updates:,} updates, "
        f"{updates / max(result.run_seconds, 1e-9):,.0f} updates/s"
    )
    failed = np.flatnonzero(result.failed_episode >= 0)
    for r in failed:
        lines.append(f"  run {r}: FAILED, non-finite loss at episode {result.failed_episode[r]}")
    print("\n".join(lines))
