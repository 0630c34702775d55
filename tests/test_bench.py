"""Tests for ``carryjax.bench`` and the ``carryjax.compat`` adapters.

A benchmark is a program that prints figures, not a timed test: these only check that
it runs on a tiny size and writes well-formed output, and that the adapters give
carryjax's own numbers (when gymnax / gymnasium, optional extras, are installed).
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
import numpy as np
import pytest

from carryjax import bench
from carryjax import env as E

ROOT = Path(__file__).resolve().parent.parent


def test_bench__quick_run_writes_well_formed_json(tmp_path):
    out = tmp_path / "bench.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("XLA_FLAGS", None)  # the benchmark sets its own two host devices
    proc = subprocess.run(
        [sys.executable, "-m", "carryjax.bench", "--quick", "--no-peers", "--out", str(out)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert (tmp_path / "bench.png").stat().st_size > 0
    for key in ("schema", "machine", "settings", "env_steps", "train", "peers", "ratios"):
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
    flops = report["flops"]
    assert flops["per_update"]["network"] == bench.update_flops()["network"]
    assert 0 < flops["fraction_of_peak"] < 1 and math.isfinite(flops["peak_gflops"]["peak"])
    products = flops["products_alone"]
    assert products["products_per_update"] == 13 and products["devices"] == 2
    assert products["updates_per_s"] > 0 and flops["fraction_of_products_alone"] > 0
    assert report["memory"]["main_peak_rss_mib"] > 0
    assert "updates/s" in proc.stdout and "matrix products alone" in proc.stdout


def _compiled_dot_shapes(fn, *args) -> list[tuple[int, ...]]:
    """Output shapes of the matrix products in ``fn``'s compiled program (what runs)."""
    text = jax.jit(fn).lower(*args).compile().as_text()
    found = re.findall(r"= f32\[([\d,]*)\]\{[\d,]*\} dot\(", text)
    return sorted(tuple(int(d) for d in dims.split(",")) for dims in found)


