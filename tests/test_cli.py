"""Tests for ``carryjax.run.train_command``: it trains, prints its summary and writes a result that
can be rerun from its run.json; a bad override or seed count exits 2 with one line."""

from __future__ import annotations

import dataclasses
import json

import chex
import numpy as np
import pytest

from carryjax.learn import config, records
from carryjax.run import io
from carryjax.run import train_command as cli

M = 60  # length of every run's per-episode metric arrays


CLI_SETS = [
    f"easy.episodes={M}",
    "easy.max_steps=20",
    "dqn.capacity=2000",
    "dqn.learning_starts=50",
    "chunk_steps=500",
]


@pytest.mark.slow
def test_main__trains_prints_summary_and_writes_a_rerunnable_result(capsys, tmp_path):
    out = tmp_path / "run"
    argv = ["--task", "easy", "--seeds", "4", "--out", str(out)]
    for item in CLI_SETS:
        argv += ["--set", item]
    assert cli.main(argv) == 0
    stdout = capsys.readouterr().out
    assert "schedule=easy" in stdout and "runs=4" in stdout
    assert "greedy return / V*(start)" in stdout
    results = io.load_npz(out / "results.npz")
    assert {f"metrics_{name}" for name in records.METRICS} <= set(results)
    chex.assert_shape(results["metrics_length"], (4, M))
    np.testing.assert_array_equal(results["seeds"], np.arange(4))
    meta = io.load_json(out / "run.json")
    rebuilt = config.apply_overrides(config.TrainConfig(), meta["overrides"])
    assert json.loads(json.dumps(dataclasses.asdict(rebuilt))) == meta["config"]
    assert meta["versions"]["jax"] and meta["devices"]


def test_main__bad_override_exits_2_with_one_line_naming_the_key(capsys):
    assert cli.main(["--task", "easy", "--set", "dqn.lrr=1"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "dqn.lrr" in lines[0], lines[0]
    assert "did you mean 'lr'" in lines[0]
    assert captured.out == ""


def test_main__zero_seeds_exits_2(capsys):
    assert cli.main(["--task", "easy", "--seeds", "0"]) == 2
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.slow
def test_main__runs_an_automatic_curriculum_with_a_step_budget(capsys, tmp_path):
    argv = ["--seeds", "2", "--out", str(tmp_path / "auto")]
    for item in ("schedule=auto", "hard.task=far", "auto.episodes=3", "hard.episodes=100",
                 "hard.env_steps=400", "dqn.capacity=2000", "dqn.learning_starts=50",
                 "chunk_steps=500"):  # fmt: skip
        argv += ["--set", item]
    assert cli.main(argv) == 0
    stdout = capsys.readouterr().out
    assert "schedule=auto" in stdout and "  band2: greedy" in stdout and "  hard: greedy" in stdout
    results = io.load_npz(tmp_path / "auto" / "results.npz")
    assert results["final_greedy_return"].shape == (2, 3)
    np.testing.assert_array_equal(results["stage_env_steps"][:, 2], [400, 400])


def test_main__a_band_no_start_qualifies_for_exits_2_with_one_line(capsys):
    argv = ["--set", "schedule=auto", "--set", "auto.bands=[(300,400),(1,5)]"]
    assert cli.main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "auto.bands[0]: no valid start" in lines[0], lines
