"""Greedy paths from the hard start: of the trained and untrained networks, and of the
exact optimum (JAX inference over a sweep's saved weights).

``compute_paths(load_results(runs/paper))`` picks the headline arm, tabulates each seed's
network Q over every lattice state, and follows the greedy action from the hard start,
for the untrained weights (re-created from the seed) and the trained ones
(``params.npz``), and for the exact Q of value iteration.

``constraint_counts(res)`` counts, per greedy path of every arm's trained networks from
its final task's start (and of the exact optimum), the steps at which the robots are
farther apart than the separation limit (``env.beyond_separation``) and the steps at
which a robot touches an obstacle (``env.on_obstacle``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import lru_cache, partial
from typing import Any, NamedTuple

import jax
import numpy as np

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config, evaluate, networks, runspec, train
from carryjax.run import results

PATH_SEEDS = 3  # seeds drawn in the path figures


class Path2D(NamedTuple):
    cells: np.ndarray  # (T + 1, 2, 2) int cells until success, a drop or the first repeat
    steps: int  # steps to success, -1 if the greedy policy never gets there
    loops: bool  # the policy revisits a state (a deterministic greedy policy then cycles)
    discounted_return: float  # of the whole rollout (``horizon`` steps at most)


def greedy_path(q_table, env_params, horizon: int, heads: int = 1) -> Path2D:
    """Greedy path of a Q table `[nx, ny, nx, ny, A]` from ``env_params.start``; a
    factorised network's table (``heads`` > 1, IQL and VDN) moves each robot by its own
    head's best move (``networks.greedy``), not by the argmax over all its outputs."""
    if heads == 1:
        rollout = optimal.greedy_rollout(q_table, env_params, horizon=horizon)
    else:
        rollout = _table_rollout(networks.greedy(q_table, heads), env_params, horizon)
    cells = np.asarray(rollout.cells)
    steps = int(rollout.steps)
    ret = float(rollout.discounted_return)
    if steps >= 0:
        return Path2D(cells[: steps + 1], steps, False, ret)
    drop = first_drop(cells, env_params)
    seen: set[bytes] = set()
    for t, c in enumerate(cells):
        if t == drop:  # the episode ends at the drop: not a loop
            return Path2D(cells[: t + 1], -1, False, ret)
        if c.tobytes() in seen:
            return Path2D(cells[: t + 1], -1, True, ret)
        seen.add(c.tobytes())
    return Path2D(cells, -1, False, ret)


@partial(jax.jit, static_argnames=("horizon",))
def _table_rollout(actions, env_params, horizon: int) -> optimal.Rollout:
    """``optimal.rollout`` of a table of actions `[nx, ny, nx, ny]` from the task's start."""
    flat = actions.reshape(-1)
    policy = lambda cells: flat[optimal.state_index(cells, env_params)]
    return optimal.rollout(policy, env_params.start, env_params, horizon)


def network_q_table(trainer, env_params) -> Callable[[Any], Any]:
    """Jitted ``params -> Q`` of the trainer's network over every clamped lattice state,
    `[nx, ny, nx, ny, A]`."""
    obs = jax.vmap(env.observation, (0, None))(optimal.all_cells(env_params), env_params)

    @jax.jit
    def table(params):
        q = trainer.network.apply(params, obs)
        return q.reshape(env_params.lattice_shape + (q.shape[-1],))

    return table


def drawable(arm: results.ArmData) -> bool:
    """Whether an arm's greedy paths can be drawn: it has a hard stage and clamped bounds
    (the Q table covers the map only)."""
    return "hard" in arm.stage_names and arm.config.env.bounds == "clamp"


def _path_arm(res: results.Results) -> results.ArmData | None:
    """The headline arm (combined, else curriculum, else any) that is ``drawable`` and has
    a usable seed."""
    usable = lambda a: a is not None and len(a.seeds) > 0 and drawable(a)
    preferred = [res.arm("combined", "combined"), res.arm("curriculum", "curriculum")]
    return next((a for a in [*preferred, *res.arms.values()] if usable(a)), None)


