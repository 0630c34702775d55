"""Tests for ``carryjax.env.tasks``: the registry's data, the exact map-unit arithmetic and
the listing command (``python -m carryjax tasks``)."""

from __future__ import annotations

import pytest

from carryjax import env
from carryjax.env import catalogue as listing
from carryjax.env import tasks


def test_registry__is_envs_and_holds_the_paper_tasks_unchanged():
    assert env.TASKS is tasks.TASKS and env.EnvConfig is tasks.EnvConfig
    easy, hard = tasks.TASKS["easy"], tasks.TASKS["hard"]
    assert (easy.start, easy.max_steps, easy.env, easy.starts) == (
        ((2.0, 5.0), (3.0, 6.0)), 2_000, (), "fixed"
    )  # fmt: skip
    assert (hard.start, hard.max_steps, hard.env, hard.starts) == (
        ((2.0, 4.0), (2.0, 5.0)), 10_000, (), "fixed"
    )  # fmt: skip
    assert all(t.starts in tasks.STARTS for t in tasks.TASKS.values())


def test_sparse_far__is_far_s_start_with_sparse_s_reward():
    far, sparse, both = (tasks.TASKS[n] for n in ("far", "sparse", "sparse_far"))
    assert (both.start, both.max_steps, both.starts) == (far.start, far.max_steps, "fixed")
    assert both.env == sparse.env and sparse.env != far.env
    cfg = both.config()
    assert (cfg.shaping_scale, cfg.separation_scale, cfg.obstacle_penalty) == (0.0, 0.0, 0.0)


def test_sparse_far_short__is_sparse_far_with_episodes_of_40_steps():
    long, short = tasks.TASKS["sparse_far"], tasks.TASKS["sparse_far_short"]
    assert short.max_steps == 40 and long.max_steps == 2_000
    assert (short.start, short.env, short.starts) == (long.start, long.env, long.starts)
    assert env.make_task("sparse_far_short").max_steps == 40


def test_wall__crossed_only_through_its_gap():
    params = env.make_task("wall")
    rows = tasks.ascii_map(params).splitlines()[::-1]  # rows[y], y up
    assert rows[7] == "########...####"  # y = 3.5 map units: blocked but x = 4 .. 5
    assert rows[12][12] == "T" and rows[2][4:6] == "12"


def test_object_reach2__exact_and_checked():
    assert tasks.object_reach2(tasks.EnvConfig(object_radius=0.25), 15, 15) == 9 / 4
    with pytest.raises(ValueError, match="object_radius=-0.1"):
        tasks.object_reach2(tasks.EnvConfig(object_radius=-0.1), 15, 15)
    with pytest.raises(ValueError, match="too large a denominator"):
        tasks.object_reach2(tasks.EnvConfig(object_radius=0.123), 29, 29)


def test_env_id__names_every_task():
    assert tasks.env_id("hard") == "CarryJax-Hard-v0"
    assert tasks.env_id("large_wall") == "CarryJax-LargeWall-v0"


@pytest.mark.slow
def test_main__lists_size_value_path_and_map(capsys):
    assert listing.main(["easy", "random"]) == 0
    out = capsys.readouterr().out
    assert "easy        15 x 15 cells" in out and "optimal path 8 steps" in out  # SPEC
    assert "starts: uniform" in out and "T" in out
    with pytest.raises(SystemExit):
        listing.main(["nowhere"])
