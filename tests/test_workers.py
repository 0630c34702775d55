"""Tests for ``carryjax.run.workers``: a sweep over worker processes gives every run
the bits of the one-process sweep, whatever the parts; parts merge back in run order;
an interrupted sweep resumes from the parts' checkpoints; a damaged one is named.

Budget: ``GRID`` of tests/test_sweep.py with two seeds (two tiny programs) in two
workers. Each worker starts its own Python and JAX (a few seconds) and loads its
one-device programs from the session's compilation cache after their first compile.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import psutil
import pytest
from test_sweep import GRID, TIMINGS

from carryjax.bench import schedule
from carryjax.learn import config, records, runspec
from carryjax.run import fit, io, sweep, workers

GRID2 = GRID.replace("seeds = 1", "seeds = 2")  # two seeds: every group split in two parts


class _Interrupted(Exception):
    pass


def assert_sweeps_equal(a: Path, b: Path, text: str = GRID2) -> None:
    """Every result and weight array of the sweep ``text``'s arms the same in ``a`` and ``b``
    (but the wall-clock ``TIMINGS``)."""
    for key in sweep.parse_sweep(text).arms:
        for name in ("results.npz", "params.npz"):
            x, y = io.load_npz(a / key / name), io.load_npz(b / key / name)
            assert x.keys() == y.keys()
            for array in sorted(set(x) - set(TIMINGS)):
                np.testing.assert_array_equal(x[array], y[array], err_msg=f"{key}/{name}:{array}")


@pytest.fixture(scope="module")
def in_process(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("in_process") / "out"
    sweep.run_sweep(sweep.parse_sweep(GRID2), out, progress=False)
    return out


@pytest.fixture(scope="module")
def in_workers(tmp_path_factory) -> tuple[Path, dict, list[int]]:
    out = tmp_path_factory.mktemp("in_workers") / "out"
    chunks: list[int] = []
    own = resource.getrusage(resource.RUSAGE_SELF)
    summary = sweep.run_sweep(
        sweep.parse_sweep(GRID2), out, progress=False, workers=2, on_chunk=chunks.append
    )
    after = resource.getrusage(resource.RUSAGE_SELF)
    assert chunks, "the workers reported their chunks"
    summary["own_cpu_seconds"] = (after.ru_utime - own.ru_utime) + (after.ru_stime - own.ru_stime)
    return out, summary, chunks


# ------------------------------------------------------------------------- splitting


def _job(n_runs: int, n_arm_seeds: int, index: int = 0) -> workers.GroupJob:
    cfg = config.TrainConfig()
    return workers.GroupJob(index, (cfg,) * n_runs, tuple(range(n_runs)), n_arm_seeds, None, 0.0)


def test_queue__every_run_in_one_part_runs_k_mod_p_the_most_runs_first():
    jobs = [_job(6, 3), _job(12, 3, index=1), _job(2, 1, index=2)]
    parts = workers.part_queue(jobs, n_workers=2)
    assert [(p.group, p.k, p.p) for p in parts] == [
        (1, 0, 2),  # 6 runs each
        (1, 1, 2),
        (0, 0, 2),  # 3 runs each: after the larger, in group and part order
        (0, 1, 2),
        (2, 0, 1),  # one seed an arm: one part
    ]
    assert [(p.seeds, len(p.configs)) for p in parts if p.group == 0] == [
        ((0, 2, 4), 3),
        ((1, 3, 5), 3),
    ]
    cfg = config.TrainConfig()
    # Every part's arrays line up with its group's: the group's stages and episodes.
    assert {(p.n_stages, p.max_episodes) for p in parts} == {
        (runspec.n_stages([cfg]), cfg.total_episodes)
    }


def test_worker_env__one_device_one_thread_and_the_other_flags_kept():
    env = workers.worker_env(
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=2 --xla_cpu_enable_fast_math=false"}
    )
    assert env["XLA_FLAGS"].split() == [
        "--xla_cpu_enable_fast_math=false",
        "--xla_force_host_platform_device_count=1",
    ]
    assert env["PJRT_NPROC"] == "1" and env["JAX_PLATFORMS"] == "cpu"


# --------------------------------------------------------------------------- merging

SMALL = ["dqn.capacity=2000", "dqn.learning_starts=50", "chunk_steps=500", "easy.max_steps=200"]
EASY = config.apply_overrides(config.TrainConfig(schedule="easy"), [*SMALL, "easy.episodes=8"])
LONG = config.apply_overrides(config.TrainConfig(schedule="easy"), [*SMALL, "easy.episodes=20"])


@pytest.mark.slow
def test_merge__a_fits_parts_merge_to_the_whole_fit_bit_for_bit():
    configs, seeds = [EASY, LONG, EASY, LONG], [0, 0, 1, 1]
    whole = fit.fit(configs, seeds, progress=False, devices=jax.devices()[:1])
    n_stages, m = runspec.n_stages(configs), max(c.total_episodes for c in configs)
    parts = [
        fit.fit(configs[k::2], seeds[k::2], progress=False, devices=jax.devices()[:1],
                max_episodes=m, n_stages=n_stages)
        for k in range(2)
    ]  # fmt: skip
    assert parts[0].chunks < parts[1].chunks == whole.chunks, "the short runs' part ends first"
    merged = workers.merge(parts)
    assert merged.chunks == whole.chunks
    for name in records.METRICS:
        np.testing.assert_array_equal(merged.metrics[name], whole.metrics[name], name)
    for name in whole.evals:
        np.testing.assert_array_equal(merged.evals[name], whole.evals[name], name)
    for name in whole.final:
        np.testing.assert_array_equal(merged.final[name], whole.final[name], name)
    for name in whole.constraints:
        np.testing.assert_array_equal(merged.constraints[name], whole.constraints[name], name)
    for x, y in zip(jax.tree.leaves(merged.params), jax.tree.leaves(whole.params), strict=True):
        np.testing.assert_array_equal(x, y)
    for name in ("env_steps", "updates", "failed_episode", "all_starts_success", "stage_env_steps"):
        np.testing.assert_array_equal(getattr(merged, name), getattr(whole, name), name)
    assert merged.lane_steps == sum(p.lane_steps for p in parts)


# -------------------------------------------------------------------------- sweeping


@pytest.mark.slow
def test_run_sweep__workers_give_every_run_the_bits_of_one_process(in_process, in_workers):
    out, summary, _ = in_workers
    assert_sweeps_equal(out, in_process)
    devices = io.load_json(out / next(iter(sweep.parse_sweep(GRID2).arms)) / "run.json")["devices"]
    assert len(devices) == 2 and all("worker" in d for d in devices)
    assert summary["env_steps"] == io.load_json(in_process / "sweep.json")["env_steps"]
    # The workers' CPU counts: two processes that each start Python and import JAX.
    assert summary["cpu_seconds"] - summary["own_cpu_seconds"] > 1.0
    assert 0 < summary["cpu_busy"] <= 1.0
    assert list((out / ".checkpoints").iterdir()) == [], "the parts' checkpoints are gone"
    # Each part was fitted by one of the two workers, and both took parts.
    fitted_by = [w for g in summary["groups"] for w in g["part_workers"]]
    assert len(fitted_by) == 2 * len(summary["groups"]) and set(fitted_by) == {0, 1}
    # The compile: each worker's parts' compiles summed, the larger of the two.
    per_worker = [0.0, 0.0]
    for g in summary["groups"]:
        assert len(g["part_compile_seconds"]) == 2
        assert g["compile_seconds"] == max(g["part_compile_seconds"])
        for w, seconds in zip(g["part_workers"], g["part_compile_seconds"], strict=True):
            per_worker[w] += seconds
    assert summary["compile_seconds"] == pytest.approx(max(per_worker))


@pytest.mark.slow
def test_schedule__replays_each_groups_parts_as_the_workers_fitted_them(in_workers):
    out, summary, _ = in_workers
    report = schedule.sweep_schedule(out)
    for got, entry in zip(report["groups"], summary["groups"], strict=True):
        assert (got["chunks"], got["lane_steps"], got["moves"]) == (
            entry["chunks"],
            entry["lane_steps"],
            entry["moves"],
        ), f"group {entry['index']}"
    # Each part's tile-steps on the worker that fitted it, as sweep.json records.
    for got, entry in zip(report["groups"], summary["groups"], strict=True):
        assert sorted(got["worker_tile_steps"]) == sorted(set(entry["part_workers"]))
    assert len(report["worker_priced"]) == 2 and min(report["worker_priced"]) > 0
    assert 0 < report["balance"] <= 1
    assert report["bound_workers"] == pytest.approx(report["bound"] * report["balance"])


@pytest.mark.slow
def test_run_sweep__interrupted_workers_resume_from_their_parts_checkpoints(
    in_process, in_workers, tmp_path
):
    out = tmp_path / "out"

    def interrupt(n: int) -> None:
        raise _Interrupted

    with pytest.raises(_Interrupted):
        sweep.run_sweep(
            sweep.parse_sweep(GRID2), out, progress=False, workers=2, on_chunk=interrupt
        )
    saved = sorted(p.name for p in (out / ".checkpoints").glob("group-*-part-*-of-2.npz"))
    assert saved, "the first chunk's checkpoints are kept"
    assert not list(out.glob("*/results.npz"))
    resumed: list[int] = []
    sweep.run_sweep(
        sweep.parse_sweep(GRID2), out, progress=False, workers=2, on_chunk=resumed.append
    )
    assert len(resumed) < len(in_workers[2]), "a part resumed after its saved chunk"
    assert_sweeps_equal(out, in_process)


@pytest.mark.slow
def test_run_sweep__a_damaged_part_checkpoint_is_named_and_left_as_it_was(tmp_path):
    out = tmp_path / "out"
    damaged = out / ".checkpoints" / "group-0-part-1-of-2.npz"  # the queue's second part
    damaged.parent.mkdir(parents=True)
    damaged.write_bytes(b"not a checkpoint")
    with pytest.raises(io.CorruptFileError, match=str(damaged)):
        sweep.run_sweep(sweep.parse_sweep(GRID2), out, progress=False, workers=2)
    assert damaged.read_bytes() == b"not a checkpoint"
    assert not list(out.glob("*/results.npz"))


@pytest.mark.parametrize("given", ["-1", "two"])
def test_sweep_main__workers_must_be_a_count(given, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["sweeps/smoke.toml", "--out", str(tmp_path), "--workers", given])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--workers" in err and given in err, err
    assert not (tmp_path / "sweep.json").exists()


# ------------------------------------------------------------- what survives a kill


@pytest.mark.slow
def test_fit_groups__finished_parts_are_kept_by_the_driver_and_read_back(tmp_path, monkeypatch):
    job = workers.GroupJob(0, (EASY, EASY), (0, 1), 2, tmp_path, 0.0)
    first = workers.fit_groups([job], 2)
    kept = sorted(p.name for p in tmp_path.glob("*.done.pkl"))
    assert kept == ["group-0-part-0-of-2.done.pkl", "group-0-part-1-of-2.done.pkl"]

    def refit(parts, *args):
        raise AssertionError(f"refitted {[(p.group, p.k) for p in parts]}")

    monkeypatch.setattr(workers, "_fit_local", refit)
    again = workers.fit_groups([job], 2)
    for name in ("env_steps", "updates", "all_starts_success"):
        np.testing.assert_array_equal(
            getattr(again.results[0], name), getattr(first.results[0], name)
        )
    np.testing.assert_array_equal(
        again.results[0].metrics["discounted_return"], first.results[0].metrics["discounted_return"]
    )
    # Other runs under the same file names: the kept results are not theirs.
    other = workers.GroupJob(0, (LONG, LONG), (0, 1), 2, tmp_path, 0.0)
    with pytest.raises(AssertionError, match=r"refitted \[\(0, 0\), \(0, 1\)\]"):
        workers.fit_groups([other], 2)


# Long enough that the driver is killed with parts still running (4 parts, 2 workers).
KILLED = GRID2.replace('"easy.episodes" = 6', '"easy.episodes" = 40')


def _sweep_command(sweep_file: Path, out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "carryjax", "sweep", str(sweep_file), "--out", str(out),
            "--workers", "2", "--no-progress", "--checkpoint-every", "0", *extra]  # fmt: skip


def kill_after_first_part(command: list[str], out: Path, timeout: float = 600) -> list[int]:
    """Start the sweep, ``kill -9`` its driver once a part's result is kept; returns the
    process ids of the driver's children at the kill."""
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + timeout
    while not list((out / ".checkpoints").glob("*.done.pkl")):
        assert proc.poll() is None, f"the sweep ended before a part finished: {proc.returncode}"
        assert time.monotonic() < deadline, "no part finished in time"
        time.sleep(0.2)
    children = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
    proc.kill()
    proc.wait()
    return children


@pytest.mark.slow
def test_sweep__a_driver_killed_with_sigkill_resumes_bit_identical(tmp_path):
    sweep_file = tmp_path / "killed.toml"
    sweep_file.write_text(KILLED)
    whole = tmp_path / "whole"
    sweep.run_sweep(sweep.parse_sweep(KILLED), whole, progress=False)
    out = tmp_path / "out"
    children = kill_after_first_part(_sweep_command(sweep_file, out), out)
    assert not list(out.glob("*/results.npz")), "killed before any group was written"
    deadline = time.monotonic() + 30
    while any(psutil.pid_exists(p) and psutil.Process(p).status() != "zombie" for p in children):
        assert time.monotonic() < deadline, "the workers outlived their driver"
        time.sleep(0.2)
    done = subprocess.run(_sweep_command(sweep_file, out), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_sweeps_equal(out, whole, KILLED)
    assert list((out / ".checkpoints").iterdir()) == []