@dataclasses.dataclass
class PathSet:
    arm: results.ArmData
    env_params: Any
    before: list[tuple[int, Path2D]]  # (seed, path) of the untrained network
    after: list[tuple[int, Path2D]]  # (seed, path) of the trained network
    optimal: Path2D
    before_fraction: np.ndarray  # [S] greedy return / V*(hard start), untrained
    after_fraction: np.ndarray  # [S] the same, trained (from results.npz)


@lru_cache(maxsize=32)
def _path_programs(train_config: config.TrainConfig):
    """The trainer, its jitted Q table over the hard task's lattice (``network_q_table``)
    and its jitted ``keys [S] -> untrained params``: one set a config, shared by the grids
    of one report."""
    env_params = config.env_params(train_config.env, train_config.hard)
    trainer = train.make_train(train_config)
    spec = runspec.make_spec(train_config)
    init = jax.jit(jax.vmap(lambda key: trainer.init(key, spec).params))
    return trainer, network_q_table(trainer, env_params), init


def compute_paths(res: results.Results) -> PathSet | None:
    """Greedy paths from the hard start, before and after training, and the optimum."""
    arm = _path_arm(res)
    if arm is None:
        return None
    train_config = arm.config
    stage = arm.stage_index("hard")
    env_params = config.env_params(train_config.env, train_config.hard)
    trainer, q_table, init = _path_programs(train_config)
    # fit() keys run ``seed`` with PRNGKey(seed) and ``init`` splits it: the same weights.
    keys = jax.numpy.stack([jax.random.PRNGKey(int(seed)) for seed in arm.seeds])
    untrained = init(keys)
    trained = results.load_params(res.directory, arm)  # checked against the arm's network
    horizon, heads = train_config.eval_horizon, trainer.network.heads
    n, drawn = len(arm.seeds), min(PATH_SEEDS, len(arm.seeds))
    path = lambda tree, i: greedy_path(
        q_table(jax.tree.map(lambda x: x[i], tree)), env_params, horizon, heads
    )
    before = [path(untrained, i) for i in range(n)]
    after = [path(trained, i) for i in range(drawn)]
    seeds = [int(s) for s in arm.seeds[:drawn]]
    best = greedy_path(results.exact_solution(train_config).q, env_params, horizon)
    return PathSet(
        arm=arm,
        env_params=env_params,
        before=list(zip(seeds, before[:drawn], strict=True)),
        after=list(zip(seeds, after, strict=True)),
        optimal=best,
        before_fraction=np.array([p.discounted_return for p in before]) / arm.v_start[stage],
        after_fraction=arm.results["final_greedy_fraction"][:, stage].astype(np.float64),
    )


# ------------------------------------------------------------------ constraint counts


class Constraints(NamedTuple):
    """Per greedy path (``[S]`` over seeds, or ``[1]`` for the optimum), counted over the
    states after each step, up to success, else up to a drop (counted once), else up to
    the first repeated state (the path the figures draw), else the whole horizon."""

    beyond_separation: np.ndarray  # steps with the robots farther apart than the limit
    on_obstacle: np.ndarray  # steps with a robot within the obstacle radius of one
    length: np.ndarray  # steps counted
    success: np.ndarray  # the path reaches the target


@jax.jit
def _flags(cells, env_params):
    """`[T + 1]` each: beyond the separation limit, on an obstacle, a drop, of every state
    of a path `[T + 1, 2, 2]` (one program a path length, not one a slice)."""
    each = lambda fn: jax.vmap(fn, (0, None))(cells, env_params)
    return each(env.beyond_separation), each(env.on_obstacle), each(env.is_failure)


def first_drop(cells: np.ndarray, env_params) -> int:
    """The first step ``t >= 1`` of a rollout's path `[T + 1, 2, 2]` whose state drops
    the object (``env.is_failure``: the episode ends there, and ``optimal.rollout``
    repeats that state after it), or -1: none, or the task's carry cannot fail (a start
    that is a drop does not end the path)."""
    if env_params is None or not env_params.fail or len(cells) < 2:
        return -1
    return _first_drop(np.asarray(_flags(jax.numpy.asarray(cells), env_params)[2]), env_params)


