"""``python -m carryjax tasks [NAMES] [--no-map] [--timing] [--summarize DIR]``: every
named task (``carryjax.env.TASKS``) solved exactly, with its lattice size, V*(start), the
optimal path length, the solver's time and the process's peak memory, and an ASCII map;
or, with ``--summarize``, a task sweep's results (``sweeps/tasks.toml``) as a table.

    python -m carryjax tasks            # every task
    python -m carryjax tasks wall large # some of them
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path
from typing import Any

import numpy as np

from carryjax import env
from carryjax.env import optimal, tasks


def describe(name: str, timing: bool = False) -> dict[str, Any]:
    """A task's lattice size, exact V* at its start (and over its start distribution),
    optimal path length, solver time (compiling included; with ``timing`` also a second,
    compiled solve alone) and the process's peak memory after the solve."""
    params = env.EnvParams.create(task=name)
    t0 = time.perf_counter()
    solution = optimal.solution(params)
    solution.v.block_until_ready()
    seconds = time.perf_counter() - t0
    warm = None
    if timing:
        t0 = time.perf_counter()
        optimal.solve(params).v.block_until_ready()
        warm = time.perf_counter() - t0
    path = optimal.greedy_rollout(solution.q, params)
    out = {
        "name": name,
        "about": tasks.TASKS[name].about,
        "lattice": f"{params.nx} x {params.ny}",
        "states": params.nx**2 * params.ny**2,
        "actions": params.n_actions,
        "obstacles": int(params.obstacles.shape[0]),
        "fail": params.fail,
        "max_steps": int(params.max_steps),
        "v_start": float(optimal.value_at_start(solution, params)),
        "optimal_steps": int(path.steps),
        "solve_seconds": seconds,
        "solve_warm_seconds": warm,
        "iterations": int(solution.iterations),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "object_over_obstacle_steps": int(optimal.path_constraints(path, params)[2]),
        "map": tasks.ascii_map(params),
    }
    task = tasks.TASKS[name]
    if task.starts != "fixed":
        drawn = optimal.with_starts(params, task.starts, task.band)
        table = drawn.start_table[: int(drawn.n_start_table)]
        lengths = optimal.path_lengths(solution, params).reshape(-1)[table]
        out["starts"] = f"{task.starts}, {int(drawn.n_start_table)} starts"
        out["v_start_mean"] = float(solution.v.reshape(-1)[table].mean())
        out["optimal_steps_range"] = (int(lengths.min()), int(lengths.max()))
    return out


def summarize(directory: str) -> list[str]:
    """Markdown rows of a sweep's runs that name a task (``sweeps/tasks.toml``): the
    final greedy return over V*(start) and greedy successes over seeds, the greedy
    success rate from every valid start, the budget, and the last 50 training episodes'
    success and constraint counts (mean per episode)."""
    rows = [
        "| task | greedy / V* (median, min-max) | greedy success | all starts | episodes "
        "| env steps / seed | train success (last 50) | beyond sep. | obstacle | object over "
        "| drops |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    found = {}
    for run in sorted(Path(directory).glob("*/run.json")):
        stage = json.loads(run.read_text())["config"]["hard"]
        found[stage["task"]] = (run.parent / "results.npz", stage["episodes"])
    for name in [t for t in tasks.TASKS if t in found]:
        path, episodes = found[name]
        r = np.load(path)
        frac, success = r["final_greedy_fraction"][:, 0], r["final_greedy_success"][:, 0]
        tail = slice(episodes - 50, episodes)
        last = {k: np.nanmean(r[f"constraints_{k}"][:, tail]) for k in optimal.CONSTRAINTS}
        rows.append(
            f"| {name} | {np.median(frac):.2f} ({frac.min():.2f} to {frac.max():.2f}) "
            f"| {int(success.sum())}/{len(success)} | {r['all_starts_success'].mean():.2f} "
            f"| {episodes} | {r['env_steps'].mean():,.0f} "
            f"| {np.nanmean(r['metrics_success'][:, tail]):.2f} | "
            + " | ".join(f"{last[k]:.2f}" for k in optimal.CONSTRAINTS)
            + " |"
        )
    return rows


def main(argv: list[str] | None = None, prog: str = "python -m carryjax tasks") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__)
    names = ", ".join(tasks.TASKS)
    parser.add_argument("names", nargs="*", help=f"tasks to list (default all): {names}")
    parser.add_argument("--no-map", action="store_true", help="leave out the ASCII maps")
    parser.add_argument("--timing", action="store_true", help="time a second, compiled solve")
    parser.add_argument("--summarize", metavar="DIR", help="a task sweep's results instead")
    args = parser.parse_args(argv)
    if args.summarize:
        print("\n".join(summarize(args.summarize)))
        return 0
    for name in args.names or list(tasks.TASKS):
        if name not in tasks.TASKS:
            parser.error(f"task {name!r} is unknown; choose from {sorted(tasks.TASKS)}")
        d = describe(name, timing=args.timing)
        line = (
            f"{d['name']:<11} {d['lattice']} cells, {d['obstacles']} obstacles, "
            f"fail={d['fail']}, max_steps={d['max_steps']}: V*(start) {d['v_start']:.2f}, "
            f"optimal path {d['optimal_steps']} steps (object over an obstacle "
            f"{d['object_over_obstacle_steps']}); solve {d['solve_seconds']:.1f} s"
            + (f" ({d['solve_warm_seconds']:.1f} s compiled)" if args.timing else "")
            + ", "
            f"{d['iterations']} sweeps, peak RSS {d['peak_rss_mb']:.0f} MB"
        )
        print(line + f"\n    {d['about']}")
        if "starts" in d:
            lo, hi = d["optimal_steps_range"]
            print(f"    starts: {d['starts']}, mean V* {d['v_start_mean']:.2f}, paths {lo}-{hi}")
        if not args.no_map:
            print(d["map"] + "\n")
    return 0
