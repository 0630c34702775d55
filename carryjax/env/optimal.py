"""Exact solution of the clamped carry MDP by value iteration over the whole lattice.

With the defaults the clamped state space is 15^4 = 50,625 states, small enough to
tabulate every (state, action) outcome once with ``env.transition`` (the same function
``env.step`` uses, so solver and environment agree to the last bit) and iterate

    Q(s, a) = (1 - slip) Q0(s, a) + slip * mean_b Q0(s, b),
    Q0(s, a) = r(s, a) + gamma * (1 - terminated(s, a)) * V(s'(s, a)),
    V(s) = max_a Q(s, a), and V(s) = 0 on terminal states,

until the Bellman residual ``max_s |V_new(s) - V(s)|`` falls below ``tol``. A terminal
state is a success, or, when the carry can fail (``params.fail``), a drop
(``env.is_terminal``); ``terminated(s, a)`` says the step ends in either, and a step
into a drop earns ``r = -failure_penalty``. Truncation is ignored: this is the
infinite-horizon discounted optimum.

    sol = optimal.solution(params)  # solve, cached per geometry
    path = optimal.greedy_rollout(sol.q, params)  # a Rollout: cells, actions, steps, ...
    path = optimal.rollout(policy, start, params, horizon)  # any policy(cells) -> action
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from carryjax import env
from carryjax.env import tasks


class Solution(NamedTuple):
    v: jax.Array  # (nx, ny, nx, ny) float32 V*, indexed [cx1, cy1, cx2, cy2]
    q: jax.Array  # (nx, ny, nx, ny, A) float32 Q*, action axis last
    residual: jax.Array  # () float32 final Bellman residual max |V_new - V|
    iterations: jax.Array  # () int32 sweeps done


class Rollout(NamedTuple):
    cells: jax.Array  # (T + 1, 2, 2) int32 path, padded with the final cells
    actions: jax.Array  # (T,) int32 the policy's actions, -1 after the end
    rewards: jax.Array  # (T,) float32, 0 after the end
    steps: jax.Array  # () int32 steps to success, -1 after a drop or if not reached within T
    discounted_return: jax.Array  # () float32

    @property
    def success(self) -> jax.Array:
        """`[]` bool: the rollout reached a success within its horizon."""
        return self.steps >= 0


def all_cells(params: env.EnvParams) -> jax.Array:
    """`[S, 2, 2]` int32 cells of every clamped lattice state, in ``lattice_shape`` order."""
    axes = [jnp.arange(n, dtype=jnp.int32) for n in params.lattice_shape]
    grid = jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)  # (nx, ny, nx, ny, 4)
    return grid.reshape(-1, 2, 2)


def state_index(cells: jax.Array, params: env.EnvParams) -> jax.Array:
    """Flat index into a ``lattice_shape`` table for `[..., 2, 2]` cells (on the map)."""
    nx, ny = params.nx, params.ny
    c = cells.astype(jnp.int32)
    return ((c[..., 0, 0] * ny + c[..., 0, 1]) * nx + c[..., 1, 0]) * ny + c[..., 1, 1]


def lookup(table: jax.Array, cells: jax.Array, params: env.EnvParams) -> jax.Array:
    """``table[cx1, cy1, cx2, cy2]`` for `[..., 2, 2]` cells; NaN where a robot is off the map.

    Args:
      table: `[nx, ny, nx, ny, ...]` values over clamped states.
      cells: `[..., 2, 2]` int cells (penalty-mode cells may be off the map).
    """
    on_map = jnp.all(env.on_map(cells, params), axis=-1)
    hi = jnp.array([params.nx - 1, params.ny - 1], jnp.int32)
    flat = table.reshape((-1,) + table.shape[4:])
    values = flat[state_index(jnp.clip(cells, 0, hi), params)]
    mask = on_map.reshape(on_map.shape + (1,) * (values.ndim - on_map.ndim))
    return jnp.where(mask, values, jnp.nan)


def _tabulate(params: env.EnvParams) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Every (state, action) outcome: next index, reward, terminated `[S, A]` (a success,
    or a drop when the carry can fail); terminal `[S]` (``env.is_terminal``).

    Tabulated one block of ``ny * nx * ny`` states (one ``cx1``) at a time, so that the
    intermediates of ``env.transition`` (e.g. every robot against every obstacle) never
    exist for all states at once: 29 x 29 cells are 707,281 states x 25 actions.
    """
    actions = jnp.arange(params.n_actions)
    outcome = jax.vmap(jax.vmap(env.transition, (None, 0, None)), (0, None, None))

    def block(cells: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        next_cells, reward, terminated = outcome(cells, actions, params)  # (B, A, ...)
        terminal = jax.vmap(env.is_terminal, (0, None))(cells, params)
        return state_index(next_cells, params), reward, terminated, terminal

    blocks = all_cells(params).reshape(params.nx, -1, 2, 2)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), jax.lax.map(block, blocks))


