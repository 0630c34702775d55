"""Reliability (issue 6): a bad config fails loudly before anything is compiled or
written, a sweep killed with SIGKILL resumes to results bit-identical to an uninterrupted
run, a damaged checkpoint or results file is named and never loaded silently, a run whose
loss becomes non-finite is marked failed, and results do not depend on the device count.

Budget: every training program here is the same one (``TINY``, two runs, 6 episodes of
metrics), on two devices or on one, so a persistent compilation cache shared by this
module, ``test_sweep.py`` and the subprocesses turns every compile after the first of
each into a load.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from io import StringIO
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import pytest

from carryjax.learn import config
from carryjax.run import fit, io, sweep
from carryjax.run import train_command as cli

# Budgets small enough that a run is ~360 lockstep steps: every program compiles in the
# same shape (easy task, 6 episodes).
TINY = {
    "schedule": "easy",
    "easy.episodes": 6,
    "easy.max_steps": 60,
    "dqn.capacity": 500,
    "dqn.learning_starts": 20,
    "chunk_steps": 50,
    "eval_horizon": 30,
}
# Adam's first step moves every weight by ~lr: from the next step on, Q and the loss are
# infinite. Learning starts at transition 200, so the failure lands in episode 3 (of 60
# steps each), after three recorded episodes.
DIVERGING = {"dqn.lr": 1e30, "dqn.learning_starts": 200}
HEALTHY_CONFIG = config.apply_overrides(config.TrainConfig(), TINY)
DIVERGING_CONFIG = config.apply_overrides(HEALTHY_CONFIG, DIVERGING)

# Wall-clock seconds: the only numbers in results.npz a rerun may change.
TIMINGS = ("finished_at",)


def toml_value(value) -> str:
    return json.dumps(value) if isinstance(value, str) else repr(value)


def toml_table(overrides: dict) -> str:
    items = ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in overrides.items())
    return f"{{ {items} }}" if items else "{}"


def sweep_text(name: str, arms: dict[str, dict], base: dict = TINY, seeds: int = 1) -> str:
    """A one-ablation sweep file."""
    lines = [f'name = "{name}"', f"seeds = {seeds}", "", "[base]"]
    lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in base.items()]
    lines += ["", "[[ablation]]", 'name = "lr"']
    lines += [f"arms.{label} = {toml_table(o)}" for label, o in arms.items()]
    return "\n".join(lines) + "\n"


# The sweep that is killed: one group (both arms share a shape), ~36 chunks of 10 steps,
# a checkpoint after every chunk; its diverging arm also fails on the way.
KILL_SWEEP = sweep_text(
    "kill", {"healthy": {}, "diverging": DIVERGING}, base={**TINY, "chunk_steps": 10}
)


def arm_key(text: str, label: str) -> str:
    (ablation,) = sweep.parse_sweep(text).ablations
    return ablation.arms[label]


def is_temp(path: Path) -> bool:
    """A temporary file of ``io``'s atomic writes: ``.<name>.<random>.tmp``."""
    return path.name.startswith(".") and path.name.endswith(".tmp")


def assert_npz_equal(a: Path, b: Path, skip: tuple[str, ...] = ()) -> None:
    """Every array of two .npz files equal bit for bit (NaNs in the same places)."""
    x, y = io.load_npz(a), io.load_npz(b)
    assert x.keys() == y.keys()
    for name in sorted(set(x) - set(skip)):
        np.testing.assert_array_equal(x[name], y[name], err_msg=f"{a.parent.name}/{a.name}:{name}")


def assert_arms_equal(out_a: Path, out_b: Path, keys) -> None:
    for key in keys:
        assert_npz_equal(out_a / key / "results.npz", out_b / key / "results.npz", TIMINGS)
        assert_npz_equal(out_a / key / "params.npz", out_b / key / "params.npz")
        meta_a = io.load_json(out_a / key / "run.json")
        meta_b = io.load_json(out_b / key / "run.json")
        for field in ("config", "overrides", "seeds", "fingerprint", "labels"):
            assert meta_a[field] == meta_b[field], field
        assert meta_a["group"]["chunks"] == meta_b["group"]["chunks"]


