"""Greedy paths from the hard start: of the trained and untrained networks, and of the
exact optimum (JAX inference over a sweep's saved weights).

``compute_paths(load_results(runs/paper))`` picks the headline arm, tabulates each seed's
network Q over every lattice state, and follows the greedy action from the hard start,
for the untrained weights (re-created from the seed) and the trained ones
(``params.npz``), and for the exact Q of value iteration.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np
from flax import traverse_util

from carryjax import config, env, io, optimal, results, runspec, train

PATH_SEEDS = 3  # seeds drawn in the path figures


class Path2D(NamedTuple):
    cells: np.ndarray  # (T + 1, 2, 2) int cells until success or the first repeated state
    steps: int  # steps to success, -1 if the greedy policy never gets there
    loops: bool  # the policy revisits a state (a deterministic greedy policy then cycles)
    discounted_return: float  # of the whole rollout (``horizon`` steps at most)


def greedy_path(q_table, env_params, horizon: int) -> Path2D:
    """Greedy path of a Q table `[nx, ny, nx, ny, A]` from ``env_params.start``."""
    rollout = optimal.greedy_rollout(q_table, env_params, horizon=horizon)
    cells = np.asarray(rollout.cells)
    steps = int(rollout.steps)
    ret = float(rollout.discounted_return)
    if steps >= 0:
        return Path2D(cells[: steps + 1], steps, False, ret)
    seen: set[bytes] = set()
    for t, c in enumerate(cells):
        if c.tobytes() in seen:
            return Path2D(cells[: t + 1], -1, True, ret)
        seen.add(c.tobytes())
    return Path2D(cells, -1, False, ret)


def network_q_table(trainer, env_params) -> Callable[[Any], Any]:
    """Jitted ``params -> Q`` of the trainer's network over every clamped lattice state,
    `[nx, ny, nx, ny, A]`."""
    obs = jax.vmap(env.observation, (0, None))(optimal.all_cells(env_params), env_params)

    @jax.jit
    def table(params):
        q = trainer.network.apply(params, obs)
        return q.reshape(env_params.lattice_shape + (q.shape[-1],))

    return table


def _path_arm(res: results.Results) -> results.ArmData | None:
    """The headline arm (combined, else curriculum, else any) with a hard stage, clamped
    bounds (the Q table covers the map only) and a usable seed."""
    usable = lambda a: (
        a is not None and len(a.seeds) > 0 and "hard" in a.stage_names
        and a.config.env.bounds == "clamp"
    )  # fmt: skip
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


def compute_paths(res: results.Results) -> PathSet | None:
    """Greedy paths from the hard start, before and after training, and the optimum."""
    arm = _path_arm(res)
    if arm is None:
        return None
    train_config = arm.config
    stage = arm.stage_index("hard")
    env_params = config.env_params(train_config.env, train_config.hard)
    trainer = train.make_train(train_config)
    spec = runspec.make_spec(train_config)
    q_table = network_q_table(trainer, env_params)
    # fit() keys run ``seed`` with PRNGKey(seed) and ``init`` splits it: the same weights.
    keys = jax.numpy.stack([jax.random.PRNGKey(int(seed)) for seed in arm.seeds])
    untrained = jax.jit(jax.vmap(lambda key: trainer.init(key, spec).params))(keys)
    flat = io.load_npz(res.directory / arm.key / "params.npz")
    trained = traverse_util.unflatten_dict({k: v[arm.kept] for k, v in flat.items()}, sep="/")
    horizon = train_config.eval_horizon
    n, drawn = len(arm.seeds), min(PATH_SEEDS, len(arm.seeds))
    pick = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    before = [greedy_path(q_table(pick(untrained, i)), env_params, horizon) for i in range(n)]
    after = [greedy_path(q_table(pick(trained, i)), env_params, horizon) for i in range(drawn)]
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
