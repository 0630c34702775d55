"""How busy a sweep kept the machine: its steps against the full rate, and its CPU.

    utilisation.of(groups)                               # sweep.json's steps and compile
    utilisation.line(summary)                            # what a sweep prints at its end
    utilisation.of_sweep("runs/paper", "figures/bench.json")  # bench --utilisation's line

The utilisation is the environment steps a sweep needed over its wall seconds times the
full rate: ``bench.training.bench_rate``, the same code stepping every lane and learning,
measured on as many devices of the same CPU (on a CPU host in worker processes, as a
sweep runs). A sweep runs no benchmark: the utilisation is computed afterwards from its
sweep.json and a bench report (``python -m carryjax bench --utilisation DIR [--rate
REPORT]``). This machine's speed drifts by more than a tenth within minutes, so a rate
measured at another time can be off by as much as the gap to the goal. The share of the
cores' time the sweep's processes ran (``cpu_busy``, in sweep.json) needs no rate: it
shows idle cores whatever the drift.
"""

from __future__ import annotations

import resource
from pathlib import Path
from typing import Any

from carryjax.run import io

MEASURE = "python -m carryjax bench --rate"  # measures a full rate, into runs/rate.json


class NoRate(Exception):
    """Why a sweep's utilisation cannot be computed, in one line."""


def cpu_seconds() -> float:
    """User and system CPU seconds of this process and of its children waited for."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def of(group_entries: list[dict[str, Any]]) -> dict[str, Any]:
    """A sweep's steps for sweep.json: the environment steps it needed, the lane-steps it
    computed (idle lanes of busy tiles included) and its compile seconds (``compile_of``).
    Groups done before this sweep started count with the steps they recorded."""
    return {
        "env_steps": sum(int(g.get("env_steps", 0)) for g in group_entries),
        "lane_steps": sum(int(g.get("lane_steps", 0)) for g in group_entries),
        "compile_seconds": compile_of(group_entries),
    }


def against(summary: dict[str, Any], full_rate: float) -> dict[str, Any]:
    """A sweep.json's steps over its wall seconds x ``full_rate``, and the same past its
    compile (None if the compile took the whole wall)."""
    steps = of(summary["groups"])

    def share(seconds: float) -> float | None:
        return steps["env_steps"] / full_rate / seconds if seconds > 0 else None

    wall = summary["wall_seconds"]
    return {
        **steps,
        "full_rate": full_rate,
        "utilisation": share(wall),
        "utilisation_past_compile": share(wall - steps["compile_seconds"]),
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


def full_rate_of(bench: Path | str, n_devices: int, cpu_id: str | None) -> float:
    """The full rate (``bench.training.bench_rate``: env steps per second, every lane busy
    and learning) of a ``make bench`` or ``--rate`` report on ``n_devices`` devices of the
    CPU ``cpu_id`` (``results.cpu_id``: rates differ several times between CPUs, even
    under one model name).

    Raises:
      NoRate: the report is missing, has no rate (schema 1 reports), was measured on
        another CPU or says not which (reports from before ``cpu_id``; None: the sweep's
        CPU is unknown), or on another device count.
      io.CorruptFileError: the report is not whole.
    """
    path = Path(bench)
    if not path.is_file():
        raise NoRate(f"{path}: no such bench report ({MEASURE} measures a full rate)")
    report = io.load_json(path)
    measured_on = report.get("machine", {}).get("cpu_id")
    if cpu_id is None or measured_on != cpu_id:
        raise NoRate(
            f"{path}: measured on {measured_on or 'a CPU it does not name'}, the sweep ran on "
            f"{cpu_id or 'a CPU its sweep.json does not name'}; {MEASURE} on the sweep's CPU "
            "measures a rate of it"
        )
    rate = report.get("rate") or {}
    if not rate.get("env_steps_per_s"):
        raise NoRate(f"{path}: no full rate in it ({MEASURE} measures one)")
    if rate.get("devices") != n_devices:
        raise NoRate(
            f"{path}: a full rate on {rate.get('devices')} devices, the sweep ran on "
            f"{n_devices} ({MEASURE} measures one on all of them)"
        )
    return float(rate["env_steps_per_s"])


def of_sweep(run_dir: Path | str, bench: Path | str) -> str:
    """``bench --utilisation``'s line: the sweep of ``run_dir`` (its sweep.json, or that
    file) against the full rate of the report ``bench`` on the sweep's CPU and devices.

    Raises:
      NoRate: either file is missing, or the report has no rate of the sweep's CPU and
        devices (``full_rate_of``).
      io.CorruptFileError: either file is not whole.
    """
    path = Path(run_dir)
    path = path if path.is_file() else path / "sweep.json"
    if not path.is_file():
        raise NoRate(f"{path}: no such file (a finished sweep writes it)")
    summary = io.load_json(path)
    cpu_id = summary.get("machine", {}).get("cpu_id")
    rate = full_rate_of(bench, len(summary.get("devices", [])), cpu_id)
    return line(summary, rate, bench)


def line(
    summary: dict[str, Any], full_rate: float | None = None, bench: Path | str | None = None
) -> str:
    """A sweep.json's CPU and lane-steps (what a sweep prints at its end) and, given the
    full rate (from the report ``bench``), its utilisation before them."""
    u = of(summary["groups"])
    steps, lanes = u["env_steps"], u["lane_steps"]
    computed = f"{lanes:,} lane-steps computed for {steps:,} environment steps needed"
    busy = summary.get("cpu_busy")
    if busy is not None:
        computed = f"cores busy {busy:.0%} ({summary['cpu_seconds']:.1f} CPU s); {computed}"
    if full_rate is None:
        return computed
    u = against(summary, full_rate)
    if u["utilisation"] is None:  # a sweep of no wall seconds
        return computed
    past = u["utilisation_past_compile"]  # None if the compile took the whole wall
    past_text = (
        "" if past is None else f", {past:.0%} past the {u['compile_seconds']:.1f} s compile"
    )
    rate = f"full rate {full_rate:,.0f} steps/s from {bench}"
    return f"utilisation {u['utilisation']:.0%}{past_text} ({rate}); {computed}"