def _products_args(runs: tuple[int, ...] = ()):
    sizes = (bench.OBS_DIM, *bench.HIDDEN, bench.N_ACTIONS)
    kernels = [jnp.ones((*runs, i, o)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]
    rows = [(bench.BATCH, bench.OBS_DIM), (bench.BATCH, bench.OBS_DIM), (1, bench.OBS_DIM)]
    xs = [jnp.ones((*runs, *shape)) for shape in rows]
    return kernels, *xs, jnp.ones((*runs, bench.BATCH, bench.N_ACTIONS))


def test_products_alone__are_the_products_of_the_compiled_training_step():
    # The benchmark's ceiling is only a ceiling if it runs the step's own products: the
    # same count and shapes as XLA's program for train.step (which drops the unused
    # gradient of the observation). A product added to or dropped from either fails.
    from carryjax import train as T

    config = bench.workload_config(2_000)
    trainer = T.make_train(config, max_episodes=10)
    spec = T.make_spec(config)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    step_dots = _compiled_dot_shapes(trainer.step, state, spec)
    floor_dots = _compiled_dot_shapes(bench._update_products, *_products_args())
    assert len(step_dots) == bench.update_product_flops()[0] == 13
    assert floor_dots == step_dots


def test_update_product_flops__counts_the_products_two_flops_a_multiply_add():
    jaxpr = jax.make_jaxpr(bench._update_products)(*_products_args())
    flops = [
        2 * math.prod(e.outvars[0].aval.shape) * e.invars[0].aval.shape[-1]
        for e in jaxpr.jaxpr.eqns
        if e.primitive.name == "dot_general"
    ]
    assert (len(flops), sum(flops)) == bench.update_product_flops()
    # By hand: forward 2*(10*16 + 16*32 + 32*25) = 2,944 per row, on 50 + 50 + 1 rows;
    # weight gradients 2,944 per row on 50 rows; one input gradient 2*32*16 on 50 rows.
    assert bench.update_product_flops() == (13, 2_944 * 101 + 2_944 * 50 + 1_024 * 50)


def test_measure_products__runs_each_device_and_reports_a_rate():
    out = bench.measure_products(runs_per_device=2, steps=3, repeats=1)
    assert out["devices"] == len(jax.devices()) and out["runs_per_device"] == 2
    assert out["updates_per_s"] > 0 and out["gflops"] > 0
    assert out["flops_per_update"] == bench.update_product_flops()[1]


# ----------------------------------------------------------------- gymnax adapter


def test_gymnax_adapter__step_is_carryjax_step_autoreset():
    pytest.importorskip("gymnax")
    from carryjax.compat.gymnax import CarryEnv, LegacyCarryEnv

    env = CarryEnv("hard", max_steps=3, slip=0.3)
    params = env.default_params
    key = jax.random.PRNGKey(0)
    obs, state = env.reset(key, params)
    obs_ref, state_ref = E.reset(key, params.env)
    np.testing.assert_array_equal(obs, obs_ref)
    step_ref = jax.jit(E.step_autoreset)
    for i in range(8):  # crosses two truncations
        k = jax.random.fold_in(key, i)
        action = jnp.int32(i % env.num_actions)
        got = env.step(k, state, action, params)
        want = step_ref(k, state_ref, action, params.env)
        for a, b in zip(got[:5], want[:5], strict=True):
            jax.tree.map(np.testing.assert_array_equal, a, b)
        np.testing.assert_array_equal(got[5]["final_observation"], want[5]["final_obs"])
        state, state_ref = got[1], want[1]
    legacy = LegacyCarryEnv("hard", max_steps=1)
    out = legacy.step(key, state, jnp.int32(0), legacy.default_params)
    assert len(out) == 5 and bool(out[3])  # done = truncated at the one-step limit
    assert env.action_space(params).n == 25
    assert env.observation_space(params).shape == (10,)
    assert env.name == "CarryJax-Hard-v0"


def test_gymnax_adapter__vmaps_over_episodes():
    pytest.importorskip("gymnax")
    from carryjax.compat.gymnax import CarryEnv

    env = CarryEnv("easy")
    params = env.default_params
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    obs, state = jax.vmap(env.reset, (0, None))(keys, params)
    actions = jnp.arange(4, dtype=jnp.int32)
    obs, state, reward, terminated, truncated, _ = jax.vmap(env.step, (0, 0, 0, None))(
        keys, state, actions, params
    )
    assert obs.shape == (4, 10) and reward.shape == (4,) and state.cells.shape == (4, 2, 2)


# -------------------------------------------------------------- gymnasium adapter


def test_gymnasium_adapter__registered_and_passes_the_env_checker():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    import carryjax.compat.gymnasium as G

    for env_id in ("CarryJax-Easy-v0", "CarryJax-Hard-v0"):
        assert env_id in gymnasium.registry
    check_env(gymnasium.make("CarryJax-Easy-v0").unwrapped, skip_render_check=True)
    env = gymnasium.make("CarryJax-Hard-v0")
    assert env.unwrapped.params.max_steps == 10_000
    assert isinstance(env.unwrapped, G.CarryJaxEnv)


def test_gymnasium_adapter__episode_matches_carryjax_env():
    pytest.importorskip("gymnasium")
    from carryjax.compat.gymnasium import CarryJaxEnv

    env = CarryJaxEnv("hard", max_steps=4, slip=0.5)
    obs, _ = env.reset(seed=0)
    # The reference: carryjax's jitted step with the same key stream (one split a step).
    params = jax.device_put(E.make_task("hard", max_steps=4, slip=0.5))
    step = jax.jit(E.step)
    key = jax.random.PRNGKey(0)
    ref_obs, state = jax.jit(E.reset)(key, params)
    np.testing.assert_array_equal(obs, ref_obs)
    assert env.observation_space.contains(obs)
    truncated = False
    for action in (3, 3, 0, 24):
        obs, reward, terminated, truncated, info = env.step(action)
        key, step_key = jax.random.split(key)
        ref_obs, state, ref_reward, ref_term, ref_trunc, ref_info = step(
            step_key, state, jnp.int32(action), params
        )
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == float(ref_reward) and terminated == bool(ref_term)
        assert truncated == bool(ref_trunc)
        assert info["executed_action"] == int(ref_info["executed_action"])
        assert env.observation_space.contains(obs)
    assert truncated  # the task's own step limit, no Gymnasium TimeLimit wrapper
