"""Tests for ``carryjax.learn.curriculum``: the automatic curriculum's bands, and that every
start a band stage draws has an exact optimal path length inside its band."""

from __future__ import annotations

import math
import re

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config, curriculum, runspec


def auto(*overrides: str) -> config.TrainConfig:
    return config.apply_overrides(
        config.TrainConfig(), ["schedule=auto", "hard.task=far", *overrides]
    )


def lengths_of(cfg: config.TrainConfig) -> np.ndarray:
    """`[S]` exact optimal path length from every lattice state of the hard stage's map."""
    params = config.env_params(cfg.env, cfg.hard)
    return np.asarray(optimal.path_lengths(optimal.solution(params), params)).reshape(-1)


def test_longest_path__is_the_fixed_starts_optimal_path():
    params = config.env_params(config.TrainConfig().env, auto().hard)
    steps = int(optimal.greedy_rollout(optimal.solution(params).q, params).steps)
    assert curriculum.longest_path(auto()) == steps == 23  # the far task


def test_longest_path__of_drawn_starts_is_their_longest():
    cfg = auto("hard.task=random")
    params = optimal.task_params("random")
    table = np.asarray(params.start_table)[: int(params.n_start_table)]
    assert curriculum.longest_path(cfg) == int(lengths_of(cfg)[table].max())


@pytest.mark.parametrize("n", [1, 2, 3])
def test_bands__automatic_bands_reach_farther_stage_by_stage(n):
    bands = curriculum.bands(auto(f"auto.stages={n}"))
    assert bands == tuple((1, math.ceil(23 * i / (n + 1))) for i in range(1, n + 1))
    assert len(bands) == n and bands[-1][1] < 23


def test_bands__explicit_bands_are_used_as_given():
    cfg = auto("auto.stages=2", "auto.bands=[(3, 5), (6, 9)]")
    assert curriculum.bands(cfg) == ((3, 5), (6, 9))


@pytest.mark.parametrize("bands", ["", "auto.bands=[(4, 6), (10, 12)]"])
def test_make_spec__each_band_stage_holds_exactly_the_valid_starts_of_its_band(bands):
    cfg = auto("auto.stages=2", *([bands] if bands else []))
    spec = runspec.make_spec(cfg)
    chex.assert_shape(spec.n_start_table, (3,))
    params = config.env_params(cfg.env, cfg.hard)
    cells = optimal.all_cells(params)
    valid = np.asarray(jax.vmap(env.valid_start, (0, None))(cells, params))
    lengths = lengths_of(cfg)
    for stage, (lo, hi) in enumerate(curriculum.bands(cfg)):
        table = np.asarray(spec.start_table[stage])[: int(spec.n_start_table[stage])]
        expected = np.flatnonzero(valid & (lengths >= lo) & (lengths <= hi))
        np.testing.assert_array_equal(np.sort(table), expected)
    # the final stage is the hard stage unchanged: its one fixed start
    assert int(spec.n_start_table[2]) == 1
    assert int(spec.start_table[2, 0]) == int(optimal.state_index(params.start, params))


def test_start_envs__every_drawn_start_of_band_stage_i_lies_in_its_band():
    cfg = auto("auto.stages=3")
    spec = runspec.make_spec(cfg)
    params = config.env_params(cfg.env, cfg.hard)
    lengths = lengths_of(cfg)
    for stage, (lo, hi) in enumerate(curriculum.bands(cfg)):
        key = jax.random.PRNGKey(stage)
        cells = runspec.start_envs(spec, jnp.int32(stage), 512, key).cells  # (512, 2, 2)
        drawn = lengths[np.asarray(jax.vmap(optimal.state_index, (0, None))(cells, params))]
        assert ((drawn >= lo) & (drawn <= hi)).all(), (stage, drawn.min(), drawn.max())
        assert len(np.unique(drawn)) > 1  # drawn, not one start
    final = runspec.start_envs(spec, jnp.int32(3), 8, jax.random.PRNGKey(9)).cells
    np.testing.assert_array_equal(np.asarray(final), np.broadcast_to(params.start, (8, 2, 2)))


def test_stages__band_stages_are_the_hard_stage_with_their_own_budgets():
    cfg = auto("auto.stages=3", "auto.episodes=7", "auto.env_steps=400", "hard.episodes=11")
    assert cfg.stage_names == ("band1", "band2", "band3", "hard")
    assert [s.episodes for s in cfg.stages] == [7, 7, 7, 11]
    assert [s.env_steps for s in cfg.stages] == [400, 400, 400, 0]
    assert {(s.task, s.max_steps, s.target_period) for s in cfg.stages} == {
        ("far", cfg.hard.max_steps, cfg.hard.target_period)
    }


@pytest.mark.parametrize(
    ("overrides", "phrase"),
    [
        (["auto.bands=[(300, 400), (1, 5)]"], "auto.bands[0]: no valid start"),
        (["auto.bands=[(1, 5), (0, 0)]"], "auto.bands[1]: no valid start"),
    ],
)
def test_check__a_band_no_start_qualifies_for_raises_one_line(overrides, phrase):
    cfg = auto(*overrides)  # config.validate cannot know: it needs the exact solution
    for check in (curriculum.check, runspec.make_spec):
        with pytest.raises(config.ConfigError, match=re.escape(phrase)) as err:
            check(cfg)
        assert "\n" not in str(err.value)
