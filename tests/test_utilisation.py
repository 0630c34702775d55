"""Tests for ``carryjax.run.utilisation`` (issue 19): a sweep's steps and the cores' busy
share, the line a sweep prints, the full rate read from a ``--rate`` report, and ``python
-m carryjax bench --utilisation`` computing a finished sweep's utilisation from its
sweep.json and a report of the same CPU (a sweep runs no benchmark).

Budget: host-side arithmetic and small JSON files, a sweep.json built as a sweep writes
one (the real one, of the smoke sweep, in the slow tier); the real ``bench --rate`` is
tested in tests/test_bench.py, and its report read there through ``full_rate_of``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from carryjax import cli
from carryjax.bench import __main__ as bench_main
from carryjax.run import io, results, sweep, utilisation

GROUPS = [
    {"env_steps": 300, "lane_steps": 400, "compile_seconds": 1.0},
    {"env_steps": 100, "lane_steps": 100, "compile_seconds": 2.0},
]


def test_of__the_steps_and_compile_sweep_json_records():
    assert utilisation.of(GROUPS) == {"env_steps": 400, "lane_steps": 500, "compile_seconds": 2.0}


def test_against__steps_over_wall_seconds_at_the_full_rate():
    u = utilisation.against({"groups": GROUPS, "wall_seconds": 4.0}, full_rate=200.0)
    assert u == {
        "env_steps": 400, "lane_steps": 500, "compile_seconds": 2.0, "full_rate": 200.0,
        "utilisation": 0.5, "utilisation_past_compile": 1.0,
    }  # fmt: skip
    whole = utilisation.against({"groups": GROUPS, "wall_seconds": 2.0}, full_rate=200.0)
    assert whole["utilisation"] == 1.0 and whole["utilisation_past_compile"] is None


def test_compile_of__in_workers_the_parts_a_worker_fitted_add_up():
    # Worker 0 fitted group 0's part 0 and group 1's part 1: 1.5 + 0.25 s; worker 1 the
    # other two: 0.5 + 0.75 s. The parts of a worker compile one after another.
    entries = [
        {"compile_seconds": 1.5, "part_workers": [0, 1], "part_compile_seconds": [1.5, 0.5]},
        {"compile_seconds": 0.75, "part_workers": [1, 0], "part_compile_seconds": [0.75, 0.25]},
    ]
    assert utilisation.compile_of(entries) == 1.75
    assert utilisation.of(entries)["compile_seconds"] == 1.75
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


def test_line__without_a_rate_gives_the_cores_busy_and_the_steps():
    summary = {"groups": GROUPS, "wall_seconds": 4.0, **utilisation.cpu_busy(6.0, 4.0, 2)}
    assert utilisation.line(summary) == (
        "cores busy 75% (6.0 CPU s); 500 lane-steps computed for 400 environment steps needed"
    )
    assert utilisation.line({"groups": GROUPS}) == (  # recorded before cpu_busy
        "500 lane-steps computed for 400 environment steps needed"
    )


def test_line__with_a_rate_gives_both_figures_and_the_cores_busy():
    u = {"groups": GROUPS[1:], "wall_seconds": 4.0, **utilisation.cpu_busy(6.0, 4.0, 2)}
    line = utilisation.line(u, 50.0, Path("bench.json"))
    assert line == (
        "utilisation 50%, 100% past the 2.0 s compile (full rate 50 steps/s from bench.json); "
        "cores busy 75% (6.0 CPU s); 100 lane-steps computed for 100 environment steps needed"
    )
    resumed = {"groups": [{"env_steps": 400, "compile_seconds": 9.0}], "wall_seconds": 4.0}
    line = utilisation.line(resumed, 200.0, Path("bench.json"))  # compile recorded earlier
    assert line.startswith("utilisation 50% (full rate 200 steps/s")


def _report(path: Path, rate: dict | None, cpu_id: str | None = None) -> Path:
    """A bench report of ``rate`` measured on ``cpu_id`` (None: one that names none)."""
    machine = {"cpu_model": results.cpu_model(), **({"cpu_id": cpu_id} if cpu_id else {})}
    train = [{"devices": 2, "env_steps_per_s": 500.0}]  # short fits: not the full rate
    io.atomic_write_json(path, {"machine": machine, "train": train, "rate": rate})
    return path


def test_full_rate_of__the_reports_rate_row_of_the_cpu_on_the_devices(tmp_path):
    here = results.cpu_id()
    rate = {"devices": 2, "env_steps_per_s": 120.0}
    path = _report(tmp_path / "bench.json", rate, here)
    assert utilisation.full_rate_of(path, 2, here) == 120.0
    with pytest.raises(utilisation.NoRate, match="a full rate on 2 devices, the sweep ran on 4"):
        utilisation.full_rate_of(path, 4, here)
    with pytest.raises(utilisation.NoRate, match="the sweep ran on a CPU its sweep.json does not"):
        utilisation.full_rate_of(path, 2, None)  # a sweep from before cpu_id
    _report(path, None, here)  # schema 1: no rate
    with pytest.raises(utilisation.NoRate, match="no full rate in it"):
        utilisation.full_rate_of(path, 2, here)
    io.atomic_write_json(path, {"machine": {"cpu_model": "another CPU"}, "rate": rate})
    with pytest.raises(utilisation.NoRate, match="measured on a CPU it does not name"):
        utilisation.full_rate_of(path, 2, here)
    _report(path, rate, "another CPU of the same name")
    with pytest.raises(utilisation.NoRate, match="measured on another CPU of the same name, "):
        utilisation.full_rate_of(path, 2, here)
    _report(path, rate, None)  # from before cpu_id: which CPU is unknown
    with pytest.raises(utilisation.NoRate, match="measured on a CPU it does not name"):
        utilisation.full_rate_of(path, 2, here)
    with pytest.raises(utilisation.NoRate, match="missing.json: no such bench report"):
        utilisation.full_rate_of(tmp_path / "missing.json", 2, here)


# ------------------------------------------------------------ bench --utilisation

CPU = "AMD EPYC (cpu family 26, model 2, stepping 1, cache size 1024 KB)"
# Two programs fitted in two workers: worker 0 compiled 1.5 + 0.5 s, worker 1 0.5 + 0.25 s.
SWEPT = [
    {"arms": ["a", "b"], "index": 0, "compile_seconds": 1.5, "run_seconds": 5.0,
     "wall_seconds": 7.5, "chunks": 3, "runs": 4, "lockstep_steps": 1000, "lane_steps": 4000,
     "env_steps": 3000, "moves": 0, "part_workers": [0, 1], "part_compile_seconds": [1.5, 0.5]},
    {"arms": ["c"], "index": 1, "compile_seconds": 0.5, "run_seconds": 4.0,
     "wall_seconds": 7.5, "chunks": 2, "runs": 2, "lockstep_steps": 500, "lane_steps": 1000,
     "env_steps": 1000, "moves": 0, "part_workers": [1, 0], "part_compile_seconds": [0.25, 0.5]},
]  # fmt: skip


def _swept(run_dir: Path, cpu_id: str = CPU) -> Path:
    """A sweep.json as ``sweep.run_sweep`` writes one: 8 s of wall, 12 CPU s on 2 cores."""
    wall = 8.0
    summary = {
        "name": "grid", "seeds": [0, 1], "source": "", "ablations": [], "arms": {},
        "groups": SWEPT, "wall_seconds": wall, **utilisation.of(SWEPT),
        **utilisation.cpu_busy(12.0, wall, 2), "versions": results.versions(),
        "devices": ["TFRT_CPU_0 of worker 0", "TFRT_CPU_0 of worker 1"],
        "machine": {**results.machine(), "cpu_id": cpu_id},
    }  # fmt: skip
    io.atomic_write_json(run_dir / "sweep.json", summary)
    return run_dir


def test_bench_utilisation__divides_the_sweeps_steps_by_the_reports_full_rate(tmp_path, capsys):
    run_dir = _swept(tmp_path / "runs" / "grid")
    report = _report(tmp_path / "rate.json", {"devices": 2, "env_steps_per_s": 1600.0}, CPU)
    assert cli.main(["bench", "--utilisation", str(run_dir), "--rate", str(report)]) == 0
    # By hand: 4,000 env steps / 1,600 steps/s = 2.5 s of full-rate work, over 8 s of wall
    # (31%) and over 8 - 2 s past worker 0's 1.5 + 0.5 s of compiles (42%); 12 CPU s over
    # 2 cores x 8 s (75%); 4,000 + 1,000 lane-steps.
    captured = capsys.readouterr()
    assert captured.out == (
        f"utilisation 31%, 42% past the 2.0 s compile (full rate 1,600 steps/s from {report}); "
        "cores busy 75% (12.0 CPU s); 5,000 lane-steps computed for 4,000 environment steps "
        "needed\n"
    )
    assert captured.err == ""
    assert "utilisation" not in io.load_json(run_dir / "sweep.json"), "it reads, never writes"


def test_bench_utilisation__reads_figures_bench_json_by_default(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _swept(tmp_path / "runs" / "grid")
    _report(tmp_path / "figures" / "bench.json", {"devices": 2, "env_steps_per_s": 500.0}, CPU)
    assert bench_main.main(["--utilisation", "runs/grid"]) == 0
    assert capsys.readouterr().out.startswith(
        "utilisation 100%, 133% past the 2.0 s compile (full rate 500 steps/s from "
        "figures/bench.json); "
    )


def test_bench_utilisation__a_rate_of_another_cpu_exits_2_with_one_line(tmp_path, capsys):
    run_dir = _swept(tmp_path / "grid")
    other = "AMD EPYC (cpu family 25, model 1, stepping 1, cache size 512 KB)"
    report = _report(tmp_path / "rate.json", {"devices": 2, "env_steps_per_s": 1600.0}, other)
    assert bench_main.main(["--utilisation", str(run_dir), "--rate", str(report)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        f"error: {report}: measured on {other}, the sweep ran on {CPU}; python -m carryjax "
        "bench --rate on the sweep's CPU measures a rate of it\n"
    )


@pytest.mark.parametrize("missing", ["sweep.json", "rate.json"])
def test_bench_utilisation__a_missing_file_exits_2_with_one_line_naming_it(
    missing, tmp_path, capsys
):
    run_dir = _swept(tmp_path / "grid")
    report = _report(tmp_path / "rate.json", {"devices": 2, "env_steps_per_s": 1600.0}, CPU)
    gone = run_dir / "sweep.json" if missing == "sweep.json" else report
    gone.unlink()
    assert bench_main.main(["--utilisation", str(run_dir), "--rate", str(report)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(f"error: {gone}: no such ") and captured.err.count("\n") == 1


def test_bench_utilisation__a_corrupt_sweep_json_exits_2_with_one_line(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text('{"groups": [')
    report = _report(tmp_path / "rate.json", {"devices": 2, "env_steps_per_s": 1600.0}, CPU)
    assert bench_main.main(["--utilisation", str(tmp_path), "--rate", str(report)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path / 'sweep.json'}: truncated or corrupt JSON")
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    "argv", [["--rate", "rate.json"], ["--utilisation", "runs/grid", "--rate"],
             ["--utilisation", "runs/grid", "--quick"]],
)  # fmt: skip
def test_bench__a_report_goes_with_utilisation_and_utilisation_measures_nothing(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench_main.main(argv)
    assert exit_info.value.code == 2
    assert "--utilisation" in capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.slow
def test_bench_utilisation__of_a_real_sweep(smoke_runs, tmp_path, capsys):
    summary = io.load_json(smoke_runs / "sweep.json")
    for key in ("utilisation", "utilisation_past_compile", "utilisation_past_compile_each"):
        assert key not in summary
    assert not [k for k in summary if k.startswith("full_rate")]
    rate = {"devices": len(summary["devices"]), "env_steps_per_s": 1e6}
    report = _report(tmp_path / "rate.json", rate, summary["machine"]["cpu_id"])
    assert bench_main.main(["--utilisation", str(smoke_runs), "--rate", str(report)]) == 0
    share = summary["env_steps"] / 1e6 / summary["wall_seconds"]
    out = capsys.readouterr().out
    assert out.startswith(f"utilisation {share:.0%}") and out.count("\n") == 1
    assert f"(full rate 1,000,000 steps/s from {report}); " in out


# ------------------------------------------------------------ sweep: no benchmark


@pytest.mark.parametrize("option", ["--bench", "--rate-after"])
def test_sweep_main__runs_no_benchmark_and_has_no_rate_options(option, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        sweep.main(["sweeps/smoke.toml", "--out", str(tmp_path), option, str(tmp_path / "r.json")])
    assert exit_info.value.code == 2
    assert f"unrecognized arguments: {option}" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "sweep.json").exists()
    assert not hasattr(sweep, "rate_after")