def _first_drop(drops: np.ndarray, env_params) -> int:
    """``first_drop`` from the path's drop flags `[T + 1]` (``_flags``)."""
    if env_params is None or not env_params.fail or len(drops) < 2:
        return -1
    return int(np.argmax(drops[1:])) + 1 if drops[1:].any() else -1


def path_length(cells: np.ndarray, steps: int, env_params=None) -> int:
    """Steps of a rollout's path `[T + 1, 2, 2]`: to success (``steps >= 0``), else to a
    drop (with ``env_params`` of a task whose carry can fail: ``first_drop``; the
    repeats of the drop state after it are no steps), else to the first repeated state,
    else all ``T``."""
    if steps >= 0:
        return int(steps)
    return _length(np.asarray(cells), first_drop(cells, env_params))


def _length(cells: np.ndarray, drop: int) -> int:
    """``path_length`` of a path that did not succeed, its first drop given."""
    seen: set[bytes] = set()
    for t, c in enumerate(cells):
        if t == drop or c.tobytes() in seen:
            return t
        seen.add(c.tobytes())
    return len(cells) - 1


def count_constraints(cells: np.ndarray, steps: int, env_params) -> tuple[int, int, int]:
    """(steps beyond the separation limit, steps on an obstacle, steps counted) of one
    rollout's path `[T + 1, 2, 2]` (the start state not counted; a drop state once); the
    path's flags computed once (``_flags``)."""
    cells = np.asarray(cells)
    beyond, touch, drops = (np.asarray(x) for x in _flags(jax.numpy.asarray(cells), env_params))
    length = int(steps) if steps >= 0 else _length(cells, _first_drop(drops, env_params))
    return int(np.sum(beyond[1 : length + 1])), int(np.sum(touch[1 : length + 1])), length


def _counts(rollouts: list[tuple[np.ndarray, int]], env_params) -> Constraints:
    counted = np.array([count_constraints(c, s, env_params) for c, s in rollouts]).reshape(-1, 3)
    success = np.array([s >= 0 for _, s in rollouts])
    return Constraints(counted[:, 0], counted[:, 1], counted[:, 2], success)


@lru_cache(maxsize=32)
def _trained_rollouts(train_config: config.TrainConfig):
    """Jitted ``params [S] -> (cells, steps)``: each seed's greedy rollout from the final
    task's start, the network queried at each step; one program a config (the grids of
    one report share it)."""
    env_params = config.env_params(train_config.env, train_config.stages[-1])
    trainer = train.make_train(train_config)

    def one(params):
        policy = lambda c: evaluate.greedy_action(trainer.network, params, c, env_params)
        path = optimal.rollout(policy, env_params.start, env_params, train_config.eval_horizon)
        return path.cells, path.steps

    return jax.jit(jax.vmap(one))


def arm_constraints(arm: results.ArmData, directory) -> tuple[Constraints, Constraints]:
    """Constraint counts of the arm's trained greedy policies `[S]` (the network queried
    at each step, so penalty mode may leave the map) and of the exact optimum `[1]`, from
    the final task's start."""
    train_config = arm.config
    env_params = config.env_params(train_config.env, train_config.stages[-1])
    trained = results.load_params(directory, arm)  # checked against the arm's network
    cells, steps = _trained_rollouts(train_config)(trained)
    learned = _counts(list(zip(np.asarray(cells), np.asarray(steps), strict=True)), env_params)
    best = optimal.greedy_rollout(results.exact_solution(train_config).q, env_params)
    exact = _counts([(np.asarray(best.cells), int(best.steps))], env_params)
    return learned, exact


def constraint_counts(res: results.Results) -> dict[str, tuple[Constraints, Constraints]]:
    """``arm_constraints`` of every arm with seeds, by arm key."""
    return {
        key: arm_constraints(arm, res.directory)
        for key, arm in res.arms.items()
        if len(arm.seeds) > 0
    }
