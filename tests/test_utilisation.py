"""Tests for ``carryjax.run.utilisation`` (issue 19): a sweep's steps against the full rate,
measured before it and, with ``--rate-after``, after it; the cores' busy share; the line
a sweep prints; the full rate read from a ``--rate`` report.

Budget: host-side arithmetic and small JSON files; the bench that ``--rate-after`` runs
is replaced by one that writes a report (the real one, ``bench --rate``, is tested in
tests/test_bench.py, and its report read here through ``full_rate_of``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from carryjax.run import io, results, sweep, utilisation

GROUPS = [
    {"env_steps": 300, "lane_steps": 400, "compile_seconds": 1.0},
    {"env_steps": 100, "lane_steps": 100, "compile_seconds": 2.0},
]


def test_of__steps_over_wall_seconds_at_the_full_rate():
    u = utilisation.of(GROUPS, wall=4.0, rate_before=200.0)
    assert u == {
        "env_steps": 400, "lane_steps": 500, "full_rate": 200.0, "full_rate_before": 200.0,
        "full_rate_after": None, "compile_seconds": 2.0, "utilisation": 0.5,
        "utilisation_past_compile": 1.0, "utilisation_past_compile_each": [1.0],
    }  # fmt: skip
    none = utilisation.of(GROUPS, wall=4.0, rate_before=None)
    assert none["utilisation"] is None and none["utilisation_past_compile"] is None
    assert none["utilisation_past_compile_each"] == []


def test_of__a_rate_after_the_sweep_gives_the_mean_and_the_figure_against_each():
    u = utilisation.of(GROUPS, wall=6.0, rate_before=100.0, rate_after=300.0)
    assert u["full_rate"] == 200.0  # the mean: the machine's speed drifts between the two
    assert u["full_rate_before"] == 100.0 and u["full_rate_after"] == 300.0
    assert u["utilisation"] == pytest.approx(400 / 200 / 6)
    assert u["utilisation_past_compile"] == pytest.approx(400 / 200 / 4)
    assert u["utilisation_past_compile_each"] == pytest.approx([400 / 100 / 4, 400 / 300 / 4])


def test_compile_of__in_workers_the_parts_a_worker_fitted_add_up():
    # Worker 0 fitted group 0's part 0 and group 1's part 1: 1.5 + 0.25 s; worker 1 the
    # other two: 0.5 + 0.75 s. The parts of a worker compile one after another.
    entries = [
        {"compile_seconds": 1.5, "part_workers": [0, 1], "part_compile_seconds": [1.5, 0.5]},
        {"compile_seconds": 0.75, "part_workers": [1, 0], "part_compile_seconds": [0.75, 0.25]},
    ]
    assert utilisation.compile_of(entries) == 1.75
    assert utilisation.of(entries, wall=4.0, rate_before=1.0)["compile_seconds"] == 1.75
    # In one process (no parts), or recorded before parts' compiles were: the slowest group.
    assert utilisation.compile_of(GROUPS) == 2.0
    assert utilisation.compile_of([{**entries[0]}, {"compile_seconds": 3.0}]) == 3.0
    assert utilisation.compile_of([]) == 0.0


def test_cpu_busy__cpu_seconds_over_the_cores_wall_seconds():
    assert utilisation.cpu_busy(6.0, wall=4.0, n_cores=2) == {"cpu_seconds": 6.0, "cpu_busy": 0.75}
    assert utilisation.cpu_busy(1.0, wall=0.0, n_cores=2)["cpu_busy"] is None


def test_cpu_seconds__counts_the_children_waited_for():
    before = utilisation.cpu_seconds()
    subprocess.run([sys.executable, "-c", "sum(i * i for i in range(3_000_000))"], check=True)
    assert utilisation.cpu_seconds() - before > 0.05  # the child's loop, not this process's


def test_line__without_a_rate_names_the_device_count():
    summary = {"env_steps": 400, "lane_steps": 500, "utilisation": None, "devices": ["a"] * 3}
    assert utilisation.line(summary, Path("bench.json")) == (
        "500 lane-steps computed for 400 environment steps needed; utilisation unknown: "
        "bench.json has no full rate of this CPU on 3 devices "
        "(python -m carryjax.bench --rate measures one)"
    )


def test_line__with_a_rate_gives_both_figures_and_the_cores_busy():
    u = {**utilisation.of(GROUPS[1:], 4.0, 50.0), **utilisation.cpu_busy(6.0, 4.0, 2)}
    line = utilisation.line(u, Path("bench.json"))
    assert line == (
        "utilisation 50%, 100% past the 2.0 s compile (full rate 50 steps/s from bench.json); "
        "cores busy 75% (6.0 CPU s); 100 lane-steps computed for 100 environment steps needed"
    )
    resumed = utilisation.of([{"env_steps": 400, "compile_seconds": 9.0}], 4.0, 200.0)
    line = utilisation.line(resumed, Path("bench.json"))  # compile recorded earlier
    assert line.startswith("utilisation 50% (full rate 200 steps/s")


def test_line__with_a_rate_after_names_both_rates_and_the_figure_against_each():
    u = utilisation.of(GROUPS, wall=6.0, rate_before=100.0, rate_after=300.0)
    assert utilisation.line(u, "rate.json").startswith(
        "utilisation 33%, 50% past the 2.0 s compile (full rate 200 steps/s, the mean of "
        "100 from rate.json and 300 after: 100% and 33% past the compile); "
    )


def test_line__a_rate_measured_only_after_the_sweep_is_named_so():
    u = utilisation.of(GROUPS, wall=6.0, rate_before=None, rate_after=100.0)
    assert utilisation.line(u, "missing.json").startswith(
        "utilisation 67%, 100% past the 2.0 s compile (full rate 100 steps/s measured after "
        "the sweep); "
    )


def test_full_rate_of__the_reports_rate_row_of_this_cpu_on_the_devices(tmp_path):
    machine = {"cpu_model": results.cpu_model(), "cpu_id": results.cpu_id()}
    rate = {"devices": 2, "env_steps_per_s": 120.0}
    train = [{"devices": 2, "env_steps_per_s": 500.0}]  # short fits: not the full rate
    path = tmp_path / "bench.json"
    io.atomic_write_json(path, {"machine": machine, "train": train, "rate": rate})
    assert utilisation.full_rate_of(path, 2) == 120.0
    assert utilisation.full_rate_of(path, 4) is None
    io.atomic_write_json(path, {"machine": machine, "train": train})  # schema 1: no rate
    assert utilisation.full_rate_of(path, 2) is None
    io.atomic_write_json(path, {"machine": {"cpu_model": "another CPU"}, "rate": rate})
    assert utilisation.full_rate_of(path, 2) is None
    same_name = {"cpu_model": results.cpu_model(), "cpu_id": "another CPU of the same name"}
    io.atomic_write_json(path, {"machine": same_name, "rate": rate})
    assert utilisation.full_rate_of(path, 2) is None
    io.atomic_write_json(path, {"machine": {"cpu_model": results.cpu_model()}, "rate": rate})
    assert utilisation.full_rate_of(path, 2) is None  # from before cpu_id: which CPU is unknown
    assert utilisation.full_rate_of(tmp_path / "missing.json", 2) is None


# ------------------------------------------------------------ sweep --rate-after


def _summary(out: Path) -> dict:
    summary = {
        "name": "grid", "groups": GROUPS, "wall_seconds": 6.0, "devices": ["a", "b"],
        **utilisation.of(GROUPS, 6.0, 100.0),
    }  # fmt: skip
    io.atomic_write_json(out / "sweep.json", summary)
    return summary


def _bench_writing(rate: dict | None, code: int = 0):
    """``subprocess.run`` for the bench command: writes a report with ``rate`` to its --out."""

    def run(command, **kwargs):
        assert command[1:4] == ["-m", "carryjax.bench", "--rate"], command
        report = {"machine": {"cpu_id": results.cpu_id()}, "rate": rate}
        io.atomic_write_json(Path(command[command.index("--out") + 1]), report)
        return subprocess.CompletedProcess(command, code)

    return run


def test_rate_after__rewrites_sweep_json_against_both_rates(tmp_path, monkeypatch):
    summary = _summary(tmp_path)
    rate = {"devices": 2, "env_steps_per_s": 300.0}
    monkeypatch.setattr(sweep.subprocess, "run", _bench_writing(rate))
    new = sweep.rate_after(summary, tmp_path, tmp_path / "after.json", n_devices=2)
    assert new == io.load_json(tmp_path / "sweep.json")
    assert new["full_rate"] == 200.0 and new["full_rate_before"] == 100.0
    assert new["full_rate_after"] == 300.0 and new["name"] == "grid"


@pytest.mark.parametrize("rate, code", [({"devices": 2, "env_steps_per_s": 300.0}, 1),
                                        ({"devices": 4, "env_steps_per_s": 300.0}, 0)])  # fmt: skip
def test_rate_after__a_failed_bench_is_named_and_sweep_json_kept(
    rate, code, tmp_path, monkeypatch, capsys
):
    summary = _summary(tmp_path)
    monkeypatch.setattr(sweep.subprocess, "run", _bench_writing(rate, code))
    assert sweep.rate_after(summary, tmp_path, tmp_path / "after.json", n_devices=2) is None
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: the full rate after the sweep (-m carryjax.bench --rate")
    assert (f"exited with code {code}" if code else "no rate of these devices") in err
    assert io.load_json(tmp_path / "sweep.json") == summary


def test_sweep_main__rate_after_is_refused_with_distributed(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["sweeps/smoke.toml", "--out", str(tmp_path), "--distributed",
                    "--rate-after", str(tmp_path / "after.json")])  # fmt: skip
    assert exit_info.value.code == 2
    assert "--rate-after" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "sweep.json").exists()
