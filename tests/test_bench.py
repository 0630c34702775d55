"""Tests for the ``carryjax.bench`` package.

A benchmark is a program that prints figures, not a timed test: these only check that
it runs on a tiny size and writes well-formed output, and that its FLOP counts and its
products-alone ceiling are those of the compiled training step.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from carryjax.analysis import figures
from carryjax.bench import flops, workload
from carryjax.learn import runspec, train
from carryjax.run import fit, results, utilisation

ROOT = Path(__file__).resolve().parent.parent


def _bench(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python -m carryjax.bench ARGS`` in ``cwd``; fails the test if it fails."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("XLA_FLAGS", None)  # the benchmark sets its own two host devices
    proc = subprocess.run(
        [sys.executable, "-m", "carryjax.bench", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,  # a hang's guard, not a speed check: cold compiles took > 180 s on a slow EPYC
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


@pytest.mark.slow
def test_bench__quick_run_writes_well_formed_json(tmp_path):
    out = tmp_path / "bench.json"
    proc = _bench(tmp_path, "--quick", "--no-peers", "--out", str(out))
    report = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    # The bench writes JSON only; its chart is drawn from that JSON by figures.
    figures.bench_chart(report, tmp_path / "bench.png")
    assert (tmp_path / "bench.png").stat().st_size > 0
    for key in ("schema", "machine", "settings", "env_steps", "train", "rate", "peers", "ratios"):
        assert key in report
    for key in ("flops", "memory", "total_seconds"):
        assert key in report
    assert report["quick"] is True and report["peers"] == {}
    assert report["machine"]["cores"] >= 1 and report["machine"]["cpu_model"]
    assert len(report["machine"]["jax_devices"]) == 2
    assert report["settings"]["hidden"] == [16, 32] and report["settings"]["batch_size"] == 50
    assert report["env_steps"], "no environment measurement"
    for row in report["env_steps"]:
        assert row["steps_per_s"] > 0 and row["compile_seconds"] > 0
    assert report["train"], "no training measurement"
    for row in report["train"]:
        assert {"seeds", "devices", "updates_per_s", "compile_seconds", "peak_rss_mib"} <= set(row)
        assert row["updates_per_s"] > 0 and all(u > 0 for u in row["updates"])
    report_flops = report["flops"]
    assert report_flops["per_update"]["network"] == flops.update_flops()["network"]
    assert 0 < report_flops["fraction_of_peak"] < 1
    assert math.isfinite(report_flops["peak_gflops"]["peak"])
    products = report_flops["products_alone"]
    assert products["products_per_update"] == 13 and products["devices"] == 2
    assert products["updates_per_s"] > 0 and report_flops["fraction_of_products_alone"] > 0
    assert report["memory"]["main_peak_rss_mib"] > 0
    assert "updates/s" in proc.stdout and "matrix products alone" in proc.stdout
    assert report["rate"]["env_steps_per_s"] > 0 and "full rate" in proc.stdout


@pytest.mark.slow
def test_bench__rate_writes_the_full_rate_a_sweep_reads(tmp_path):
    proc = _bench(tmp_path, "--quick", "--rate")
    out = tmp_path / "runs" / "rate.json"  # the default: figures/bench.json is left alone
    assert not (tmp_path / "figures").exists()
    report = json.loads(out.read_text())
    assert report["rate_only"] is True and report["quick"] is True and "train" not in report
    rate = report["rate"]
    assert rate["devices"] == 2 and rate["seeds"] == 2 * fit.TILE * 2  # two tiles a device
    assert rate["workers"] == 2, "on a CPU host measured as a sweep runs: a worker a device"
    assert rate["steps_per_run"] == workload.QUICK.rate_steps
    assert 0 < rate["updates_share"] < 1  # the first learning_starts steps skip the update
    assert utilisation.full_rate_of(out, 2, results.cpu_id()) == rate["env_steps_per_s"] > 0
    assert f"full rate {rate['env_steps_per_s']:,.0f} environment steps/s" in proc.stdout


def _compiled_dot_shapes(fn, *args) -> list[tuple[int, ...]]:
    """Output shapes of the matrix products in ``fn``'s compiled program (what runs)."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    found = re.findall(r"= f32\[([\d,]*)\]\{[\d,]*\} dot\(", text)
    return sorted(tuple(int(d) for d in dims.split(",")) for dims in found)


def _products_args(runs: tuple[int, ...] = ()):
    sizes = (workload.OBS_DIM, *workload.HIDDEN, workload.N_ACTIONS)
    kernels = [jnp.ones((*runs, i, o)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    rows = [
        (workload.BATCH, workload.OBS_DIM),
        (workload.BATCH, workload.OBS_DIM),
        (1, workload.OBS_DIM),
    ]
    xs = [jnp.ones((*runs, *shape)) for shape in rows]
    return kernels, *xs, jnp.ones((*runs, workload.BATCH, workload.N_ACTIONS))


@pytest.mark.slow
def test_products_alone__are_the_products_of_the_compiled_training_step():
    # The benchmark's ceiling is only a ceiling if it runs the step's own products: the
    # same count and shapes as XLA's program for train.step (which drops the unused
    # gradient of the observation). A product added to or dropped from either fails.
    config = workload.workload_config(2_000)
    trainer = train.make_train(config, max_episodes=10)
    spec = runspec.make_spec(config)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    step_dots = _compiled_dot_shapes(trainer.step, state, spec)
    floor_dots = _compiled_dot_shapes(flops.update_products, *_products_args())
    assert len(step_dots) == flops.update_product_flops()[0] == 13
    assert floor_dots == step_dots


def test_update_product_flops__counts_the_products_two_flops_a_multiply_add():
    jaxpr = jax.make_jaxpr(flops.update_products)(*_products_args())
    counts = [
        2 * math.prod(e.outvars[0].aval.shape) * e.invars[0].aval.shape[-1]
        for e in jaxpr.jaxpr.eqns
        if e.primitive.name == "dot_general"
    ]
    assert (len(counts), sum(counts)) == flops.update_product_flops()
    # By hand: forward 2*(10*16 + 16*32 + 32*25) = 2,944 per row, on 50 + 50 + 1 rows;
    # weight gradients 2,944 per row on 50 rows; one input gradient 2*32*16 on 50 rows.
    assert flops.update_product_flops() == (13, 2_944 * 101 + 2_944 * 50 + 1_024 * 50)


def test_measure_products__runs_each_device_and_reports_a_rate():
    out = flops.measure_products(runs_per_device=2, steps=3, repeats=1)
    assert out["devices"] == len(jax.devices()) and out["runs_per_device"] == 2
    assert out["updates_per_s"] > 0 and out["gflops"] > 0
    assert out["flops_per_update"] == flops.update_product_flops()[1]
