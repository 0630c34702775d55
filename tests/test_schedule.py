"""Tests for ``carryjax.bench.schedule``: the replay of a sweep's tiles agrees with the
tiles ``fit`` stepped, and its arithmetic is the documented one. The tests on the smoke
sweep's results are slow (the sweep runs once a session, for the slow tier)."""

import numpy as np
import pytest

from carryjax.bench import schedule
from carryjax.run import io


def test_replay__two_chunks_in_tiles_of_two_then_the_long_runs_in_tiles_of_one():
    # Runs 0 and 2 sit on device 0, 1 and 3 on device 1, in a tile of two each (and a
    # tile of one beside it). After two chunks of 2 steps the short runs (3 steps) are
    # done; the long ones (10) are moved to the tiles of one, 2 steps a chunk, 3 chunks.
    got = schedule.replay(np.array([3, 3, 10, 10]), chunk_steps=2, n_dev=2)
    assert got["chunks"] == 5 and got["moves"] == 1
    assert got["tile_steps"] == {1: 12, 2: 8}
    assert got["lane_steps"] == 28
    np.testing.assert_array_equal(got["device_lanes"], [[4, 4], [4, 4], [2, 2], [2, 2], [2, 2]])
    assert schedule.priced(got["tile_steps"], overhead=0.5) == 12 * 1.5 + 8 * 2.5


def test_replay__runs_on_one_device_are_moved_to_the_idle_one():
    # Dealt round-robin, device 0 holds both long runs (0, 2), device 1 the short ones.
    got = schedule.replay(np.array([9, 1, 9, 1]), chunk_steps=3, n_dev=2, tile=1)
    assert got["moves"] == 1
    np.testing.assert_array_equal(got["device_lanes"][0], [6, 2])  # 2 tiles a device
    np.testing.assert_array_equal(got["device_lanes"][1:], [[3, 3], [3, 3]])


def test_replay_parts__each_part_on_its_workers_one_device_and_merged_as_the_sweep_records():
    # Group 1, two workers, two seeds an arm, recorded without part_workers: part 0 (runs
    # 0, 2: 3 and 3 steps) on worker (1 + 0) mod 2 = 1, part 1 (runs 1, 3: 10 and 3 steps)
    # on worker 0; chunks of 2.
    # Part 0: its tile of two for 2 + 1 steps, 2 chunks. Part 1: the tile of two for two
    # chunks (run 3 done), the long run moved to the tile of one, 3 chunks of 2 more.
    got = schedule.replay_parts(np.array([3, 10, 3, 3]), 2, n_workers=2, n_arm_seeds=2, group=1)
    assert got["chunks"] == 5, "the group's chunks are its longest part's"
    assert (got["lane_steps"], got["moves"]) == (6 + 14, 1)
    assert got["tile_steps"] == {1: 6, 2: 7}
    assert got["worker_tile_steps"] == {0: {1: 6, 2: 4}, 1: {2: 3}}
    # One seed an arm: the group is one part, on worker (group + 0) mod 2.
    one = schedule.replay_parts(np.array([3, 10]), 2, n_workers=2, n_arm_seeds=1, group=1)
    assert list(one["worker_tile_steps"]) == [1] and one["chunks"] == 5


def test_replay_parts__each_part_counted_on_the_worker_sweep_json_says_fitted_it():
    steps = np.array([3, 10, 3, 3])  # the parts of the test above
    both_on_1 = schedule.replay_parts(steps, 2, 2, 2, group=1, part_workers=[1, 1])
    assert both_on_1["worker_tile_steps"] == {1: {1: 6, 2: 7}}
    swapped = schedule.replay_parts(steps, 2, 2, 2, group=1, part_workers=[0, 1])
    assert swapped["worker_tile_steps"] == {0: {2: 3}, 1: {1: 6, 2: 4}}
    assert swapped["lane_steps"] == both_on_1["lane_steps"] == 6 + 14


def test_n_workers_of__workers_from_the_device_names_a_sweep_records():
    assert schedule.n_workers_of(["TFRT_CPU_0 of worker 0", "TFRT_CPU_0 of worker 1"]) == 2
    assert schedule.n_workers_of(["TFRT_CPU_0", "TFRT_CPU_1"]) == 0
    assert schedule.n_workers_of([]) == 0


@pytest.mark.slow
def test_sweep_schedule__replays_the_chunks_lane_steps_and_moves_the_sweep_recorded(smoke_runs):
    report = schedule.sweep_schedule(smoke_runs)
    summary = io.load_json(smoke_runs / "sweep.json")
    assert len(report["groups"]) == len(summary["groups"])
    for got, entry in zip(report["groups"], summary["groups"], strict=True):
        assert (got["chunks"], got["lane_steps"], got["moves"]) == (
            entry["chunks"],
            entry["lane_steps"],
            entry["moves"],
        )
    assert report["env_steps"] == sum(g["env_steps"] for g in summary["groups"])
    assert 0 < report["bound"] <= 1
    assert report["balance"] is None and report["bound_workers"] is None, "one process"


def test_cli__a_directory_without_a_sweep_exits_2_with_one_line(tmp_path, capsys):
    assert schedule.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no sweep.json" in err


@pytest.mark.slow
def test_cli__a_negative_overhead_exits_2(smoke_runs, capsys):
    assert schedule.main([str(smoke_runs), "--overhead", "-1"]) == 2
    assert "--overhead must be >= 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("overhead", [0.0, 0.74])
def test_cli__prints_each_group_and_the_bound(smoke_runs, capsys, overhead):
    assert schedule.main([str(smoke_runs), "--overhead", str(overhead)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("group") and "bound " in out and "not run with" not in out