def _clamped(params: env.EnvParams) -> env.EnvParams:
    """The solver works on the clamped lattice (see ``solve``)."""
    return params if params.bounds == "clamp" else params.replace(bounds="clamp")


@partial(jax.jit, static_argnames=("max_iters",))
def _solve(params: env.EnvParams, tol: jax.Array, max_iters: int) -> Solution:
    next_idx, reward, terminated, terminal = _tabulate(params)
    continues = params.discount * (1.0 - terminated.astype(jnp.float32))  # (S, A)

    def q_of(v: jax.Array) -> jax.Array:
        q0 = reward + continues * v[next_idx]
        q = (1.0 - params.slip) * q0 + params.slip * q0.mean(axis=-1, keepdims=True)
        return jnp.where(terminal[:, None], 0.0, q)

    def body(carry):
        v, _, it = carry
        v_new = q_of(v).max(axis=-1)
        return v_new, jnp.max(jnp.abs(v_new - v)), it + 1

    def cond(carry):
        _, residual, it = carry
        return (residual > tol) & (it < max_iters)

    v0 = jnp.zeros(next_idx.shape[0], jnp.float32)
    v, residual, iterations = jax.lax.while_loop(cond, body, (v0, jnp.inf, jnp.int32(0)))
    shape = params.lattice_shape
    return Solution(
        v=v.reshape(shape),
        q=q_of(v).reshape(shape + (params.n_actions,)),
        residual=residual.astype(jnp.float32),
        iterations=iterations,
    )


def solve(params: env.EnvParams, tol: float = 1e-3, max_iters: int = 5_000) -> Solution:
    """Value iteration to a Bellman residual below ``tol`` (map reward units).

    The error of ``v`` against the true V* is at most ``residual * gamma / (1 - gamma)``
    (0.049 at the defaults). Penalty-mode parameters are solved on the clamped lattice:
    the penalty world box (43^4 states) is out of reach, and from an on-map start no
    optimal path leaves the map, so V* at the task's starts is the same.

    Args:
      params: environment parameters (either action set, any slip).
      tol: stop when ``max |V_new - V| <= tol``; float32 values near 1000 have a spacing
        of 6e-5, so tolerances below ~1e-4 may not be reachable.
      max_iters: hard cap on sweeps; check ``Solution.residual`` against ``tol``.
    """
    if not tol > 0:
        raise ValueError(f"tol={tol} must be > 0")
    return _solve(_clamped(params), jnp.float32(tol), int(max_iters))


_SOLUTIONS: dict[tuple, Solution] = {}


def _geometry_key(params: env.EnvParams, tol: float, max_iters: int) -> tuple:
    """What ``solve`` depends on: the clamped params' static fields but ``scale_obs``,
    and the bytes of every traced leaf but the start (and its table) and ``max_steps``."""
    key: list = [float(tol), int(max_iters)]
    for f in dataclasses.fields(params):
        if f.name in ("scale_obs", "start", "max_steps", "start_table", "n_start_table"):
            continue
        value = getattr(params, f.name)
        if f.metadata.get("pytree_node", True):
            a = np.asarray(value)
            value = (a.dtype.str, a.shape, a.tobytes())
        key.append((f.name, value))
    return tuple(key)


def solution(params: env.EnvParams, tol: float = 1e-3, max_iters: int = 5_000) -> Solution:
    """``solve(params, tol, max_iters)``, cached per geometry (host; not under ``jit``).

    Parameters that differ only in ``scale_obs``, ``start`` (or its distribution),
    ``max_steps`` or ``bounds`` (solved on the clamped lattice) share one ``Solution``:
    none of them changes V*, so many runs and stages share a solve, and every named task
    (``env.TASKS``) is solved once per process.
    """
    params = _clamped(params)
    key = _geometry_key(params, tol, max_iters)
    if key not in _SOLUTIONS:
        _SOLUTIONS[key] = solve(params.replace(scale_obs=True), tol, max_iters)
    return _SOLUTIONS[key]


def value_at_start(solution: Solution, params: env.EnvParams) -> jax.Array:
    """`[]` V* at the task's start cells."""
    return lookup(solution.v, jnp.asarray(params.start), _clamped(params))


def rollout(
    policy: Callable[[jax.Array], jax.Array],
    start: jax.Array,
    params: env.EnvParams,
    horizon: int,
) -> Rollout:
    """Follow ``policy`` deterministically (no slip) from ``start`` for ``horizon`` steps.

    Pure and traceable: jit or vmap it (over starts) in the caller. The path stops at the
    first termination (a success, or a failure when the carry can fail: then ``steps``
    stays -1); later steps repeat its cells, record action -1 and reward 0. The
    return is ``sum_t gamma^t r_t`` over the steps taken, in float32 with each product
    and each sum rounded (no fused multiply-add).

    Args:
      policy: `[2, 2]` int32 cells -> `[]` int32 action in ``[0, params.n_actions)``.
      start: `[2, 2]` int start cells.
      params: the environment; its bounds mode is used as given (clamp it for a table
        policy over the lattice).
      horizon: static number of steps.

    Returns:
      ``Rollout``; ``steps`` is 0 from a start that is already a success. A start that
      is already a drop is not taken as an end: the path goes on from it.
    """
    cells0 = jnp.asarray(start, jnp.int32)
    chex.assert_shape(cells0, (2, 2))

    def body(carry, _):
        cells, done, t, ret, disc, steps = carry
        action = policy(cells)
        next_cells, reward, terminated = env.transition(cells, action, params)
        success = terminated & ~env.is_failure(next_cells, params) if params.fail else terminated
        live = ~done
        new_cells = jnp.where(live, next_cells, cells)
        # The select between product and sum keeps XLA from fusing them into one
        # rounding (an FMA): each term is rounded to float32, then added.
        ret = ret + jnp.where(live, disc * reward, 0.0)
        reward = jnp.where(live, reward, 0.0)
        steps = jnp.where(live & success, t + 1, steps)
        carry = (new_cells, done | terminated, t + 1, ret, disc * params.discount, steps)
        return carry, (new_cells, jnp.where(live, action, -1), reward)

    done0 = env.is_success(cells0, params)
    init = (cells0, done0, jnp.int32(0), jnp.float32(0), jnp.float32(1), jnp.int32(-1))
    (_, _, _, ret, _, steps), (path, actions, rewards) = jax.lax.scan(
        body, init, None, length=horizon
    )
    steps = jnp.where(done0, 0, steps)
    return Rollout(
        cells=jnp.concatenate([cells0[None], path], axis=0),
        actions=actions,
        rewards=rewards,
        steps=steps,
        discounted_return=ret,
    )


@partial(jax.jit, static_argnames=("horizon",))
def greedy_rollout(
    q: jax.Array, params: env.EnvParams, start: jax.Array | None = None, horizon: int = 200
) -> Rollout:
    """``rollout`` of ``argmax_a q`` on the clamped lattice from ``start`` (no slip).

    Args:
      q: `[nx, ny, nx, ny, A]` action values, e.g. ``Solution.q``.
      start: `[2, 2]` start cells; the task's start by default.
    """
    params = _clamped(params)
    flat_q = q.reshape(-1, q.shape[-1])

    def policy(cells: jax.Array) -> jax.Array:
        return jnp.argmax(flat_q[state_index(cells, params)]).astype(jnp.int32)

    return rollout(policy, params.start if start is None else start, params, horizon)


def reaches(
    policy: Callable[[jax.Array], jax.Array],
    start: jax.Array,
    params: env.EnvParams,
    horizon: int,
) -> jax.Array:
    """`[]` bool: ``rollout(policy, start, params, horizon).success``, carrying only the
    cells (no path is kept), so that it vmaps over every start of a 29 x 29 lattice."""
    cells0 = jnp.asarray(start, jnp.int32)

    def body(carry, _):
        cells, done, success = carry
        next_cells, _, terminated = env.transition(cells, policy(cells), params)
        hit = terminated & ~env.is_failure(next_cells, params) if params.fail else terminated
        live = ~done
        carry = (jnp.where(live, next_cells, cells), done | terminated, success | (live & hit))
        return carry, None

    done0 = env.is_success(cells0, params)
    (_, _, success), _ = jax.lax.scan(body, (cells0, done0, done0), None, length=horizon)
    return success


