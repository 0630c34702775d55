"""The whole benchmark: every measurement in turn, gathered into the report that
``figures/bench.json`` holds."""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from collections.abc import Iterator
from typing import Any

import jax
import numpy as np

from carryjax.bench import env_steps, flops, machine, peers, table, timing, training, workload
from carryjax.run.fit import TILE


def _measure_carryjax(sizes: workload.Sizes) -> dict[str, Any]:
    """Machine facts, FLOPs, the peak, env steps, fits and the products alone, compiled
    into a fresh persistent cache: the first fit of each program compiles cold (the
    compile time reported); the repeats of the same program load it instead."""
    with _fresh_cache():
        out = {"machine": machine.machine_info(), "flops": flops.update_flops()}
        out["peak"] = flops.measure_peak(sizes.peak_n)
        timing.say(f"peak matmul {out['peak']['peak']:.1f} GFLOP/s")
        out["env_steps"] = env_steps.bench_env_steps(sizes, sizes.repeats)
        out["train"] = training.bench_train(sizes)
        out["rate"] = training.bench_rate(sizes, len(jax.devices()))
        products = flops.measure_products(TILE, sizes.floor_steps, sizes.floor_repeats)
        timing.say(
            f"matrix products alone  {products['updates_per_s']:>10,.0f} updates/s"
            f"  ({products['us_per_update_per_device']:.2f} us an update on a device)"
        )
        out["products"] = products
    return out


@contextlib.contextmanager
def _fresh_cache() -> Iterator[None]:
    """Compiles go to a new, empty persistent cache, removed at the end: the first fit
    of a program compiles cold, its repeats load it."""
    cache_dir = tempfile.mkdtemp(prefix="carryjax-bench-cache-")
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    try:
        yield
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)


def _flops_report(ours: dict[str, Any]) -> dict[str, Any]:
    """The ``flops`` section: the best fit's GFLOP/s against the peak and the products."""
    best = max((r["updates_per_s"] for r in ours["train"]), default=float("nan"))
    achieved = timing.gflops(ours["flops"]["network"] * best, 1.0)
    return {
        "per_update": ours["flops"],
        "peak_gflops": ours["peak"],
        "achieved_gflops": achieved,
        "fraction_of_peak": achieved / ours["peak"]["peak"],
        "products_alone": ours["products"],
        "fraction_of_products_alone": best / ours["products"]["updates_per_s"],
    }


def run(sizes: workload.Sizes, *, with_peers: bool, python: str, quick: bool) -> dict[str, Any]:
    """Measure everything in ``sizes`` (the peers too, if ``with_peers``, with the
    interpreter ``python``); returns the report written to JSON."""
    t_start = time.perf_counter()
    ours = _measure_carryjax(sizes)
    main_rss = machine.peak_rss_mib()
    peer_rows = peers.bench_peers(sizes, python) if with_peers else {}
    return {
        "schema": workload.SCHEMA,
        "quick": quick,
        "machine": ours["machine"],
        "settings": workload.settings(sizes),
        "env_steps": ours["env_steps"],
        "train": ours["train"],
        "rate": ours["rate"],
        "peers": peer_rows,
        "ratios": table.ratios(ours["train"], peer_rows) if with_peers else {},
        "flops": _flops_report(ours),
        "memory": {
            "main_peak_rss_mib": main_rss,
            "peers_peak_rss_mib": {
                k: v["peak_rss_mib"] for k, v in peer_rows.items() if "peak_rss_mib" in v
            },
        },
        "total_seconds": time.perf_counter() - t_start,
        "load_average_at_end": machine.load_average(),
    }


def run_rate(sizes: workload.Sizes, *, quick: bool = False) -> dict[str, Any]:
    """Only the full rate on all of this host's devices (``training.bench_rate``, what a
    sweep's utilisation divides by), about two minutes: a report of the same schema with
    its ``rate`` row alone, for ``python -m carryjax bench --utilisation DIR --rate``."""
    t_start = time.perf_counter()
    with _fresh_cache():
        rate = training.bench_rate(sizes, len(jax.devices()))
    return {
        "schema": workload.SCHEMA,
        "quick": quick,
        "rate_only": True,
        "machine": machine.machine_info(),
        "settings": workload.settings(sizes),
        "rate": rate,
        "total_seconds": time.perf_counter() - t_start,
        "load_average_at_end": machine.load_average(),
    }


def json_clean(obj: Any) -> Any:
    """``obj`` with every non-finite float as ``None``: strict JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_clean(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj
