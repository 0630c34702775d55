"""How busy a sweep kept the machine: its steps against the full rate, and its CPU.

    u = utilisation.of(groups, wall, rate_before, rate_after)  # sweep.json's figures
    utilisation.full_rate_of("runs/rate.json", n_devices)       # a --rate report's rate
    utilisation.line(summary, "runs/rate.json")                 # what a sweep prints

The utilisation is the environment steps a sweep needed over its wall seconds times the
full rate: ``bench.training.bench_rate``, the same code stepping every lane and learning,
measured on the same devices (on a CPU host in worker processes, as a sweep runs). This
machine's speed drifts by more than a tenth within minutes, so a rate measured once
before a sweep can be off by as much as the gap to the goal: a sweep given a second
rate, measured right after it (``sweep --rate-after``), divides by the mean of the two
and also records the figure against each. The share of the cores' time the sweep's
processes ran (``cpu_busy``) needs no rate: it shows idle cores whatever the drift.
"""

from __future__ import annotations

import resource
from pathlib import Path
from typing import Any

from carryjax.run import io, results


def cpu_seconds() -> float:
    """User and system CPU seconds of this process and of its children waited for."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def of(
    group_entries: list[dict[str, Any]],
    wall: float,
    rate_before: float | None,
    rate_after: float | None = None,
) -> dict[str, Any]:
    """A sweep's figures for sweep.json.

    The environment steps it needed over wall seconds x the full rate (the mean of the
    rates measured before and after it, those given; None without one), the same past
    its compile (``compile_of``) against that rate and against each rate alone, and the
    lane-steps it computed (idle lanes of busy tiles included) against the steps needed.
    Groups done before this sweep started count with the steps they recorded.
    """
    env_steps = sum(int(g.get("env_steps", 0)) for g in group_entries)
    compile_seconds = compile_of(group_entries)
    rates = [r for r in (rate_before, rate_after) if r]
    rate = sum(rates) / len(rates) if rates else None

    def share(seconds: float, full_rate: float | None) -> float | None:
        return env_steps / full_rate / seconds if full_rate and seconds > 0 else None

    return {
        "env_steps": env_steps,
        "lane_steps": sum(int(g.get("lane_steps", 0)) for g in group_entries),
        "full_rate": rate,
        "full_rate_before": rate_before,
        "full_rate_after": rate_after,
        "compile_seconds": compile_seconds,
        "utilisation": share(wall, rate),
        "utilisation_past_compile": share(wall - compile_seconds, rate),
        "utilisation_past_compile_each": [share(wall - compile_seconds, r) for r in rates],
    }


def compile_of(group_entries: list[dict[str, Any]]) -> float:
    """A sweep's compile seconds: in worker processes (entries with ``part_workers`` and
    ``part_compile_seconds``), the most any worker spent compiling, the parts it fitted
    one after another summed; in one process, where the groups compile at once in
    threads, the slowest group's."""
    if group_entries and all(
        "part_workers" in g and "part_compile_seconds" in g for g in group_entries
    ):
        per_worker: dict[int, float] = {}
        for g in group_entries:
            for w, seconds in zip(g["part_workers"], g["part_compile_seconds"], strict=True):
                per_worker[w] = per_worker.get(w, 0.0) + float(seconds)
        return max(per_worker.values())
    return max((float(g.get("compile_seconds", 0.0)) for g in group_entries), default=0.0)


def cpu_busy(cpu: float, wall: float, n_cores: int) -> dict[str, Any]:
    """The CPU seconds a sweep's processes ran and their share of ``n_cores`` cores'
    wall seconds."""
    return {"cpu_seconds": cpu, "cpu_busy": cpu / (wall * n_cores) if wall > 0 else None}


def full_rate_of(bench: Path | str, n_devices: int) -> float | None:
    """The full rate (``bench.training.bench_rate``: env steps per second, every lane busy
    and learning) of a ``make bench`` or ``--rate`` report on ``n_devices`` devices, or
    None when the report is missing, has none (schema 1 reports) or was measured on
    another CPU (``results.cpu_id``: rates differ several times between CPUs, even
    under one model name), or says not which (reports from before ``cpu_id``)."""
    path = Path(bench)
    if not path.is_file():
        return None
    report = io.load_json(path)
    if not results.measured_here(report.get("machine", {})):
        return None
    rate = report.get("rate") or {}
    return rate.get("env_steps_per_s") if rate.get("devices") == n_devices else None


def line(summary: dict[str, Any], bench: Path | str) -> str:
    """The sweep's closing line: its utilisation, CPU and lane-steps."""
    steps, lanes = summary["env_steps"], summary["lane_steps"]
    computed = f"{lanes:,} lane-steps computed for {steps:,} environment steps needed"
    busy = summary.get("cpu_busy")
    if busy is not None:
        computed = f"cores busy {busy:.0%} ({summary['cpu_seconds']:.1f} CPU s); {computed}"
    if summary["utilisation"] is None:
        n = len(summary["devices"])
        return (
            f"{computed}; utilisation unknown: {bench} has no full rate of this CPU on {n} "
            "devices (python -m carryjax.bench --rate measures one)"
        )
    past = summary["utilisation_past_compile"]  # None if the compile took the whole wall
    past_text = (
        "" if past is None else f", {past:.0%} past the {summary['compile_seconds']:.1f} s compile"
    )
    before, after = summary["full_rate_before"], summary["full_rate_after"]
    if before and after:
        each = " and ".join(f"{u:.0%}" for u in summary["utilisation_past_compile_each"] if u)
        each = f": {each} past the compile" if past is not None and each else ""
        source = f", the mean of {before:,.0f} from {bench} and {after:,.0f} after{each}"
    else:
        source = f" from {bench}" if before else " measured after the sweep"
    rate = f"full rate {summary['full_rate']:,.0f} steps/s{source}"
    return f"utilisation {summary['utilisation']:.0%}{past_text} ({rate}); {computed}"
