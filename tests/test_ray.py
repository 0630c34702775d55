"""The Ray backend of a sweep (``--backend ray``, extras): on a local Ray instance a small
sweep gives the local backend's bits, and a driver killed with ``kill -9`` once a part's
result is kept resumes to the same bits from what was kept."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
from test_workers import GRID2, KILLED, assert_sweeps_equal, kill_after_first_part

from carryjax.run import io, sweep

pytest.importorskip("ray")

pytestmark = pytest.mark.slow


def _command(sweep_file: Path, out: Path) -> list[str]:
    options = ["--backend", "ray", "--workers", "2", "--no-progress", "--checkpoint-every", "0"]
    return [sys.executable, "-m", "carryjax", "sweep", str(sweep_file), "--out", str(out), *options]


def test_ray__a_sweep_gives_the_local_backends_bits(tmp_path):
    local = tmp_path / "local"
    sweep.run_sweep(sweep.parse_sweep(GRID2), local, progress=False, workers=2)
    sweep_file = tmp_path / "grid.toml"
    sweep_file.write_text(GRID2)
    out = tmp_path / "ray"
    done = subprocess.run(_command(sweep_file, out), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert_sweeps_equal(out, local, GRID2)
    devices = io.load_json(out / next(iter(sweep.parse_sweep(GRID2).arms)) / "run.json")["devices"]
    assert len(devices) == 2 and all("worker" in d for d in devices)
    assert list((out / ".checkpoints").iterdir()) == []


def test_ray__a_killed_driver_resumes_to_the_same_bits(tmp_path):
    local = tmp_path / "local"
    sweep.run_sweep(sweep.parse_sweep(KILLED), local, progress=False)
    sweep_file = tmp_path / "killed.toml"
    sweep_file.write_text(KILLED)
    out = tmp_path / "ray"
    kill_after_first_part(_command(sweep_file, out), out)
    kept = {p.name: pickle.loads(p.read_bytes()) for p in (out / ".checkpoints").glob("*.done.pkl")}
    assert kept and not list(out.glob("*/results.npz"))
    ray_cli = str(Path(sys.executable).with_name("ray"))
    subprocess.run([ray_cli, "stop", "--force"], capture_output=True)  # the killed driver's Ray
    done = subprocess.run(_command(sweep_file, out), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert_sweeps_equal(out, local, KILLED)
