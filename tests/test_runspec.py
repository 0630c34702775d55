"""Tests for ``carryjax.runspec``'s sampling fields: the dose k is traced, PER static."""

import chex
import numpy as np

from carryjax import config, runspec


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
