"""Tests for ``carryjax.learn.runspec``'s sampling fields: the dose k is traced, PER static."""

import chex
import numpy as np
import pytest

from carryjax.learn import config, runspec


def cfg(*overrides: str) -> config.TrainConfig:
    return config.apply_overrides(config.TrainConfig(), list(overrides))


def test_success_k__random_0_revised_1_and_an_explicit_dose():
    assert runspec.success_k(cfg().dqn) == 0
    assert runspec.success_k(cfg("dqn.sampling=revised").dqn) == 1
    assert runspec.success_k(cfg("dqn.sampling=revised", "dqn.success_k=5").dqn) == 5
    assert runspec.success_k(cfg("dqn.sampling=revised", "dqn.success_k=0").dqn) == 0


def test_static_of__every_dose_shares_one_program_and_per_has_its_own():
    doses = [cfg(), cfg("dqn.sampling=revised"), cfg("dqn.sampling=revised", "dqn.success_k=7")]
    assert len({runspec.static_of(c) for c in doses}) == 1
    assert not runspec.static_of(doses[0]).prioritised
    assert runspec.static_of(cfg("dqn.sampling=prioritised")).prioritised


def test_make_spec__success_k_is_a_traced_scalar_and_per_only_when_prioritised():
    spec = runspec.make_spec(cfg("dqn.sampling=revised", "dqn.success_k=7"))
    chex.assert_shape(spec.success_k, ())
    assert spec.success_k.dtype == np.int32 and int(spec.success_k) == 7
    assert spec.per is None
    prioritised = runspec.make_spec(cfg("dqn.sampling=prioritised", "dqn.per_alpha=0.5"))
    np.testing.assert_allclose(float(prioritised.per.alpha), 0.5)
    np.testing.assert_allclose(float(prioritised.per.beta), 0.4)


# ------------------------------------------------------------ the stage count


def test_static_of__stage_count_is_the_runs_own_never_below_two():
    assert runspec.static_of(cfg()).n_stages == 2  # one stage, padded
    assert runspec.static_of(cfg("schedule=curriculum")).n_stages == 2
    assert runspec.static_of(cfg("schedule=auto")).n_stages == 3
    four = cfg("schedule=auto", "auto.stages=3")
    assert runspec.static_of(four).n_stages == 4
    # not part of the program's identity: the group pads to its most stages
    assert runspec.static_of(four) == runspec.static_of(cfg("schedule=auto", "auto.stages=1"))
    assert runspec.n_stages([cfg("schedule=auto", "auto.stages=1"), four]) == 4


def test_make_spec__pads_a_run_to_the_programs_stages_with_zero_episode_stages():
    curriculum = cfg("schedule=curriculum", "easy.episodes=5", "hard.episodes=7")
    spec = runspec.make_spec(curriculum, n_stages=4)
    chex.assert_shape(
        [spec.start, spec.episodes, spec.max_steps, spec.v_start], [(4, 2, 2), (4,), (4,), (4,)]
    )
    np.testing.assert_array_equal(spec.episodes, [5, 7, 0, 0])
    assert np.isnan(spec.v_start[2:]).all()
    alone = runspec.make_spec(curriculum)
    chex.assert_shape(alone.episodes, (2,))
    np.testing.assert_array_equal(spec.episodes[:2], alone.episodes)
    with pytest.raises(config.ConfigError, match="more than n_stages=2"):
        runspec.make_spec(cfg("schedule=auto"), n_stages=2)
