"""Tests for ``carryjax.run.digests``: a sweep's arrays digested, written, read back and
checked on the smoke sweep's results; a changed array, a missing one and a changed
dtype are each named; the command line prints one line and exits 2 on bad input."""

from __future__ import annotations

import numpy as np
import pytest

from carryjax.run import digests, io


def test_digest__dtype_shape_and_bits_all_count():
    a = np.arange(6, dtype=np.float32)
    assert digests.digest(a) == digests.digest(a.copy())
    assert digests.digest(a) != digests.digest(a.astype(np.float64))
    assert digests.digest(a) != digests.digest(a.reshape(2, 3))
    b = a.copy()
    b[3] = np.nextafter(b[3], np.float32(10))
    assert digests.digest(a) != digests.digest(b)


def test_sweep_digests__every_array_but_finished_at_labelled_by_its_ablation(smoke_runs):
    found = digests.sweep_digests(smoke_runs)
    summary = io.load_json(smoke_runs / "sweep.json")
    expected = 0
    for arm_dir in summary["arms"]:
        for name in digests.FILES:
            expected += len([k for k in io.load_npz(smoke_runs / arm_dir / name)])
    expected -= len(summary["arms"])  # each results.npz's finished_at
    assert len(found) == expected
    assert not any(label.endswith(":finished_at") for label in found)
    assert "bounds.clamp/results.npz:final_greedy_return" in found


def test_check_line__all_match_then_each_changed_array_is_named(smoke_runs, tmp_path):
    record = tmp_path / "smoke.sha256"
    digests.write(digests.sweep_digests(smoke_runs), record, "smoke")
    line, same = digests.check_line(smoke_runs, record)
    n = len(digests.read(record))
    assert same and line == f"{smoke_runs}: {n} of {n} arrays match {record}"

    summary = io.load_json(smoke_runs / "sweep.json")
    arm_dir = next(d for d, serves in summary["arms"].items() if ["bounds", "clamp"] in serves)
    path = smoke_runs / arm_dir / "results.npz"
    arrays = io.load_npz(path)
    arrays["final_greedy_return"] = arrays["final_greedy_return"] + 1.0
    arrays["finished_at"] = arrays["finished_at"] + 5.0  # not a result: never named
    io.atomic_savez(path, arrays)
    line, same = digests.check_line(smoke_runs, record)
    assert not same
    assert line == (
        f"{smoke_runs}: {n - 1} of {n} arrays match {record}; "
        "differ: bounds.clamp/results.npz:final_greedy_return"
    )


def test_read__a_line_that_is_not_a_digest_is_named(tmp_path):
    bad = tmp_path / "bad.sha256"
    bad.write_text("# ok\nnot a digest line\n")
    with pytest.raises(ValueError, match="bad.sha256:2: not a"):
        digests.read(bad)


def test_main__one_line_and_exit_codes(smoke_runs, tmp_path, capsys):
    record = tmp_path / "d.sha256"
    assert digests.main([str(smoke_runs), "--write", str(record)]) == 0
    assert digests.main([str(smoke_runs), "--check", str(record), "--strict"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].endswith(f"arrays match {record}")
    record.write_text(record.read_text().replace("bounds.clamp/params.npz", "bounds.clamp/x"))
    assert digests.main([str(smoke_runs), "--check", str(record)]) == 0
    assert digests.main([str(smoke_runs), "--check", str(record), "--strict"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and "differ: bounds.clamp/x" in out[-1]
    assert digests.main([str(tmp_path / "nowhere"), "--check", str(record)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "sweep.json" in err and err.count("\n") == 1