def assert_fits_equal(a: fit.FitResult, b: fit.FitResult) -> None:
    """Bit-identical results of two ``fit`` calls, wall times aside."""
    for group in ("metrics", "evals", "final"):
        x, y = getattr(a, group), getattr(b, group)
        assert x.keys() == y.keys()
        for name in x:
            np.testing.assert_array_equal(x[name], y[name], err_msg=f"{group}.{name}")
    for name in ("all_starts_success", "failed_episode", "env_steps", "updates"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.chunks == b.chunks


def cli_env(cache: Path) -> dict[str, str]:
    """The environment of a CLI subprocess: two CPU devices, this session's compile cache."""
    return {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "JAX_COMPILATION_CACHE_DIR": str(cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1",
    }


def sweep_command(toml: Path, out: Path) -> list[str]:
    return [
        sys.executable, "-m", "carryjax", "sweep", str(toml), "--out", str(out),
        "--no-progress", "--checkpoint-every", "0", "--workers", "0",
    ]  # fmt: skip


# ------------------------------------------------------------------------ fixtures


class Fits(NamedTuple):
    two_devices: fit.FitResult
    again: fit.FitResult
    one_device: fit.FitResult
    alone: list[fit.FitResult]


FIT_SEEDS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def fits() -> Fits:
    """Four healthy runs (seeds 0-3): on both devices (two runs each), again, on one
    device (four runs), and each run alone on one device."""
    configs = [HEALTHY_CONFIG] * len(FIT_SEEDS)
    assert len(jax.devices()) == 2, "conftest forces two host devices"
    one = jax.devices()[:1]
    return Fits(
        fit.fit(configs, FIT_SEEDS, progress=False),
        fit.fit(configs, FIT_SEEDS, progress=False),
        fit.fit(configs, FIT_SEEDS, progress=False, devices=one),
        [fit.fit([HEALTHY_CONFIG], [s], progress=False, devices=one) for s in FIT_SEEDS],
    )


@pytest.fixture(scope="module")
def moved() -> tuple[fit.FitResult, fit.FitResult]:
    """Runs 0 and 2 short, 1 and 3 long, in tiles of one run (tile=1) and untiled.

    Dealt round-robin, the short runs share device 0; once they end, the long runs are
    moved one to each device, and each device steps one tile instead of two."""
    short = config.apply_overrides(HEALTHY_CONFIG, {"easy.episodes": 2})
    configs = [short, HEALTHY_CONFIG, short, HEALTHY_CONFIG]
    return (
        fit.fit(configs, FIT_SEEDS, progress=False, tile=1),
        fit.fit(configs, FIT_SEEDS, progress=False, tile=None),
    )


@pytest.fixture(scope="module")
def faulty() -> fit.FitResult:
    """A healthy run beside one whose loss becomes non-finite, in one program."""
    return fit.fit([HEALTHY_CONFIG, DIVERGING_CONFIG], [0, 0], progress=False)


class SweepRun(NamedTuple):
    out: Path
    stderr: str


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> SweepRun:
    """``KILL_SWEEP`` run in-process without interruption."""
    out = tmp_path_factory.mktemp("reference") / "out"
    stderr = StringIO()
    with contextlib.redirect_stderr(stderr):
        sweep.run_sweep(sweep.parse_sweep(KILL_SWEEP), out, progress=False)
    return SweepRun(out, stderr.getvalue())


class Killed(NamedTuple):
    root: Path
    out: Path
    files: list[Path]  # every file under out right after the kill
    checkpoint: bytes  # the checkpoint's bytes right after the kill
    chunk: int  # the chunk it was written after


@pytest.fixture(scope="module")
def killed(tmp_path_factory, compile_cache, reference) -> Killed:
    """``python -m carryjax sweep`` killed with SIGKILL while it writes a checkpoint.

    A checkpoint is written after every chunk (~30 of them), each to a temp file that is
    then renamed: the kill lands while the temp file of about the sixth is on disk.
    ``reference`` comes first so that the subprocess loads its program from the cache.
    """
    root = tmp_path_factory.mktemp("killed")
    toml = root / "kill.toml"
    toml.write_text(KILL_SWEEP)
    out = root / "out"
    checkpoint = out / ".checkpoints" / "group-0.npz"
    with (root / "stderr.txt").open("wb") as log:
        proc = subprocess.Popen(
            sweep_command(toml, out), cwd=root, env=cli_env(compile_cache), stderr=log,
            stdout=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            deadline = time.monotonic() + 300
            seen: set[str] = set()  # temp files of checkpoint writes
            while True:
                names = os.listdir(checkpoint.parent) if checkpoint.parent.is_dir() else []
                writing = {n for n in names if is_temp(Path(n))}
                seen |= writing
                if len(seen) >= 6 and writing and checkpoint.exists():
                    break
                assert proc.poll() is None, (
                    f"the sweep ended before its 6th checkpoint write was seen (temp files "
                    f"seen: {len(seen)}): {(root / 'stderr.txt').read_text()}"
                )
                assert time.monotonic() < deadline, "no checkpoints within 300 s"
                time.sleep(0.0002)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == -signal.SIGKILL
    files = sorted(p for p in out.rglob("*") if p.is_file())
    data = checkpoint.read_bytes()
    chunk = int(io.load_npz(checkpoint)["host_chunk"])
    return Killed(root, out, files, data, chunk)


class Resumed(NamedTuple):
    out: Path
    stderr: str
    planted: list[Path]  # temp files left as a kill mid-write would leave them


@pytest.fixture(scope="module")
def resumed(killed, compile_cache) -> Resumed:
    """The same command rerun to completion on the killed sweep's directory."""
    planted = [
        killed.out / ".checkpoints" / ".group-0.npz.k1ll3d.tmp",
        killed.out / ".sweep.json.k1ll3d.tmp",
    ]
    for path in planted:
        path.write_bytes(b"PK\x03\x04 half a file")
    proc = subprocess.run(
        sweep_command(killed.root / "kill.toml", killed.out), cwd=killed.root,
        env=cli_env(compile_cache), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return Resumed(killed.out, proc.stderr, planted)


# ------------------------------------------------------------ 1. config validation

TRAIN, SWEEP = "train", "sweep"


def later_arm(overrides: str) -> str:
    """The second ablation of a sweep file, its one arm given ``overrides`` (TOML)."""
    return f'[[ablation]]\nname = "later"\narms.b = {{ schedule = "easy", {overrides} }}\n'


# A valid sweep file in parts; a case replaces one part.
PARTS = {
    "top": 'name = "bad"\nseeds = 2\n',
    "base": '[base]\n"easy.episodes" = 6\n',
    "first": '[[ablation]]\nname = "first"\narms.a = { schedule = "easy" }\n',
    "later": later_arm('"dqn.sampling" = "revised"'),
}


def sweep_file(**parts: str) -> str:
    return "\n".join({**PARTS, **parts}.values())


# (CLI, --set values or sweep file text (None: no file), key the message starts with
# ("{path}": the sweep file), a phrase it must contain)
BAD_CONFIGS = [
    pytest.param(TRAIN, ["dqn.lrr=1e-3"], "dqn.lrr", "did you mean 'lr'", id="unknown-key"),
    pytest.param(TRAIN, ["dqn.batch_size=fifty"], "dqn.batch_size", "fifty", id="not-a-number"),
    pytest.param(TRAIN, ["dqn.capacity=1.5"], "dqn.capacity", "integer", id="float-for-int"),
    pytest.param(TRAIN, ["dqn.lr=-1e-3"], "dqn.lr", "> 0", id="negative-lr"),
    pytest.param(TRAIN, ["dqn.capacity=0"], "dqn.capacity", ">= 1", id="zero-capacity"),
    pytest.param(TRAIN, ["dqn.capacity=40"], "dqn.batch_size", "larger than", id="batch>capacity"),
    pytest.param(
        TRAIN, ["hard.start=((9.0,4.0),(2.0,5.0))"], "hard.start", "off the", id="start-off-map"
    ),
    pytest.param(TRAIN, ["env.target=(7.5,6.0)"], "env.target", "off the", id="target-off-map"),
    pytest.param(
        TRAIN, ["hard.start=((3.0,3.0),(3.0,4.0))"], "hard.start", "obstacle", id="on-obstacle"
    ),
    pytest.param(
        # Midpoint (5.75, 6.0) is 0.25 from the target (6, 6): a success before any step.
        TRAIN,
        ["easy.start=((5.5,6.0),(6.0,6.0))"],
        "easy.start",
        "reach",
        id="start-in-reach",
    ),
    pytest.param(
        # Any lattice target is reachable in principle (both robots on it); within the
        # step limit it is not: the easy start is at least 7 joint moves away.
        TRAIN,
        ["easy.max_steps=6"],
        "easy.max_steps",
        "cannot reach env.target",
        id="unreachable",
    ),
    pytest.param(TRAIN, ["dqn.lr"], "dqn.lr", "key=value", id="no-equals-sign"),
    pytest.param(TRAIN, None, "--seeds", ">= 1", id="zero-seeds"),
    pytest.param(
        SWEEP,
        sweep_file(top='name = "bad"\nseed = 2\n'),
        "seed",
        "did you mean 'seeds'",
        id="sweep-unknown-top-key",
    ),
    pytest.param(
        SWEEP,
        sweep_file(first='[[ablation]]\nname = "first"\nclam = "x"\narms.a = {}\n'),
        "ablation[first].clam",
        "did you mean 'claim'",
        id="sweep-unknown-ablation-key",
    ),
    pytest.param(
        SWEEP,
        sweep_file(later=later_arm('"dqn.samplng" = "revised"')),
        "ablation[later].arms.b.dqn.samplng",
        "did you mean 'sampling'",
        id="sweep-unknown-arm-key",
    ),
    pytest.param(
        # The first ablation is fine: nothing of it may be run or written either.
        SWEEP,
        sweep_file(later=later_arm('"dqn.lr" = -0.001')),
        "ablation[later].arms.b.dqn.lr",
        "> 0",
        id="sweep-bad-arm-in-later-ablation",
    ),
    pytest.param(
        SWEEP,
        sweep_file(later=later_arm('"dqn.hidden" = 16')),
        "ablation[later].arms.b.dqn.hidden",
        "sequence",
        id="sweep-wrong-type-in-arm",
    ),
    pytest.param(
        SWEEP,
        sweep_file(base='[base]\n"dqn.capacty" = 500\n'),
        "base.dqn.capacty",
        "did you mean 'capacity'",
        id="sweep-unknown-base-key",
    ),
    pytest.param(
        SWEEP, sweep_file(top='name = "bad"\nseeds = 0\n'), "seeds", ">= 1", id="sweep-zero-seeds"
    ),
    pytest.param(
        SWEEP,
        sweep_file(top='name = "bad"\nseeds = "two"\n'),
        "seeds",
        "integer",
        id="sweep-seeds-not-an-integer",
    ),
    pytest.param(SWEEP, sweep_file(top="seeds = 2\n"), "name", "non-empty", id="sweep-no-name"),
    pytest.param(
        SWEEP, 'name = "bad"\nablation = [1]\n', "ablation[0]", "table", id="sweep-ablation-value"
    ),
    pytest.param(SWEEP, 'name = "bad\n', "{path}", "not valid TOML", id="sweep-invalid-toml"),
    pytest.param(SWEEP, None, "{path}", "no such sweep file", id="sweep-file-missing"),
]


@pytest.mark.parametrize(("command", "given", "key", "phrase"), BAD_CONFIGS)
def test_main__bad_config_exits_2_with_one_line_naming_the_key_and_writes_nothing(
    command, given, key, phrase, tmp_path, capsys, monkeypatch
):
    def no_training(*args, **kwargs):
        raise AssertionError("a bad config reached fit (and the compiler)")

    monkeypatch.setattr(fit, "fit", no_training)
    out = tmp_path / "out"
    if command == TRAIN:
        sets = [a for value in given or [] for a in ("--set", value)]
        seeds = ["--seeds", "0" if given is None else "1"]
        argv = ["--task", "easy", *seeds, *sets, "--out", f"{out}/run"]
        code = cli.main([*argv, "--checkpoint", f"{out}/c.npz"])
    else:
        path = tmp_path / "bad.toml"
        if given is not None:
            path.write_text(given)
        code = sweep.main([str(path), "--out", str(out), "--no-progress"])
        key = key.format(path=path)
    captured = capsys.readouterr()
    message = captured.err.strip()
    assert code == 2
    assert "\n" not in message, message
    assert message.startswith(f"error: {key}: "), f"{message!r} does not name {key!r}"
    assert phrase in message, f"{message!r} lacks {phrase!r}"
    assert captured.out == ""
    assert not out.exists()
    written = ["bad.toml"] if command == SWEEP and given is not None else []
    assert sorted(p.name for p in tmp_path.iterdir()) == written


# -------------------------------------------------------------- 2. nothing lost


def test_atomic_savez__writer_dying_mid_file_leaves_the_old_file_whole(tmp_path, monkeypatch):
    path = tmp_path / "results.npz"
    io.atomic_savez(path, {"x": np.arange(3)})

    def dies_midway(file, **arrays):
        file.write(b"PK\x03\x04 the first half of a zip")
        raise KeyboardInterrupt  # stands in for the process ending here

    monkeypatch.setattr(io.np, "savez", dies_midway)
    with pytest.raises(KeyboardInterrupt):
        io.atomic_savez(path, {"x": np.arange(5)})
    np.testing.assert_array_equal(io.load_npz(path)["x"], np.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["results.npz"]


@pytest.mark.slow
def test_sweep__after_sigkill_every_file_is_whole_or_a_temp_file(killed, reference):
    checkpoint = killed.out / ".checkpoints" / "group-0.npz"
    assert checkpoint in killed.files
    assert not (killed.out / "sweep.json").exists(), "the sweep ended before the kill"
    chunks = io.load_json(reference.out / arm_key(KILL_SWEEP, "healthy") / "run.json")["group"]
    assert 1 <= killed.chunk < chunks["chunks"], "killed mid-run, from a checkpoint"
    for path in killed.files:
        if is_temp(path):
            continue
        if path.suffix == ".npz":
            io.load_npz(path)
        else:
            io.load_json(path)


@pytest.mark.slow
def test_sweep__killed_with_sigkill_then_rerun_equals_uninterrupted_bit_for_bit(resumed, reference):
    keys = sweep.parse_sweep(KILL_SWEEP).arms
    assert sorted(p.name for p in resumed.out.iterdir() if p.is_dir()) == sorted(
        [*keys, ".checkpoints"]
    )
    assert_arms_equal(resumed.out, reference.out, keys)
    assert len(io.load_json(resumed.out / "sweep.json")["groups"]) == 1


@pytest.mark.slow
def test_sweep__rerun_removes_temp_files_and_the_finished_checkpoint(resumed):
    assert all(not path.exists() for path in resumed.planted)
    assert [p for p in resumed.out.rglob("*") if is_temp(p)] == []
    assert list((resumed.out / ".checkpoints").iterdir()) == []


@pytest.mark.slow
def test_sweep__truncated_checkpoint_exits_2_with_one_line_naming_it(killed, tmp_path, capsys):
    toml = tmp_path / "kill.toml"
    toml.write_text(KILL_SWEEP)
    checkpoint = tmp_path / "out" / ".checkpoints" / "group-0.npz"
    checkpoint.parent.mkdir(parents=True)
    half = killed.checkpoint[: len(killed.checkpoint) // 2]
    checkpoint.write_bytes(half)
    code = sweep.main(
        [str(toml), "--out", str(tmp_path / "out"), "--no-progress", "--workers", "0"]
    )
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2
    assert message.startswith(f"error: {checkpoint}: truncated or corrupt"), message
    assert checkpoint.read_bytes() == half, "left as it was, for the user to look at"
    assert not list((tmp_path / "out").glob("*/results.npz"))


@pytest.mark.slow
def test_sweep__checkpoint_of_another_config_exits_2_instead_of_resuming(killed, tmp_path, capsys):
    other = KILL_SWEEP.replace("1e+30", "1e+29")
    assert other != KILL_SWEEP
    toml = tmp_path / "other.toml"
    toml.write_text(other)
    checkpoint = tmp_path / "out" / ".checkpoints" / "group-0.npz"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(killed.checkpoint)
    code = sweep.main(
        [str(toml), "--out", str(tmp_path / "out"), "--no-progress", "--workers", "0"]
    )
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2
    assert message.startswith(f"error: {checkpoint}: "), message
    assert "another config" in message
    assert not list((tmp_path / "out").glob("*/results.npz"))


@pytest.mark.slow
def test_sweep__truncated_results_of_a_finished_arm_are_named_and_recomputed(reference, tmp_path):
    """Chosen behaviour: a damaged results file is not "done": its group runs again."""
    out = tmp_path / "out"
    shutil.copytree(reference.out, out)
    results = out / arm_key(KILL_SWEEP, "diverging") / "results.npz"
    data = results.read_bytes()
    results.write_bytes(data[: len(data) // 2])
    stderr = StringIO()
    with contextlib.redirect_stderr(stderr):
        summary = sweep.run_sweep(sweep.parse_sweep(KILL_SWEEP), out, progress=False)
    warnings = [line for line in stderr.getvalue().splitlines() if str(results) in line]
    assert len(warnings) == 1 and warnings[0].startswith("warning: "), stderr.getvalue()
    assert "truncated or corrupt" in warnings[0]
    assert "chunks" in summary["groups"][0], "the group ran again"
    assert_arms_equal(out, reference.out, sweep.parse_sweep(KILL_SWEEP).arms)


# ------------------------------------------------------------ 3. numerical faults


@pytest.mark.slow
def test_fit__non_finite_loss_marks_the_run_failed_at_its_episode_and_stops_it(faulty):
    healthy, failed = faulty.failed_episode
    assert healthy == -1
    assert 1 <= failed < DIVERGING_CONFIG.total_episodes
    length = faulty.metrics["length"][1]
    assert np.isfinite(length[:failed]).all(), "the episodes before the fault are kept"
    for name, values in faulty.metrics.items():
        assert np.isnan(values[1, failed:]).all(), f"{name} recorded after the fault"
    # The first update (at transition 200) is finite, the second's loss is not: the run
    # stops on that step, while the healthy run spends its whole budget.
    starts = DIVERGING["dqn.learning_starts"]
    assert faulty.env_steps[1] == starts + 1 and faulty.updates[1] == 2
    assert np.isfinite(faulty.metrics["length"][0]).sum() == HEALTHY_CONFIG.total_episodes
    assert faulty.updates[0] == faulty.env_steps[0] - TINY["dqn.learning_starts"] + 1


@pytest.mark.slow
def test_fit__healthy_run_beside_a_failing_one_is_unaffected(faulty, fits):
    # The same run (seed 0) beside a healthy neighbour instead: bit-identical.
    for name, values in faulty.metrics.items():
        np.testing.assert_array_equal(values[0], fits.two_devices.metrics[name][0], name)
    for x, y in zip(
        jax.tree.leaves(faulty.params), jax.tree.leaves(fits.two_devices.params), strict=True
    ):
        np.testing.assert_array_equal(x[0], y[0])


@pytest.mark.slow
def test_sweep__failed_run_is_marked_in_results_and_warned_naming_arm_and_seed(reference):
    healthy, diverging = arm_key(KILL_SWEEP, "healthy"), arm_key(KILL_SWEEP, "diverging")
    good = io.load_npz(reference.out / healthy / "results.npz")
    bad = io.load_npz(reference.out / diverging / "results.npz")
    np.testing.assert_array_equal(good["failed_episode"], [-1])
    (episode,) = bad["failed_episode"]
    assert episode >= 1
    assert np.isnan(bad["metrics_length"][0, episode:]).all()
    warnings = [line for line in reference.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1, reference.stderr
    assert f"{diverging} seed 0 " in warnings[0]
    assert f"episode {episode}" in warnings[0]


# ---------------------------------------------------------------- 4. determinism


@pytest.mark.slow
def test_fit__same_config_and_seed_bit_identical_when_run_again(fits):
    assert_fits_equal(fits.two_devices, fits.again)
    # Not vacuous: the seeds differ.
    q = fits.two_devices.metrics["mean_max_q"]
    assert not np.array_equal(q[0], q[1])


@pytest.mark.slow
def test_fit__one_device_and_two_devices_bit_identical(fits):
    # Four runs on one device against two on each of two: the arithmetic of a run must
    # not depend on how many runs share its device, nor on the sharded program.
    assert_fits_equal(fits.two_devices, fits.one_device)


@pytest.mark.slow
def test_fit__moving_active_runs_into_fewer_tiles_changes_no_bit(moved):
    tiled, untiled = moved
    assert tiled.moves >= 1 and untiled.moves == 0
    assert_fits_equal(tiled, untiled)
    # The work each computed: in tiles of one, a lane steps exactly while its run is
    # active; untiled, both lanes of a device step until the device's last run ends.
    steps = untiled.env_steps
    assert tiled.lane_steps == steps.sum()
    assert untiled.lane_steps == 2 * max(steps[0], steps[2]) + 2 * max(steps[1], steps[3])


@pytest.mark.slow
def test_fit__a_run_alone_is_bit_identical_to_the_same_run_beside_others(fits):
    together = fits.two_devices
    for i, alone in enumerate(fits.alone):
        for group in ("metrics", "final"):
            for name, values in getattr(alone, group).items():
                np.testing.assert_array_equal(
                    values[0], getattr(together, group)[name][i], err_msg=f"{group}.{name}"
                )
        leaves = zip(jax.tree.leaves(alone.params), jax.tree.leaves(together.params), strict=True)
        for x, y in leaves:
            np.testing.assert_array_equal(x[0], y[i])
        # Alone, a run may end in fewer chunks; its evaluations up to then are the same.
        for name, values in alone.evals.items():
            np.testing.assert_array_equal(
                values[0], together.evals[name][i, : alone.chunks], err_msg=f"evals.{name}"
            )


@pytest.mark.slow
def test_sweep__run_json_records_config_seeds_versions_and_devices(reference):
    parsed = sweep.parse_sweep(KILL_SWEEP)
    for key, arm in parsed.arms.items():
        meta = io.load_json(reference.out / key / "run.json")
        assert meta["config"] == json.loads(json.dumps(dataclasses.asdict(arm.config)))
        # Enough to rerun it: the overrides give back the very config.
        assert config.apply_overrides(config.TrainConfig(), meta["overrides"]) == arm.config
        assert meta["seeds"] == [0]
        assert meta["versions"]["jax"] == jax.__version__
        assert {"python", "jaxlib", "numpy", "flax", "optax", "carryjax"} <= set(meta["versions"])
        assert meta["devices"] == [str(d) for d in jax.devices()]
