"""Tests for ``carryjax.run.sweep`` (issue 4): sweep files parse to deduplicated arms, arms of
one static shape compile to one program, per-arm results, and the same results on one
device as on two, bit for bit.

Budget: the grid here is three tiny arms (easy task, 6 episodes), two of one shape and one
of another, so three programs in all (two shapes on two devices, one on one device); a
persistent compilation cache shared with ``test_reliability.py`` (same programs) makes
each compile after the first a load.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pytest

from carryjax.learn import config, records, runspec
from carryjax.run import fit, io, results, sweep

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"
CHUNK_EVENT = "/jax/core/compile/backend_compile_duration"

BASE = """
[base]
schedule = "easy"
"easy.episodes" = 6
"easy.max_steps" = 60
"dqn.capacity" = 500
"dqn.learning_starts" = 20
"chunk_steps" = 50
"eval_horizon" = 30
"""
# "random" and "revised" share a program (sampling is traced); "reduced" has 10 actions.
GRID = f"""
name = "grid"
seeds = 1
{BASE}
[[ablation]]
name = "sampling"
arms.random = {{}}
arms.revised = {{ "dqn.sampling" = "revised" }}

[[ablation]]
name = "actions"
arms.joint = {{}}
arms.reduced = {{ "env.action_set" = "reduced" }}
"""
# The same two same-shape arms alone, to run on one device.
PAIR = f"""
name = "pair"
seeds = 1
{BASE}
[[ablation]]
name = "sampling"
arms.random = {{}}
arms.revised = {{ "dqn.sampling" = "revised" }}
"""
# Wall-clock seconds: the only numbers in results.npz that may differ between runs.
TIMINGS = ("finished_at",)


def labelled(parsed: sweep.Sweep) -> dict[tuple[str, str], str]:
    """(ablation, arm label) -> arm key."""
    return {(a.name, label): key for a in parsed.ablations for label, key in a.arms.items()}


# ------------------------------------------------------------------------ fixtures


class GridRun(NamedTuple):
    out: Path
    summary: dict
    fit_calls: list[list[config.TrainConfig]]  # the configs of each ``fit`` call
    chunk_compiles: list[str]  # one name per compile (or cache load) of a chunk program


@pytest.fixture(scope="module")
def grid(tmp_path_factory) -> GridRun:
    """``GRID`` on both devices, counting ``fit`` calls and chunk-program compiles.

    A compile event is recorded for every XLA compile, a persistent-cache hit included
    (the cache sits inside the compile), so the count does not depend on the cache.
    """
    out = tmp_path_factory.mktemp("grid") / "out"
    fit_calls: list[list[config.TrainConfig]] = []
    compiles: list[str] = []

    def counting_fit(configs, seeds, **kwargs):
        fit_calls.append(list(configs))
        return real_fit(configs, seeds, **kwargs)

    def on_compile(event: str, duration: float, **kwargs) -> None:
        if event == CHUNK_EVENT and "run_chunk" in str(kwargs.get("fun_name")):
            compiles.append(str(kwargs["fun_name"]))

    real_fit = fit.fit
    jax.monitoring.register_event_duration_secs_listener(on_compile)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(fit, "fit", counting_fit)
            summary = sweep.run_sweep(sweep.parse_sweep(GRID), out, progress=False)
    finally:
        jax.monitoring.unregister_event_duration_listener(on_compile)
    return GridRun(out, summary, fit_calls, compiles)


@pytest.fixture(scope="module")
def one_device(tmp_path_factory) -> Path:
    """``PAIR`` (the grid's two same-shape arms) on one device, under a plan file beside
    its sweep file (``plan = "plan.toml"``: its hash goes into sweep.json)."""
    root = tmp_path_factory.mktemp("one_device")
    (root / "plan.toml").write_text(PLAN_TEXT)
    text = PAIR.replace('name = "pair"', 'name = "pair"\nplan = "plan.toml"')
    parsed = sweep.parse_sweep(text, str(root / "pair.toml"))
    sweep.run_sweep(parsed, root / "out", devices=jax.devices()[:1], progress=False)
    return root / "out"


PLAN_TEXT = "# a plan\n"


# ----------------------------------------------------------------- sweep files


@pytest.mark.parametrize("name", ["paper", "quick", "smoke"])
def test_parse_sweep__identical_arms_across_ablations_run_once(name):
    parsed = sweep.load_sweep(SWEEPS / f"{name}.toml")
    arms = labelled(parsed)
    assert len(arms) == 9  # labels: 2 + 2 + 2 + 2 + 1
    assert len(parsed.arms) == 7
    # Sampling's baseline is curriculum's "normal"; curriculum's arm is actions' "joint".
    assert arms["sampling", "random"] == arms["curriculum", "normal"]
    assert arms["curriculum", "curriculum"] == arms["actions", "joint"]
    for label, key in arms.items():
        assert label in parsed.arms[key].labels
    assert sum(len(arm.labels) for arm in parsed.arms.values()) == len(arms)
    assert len({arm.config for arm in parsed.arms.values()}) == 7


def test_parse_sweep__paper_grid_has_ten_seeds_and_the_papers_budgets():
    parsed = sweep.load_sweep(SWEEPS / "paper.toml")
    arms = labelled(parsed)
    assert parsed.seeds == tuple(range(10))
    easy = parsed.arms[arms["bounds", "clamp"]].config.easy
    hard = parsed.arms[arms["sampling", "random"]].config.hard
    assert (easy.episodes, easy.max_steps) == (500, 2_000)
    assert (hard.episodes, hard.max_steps) == (3_000, 10_000)
    assert parsed.arms[arms["bounds", "penalty"]].config.env.bounds == "penalty"
    assert parsed.arms[arms["actions", "reduced"]].config.env.action_set == "reduced"


def test_groups__paper_grid_is_three_programs():
    parsed = sweep.load_sweep(SWEEPS / "paper.toml")
    arms = labelled(parsed)
    groups = sweep.groups(parsed)
    assert len(groups) == 3
    assert sorted(len(g) for g in groups) == [1, 1, 5]
    alone = {g[0].key for g in groups if len(g) == 1}
    assert alone == {arms["bounds", "penalty"], arms["actions", "reduced"]}
    statics = [{runspec.static_of(arm.config) for arm in g} for g in groups]
    assert all(len(s) == 1 for s in statics)
    assert len(set().union(*statics)) == 3
    assert sum(len(g) for g in groups) == len(parsed.arms)


# Every field of an arm's config names its directory (dataclasses.asdict): a change to
# TrainConfig's fields or defaults renames every stored run. Before the identity shim
# went (fields added since the first grid left out at their defaults) these ended in
# 5e1833, cb5eb2, 2f3b44, 3a3909, 12c9ae, 3fd7ca and d96f56.
PAPER_ARMS = {
    ("bounds", "penalty"): "easy-penalty-random-joint-ee65fc",
    ("bounds", "clamp"): "easy-clamp-random-joint-3e2b96",
    ("sampling", "random"): "hard-clamp-random-joint-a473a6",
    ("sampling", "revised"): "hard-clamp-revised-joint-71196a",
    ("curriculum", "curriculum"): "curriculum-clamp-random-joint-926df2",
    ("curriculum", "normal"): "hard-clamp-random-joint-a473a6",
    ("actions", "joint"): "curriculum-clamp-random-joint-926df2",
    ("actions", "reduced"): "curriculum-clamp-random-reduced-73cc33",
    ("combined", "combined"): "curriculum-clamp-revised-joint-595c86",
}


def test_parse_sweep__paper_arms_are_named_by_every_field_of_their_config():
    assert labelled(sweep.load_sweep(SWEEPS / "paper.toml")) == PAPER_ARMS
    plain = sweep.parse_sweep(PAIR).arms
    # a field at its default, spelt out, names the same arm; any other value another
    spelt = sweep.parse_sweep(PAIR.replace("[[ablation]]", '"dqn.per_eps" = 1e-6\n[[ablation]]'))
    assert list(spelt.arms) == list(plain)
    inert = sweep.parse_sweep(PAIR.replace("[[ablation]]", '"dqn.per_eps" = 1e-5\n[[ablation]]'))
    assert not set(inert.arms) & set(plain)


def test_run_sweep__one_bar_for_the_sweep_from_progress_bar_smoothed_for_many_groups(
    tmp_path, monkeypatch
):
    made = []

    def stop(*args, **kwargs):
        made.append((args, kwargs))
        raise KeyboardInterrupt  # before any group runs

    monkeypatch.setattr(sweep, "progress_bar", stop)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(sweep.parse_sweep(PAIR), tmp_path / "out", progress=False)
    assert made == [((12, "pair", "ep"), {"enabled": False, "smoothing": 0.05})]


# --------------------------------------------------------- old run directories


def _old_run_dir(out: Path, arm: sweep.Arm, name: str, change) -> Path:
    """An arm directory as an older carryjax left it: ``arm``'s run.json under ``name``,
    its config changed by ``change``, and stand-ins for its arrays."""
    meta = {"arm": name, "fingerprint": "old", **results.run_metadata(
        arm.config, (0,), arm.overrides, ["cpu:0"])}  # fmt: skip
    change(meta["config"])
    io.atomic_write_json(out / name / "run.json", meta)
    for array in ("results.npz", "params.npz"):
        io.atomic_savez(out / name / array, {"seeds": np.arange(1)})
    return out / name / "run.json"


def _files(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in directory.rglob("*")
            if p.is_file()}  # fmt: skip


OLD_RUNS = [
    pytest.param(
        lambda c: c["dqn"].pop("per_alpha"),
        "an older carryjax (config lacks dqn.per_alpha)",
        id="lacks-a-field",
    ),
    pytest.param(lambda c: c.pop("auto"), "an older carryjax (config lacks auto)", id="no-section"),
    pytest.param(
        lambda c: c["dqn"].update(double=True),
        "another carryjax (config has dqn.double, unknown here)",
        id="unknown-field",
    ),
    pytest.param(lambda c: None, "an older carryjax (arm easy-clamp-random-joint-", id="old-name"),
]


@pytest.mark.parametrize(("change", "phrase"), OLD_RUNS)
def test_main__an_old_run_directory_exits_2_naming_its_run_json_and_writes_nothing(
    tmp_path, monkeypatch, capsys, change, phrase
):
    def no_fit(*args, **kwargs):
        raise AssertionError("an old run directory must stop the sweep before any fit")

    monkeypatch.setattr(sweep, "_run_group", no_fit)
    monkeypatch.setattr(sweep, "_run_in_workers", no_fit)
    (tmp_path / "pair.toml").write_text(PAIR)
    out = tmp_path / "runs"
    arm = next(iter(sweep.parse_sweep(PAIR).arms.values()))
    old_name = arm.key.rsplit("-", 1)[0] + "-5e1833"  # its name before the shim went
    run_json = _old_run_dir(out, arm, old_name, change)
    before = _files(out)
    code = sweep.main([str(tmp_path / "pair.toml"), "--out", str(out), "--no-progress",
                       "--workers", "0"])  # fmt: skip
    error = capsys.readouterr().err.splitlines()[-1]
    assert code == 2
    assert error.startswith(f"error: {run_json}: written by {phrase}"), error
    assert error.endswith("; rerun the sweep into a new directory"), error
    assert _files(out) == before  # nothing removed, nothing written (no sweep.json)


def test_main__prints_its_wall_time_cores_busy_and_steps_and_runs_no_benchmark(
    tmp_path, monkeypatch, capsys
):
    def no_process(*args, **kwargs):
        raise AssertionError("a sweep starts no benchmark")

    summary = {
        "name": "pair", "wall_seconds": 8.3, "cpu_seconds": 12.0, "cpu_busy": 0.75,
        "groups": [{"env_steps": 4000, "lane_steps": 5000, "compile_seconds": 2.0}],
    }  # fmt: skip
    monkeypatch.setattr(sweep, "run_sweep", lambda *args, **kwargs: summary)
    monkeypatch.setattr("subprocess.run", no_process)
    monkeypatch.setattr("subprocess.Popen", no_process)
    (tmp_path / "pair.toml").write_text(PAIR)
    out = tmp_path / "runs"
    assert sweep.main([str(tmp_path / "pair.toml"), "--out", str(out), "--no-progress",
                       "--workers", "0"]) == 0  # fmt: skip
    assert capsys.readouterr().out.splitlines() == [
        f"sweep pair done in 8.3 s -> {out}",
        "cores busy 75% (12.0 CPU s); 5,000 lane-steps computed for 4,000 environment steps "
        f"needed (utilisation: python -m carryjax bench --utilisation {out})",
    ]


# ------------------------------------------------------------------- grouping


@pytest.mark.slow
def test_run_sweep__arms_of_one_shape_compile_once(grid):
    parsed = sweep.parse_sweep(GRID)
    arms = labelled(parsed)
    assert len(parsed.arms) == 3  # "joint" is "random"
    assert len(grid.chunk_compiles) == 2, grid.chunk_compiles
    assert len(grid.fit_calls) == 2
    shared = [parsed.arms[arms["sampling", label]].config for label in ("random", "revised")]
    # The groups call fit from their own threads, in either order.
    calls = sorted(grid.fit_calls, key=len, reverse=True)
    assert calls[0] == shared  # one seed per arm
    assert calls[1] == [parsed.arms[arms["actions", "reduced"]].config]
    assert [g["arms"] for g in grid.summary["groups"]] == [
        [arms["sampling", "random"], arms["sampling", "revised"]],
        [arms["actions", "reduced"]],
    ]


@pytest.mark.slow
def test_run_sweep__writes_per_arm_results_seed_by_episode(grid):
    parsed = sweep.parse_sweep(GRID)
    summary = io.load_json(grid.out / "sweep.json")
    assert summary["name"] == "grid" and len(summary["groups"]) == 2
    assert set(summary["arms"]) == set(parsed.arms)
    assert summary["cpu_seconds"] > 0 and 0 < summary["cpu_busy"] <= 1.0
    # No rate, so no utilisation: bench --utilisation computes it from these afterwards.
    assert summary["env_steps"] == sum(g["env_steps"] for g in summary["groups"]) > 0
    assert not [k for k in summary if k.startswith(("utilisation", "full_rate"))]
    for key, arm in parsed.arms.items():
        results = io.load_npz(grid.out / key / "results.npz")
        n_seeds, n_episodes = len(parsed.seeds), arm.config.total_episodes
        np.testing.assert_array_equal(results["seeds"], parsed.seeds)
        for name in records.METRICS:
            assert results[f"metrics_{name}"].shape == (n_seeds, n_episodes), name
        assert np.isfinite(results["metrics_length"]).all(), "every budgeted episode ran"
        chunks = io.load_json(grid.out / key / "run.json")["group"]["chunks"]
        assert results["eval_greedy_return"].shape == (n_seeds, chunks, runspec.N_STAGES)
        assert results["final_greedy_success"].shape == (n_seeds, runspec.N_STAGES)
        for name in ("all_starts_success", "failed_episode", "env_steps", "updates"):
            assert results[name].shape == (n_seeds,), name
        params = io.load_npz(grid.out / key / "params.npz")
        assert all(v.shape[0] == n_seeds for v in params.values())
        meta = io.load_json(grid.out / key / "run.json")
        assert meta["labels"] == [list(x) for x in arm.labels]
        assert meta["config"] == json.loads(json.dumps(meta["config"]))


@pytest.mark.slow
def test_run_sweep__already_done_groups_are_not_run_again(grid, monkeypatch, capsys):
    def no_training(*args, **kwargs):
        raise AssertionError("a finished group was trained again")

    monkeypatch.setattr(fit, "fit", no_training)
    summary = sweep.run_sweep(sweep.parse_sweep(GRID), grid.out, progress=False)
    assert capsys.readouterr().err.count("already done") == 2
    assert [g["chunks"] for g in summary["groups"]] == [g["chunks"] for g in grid.summary["groups"]]


# ------------------------------------------------------------------- sharding


@pytest.mark.slow
def test_run_sweep__records_the_plan_it_ran_under(grid, one_device):
    import hashlib

    summary = io.load_json(one_device / "sweep.json")
    assert summary["plan_sha256"] == hashlib.sha256(PLAN_TEXT.encode()).hexdigest()
    assert summary["plan"].endswith("plan.toml")
    assert "plan_sha256" not in grid.summary  # a sweep file that names no plan


def test_run_sweep__two_devices_give_the_results_of_one_device_bit_for_bit(grid, one_device):
    assert len(jax.devices()) == 2, "conftest forces two host devices"
    pair = sweep.parse_sweep(PAIR)
    assert set(pair.arms) < set(sweep.parse_sweep(GRID).arms)  # same configs, same keys
    for key in pair.arms:
        for name in ("results.npz", "params.npz"):
            a, b = io.load_npz(grid.out / key / name), io.load_npz(one_device / key / name)
            assert a.keys() == b.keys()
            for array in sorted(set(a) - set(TIMINGS)):
                np.testing.assert_array_equal(a[array], b[array], err_msg=f"{name}:{array}")
        assert len(io.load_json(grid.out / key / "run.json")["devices"]) == 2
        assert len(io.load_json(one_device / key / "run.json")["devices"]) == 1


# ------------------------------------------------------------------ scheduling


def _timed_runs(monkeypatch, out: Path, concurrent: bool) -> list[tuple[float, float]]:
    """``GRID`` under ``out``, returning each group's fit as (start, end) seconds."""
    intervals = []
    real_fit = fit.fit

    def timed_fit(configs, seeds, **kwargs):
        start = time.perf_counter()
        result = real_fit(configs, seeds, **kwargs)
        intervals.append((start, time.perf_counter()))
        return result

    monkeypatch.setattr(fit, "fit", timed_fit)
    sweep.run_sweep(sweep.parse_sweep(GRID), out, progress=False, concurrent=concurrent)
    return sorted(intervals)


@pytest.mark.slow
def test_run_sweep__groups_at_once_or_one_by_one_give_every_run_the_same_bits(
    monkeypatch, tmp_path
):
    together = _timed_runs(monkeypatch, tmp_path / "together", concurrent=True)
    in_turn = _timed_runs(monkeypatch, tmp_path / "in_turn", concurrent=False)
    assert together[0][1] > together[1][0], "the two groups' fits overlapped in time"
    assert in_turn[0][1] <= in_turn[1][0], "one group after the other"
    for key in sweep.parse_sweep(GRID).arms:
        for name in ("results.npz", "params.npz"):
            a = io.load_npz(tmp_path / "together" / key / name)
            b = io.load_npz(tmp_path / "in_turn" / key / name)
            assert a.keys() == b.keys()
            for array in sorted(set(a) - set(TIMINGS)):
                np.testing.assert_array_equal(a[array], b[array], err_msg=f"{name}:{array}")


def test_parse_sweep__first_seed_shifts_the_seeds_and_defaults_to_zero():
    text = (SWEEPS / "paper.toml").read_text()
    assert sweep.parse_sweep(text).seeds == tuple(range(10))
    shifted = sweep.parse_sweep(text.replace("seeds = 10", "seeds = 10\nfirst_seed = 10"))
    assert shifted.seeds == tuple(range(10, 20))
    replication = sweep.load_sweep(SWEEPS / "replication.toml")
    assert replication.seeds == tuple(range(10, 20))
    assert list(replication.arms) == list(sweep.parse_sweep(text).arms)  # the same arms
    for bad in ("-1", "1.5", "true", '"10"'):
        with pytest.raises(config.ConfigError, match="first_seed"):
            sweep.parse_sweep(text.replace("seeds = 10", f"seeds = 10\nfirst_seed = {bad}"))


def test_parse_sweep__auto_arms_and_step_budgets_parse_and_a_bad_band_names_its_arm():
    text = """
name = "auto"
[base]
"hard.task" = "far"
"hard.env_steps" = 3000
[[ablation]]
name = "methods"
arms.plain = { schedule = "hard" }
arms.auto = { schedule = "auto", auto = { stages = 3, bands = [[1, 4], [3, 9], [8, 15]] } }
"""
    parsed = sweep.parse_sweep(text)
    configs = {label: parsed.arms[key].config for label, key in parsed.ablations[0].arms.items()}
    assert configs["auto"].auto.bands == ((1, 4), (3, 9), (8, 15))
    assert configs["plain"].hard.env_steps == configs["auto"].hard.env_steps == 3000
    # the automatic curriculum draws its starts: a program of its own
    assert [len(g) for g in sweep.groups(parsed)] == [1, 1]
    bad = text.replace("[8, 15]", "[300, 400]")
    with pytest.raises(config.ConfigError, match=r"arms\.auto\.auto\.bands\[2\]: no valid start"):
        sweep.parse_sweep(bad)
