"""Greedy evaluation of a trained network: from each stage's start, and from every start.

    evaluator = make_evaluate(config, trainer.network)   # or a ``runspec.Static``
    evals = evaluator.evaluate(params, spec)              # name -> [n_stages]
    rate = evaluator.evaluate_all_starts(params, spec)    # [] success rate
    counts = greedy_constraints(network, horizon, params, spec)  # [n_stages, 4]

Both functions are pure in ``(params, spec)`` for one run: vmap them over runs (``fit``
does, between chunks). A greedy rollout is deterministic (no slip) and lasts at most
``eval_horizon`` steps.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config, networks, runspec
from carryjax.learn.networks import QNetwork


class Evaluator(NamedTuple):
    """The evaluation functions of one program's network (see ``make_evaluate``)."""

    evaluate: Callable[[Any, runspec.RunSpec], dict]
    evaluate_all_starts: Callable[[Any, runspec.RunSpec], jax.Array]


def make_evaluate(static: runspec.Static | config.TrainConfig, network: QNetwork) -> Evaluator:
    """The evaluation functions of ``network`` for programs of shape ``static``.

    Args:
      static: the program's ``runspec.Static`` (or a config, whose ``static_of`` is taken):
        its ``eval_horizon`` and ``bounds`` mode.
      network: the trained network (``Trainer.network``).
    """
    if isinstance(static, config.TrainConfig):
        static = runspec.static_of(static)
    return Evaluator(
        evaluate=partial(evaluate, network, static.eval_horizon),
        evaluate_all_starts=partial(
            evaluate_all_starts, network, static.bounds, static.eval_horizon
        ),
    )


def greedy_action(
    network: QNetwork, params: Any, cells: jax.Array, env_params: env.EnvParams
) -> jax.Array:
    """`[]` int32 the action of highest Q at ``cells`` `[2, 2]` (of a factorised network,
    each robot's best move: ``networks.greedy``)."""
    return networks.greedy(network.apply(params, env.observation(cells, env_params)), network.heads)


def evaluate(network: QNetwork, horizon: int, params: Any, spec: runspec.RunSpec) -> dict:
    """Greedy policy from each stage's start: `[n_stages]` arrays (the program's stage
    count, ``runspec.n_stages``). A padding stage
    (zero budget) reads NaN return and fraction, no success, and -1 steps."""

    def one(stage):
        env_params = runspec.stage_env(spec, stage)
        policy = lambda c: greedy_action(network, params, c, env_params)
        path = optimal.rollout(policy, env_params.start, env_params, horizon)
        ret, success, steps = path.discounted_return, path.success, path.steps
        real = spec.episodes[stage] > 0
        return {
            "greedy_return": jnp.where(real, ret, jnp.nan),
            "greedy_fraction": jnp.where(real, ret / spec.v_start[stage], jnp.nan),
            "greedy_success": real & success,
            "greedy_steps": jnp.where(real, steps, -1),
            "optimal_steps": spec.optimal_steps[stage],
        }

    return jax.vmap(one)(jnp.arange(runspec.last_stage(spec) + 1))


def evaluate_all_starts(
    network: QNetwork,
    bounds: str,
    horizon: int,
    params: Any,
    spec: runspec.RunSpec,
    axis_name: str | None = None,
) -> jax.Array:
    """`[]` greedy success rate over every valid start of the clamped lattice: on the
    map, no robot on an obstacle, within the separation limit, not already a success.
    In clamp mode the greedy policy is tabulated over the lattice (every state a rollout
    can reach) in one batched forward pass and every start rolled out at once from the
    table (``optimal.reaches_all``); in penalty mode, whose rollouts can leave the map
    for a box of 43^4 states, the policy is asked only at the states the rollouts visit
    (``optimal.reaches_visited``; vmapped over runs, pass the vmap's ``axis_name``).
    Either gives the successes of ``optimal.reaches`` from each start."""
    env_params = spec.env
    cells = optimal.all_cells(env_params)  # (S, 2, 2)
    valid = jax.vmap(env.valid_start, (0, None))(cells, env_params)
    if bounds == "clamp":
        obs = jax.vmap(env.observation, (0, None))(cells, env_params)
        table = networks.greedy(network.apply(params, obs), network.heads)
        success = optimal.reaches_all(table, cells, env_params, horizon)
    else:
        policy = jax.vmap(lambda c: greedy_action(network, params, c, env_params))
        success = optimal.reaches_visited(policy, cells, env_params, horizon, axis_name=axis_name)
    return jnp.sum(success & valid) / jnp.sum(valid)


def greedy_constraints(
    network: QNetwork, horizon: int, params: Any, spec: runspec.RunSpec
) -> jax.Array:
    """`[n_stages, len(optimal.CONSTRAINTS)]` int32 constraint counts along the greedy
    path from each stage's start (``optimal.path_constraints``; no slip)."""

    def one(stage):
        env_params = runspec.stage_env(spec, stage)
        policy = lambda c: greedy_action(network, params, c, env_params)
        path = optimal.rollout(policy, env_params.start, env_params, horizon)
        return optimal.path_constraints(path, env_params)

    return jax.vmap(one)(jnp.arange(runspec.last_stage(spec) + 1))
