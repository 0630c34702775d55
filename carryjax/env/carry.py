"""The two-robot carry environment, as pure functions (gymnax 1.0 signature).

Two robots on a lattice carry one object to a target while staying close to each other
and away from two obstacles (paper Sec. II and IV; every rule and number in ``docs/task.md``).

Positions live on the lattice: robot ``i`` is at integer cell ``cells[i] = (cx, cy)`` and
at position ``cell * cells[i]`` in map units. Every geometric test (reach, separation,
collision, bounds) is done exactly on integers: distances are compared squared, in cell
units, against integer thresholds computed once from the radii with exact rationals.
The midpoint of the two robots may fall on a half cell, so reach is tested on the doubled
midpoint ``c1 + c2`` against the doubled target ``2 * target``.

    params = env.EnvParams.create(task="easy")
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

``EnvParams`` is passed, never stored, so a curriculum is just another ``EnvParams``.
The defaults live once, in ``EnvConfig`` (map units), the named tasks in ``TASKS`` (both
from ``carryjax.env.tasks``); ``check_start`` and ``valid_start`` say whether a start makes
sense. A carry that can fail (``fail``, off for the paper's tasks) ends in a drop, reward
``-failure_penalty``, when the robots part, one touches an obstacle, or the object (the
segment between them, ``object_radius`` thick) passes over one. With a start table
``reset`` draws the start; a fixed start draws nothing.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.experimental import checkify

import carryjax.env.rng as rng
import carryjax.env.tasks as tasks
from carryjax.env.tasks import TASKS, EnvConfig

# Moves in cell units, paper order: UP, DOWN, LEFT, RIGHT, STOP.
# numpy, not jnp: importing carryjax must not start a JAX backend before XLA_FLAGS is set.
MOVES = np.array([[0, 1], [0, -1], [-1, 0], [1, 0], [0, 0]], dtype=np.int32)  # (5, 2)
MOVE_NAMES = ("UP", "DOWN", "LEFT", "RIGHT", "STOP")
N_MOVES = 5
ACTION_SETS = ("joint", "reduced")
BOUNDS = ("clamp", "penalty")


def num_actions(action_set: str) -> int:
    """25 joint actions (``5 * a1 + a2``) or 10 reduced ones (one robot moves a step)."""
    return N_MOVES * N_MOVES if action_set == "joint" else 2 * N_MOVES


@struct.dataclass
class EnvParams:
    """Everything that defines the task, in lattice units. Build it with
    ``EnvParams.create`` or ``EnvParams.from_config``: the defaults live in ``EnvConfig``.

    Static fields (``pytree_node=False``) change the program's shape; every other field
    is a traced leaf, so it can vary across a vmapped grid of runs.
    """

    # static: lattice shape and modes
    nx: int = struct.field(pytree_node=False)  # cells along x
    ny: int = struct.field(pytree_node=False)  # cells along y
    bounds: str = struct.field(pytree_node=False)  # "clamp" | "penalty"
    action_set: str = struct.field(pytree_node=False)  # "joint" | "reduced"
    scale_obs: bool = struct.field(pytree_node=False)  # positions / map size
    # traced: geometry in cell units
    cell: jax.Array | float  # () map units per cell
    width: jax.Array | float  # () map units
    height: jax.Array | float  # () map units
    target: jax.Array  # (2,) int32 cells
    obstacles: jax.Array  # (K, 2) int32 cells
    start: jax.Array  # (2, 2) int32 cells [robot, (x, y)]
    reach_q: jax.Array | int  # () |c1 + c2 - 2 target|^2 <= reach_q: success
    sep_q: jax.Array | int  # () |c1 - c2|^2 > sep_q: separation penalty
    obstacle_q: jax.Array | int  # () |c_i - o_j|^2 <= obstacle_q: obstacle penalty
    reach_radius: jax.Array | float  # () map units, clips the shaping potential
    # traced: rewards
    success_reward: jax.Array | float
    shaping_scale: jax.Array | float
    separation_scale: jax.Array | float
    obstacle_penalty: jax.Array | float
    out_of_map_penalty: jax.Array | float
    # traced: dynamics and episode
    slip: jax.Array | float  # () probability the executed action is uniform
    discount: jax.Array | float
    max_steps: jax.Array | int
    fail: bool = struct.field(pytree_node=False, default=False)  # static: a carry that can fail
    failure_penalty: jax.Array | float = 100.0
    object_num: jax.Array | int = 1  # ((obstacle_radius + object_radius) / cell)^2 = num / den
    object_den: jax.Array | int = 1
    start_table: jax.Array | None = None  # (M,) int32 flat lattice indices; None: fixed start
    n_start_table: jax.Array | int | None = None  # () reset draws from the first n entries

    @property
    def n_actions(self) -> int:
        return num_actions(self.action_set)

    @property
    def lattice_shape(self) -> tuple[int, int, int, int]:
        """Shape of a value table over clamped states, ``[cx1, cy1, cx2, cy2]``."""
        return (self.nx, self.ny, self.nx, self.ny)

    @classmethod
    def create(
        cls,
        task: str | None = None,
        *,
        start: Sequence[Sequence[float]] | None = None,
        max_steps: int | None = None,
        **fields: Any,
    ) -> EnvParams:
        """Parameters of a named task with ``EnvConfig`` fields overridden.

        Args:
          task: a name in ``TASKS`` (default "easy") fills ``start``, ``max_steps`` and
            its ``EnvConfig`` overrides; an explicit argument wins over the task's. The
            start is fixed: ``optimal.with_starts`` adds a task's start distribution.
          start: ``((x1, y1), (x2, y2))`` robot positions in map units, on the lattice.
          **fields: ``EnvConfig`` fields (map units; see docs/task.md), e.g. ``slip=0.1``.

        Raises:
          TypeError: a field is not one of ``EnvConfig``'s.
          ValueError: as ``from_config``, or the task is unknown.
        """
        if task is not None and task not in TASKS:
            raise ValueError(f"task={task!r} is unknown; choose one of {sorted(TASKS)}")
        named = TASKS[task or "easy"]
        config = dataclasses.replace(named.config(), **fields)
        return cls.from_config(
            config,
            named.start if start is None else start,
            named.max_steps if max_steps is None else max_steps,
        )

    @classmethod
    def from_config(
        cls, config: EnvConfig, start: Sequence[Sequence[float]], max_steps: int
    ) -> EnvParams:
        """Lattice parameters from map-unit ``config``, a start and a step limit.

        Args:
          config: geometry, rewards and modes in map units.
          start: ``((x1, y1), (x2, y2))`` robot positions in map units, on the lattice.
          max_steps: the episode's step limit, ``>= 1``.

        Raises:
          ValueError: a mode is unknown, a position is off the lattice or the map, or a
            size is not positive; the message starts with the argument's name.
        """
        c = config
        if c.bounds not in BOUNDS:
            raise ValueError(f"bounds={c.bounds!r} is unknown; choose one of {BOUNDS}")
        if c.action_set not in ACTION_SETS:
            raise ValueError(f"action_set={c.action_set!r} is unknown; choose one of {ACTION_SETS}")
        for name, value in (("width", c.width), ("height", c.height), ("cell", c.cell)):
            if not value > 0:
                raise ValueError(f"{name}={value} must be > 0")
        if not 0.0 <= c.slip <= 1.0:
            raise ValueError(f"slip={c.slip} must be in [0, 1]")
        if not 0.0 <= c.discount < 1.0:
            raise ValueError(f"discount={c.discount} must be in [0, 1)")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps={max_steps} must be >= 1")
        nx = tasks.lattice_index(c.width, c.cell, "width") + 1
        ny = tasks.lattice_index(c.height, c.cell, "height") + 1

        def to_cell(point: Sequence[float], what: str) -> list[int]:
            if len(point) != 2:
                raise ValueError(f"{what}={tuple(point)} must be an (x, y) pair")
            cx = tasks.lattice_index(point[0], c.cell, f"{what}.x")
            cy = tasks.lattice_index(point[1], c.cell, f"{what}.y")
            if not (0 <= cx < nx and 0 <= cy < ny):
                raise ValueError(f"{what}={tuple(point)} is off the {c.width}x{c.height} map")
            return [cx, cy]

        if len(start) != 2:
            raise ValueError(f"start={start} must hold two robots' (x, y)")
        if len(c.obstacles) < 1:
            raise ValueError("obstacles must hold at least one (x, y)")
        reach2 = tasks.object_reach2(c, nx, ny)
        return cls(
            nx=nx,
            ny=ny,
            bounds=c.bounds,
            action_set=c.action_set,
            scale_obs=bool(c.scale_obs),
            cell=float(c.cell),
            width=float(c.width),
            height=float(c.height),
            target=jnp.array(to_cell(c.target, "target"), jnp.int32),
            obstacles=jnp.array(
                [to_cell(o, f"obstacles[{i}]") for i, o in enumerate(c.obstacles)], jnp.int32
            ),
            start=jnp.array([to_cell(s, f"start[{i}]") for i, s in enumerate(start)], jnp.int32),
            reach_q=tasks.squared_threshold(c.reach_radius, c.cell, scale=2),
            sep_q=tasks.squared_threshold(c.max_separation, c.cell),
            obstacle_q=tasks.squared_threshold(c.obstacle_radius, c.cell),
            reach_radius=float(c.reach_radius),
            success_reward=float(c.success_reward),
            shaping_scale=float(c.shaping_scale),
            separation_scale=float(c.separation_scale),
            obstacle_penalty=float(c.obstacle_penalty),
            out_of_map_penalty=float(c.out_of_map_penalty),
            slip=float(c.slip),
            discount=float(c.discount),
            max_steps=int(max_steps),
            fail=bool(c.fail),
            failure_penalty=float(c.failure_penalty),
            object_num=reach2.numerator,
            object_den=reach2.denominator,
        )


@struct.dataclass
class EnvState:
    cells: jax.Array  # (2, 2) int32 [robot, (x, y)] lattice cells
    time: jax.Array  # () int32 steps taken in this episode


# ---------------------------------------------------------------------------- moves


def action_moves(action: jax.Array, action_set: str) -> jax.Array:
    """The two robots' moves for an action index.

    Args:
      action: `[]` int, in ``[0, n_actions)``.
      action_set: "joint" (``a = 5 * a1 + a2``) or "reduced" (``a < 5`` moves robot 1 by
        ``a``, otherwise robot 2 by ``a - 5``; the other robot stops).

    Returns:
      `[2]` int32 move indices into ``MOVES`` for robot 1 and robot 2.
    """
    action = jnp.asarray(action, jnp.int32)
    if action_set == "joint":
        return jnp.stack([action // N_MOVES, action % N_MOVES])
    stop = N_MOVES - 1
    first = action < N_MOVES
    return jnp.stack([jnp.where(first, action, stop), jnp.where(first, stop, action - N_MOVES)])


def _clip_box(params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """Inclusive cell bounds `[2]` (lo, hi) per axis: the map, or the penalty world box."""
    hi_map = jnp.array([params.nx - 1, params.ny - 1], jnp.int32)
    if params.bounds == "clamp":
        return jnp.zeros(2, jnp.int32), hi_map
    return -hi_map, 2 * hi_map


def on_map(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[2]` bool: each robot inside the map."""
    hi = jnp.array([params.nx - 1, params.ny - 1], jnp.int32)
    return jnp.all((cells >= 0) & (cells <= hi), axis=-1)


# -------------------------------------------------------------------------- geometry


def _target_dist2(cells: jax.Array, params: EnvParams) -> jax.Array:
    """Squared distance of the doubled midpoint to the doubled target, in cells^2."""
    delta = cells[0] + cells[1] - 2 * params.target
    return jnp.sum(delta * delta)


def _separation2(cells: jax.Array) -> jax.Array:
    delta = cells[0] - cells[1]
    return jnp.sum(delta * delta)


def is_success(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: the robots' midpoint is within the reach radius of the target."""
    return _target_dist2(cells, params) <= params.reach_q


def _target_distance(cells: jax.Array, params: EnvParams) -> jax.Array:
    """Distance in map units from the midpoint to the target (float, for shaping only)."""
    return 0.5 * params.cell * jnp.sqrt(_target_dist2(cells, params).astype(jnp.float32))


def _shaping(cells: jax.Array, next_cells: jax.Array, params: EnvParams) -> jax.Array:
    potential = lambda c: 1.0 / jnp.maximum(_target_distance(c, params), params.reach_radius)
    return params.shaping_scale * (potential(next_cells) - potential(cells))


def beyond_separation(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: the robots are farther apart than the separation limit."""
    return _separation2(cells) > params.sep_q


def _separation_penalty(next_cells: jax.Array, params: EnvParams) -> jax.Array:
    sep2 = _separation2(next_cells)
    separation = params.cell * jnp.sqrt(sep2.astype(jnp.float32))
    return jnp.where(
        beyond_separation(next_cells, params), -params.separation_scale * separation, 0.0
    )


def on_obstacle(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: some robot is within the obstacle radius of some obstacle."""
    delta = cells[:, None, :] - params.obstacles[None, :, :]  # (2, K, 2)
    return jnp.any(jnp.sum(delta * delta, axis=-1) <= params.obstacle_q)


def object_over_obstacle(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: the carried object (the segment between the robots, ``object_radius``
    thick) overlaps some obstacle's disc, exactly on integers. The squared distance of
    obstacle ``o`` to the segment ``c1 + t (c2 - c1)``, ``t in [0, 1]``, is
    ``|w|^2 - (w.d)^2 / |d|^2`` (``w = o - c1``, ``d = c2 - c1``) where the foot of the
    perpendicular lies on it, else the nearer end's; each is compared with ``num / den``
    after multiplying through by ``den * |d|^2``.
    """
    c1, c2 = cells[0], cells[1]
    d = c2 - c1  # (2,)
    w = params.obstacles - c1  # (K, 2)
    dd = jnp.sum(d * d)
    wd = w @ d  # (K,)
    w2 = jnp.sum(w * w, axis=-1)
    v = params.obstacles - c2
    v2 = jnp.sum(v * v, axis=-1)
    num, den = params.object_num, params.object_den
    near_end = jnp.where(wd <= 0, w2, v2) * den <= num
    inside = (wd > 0) & (wd < dd) & ((w2 * dd - wd * wd) * den <= num * dd)
    return jnp.any(near_end | inside)


def is_failure(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: with ``params.fail``, the object drops at ``cells``: beyond the
    separation limit, a robot on an obstacle, or the object over one (else False)."""
    if not params.fail:
        return jnp.zeros((), jnp.bool_)
    # A robot on an obstacle puts the object's end over it too; named for the reader.
    return (
        beyond_separation(cells, params)
        | on_obstacle(cells, params)
        | object_over_obstacle(cells, params)
    )


def is_terminal(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: an episode ends at ``cells`` (a success, or a failure when the carry can
    fail); the solver gives these states the value 0."""
    if not params.fail:
        return is_success(cells, params)
    return is_success(cells, params) | is_failure(cells, params)


def _obstacle_penalty(next_cells: jax.Array, params: EnvParams) -> jax.Array:
    return jnp.where(on_obstacle(next_cells, params), -params.obstacle_penalty, 0.0)


def _out_of_map_penalty(next_cells: jax.Array, params: EnvParams) -> jax.Array:
    if params.bounds == "clamp":
        return jnp.zeros((), jnp.float32)
    off = ~jnp.all(on_map(next_cells, params))
    return jnp.where(off, -params.out_of_map_penalty, 0.0)


def reward_terms(cells: jax.Array, next_cells: jax.Array, params: EnvParams) -> dict:
    """The reward's parts for a move ``cells -> next_cells`` (all `[]` float32).

    On success the reward is exactly ``success_reward`` and nothing else, so the other
    terms are reported as computed but ``reward`` ignores them; on a failure (with
    ``params.fail``; it wins over a success) the reward is exactly ``-failure_penalty``.
    """
    terms = {
        "shaping": _shaping(cells, next_cells, params),
        "separation": _separation_penalty(next_cells, params),
        "obstacle": _obstacle_penalty(next_cells, params),
        "out_of_map": _out_of_map_penalty(next_cells, params),
    }
    success = is_success(next_cells, params)
    shaped = terms["shaping"] + terms["separation"] + terms["obstacle"] + terms["out_of_map"]
    terms["success"] = success
    terms["reward"] = jnp.where(success, params.success_reward, shaped).astype(jnp.float32)
    if params.fail:
        failure = is_failure(next_cells, params)
        terms["failure"] = failure
        terms["success"] = success & ~failure
        terms["reward"] = jnp.where(failure, -params.failure_penalty, terms["reward"]).astype(
            jnp.float32
        )
    return terms


def transition(
    cells: jax.Array, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The deterministic part of a step: executed action -> next cells, reward, success.

    Shared by ``step`` and the exact solver, so the two agree to the last bit.

    Args:
      cells: `[2, 2]` int32 lattice cells.
      action: `[]` int executed action index, in ``[0, params.n_actions)``; not checked
        (an index out of range moves as ``step`` says).

    Returns:
      next_cells `[2, 2]` int32, reward `[]` float32, terminated `[]` bool (a success,
      or with ``params.fail`` a failure: tell them apart with ``is_failure``).
    """
    chex.assert_shape(cells, (2, 2))
    moves = jnp.asarray(MOVES)[action_moves(action, params.action_set)]  # (2, 2)
    lo, hi = _clip_box(params)
    next_cells = jnp.clip(cells + moves, lo, hi)
    terms = reward_terms(cells, next_cells, params)
    if params.fail:
        return next_cells, terms["reward"], terms["success"] | terms["failure"]
    return next_cells, terms["reward"], terms["success"]


# ---------------------------------------------------------------------- start checks


def valid_start(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[]` bool: whether ``cells`` count as a start when a policy is measured from every
    state: no robot on an obstacle, within the separation limit, not already a success,
    and (when the carry can fail) the object not over an obstacle.

    Args:
      cells: `[2, 2]` int32 lattice cells (vmap it over a batch).
    """
    valid = ~on_obstacle(cells, params) & ~beyond_separation(cells, params)
    valid = valid & ~is_success(cells, params)
    if params.fail:  # nor a failure: the object over an obstacle
        return valid & ~object_over_obstacle(cells, params)
    return valid


def steps_to_reach(params: EnvParams) -> int:
    """A lower bound on the steps from ``params.start`` to a success (host, exact).

    A step moves each robot by at most one cell (L1), so the doubled midpoint
    ``c1 + c2`` by at most 2 with joint actions and 1 with reduced ones (one robot
    moves), and a success needs ``|c1 + c2 - 2 target|^2 <= reach_q``. The bound ignores
    obstacles and separation: they are penalties, not walls, unless the carry can fail
    (``params.fail``), where touching them ends the episode in a drop and the shortest
    success may take longer. A step limit shorter than this bound makes every episode
    end without a success.
    """
    r = math.isqrt(int(params.reach_q))
    ux, uy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    inside = ux**2 + uy**2 <= int(params.reach_q)
    offset = np.asarray(params.start).sum(0) - 2 * np.asarray(params.target)
    l1 = np.abs(offset[0] - ux) + np.abs(offset[1] - uy)
    per_step = 2 if params.action_set == "joint" else 1
    return int(-(-int(l1[inside].min()) // per_step))


def target_reachable(params: EnvParams) -> bool:
    """Whether some on-map midpoint lies within the reach radius of the target (host)."""
    # Doubled midpoints c1 + c2 cover every integer in [0, 2(n-1)] per axis.
    sx = np.arange(2 * params.nx - 1) - 2 * int(params.target[0])
    sy = np.arange(2 * params.ny - 1) - 2 * int(params.target[1])
    return bool((sx[:, None] ** 2 + sy[None, :] ** 2 <= int(params.reach_q)).any())


def check_start(params: EnvParams) -> None:
    """Raise ``ValueError`` when an episode from ``params.start`` is degenerate or can
    never succeed within ``params.max_steps`` (host; ``EnvParams.create`` does not call it).

    The message starts with the field it is about (``start``, ``target`` or
    ``max_steps``) and a colon, and names other fields by their ``EnvParams.create`` names.
    """
    start = jnp.asarray(params.start, jnp.int32)
    if bool(on_obstacle(start, params)):
        raise ValueError("start: a robot starts on an obstacle")
    if bool(is_success(start, params)):
        raise ValueError("start: already within reach_radius of target")
    if not target_reachable(params):
        raise ValueError("target: no pair of on-map cells puts the robots' midpoint in reach")
    steps = steps_to_reach(params)
    if steps > int(params.max_steps):
        raise ValueError(
            f"max_steps: {int(params.max_steps)} steps cannot reach target from start "
            f"(at least {steps} needed)"
        )


# ----------------------------------------------------------------------- observation


def observation(cells: jax.Array, params: EnvParams) -> jax.Array:
    """`[2 (3 + K)]` float32 for ``K`` obstacles (10 with two), in the paper's order
    ``[x1, y1, x2, y2, x_target, y_target, x_obs1, y_obs1, x_obs2, y_obs2, ...]``.

    Positions in map units, each x divided by the width and each y by the height when
    ``params.scale_obs`` (the paper feeds raw positions: ``scale_obs=False``).
    """
    points = jnp.concatenate([cells, params.target[None], params.obstacles], axis=0)
    xy = params.cell * points.astype(jnp.float32)  # (2 + 1 + K, 2)
    if params.scale_obs:
        # A multiply by the reciprocal, written out: XLA rewrites ``xy / broadcast(d)``
        # into this in some programs and not others (e.g. after sharding), which would
        # change a run's last bits with the device layout.
        xy = xy * (1.0 / jnp.array([params.width, params.height], jnp.float32))
    return xy.reshape(-1)


def observation_size(params: EnvParams) -> int:
    return 2 * (3 + params.obstacles.shape[-2])


# ------------------------------------------------------------------------- interface


def cells_of_index(index: jax.Array, params: EnvParams) -> jax.Array:
    """`[..., 2, 2]` int32 cells of flat lattice indices `[...]` (``lattice_shape`` order,
    the inverse of ``optimal.state_index``)."""
    index = jnp.asarray(index, jnp.int32)
    coords = jnp.unravel_index(index, params.lattice_shape)  # cx1, cy1, cx2, cy2
    return jnp.stack(coords, -1).reshape(*index.shape, 2, 2).astype(jnp.int32)


def reset(key: chex.PRNGKey, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """Start an episode: at the fixed start cells, or drawn from the start distribution.

    Args:
      key: draws the start uniformly from ``start_table[:n_start_table]``; unused
        (nothing is drawn) for a fixed start.

    Returns:
      obs `[2 (3 + K)]` float32 and the initial ``EnvState``.
    """
    if params.start_table is None:
        del key
        cells = jnp.asarray(params.start, jnp.int32)
    else:
        i = jax.random.randint(key, (), 0, params.n_start_table)
        cells = cells_of_index(params.start_table[i], params)
    state = EnvState(cells=cells, time=jnp.zeros((), jnp.int32))
    return observation(state.cells, params), state


def _executed_action(key: chex.PRNGKey, action: jax.Array, params: EnvParams) -> jax.Array:
    """With probability ``slip`` the action is replaced by a uniform one (paper's noise).
    One ``jax.random.bits`` call draws the three words it needs. Not ``carryjax.env.rng``:
    the environment is also stepped over thousands of episodes at once, and there XLA
    would compute a straight-line hash again in each fused consumer of the words, where
    JAX's own threefry loop computes them once."""
    words = jax.random.bits(key, (3,), jnp.uint32)
    return rng.replace_uniformly(words, params.slip, action, params.n_actions)


def step(
    key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """One step, no reset.

    Args:
      key: PRNG key for slip noise.
      state: current ``EnvState``.
      action: `[]` int in ``[0, params.n_actions)``. Nothing checks it (a traced value
        cannot be checked for free): an index out of range is not an error but another
        move, the move index wrapped once (+5) if negative and clamped to 0..4 (joint 25:
        robot 1 STOP, robot 2 UP; joint 99 and -1: both STOP; reduced >= 10: both STOP;
        docs/task.md, "What may surprise you" (f)), a float is truncated and ``True`` is 1.
        ``checked_step`` is this step with the action checked, for debugging.

    Returns:
      obs `[2 (3 + K)]` float32, next state, reward `[]` float32, terminated `[]` bool,
      truncated `[]` bool (step limit reached without termination), info with
      ``discount`` `[]` (0 on termination, else ``params.discount``) and, when the carry
      can fail, ``failure`` `[]` bool (the termination was a drop).
    """
    executed = _executed_action(key, action, params)
    next_cells, reward, terminated = transition(state.cells, executed, params)
    time = state.time + 1
    truncated = (time >= params.max_steps) & ~terminated
    next_state = EnvState(cells=next_cells, time=time)
    info = {
        "discount": jnp.where(terminated, 0.0, params.discount).astype(jnp.float32),
        "executed_action": executed,
    }
    if params.fail:
        info["failure"] = is_failure(next_cells, params)
    return observation(next_cells, params), next_state, reward, terminated, truncated, info


def step_autoreset(
    key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """``step``, then a reset when the episode ended, for training loops.

    The action is not checked, as in ``step`` (``checked_step_autoreset`` checks it).

    The returned ``obs`` and ``state`` start the next episode when the step terminated or
    truncated; the step's own outcome stays in ``info["final_obs"]`` `[2 (3 + K)]` and
    ``info["final_state"]``, which a replay buffer needs.
    """
    # A fixed start draws nothing, so the step's key serves both; a drawn start splits it.
    step_key = reset_key = key
    if params.start_table is not None:
        step_key, reset_key = jax.random.split(key)
    obs, next_state, reward, terminated, truncated, info = step(step_key, state, action, params)
    reset_obs, reset_state = reset(reset_key, params)
    done = terminated | truncated
    info = {**info, "final_obs": obs, "final_state": next_state}
    obs = jnp.where(done, reset_obs, obs)
    next_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
    return obs, next_state, reward, terminated, truncated, info


# --------------------------------------------------------------------- checked steps


def check_action(action: jax.Array, params: EnvParams | int, agent: str | None = None) -> None:
    """Check that ``action`` is one of ``params``' actions, inside a function ``checked``
    (or ``checkify.checkify``) runs: the debugging mode of ``checked_step``.

    The dtype and shape are checked as the function is traced (an integer `[]`, not a
    bool); the value, a traced one, with ``jax.experimental.checkify.check``, which fails
    "action 99 is not in Discrete(25): expected an integer in [0, 25)" (the words of the
    numpy adapters' ``carryjax.compat.check_action``). Outside ``checkify`` the value
    check cannot run: under ``jit`` JAX refuses it ("Cannot abstractly evaluate a
    checkify.check which was not functionalized").

    Args:
      action: `[]` the action.
      params: the task (its action set has ``params.n_actions``), or the number of
        actions itself (``N_MOVES`` for one robot's move).
      agent: named in the message, "action 7 for robot_1 is not in Discrete(5): ...".

    Raises:
      ValueError: the action is not an integer `[]` (as the function is traced).
    """
    n = params if isinstance(params, int) else params.n_actions
    what = "action" if agent is None else f"action for {agent}"
    space = f"Discrete({n}): expected an integer in [0, {n})"
    dtype, shape = jnp.result_type(action), jnp.shape(action)
    if not jnp.issubdtype(dtype, jnp.integer):  # bool is not an integer dtype
        raise ValueError(f"{what} of dtype {dtype} is not in {space}")
    if shape != ():
        raise ValueError(
            f"{what} of shape {shape} is not in {space} (one `[]` action: vmap over a batch)"
        )
    action = jnp.asarray(action)
    shown = "action {a}" if agent is None else f"action {{a}} for {agent}"
    checkify.check((action >= 0) & (action < n), f"{shown} is not in {space}", a=action)


def checked(fn: Callable) -> Callable:
    """``fn``, whose body checks (``check_action``, or any ``checkify.check``), made to
    raise when a check fails: jitted and functionalized by ``jax.experimental.checkify``.

    The same arguments and results as ``fn``. Called from Python, a failed check raises
    ``checkify.JaxRuntimeError`` (a ``ValueError``) with the check's message. Called inside
    a traced function (your ``jit``, ``scan``, ``vmap``), the error is handed to the
    enclosing ``checkify.checkify``, which you add::

        err, out = checkify.checkify(jax.jit(rollout))(key)
        err.throw()

    Why checkify (not ``chex.chexify``): the error comes from the call with the bad
    action (chexify's default waits and raises at a later call), and it travels out of a
    user's own ``jit``/``scan``/``vmap`` as a value.
    """
    compiled = jax.jit(checkify.checkify(fn, errors=checkify.user_checks))

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        error, out = compiled(*args, **kwargs)
        checkify.check_error(error)  # raises here, or hands it to an enclosing checkify
        return out

    return run


@checked
def checked_step(
    key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """``step`` with the action checked, for debugging: a valid action gives ``step``'s
    results; an action out of range raises ``checkify.JaxRuntimeError`` (a
    ``ValueError``), "action 99 is not in Discrete(25): expected an integer in [0, 25)
    (`check` failed)", and a float or bool action ``ValueError`` as it is traced. Jitted
    (``checked``); inside your own ``jit`` or ``scan``, wrap that in
    ``checkify.checkify``. ``step`` itself stays unchecked, its program untouched."""
    check_action(action, params)
    return step(key, state, action, params)


@checked
def checked_step_autoreset(
    key: chex.PRNGKey, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
    """``step_autoreset`` with the action checked, as ``checked_step``."""
    check_action(action, params)
    return step_autoreset(key, state, action, params)


def make_task(name: str, **overrides: Any) -> EnvParams:
    """The named task (``TASKS``) with optional ``EnvParams.create`` overrides; the start
    is the task's fixed one (``optimal.with_starts`` adds its start distribution)."""
    return EnvParams.create(task=name, **overrides)
