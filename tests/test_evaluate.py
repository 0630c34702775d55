"""Tests for ``carryjax.learn.evaluate``: output shapes per stage (a padding stage reads NaN,
no success and -1 steps), vmapping over runs, the rollout against the exact solver's,
and the all-starts rate in clamp and penalty mode, the same as each start's rollout alone."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config, evaluate, runspec, train

EASY = config.apply_overrides(
    config.TrainConfig(schedule="easy"), ["dqn.capacity=2000", "easy.episodes=20"]
)
CURRICULUM = config.apply_overrides(EASY, ["schedule=curriculum", "hard.episodes=10"])
KEYS = ("greedy_return", "greedy_fraction", "greedy_success", "greedy_steps", "optimal_steps")


def first_params(cfg: config.TrainConfig):
    trainer = train.make_train(cfg)
    spec = runspec.make_spec(cfg)
    return trainer, spec, trainer.init(jax.random.PRNGKey(0), spec).params


def test_evaluate__one_entry_per_stage_and_a_padding_stage_reads_nan():
    trainer, spec, params = first_params(EASY)
    evals = evaluate.make_evaluate(EASY, trainer.network).evaluate(params, spec)
    assert set(evals) == set(KEYS)
    for value in evals.values():
        chex.assert_shape(value, (runspec.N_STAGES,))
    # The easy schedule has one stage: the second is padding.
    assert np.isnan(evals["greedy_return"][1]) and np.isnan(evals["greedy_fraction"][1])
    assert not evals["greedy_success"][1]
    assert evals["greedy_steps"][1] == -1 and evals["optimal_steps"][1] == -1
    assert evals["optimal_steps"][0] == spec.optimal_steps[0] > 0


def test_evaluate__vmaps_over_the_runs_of_a_stack():
    trainer, spec, params = first_params(CURRICULUM)
    evaluator = evaluate.make_evaluate(runspec.static_of(CURRICULUM), trainer.network)
    specs = runspec.stack([spec, spec])
    stacked = runspec.stack([params, params])
    evals = jax.vmap(evaluator.evaluate)(stacked, specs)
    for value in evals.values():
        chex.assert_shape(value, (2, runspec.N_STAGES))


@pytest.mark.parametrize("bounds", ["clamp", pytest.param("penalty", marks=pytest.mark.slow)])
def test_evaluate_all_starts__a_rate_between_zero_and_one(bounds):
    cfg = config.apply_overrides(EASY, [f"env.bounds={bounds}"])
    trainer, spec, params = first_params(cfg)
    rate = evaluate.make_evaluate(cfg, trainer.network).evaluate_all_starts(params, spec)
    chex.assert_shape(rate, ())
    assert 0.0 <= float(rate) <= 1.0


@pytest.mark.parametrize(
    "overrides",
    [
        ["env.bounds=clamp"],
        pytest.param(["env.bounds=penalty"], marks=pytest.mark.slow),
        pytest.param(["env.bounds=penalty", "dqn.learner=iql"], marks=pytest.mark.slow),
    ],
)
def test_evaluate_all_starts__the_rate_of_each_start_rolled_out_alone_with_the_network(overrides):
    cfg = config.apply_overrides(EASY, overrides)
    trainer, spec, params = first_params(cfg)
    params = jax.tree.map(lambda x: x * 4.0, params)  # sharper: more starts succeed
    static = runspec.static_of(cfg)
    rate = jax.jit(evaluate.make_evaluate(cfg, trainer.network).evaluate_all_starts)(params, spec)

    def alone(cells):  # the network asked at every step of every start's rollout
        policy = lambda c: evaluate.greedy_action(trainer.network, params, c, spec.env)
        return optimal.reaches(policy, cells, spec.env, static.eval_horizon)

    starts = optimal.all_cells(spec.env)
    valid = jax.vmap(env.valid_start, (0, None))(starts, spec.env)
    success = jax.jit(jax.vmap(alone))(starts)
    assert 0 < int(jnp.sum(success & valid))
    assert rate == jnp.sum(success & valid) / jnp.sum(valid)


def test_greedy_action__a_factorised_network_takes_each_robots_best_move():
    cfg = config.apply_overrides(EASY, ["dqn.learner=iql"])
    trainer, spec, params = first_params(cfg)
    env_params = runspec.stage_env(spec, 0)
    cells = spec.start[0]
    q = trainer.network.apply(params, env.observation(cells, env_params)).reshape(2, 5)
    action = evaluate.greedy_action(trainer.network, params, cells, env_params)
    assert int(action) == 5 * int(np.argmax(q[0])) + int(np.argmax(q[1]))
    rate = evaluate.make_evaluate(cfg, trainer.network).evaluate_all_starts(params, spec)
    assert 0.0 <= float(rate) <= 1.0