def box_shape(params: env.EnvParams) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(lowest cell, cells per axis) over ``[cx1, cy1, cx2, cy2]`` of every state a
    rollout can reach: the map in clamp mode, the world box of three map sizes per axis
    in penalty mode (``env.transition``'s clip), as Python ints for a table's shape."""
    nx, ny = params.nx, params.ny
    if params.bounds == "clamp":
        return (0, 0, 0, 0), (nx, ny, nx, ny)
    lo, size = (1 - nx, 1 - ny), (3 * nx - 2, 3 * ny - 2)
    return lo + lo, size + size


def box_size(params: env.EnvParams) -> int:
    """``B``: the states of ``box_shape``, as a Python int."""
    return int(np.prod(box_shape(params)[1]))


def box_cells(params: env.EnvParams) -> jax.Array:
    """`[B, 2, 2]` int32 cells of every state of ``box_shape``, in ``box_index`` order
    (in clamp mode ``all_cells``)."""
    return box_cells_of(jnp.arange(box_size(params), dtype=jnp.int32), params)


def box_index(cells: jax.Array, params: env.EnvParams) -> jax.Array:
    """Flat index into ``box_cells`` of `[..., 2, 2]` cells inside the box."""
    lo, size = box_shape(params)
    flat = cells.astype(jnp.int32).reshape(*cells.shape[:-2], 4) - jnp.asarray(lo, jnp.int32)
    index = flat[..., 0]
    for axis in range(1, 4):
        index = index * size[axis] + flat[..., axis]
    return index


def box_cells_of(index: jax.Array, params: env.EnvParams) -> jax.Array:
    """`[..., 2, 2]` int32 cells of flat ``box_index`` indices `[...]` (its inverse)."""
    lo, size = box_shape(params)
    coords = jnp.unravel_index(jnp.asarray(index, jnp.int32), size)
    cells = jnp.stack([c + o for c, o in zip(coords, lo, strict=True)], -1)
    return cells.reshape(*cells.shape[:-1], 2, 2).astype(jnp.int32)


def _successor(cells: jax.Array, action: jax.Array, params: env.EnvParams) -> jax.Array:
    """`[]` int32 the ``box_index`` of the state after ``action`` at ``cells`` `[2, 2]`,
    or one of the two absorbing states past the box once the episode ends: ``B`` (a
    success) or ``B + 1`` (a failure), ``B`` the box's state count."""
    n_box = box_size(params)
    next_cells, _, terminated = env.transition(cells, action, params)
    hit = terminated & ~env.is_failure(next_cells, params) if params.fail else terminated
    ended = jnp.where(hit, n_box, n_box + 1)
    return jnp.where(terminated, ended, box_index(next_cells, params))


def reaches_all(
    actions: jax.Array, starts: jax.Array, params: env.EnvParams, horizon: int
) -> jax.Array:
    """`[N]` bool: ``reaches`` from each of ``starts`` `[N, 2, 2]` at once, for the
    policy given as a table ``actions`` `[B]` over ``box_cells``.

    A deterministic policy makes each state's next state a table too (``_successor``,
    with its two absorbing states past the box). The success within ``horizon`` steps
    is whether the table applied ``horizon`` times leads there, and that power takes
    about ``2 log2(horizon)`` gathers (squaring), not ``horizon`` steps of every start.
    The same bits as ``reaches``: only integers and the same ``env.transition``.
    """
    cells = box_cells(params)
    n_box = cells.shape[0]
    successors = jax.vmap(partial(_successor, params=params))(cells, actions)
    table = jnp.concatenate([successors, jnp.array([n_box, n_box + 1], successors.dtype)])
    power, state = table, box_index(starts, params)
    h = horizon
    while h:  # binary powers of the table; they commute, so the order does not matter
        if h & 1:
            state = power[state]
        h >>= 1
        if h:
            power = power[power]
    return jax.vmap(env.is_success, (0, None))(starts, params) | (state == n_box)


def reaches_visited(
    policy: Callable[[jax.Array], jax.Array],
    starts: jax.Array,
    params: env.EnvParams,
    horizon: int,
    lanes: int = 2048,
    axis_name: str | None = None,
) -> jax.Array:
    """`[N]` bool: ``reaches`` from each of ``starts`` `[N, 2, 2]` at once, asking
    ``policy`` (`[L, 2, 2]` cells -> `[L]` actions) only at the states the starts'
    rollouts visit, not at every state of the box.

    Breadth first from the starts, ``lanes`` states at a time: each level's states are
    asked the policy, their successors (``_successor``) noted in a table over the box,
    and the successors not seen before make the next level (no larger than the level:
    one successor a state), until a level is empty or ``horizon`` levels are done (a
    state a rollout reaches by step ``t`` is first seen by level ``t``). Then every
    start follows the table ``horizon`` steps. Penalty mode's box holds 43^4 states for
    the lattice's 15^4, of which a greedy policy's rollouts visit few (docs/performance.md);
    one that visits them all takes about 43^4 / ``lanes`` rounds. The same bits as
    ``reaches``: the same actions and ``env.transition``.

    Vmapped over runs, pass the vmap's ``axis_name``: the search then goes on while any
    run's does (a run done expands nothing), so that the loop's tables of the box are
    not selected between old and new every round, as a loop whose runs end apart is.
    """
    n_box = box_size(params)
    n = starts.shape[0]
    width = min(lanes, n)
    lane = jnp.arange(width, dtype=jnp.int32)
    successor = jax.vmap(partial(_successor, params=params))
    idx0 = box_index(starts, params)
    level_states = jnp.zeros(n + width, jnp.int32)  # a level's states, then room for `width`
    start = (
        jnp.int32(0), level_states.at[:n].set(idx0), jnp.int32(n), jnp.int32(0),
        level_states, jnp.int32(0),
        jnp.full(n_box + 2, n_box + 1, jnp.int32).at[n_box].set(n_box),  # successor table
        jnp.zeros(n_box, bool).at[idx0].set(True),  # seen
        jnp.zeros(n_box, jnp.int32),  # the lane that first saw a state in its round
    )  # fmt: skip

    def unexpanded(carry):
        level, _, count, done, *_ = carry
        going = (level < horizon) & (done < count)
        return going if axis_name is None else jax.lax.psum(going.astype(jnp.int32), axis_name) > 0

    def expand(carry):  # the next `width` states of the level
        level, states, count, done, new_states, n_new, table, seen, owner = carry
        idx = jax.lax.dynamic_slice(states, (done,), (width,))
        live = (level < horizon) & (done + lane < count)
        cells = box_cells_of(idx, params)
        nxt = successor(cells, policy(cells))
        table = table.at[jnp.where(live, idx, n_box + 2)].set(nxt, mode="drop")
        target = jnp.where(nxt < n_box, nxt, 0)
        new = live & (nxt < n_box) & ~seen[target]
        owner = owner.at[jnp.where(new, target, n_box)].set(lane, mode="drop")
        first = new & (owner[target] == lane)  # one lane of each new state
        seen = seen.at[jnp.where(first, target, n_box)].set(True, mode="drop")
        (pos,) = jnp.nonzero(first, size=width, fill_value=0)
        new_states = jax.lax.dynamic_update_slice(new_states, target[pos], (n_new,))
        n_new, done = n_new + jnp.sum(first, dtype=jnp.int32), done + width
        over = done >= count  # the level is done: the new states are the next one
        return (
            level + over, jnp.where(over, new_states, states), jnp.where(over, n_new, count),
            jnp.where(over, 0, done), jnp.where(over, states, new_states),
            jnp.where(over, 0, n_new), table, seen, owner,
        )  # fmt: skip

    table = jax.lax.while_loop(unexpanded, expand, start)[6]
    after = jax.lax.fori_loop(0, horizon, lambda _, state: table[state], idx0)
    return jax.vmap(env.is_success, (0, None))(starts, params) | (after == n_box)


# ------------------------------------------------------------- starts and constraints

CONSTRAINTS = (
    "separation_steps",  # steps that end with the robots beyond the separation limit
    "obstacle_steps",  # steps that end with a robot on an obstacle (obstacle contacts)
    "object_steps",  # steps that end with the carried object over an obstacle
    "drops",  # 1 when the episode ended in a failure (the carry can fail), else 0
)


def constraint_flags(cells: jax.Array, params: env.EnvParams) -> jax.Array:
    """`[len(CONSTRAINTS)]` bool of the cells `[2, 2]` after a step, in ``CONSTRAINTS``
    order (``drops``: the step is a failure)."""
    return jnp.stack(
        [
            env.beyond_separation(cells, params),
            env.on_obstacle(cells, params),
            env.object_over_obstacle(cells, params),
            env.is_failure(cells, params),
        ]
    )


def path_constraints(path: Rollout, params: env.EnvParams) -> jax.Array:
    """`[len(CONSTRAINTS)]` int32 counts over the steps ``path`` took (``CONSTRAINTS``)."""
    flags = jax.vmap(constraint_flags, (0, None))(path.cells[1:], params)  # (T, 4)
    taken = (path.actions >= 0)[:, None]
    return jnp.sum(flags & taken, axis=0, dtype=jnp.int32)


@jax.jit
def path_lengths(solution: Solution, params: env.EnvParams) -> jax.Array:
    """`[nx, ny, nx, ny]` int32 steps of the greedy optimal path (``argmax Q*``, ties to
    the lowest action index, no slip) from every state to a success: 0 at a success, -1
    where the path ends in a drop (when the carry can fail) or never succeeds.

    The same steps as ``greedy_rollout(solution.q, params, start).steps`` for every start
    (without a horizon), by iterating ``L(s) = 1 + L(s')`` along the greedy moves.
    """
    params = _clamped(params)
    flat_q = solution.q.reshape(-1, solution.q.shape[-1])

    def block(cells: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        actions = jnp.argmax(flat_q[state_index(cells, params)], axis=-1).astype(jnp.int32)
        next_cells, _, terminated = jax.vmap(env.transition, (0, 0, None))(cells, actions, params)
        failed = jax.vmap(env.is_failure, (0, None))(next_cells, params)
        here = jax.vmap(env.is_success, (0, None))(cells, params)
        return state_index(next_cells, params), terminated, terminated & ~failed, here

    blocks = all_cells(params).reshape(params.nx, -1, 2, 2)
    nxt, ended, success, here = jax.tree.map(lambda x: x.reshape(-1), jax.lax.map(block, blocks))
    never = jnp.int32(nxt.shape[0] + 1)
    first = jnp.where(success, 1, never)

    def body(carry):
        lengths, _ = carry
        new = jnp.where(ended, first, jnp.minimum(lengths[nxt] + 1, never))
        new = jnp.where(here, 0, new)
        return new, jnp.any(new != lengths)

    lengths, _ = jax.lax.while_loop(
        lambda c: c[1], body, (jnp.where(here, 0, never), jnp.bool_(True))
    )
    return jnp.where(lengths >= never, -1, lengths).reshape(params.lattice_shape)


def with_starts(
    params: env.EnvParams, starts: str = "uniform", band: tuple[int, int] = (0, 0)
) -> env.EnvParams:
    """``params`` with a start distribution for ``env.reset`` (host; solves for "band").

    Args:
      starts: "fixed" (``params`` as given), "uniform" (every ``env.valid_start`` of the
        clamped lattice) or "band" (those whose ``path_lengths`` lie in ``band``).
      band: inclusive (lo, hi) optimal path lengths, steps.

    Returns:
      ``params`` with ``start_table`` `[S]` int32 (the starts' flat indices, padded to
      the lattice's ``S`` states so that every distribution of a lattice has one shape)
      and ``n_start_table`` `[]` int32.

    Raises:
      ValueError: ``starts`` is unknown, or no state qualifies.
    """
    if starts not in tasks.STARTS:
        raise ValueError(f"starts={starts!r} is unknown; choose one of {tasks.STARTS}")
    if starts == "fixed":
        return params
    clamped = _clamped(params)
    cells = all_cells(clamped)
    valid = np.array(jax.vmap(env.valid_start, (0, None))(cells, clamped))
    if starts == "band":
        lengths = np.asarray(path_lengths(solution(params), params)).reshape(-1)
        valid &= (lengths >= band[0]) & (lengths <= band[1])
    index = np.flatnonzero(valid).astype(np.int32)
    if index.size == 0:
        raise ValueError(f"starts={starts!r}, band={band}: no valid start qualifies")
    table = np.zeros(cells.shape[0], np.int32)
    table[: index.size] = index
    return params.replace(start_table=jnp.asarray(table), n_start_table=jnp.int32(index.size))


def task_params(name: str, **overrides) -> env.EnvParams:
    """A named task (``env.TASKS``) whole: ``env.make_task(name, **overrides)`` with the
    task's start distribution (``with_starts``; a "band" solves the task, cached)."""
    params = env.make_task(name, **overrides)
    task = env.TASKS[name]
    return with_starts(params, task.starts, task.band)
