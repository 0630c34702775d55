"""Replay buffer for DQN, as a frozen record of pure functions (flashbax-like).

A uniform ring of the last ``capacity`` transitions, plus a second ring holding copies
of every success transition, which serves the paper's revised sampling (Sec. III-B):
a minibatch of ``batch_size - 1`` uniform transitions and one drawn uniformly from all
stored successes (plain uniform until the first success; SPEC.md, DQN table), or, as a
dose, ``batch_size - k`` uniform and ``k`` successes.

    buffer = make_buffer(capacity=100_000, batch_size=50, min_size=1_000)
    state = buffer.init()
    state = buffer.add(state, to_transition(cells, action, reward, next_cells, terminated))
    batch = buffer.sample(state, key, k)  # k: traced () int success rows (bool: 0/1)

Transitions are stored compactly (int8 cells and actions): lattice cells lie in
``[-14, 28]`` even in "penalty" bounds mode and there are at most 25 actions. Every
function is pure and works under ``jax.jit`` and ``jax.vmap`` over runs (a leading run
axis on ``BufferState``, the keys and ``revised``).
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from carryjax.env import rng
from carryjax.learn import per


class Transition(NamedTuple):
    """One transition, compact storage. Leaves may carry leading batch axes."""

    cells: jax.Array  # (2, 2) int8 [robot, (x, y)] cells before the step
    action: jax.Array  # () int8 action index (< 128)
    reward: jax.Array  # () float32
    next_cells: jax.Array  # (2, 2) int8 cells after the step (the final cells when it ended)
    terminated: jax.Array  # () bool success or failure: the TD target does not bootstrap


class BufferState(NamedTuple):
    """The buffer's contents: a pytree, vmappable over runs."""

    data: Transition  # leaves with leading axis (capacity,)
    size: jax.Array  # () int32 filled slots, <= capacity
    pos: jax.Array  # () int32 next slot to write (ring)
    success: Transition  # leaves with leading axis (success_capacity,): success copies
    success_size: jax.Array  # () int32 filled success slots, <= success_capacity
    success_pos: jax.Array  # () int32 next success slot to write (ring)
    priority: per.PERState | None = None  # prioritised replay's sum tree, else None


class Buffer(NamedTuple):
    """Pure functions over a ``BufferState``, built by ``make_buffer``."""

    init: Callable[[], BufferState]
    add: Callable[..., BufferState]  # (state, batch, success=None)
    sample: Callable[[BufferState, chex.PRNGKey, jax.Array], Transition]
    can_sample: Callable[[BufferState], jax.Array]


# Trailing shape and dtype of each field of one transition; dtypes, not arrays, so that
# importing carryjax starts no JAX backend.
_LAYOUT = Transition(
    cells=((2, 2), jnp.int8),
    action=((), jnp.int8),
    reward=((), jnp.float32),
    next_cells=((2, 2), jnp.int8),
    terminated=((), jnp.bool_),
)


def _is_layout_leaf(x: object) -> bool:
    return isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], tuple)


def _check_rows(rows: Transition, n: int, what: str) -> None:
    """Checks at trace time (nothing computed) that every field of ``rows`` is ``n`` rows of
    its ``_LAYOUT`` shape and dtype, as flashbax checks what is added: one leading axis
    ``(n,)`` on every leaf (``chex.assert_tree_shape_prefix``), then each field's trailing
    shape and dtype.

    Raises:
      AssertionError: (chex) naming ``what``, the field and its shape or dtype.
    """
    chex.assert_tree_shape_prefix(rows, (n,), custom_message=f"{what}: leading ({n},)")
    for name, (shape, dtype) in zip(Transition._fields, _LAYOUT, strict=True):
        leaf = getattr(rows, name)
        chex.assert_shape(leaf, (n, *shape), custom_message=f"{what}.{name}")
        chex.assert_type(leaf, dtype, custom_message=f"{what}.{name}")


def _check_state(state: BufferState, capacity: int, success_capacity: int) -> None:
    """Checks at trace time that ``state`` (no run axis) is a buffer of these capacities."""
    _check_rows(state.data, capacity, "BufferState.data")
    _check_rows(state.success, success_capacity, "BufferState.success")
    for name in ("size", "pos", "success_size", "success_pos"):
        chex.assert_shape(getattr(state, name), (), custom_message=f"BufferState.{name}")
        chex.assert_type(getattr(state, name), jnp.int32, custom_message=f"BufferState.{name}")


def _zeros(n: int) -> Transition:
    """``n`` all-zero transitions: leaves with leading axis ``[n]``."""
    return jax.tree.map(
        lambda layout: jnp.zeros((n, *layout[0]), layout[1]), _LAYOUT, is_leaf=_is_layout_leaf
    )


def to_transition(
    cells: jax.Array,
    action: jax.Array,
    reward: jax.Array,
    next_cells: jax.Array,
    terminated: jax.Array,
) -> Transition:
    """Casts one transition, or a batch of them, to the compact storage dtypes.

    The int8 casts wrap silently outside ``[-128, 127]``; env cells lie in ``[-14, 28]``
    and actions below 25, so nothing from ``carryjax.env`` is lost.

    Args:
      cells: `[..., 2, 2]` integer cells before the step, `[robot, (x, y)]`.
      action: `[...]` integer action index.
      reward: `[...]` reward.
      next_cells: `[..., 2, 2]` integer cells after the step.
      terminated: `[...]` termination flag, a success or a failure (truncation is not
        termination).

    Returns:
      A ``Transition`` with the same leading dims `[...]`: int8 cells and action,
      float32 reward, bool terminated.
    """
    transition = Transition(
        cells=jnp.asarray(cells).astype(jnp.int8),
        action=jnp.asarray(action).astype(jnp.int8),
        reward=jnp.asarray(reward).astype(jnp.float32),
        next_cells=jnp.asarray(next_cells).astype(jnp.int8),
        terminated=jnp.asarray(terminated).astype(jnp.bool_),
    )
    batch_shape = transition.action.shape
    chex.assert_shape([transition.cells, transition.next_cells], (*batch_shape, 2, 2))
    chex.assert_shape([transition.reward, transition.terminated], batch_shape)
    return transition


def clear(state: BufferState) -> BufferState:
    """Empties a buffer in O(1): both rings forget their contents.

    Stale rows stay in memory but can never be sampled: ``sample`` draws only from
    ``[0, size)`` and ``[0, success_size)``, and returns zero rows from an empty buffer.

    Args:
      state: a ``BufferState`` (any leading run axes).

    Returns:
      The state with ``size``, ``pos``, ``success_size`` and ``success_pos`` set to 0.
    """
    return state._replace(
        size=jnp.zeros_like(state.size),
        pos=jnp.zeros_like(state.pos),
        success_size=jnp.zeros_like(state.success_size),
        success_pos=jnp.zeros_like(state.success_pos),
        priority=None if state.priority is None else per.clear(state.priority),
    )


def _check_int(name: str, value: object, low: int, high: int | None = None, bound: str = "") -> int:
    """``value`` as a Python int in ``[low, high]``, else a one-line ValueError naming it."""
    try:
        number = operator.index(value)  # accepts numpy ints, rejects floats
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if number < low:
        raise ValueError(f"{name} must be >= {low}, got {number}")
    if high is not None and number > high:
        raise ValueError(f"{name} must be <= {bound} ({high}), got {number}")
    return number


def make_buffer(
    capacity: int,
    batch_size: int,
    min_size: int = 1,
    success_capacity: int | None = None,
    prioritised: bool = False,
) -> Buffer:
    """Builds a uniform replay buffer with a success ring for revised sampling.

    Args:
      capacity: slots in the main ring; the oldest transition is overwritten first.
      batch_size: transitions per sampled minibatch, ``<= capacity``.
      min_size: ``can_sample`` is True once this many transitions are stored,
        ``1 <= min_size <= capacity``.
      success_capacity: slots in the success ring (default: ``capacity``).
      prioritised: keep a sum tree of priorities (``carryjax.learn.per``) beside the ring,
        new rows at the largest priority, for ``sample_prioritised``.

    Returns:
      A ``Buffer(init, add, sample, can_sample)`` of pure, jittable functions.

    Raises:
      ValueError: an argument is not an integer or is out of range; the message names it.
    """
    capacity = _check_int("capacity", capacity, 1)
    batch_size = _check_int("batch_size", batch_size, 1, capacity, "capacity")
    min_size = _check_int("min_size", min_size, 1, capacity, "capacity")
    if success_capacity is None:
        success_capacity = capacity
    success_capacity = _check_int("success_capacity", success_capacity, 1)

    def init() -> BufferState:
        """An empty buffer.

        Returns:
          A ``BufferState`` with ``data`` leaves `[capacity, ...]`, ``success`` leaves
          `[success_capacity, ...]`, all zero, and zero counters.
        """
        zero = jnp.zeros((), jnp.int32)
        return BufferState(
            data=_zeros(capacity),
            size=zero,
            pos=zero,
            success=_zeros(success_capacity),
            success_size=zero,
            success_pos=zero,
            priority=per.init(capacity) if prioritised else None,
        )

    def add(state: BufferState, batch: Transition, success: jax.Array | None = None) -> BufferState:
        """Writes a batch of transitions into the ring and copies its successes.

        Args:
          state: the buffer (no run axis; vmap for runs).
          batch: a ``Transition`` with leaves `[B, ...]`, ``1 <= B <= capacity``, in
            the storage dtypes (see ``to_transition``).
          success: `[B]` bool, the rows for the success ring; default
            ``batch.terminated`` (pass it where a termination may be a failure, which
            is terminal for the TD target but no success).

        Returns:
          The new state: rows at ``(pos + arange(B)) % capacity``; every success row
          also appended to the success ring, in batch order.

        Raises:
          AssertionError: (chex) a leaf's shape or dtype does not match ``Transition``.
          ValueError: ``B > capacity``.
        """
        chex.assert_rank(batch.terminated, 1, custom_message="add: Transition.terminated (B,)")
        n_rows = batch.terminated.shape[0]
        _check_rows(batch, n_rows, "add: Transition")  # at trace time, as flashbax does
        _check_state(state, capacity, success_capacity)
        if n_rows > capacity:
            # Rows would collide in one scatter and which one wins is unspecified.
            raise ValueError(f"add: batch of {n_rows} transitions exceeds capacity={capacity}")

        rows = state.pos + jnp.arange(n_rows, dtype=jnp.int32)
        slots = rows % capacity
        data = jax.tree.map(
            lambda store, new: store.at[slots].set(new, unique_indices=True),
            state.data,
            batch,
        )

        # Each success's rank among this batch's successes gives its slot; with more
        # successes than slots only the last success_capacity are written, so no two
        # writes share a slot. Every other row goes out of bounds and is dropped.
        term = batch.terminated if success is None else success
        chex.assert_shape(term, (n_rows,), custom_message="add: success")
        n_success = jnp.sum(term, dtype=jnp.int32)
        rank = jnp.cumsum(term, dtype=jnp.int32) - 1
        keep = term & (rank >= n_success - success_capacity)
        success_slots = jnp.where(
            keep, (state.success_pos + rank) % success_capacity, success_capacity
        )
        success = jax.tree.map(
            lambda store, new: store.at[success_slots].set(new, mode="drop"),
            state.success,
            batch,
        )

        return BufferState(
            data=data,
            size=jnp.minimum(state.size + n_rows, capacity),
            pos=(state.pos + n_rows) % capacity,
            success=success,
            success_size=jnp.minimum(state.success_size + n_success, success_capacity),
            success_pos=(state.success_pos + n_success) % success_capacity,
            priority=None if state.priority is None else per.add(state.priority, slots),
        )

    def sample(
        state: BufferState, key: chex.PRNGKey, revised: jax.Array | bool | int
    ) -> Transition:
        """Draws a minibatch uniformly with replacement; O(batch_size) work.

        Args:
          state: the buffer (no run axis; vmap for runs).
          key: a PRNG key.
          revised: `[]` bool or int, may be traced: the number ``k`` of success rows
            (True is 1, False 0; revised sampling, paper Sec. III-B, is ``k = 1``). When
            a success is stored, the last ``min(k, batch_size)`` rows are drawn
            uniformly from the success ring.

        Returns:
          A ``Transition`` with leaves `[batch_size, ...]`. An empty buffer (``size ==
          0``) yields all-zero rows; gate training with ``can_sample``.
        """
        chex.assert_shape(revised, (), custom_message="sample: revised")
        _check_state(state, capacity, success_capacity)
        k = jnp.asarray(revised).astype(jnp.int32)
        # One draw for every index, two words each (see ``carryjax.env.rng``). An
        # empty range gives index 0; empty buffers are zeroed below. Success row j
        # draws from word j + 1: the last row from the extra word (so k = 1 draws as
        # revised sampling always has), the others from the words of the uniform rows
        # they replace.
        words = rng.bits(key, (2, batch_size + 1))
        idx = rng.randint(words[0, :batch_size], words[1, :batch_size], state.size)
        success_idx = rng.randint(words[0, 1:], words[1, 1:], state.success_size)
        row = jnp.arange(batch_size, dtype=jnp.int32)
        use_success = (row >= batch_size - k) & (state.success_size > 0)  # [batch_size]
        has_data = state.size > 0

        def gather(store: jax.Array, success_store: jax.Array) -> jax.Array:
            rows = store[idx]
            # A select per row, not lax.cond on the batch: under vmap a cond turns
            # into computing both branches over the whole batch anyway.
            mask = use_success.reshape((batch_size,) + (1,) * (rows.ndim - 1))
            rows = jnp.where(mask, success_store[success_idx], rows)
            return jnp.where(has_data, rows, jnp.zeros_like(rows))

        batch = jax.tree.map(gather, state.data, state.success)
        _check_rows(batch, batch_size, "sample: Transition")
        return batch

    def can_sample(state: BufferState) -> jax.Array:
        """`[]` bool: at least ``min_size`` transitions are stored."""
        return state.size >= min_size

    return Buffer(init=init, add=add, sample=sample, can_sample=can_sample)


def sample_prioritised(
    state: BufferState, key: chex.PRNGKey, batch_size: int
) -> tuple[Transition, jax.Array, jax.Array]:
    """A minibatch drawn in proportion to the priorities (``per.sample``); O(batch_size
    log capacity) work. ``state`` is of a ``make_buffer(..., prioritised=True)``.

    Returns:
      ``(batch, idx, prob)``: leaves `[batch_size, ...]` (all zero from an empty
      buffer), `[batch_size]` int32 slots and float32 draw probabilities.
    """
    chex.assert_shape(state.size, (), custom_message="BufferState.size")
    idx, prob = per.sample(state.priority, key, state.size, batch_size)
    has_data = state.size > 0
    batch = jax.tree.map(
        lambda store: jnp.where(has_data, store[idx], jnp.zeros_like(store[idx])), state.data
    )
    _check_rows(batch, batch_size, "sample_prioritised: Transition")  # at trace time
    chex.assert_shape([idx, prob], (batch_size,), custom_message="sample_prioritised: idx, prob")
    return batch, idx, prob


def update_priorities(
    state: BufferState, idx: jax.Array, td: jax.Array, spec: per.PERSpec, do: jax.Array
) -> BufferState:
    """``per.update`` of the buffer's priorities at the learned-from slots ``idx``."""
    return state._replace(priority=per.update(state.priority, idx, td, spec, do))


def clear_where(switch: jax.Array, buf: BufferState) -> BufferState:
    """``buffer.clear`` where ``switch``; selects only the counters, never the stored data
    (a select over the data would copy the whole buffer every step)."""
    cleared = clear(buf)
    counters = ("size", "pos", "success_size", "success_pos")
    buf = buf._replace(
        **{f: jnp.where(switch, getattr(cleared, f), getattr(buf, f)) for f in counters}
    )
    if buf.priority is None:
        return buf
    top = jnp.where(switch, cleared.priority.max_priority, buf.priority.max_priority)
    return buf._replace(priority=buf.priority._replace(max_priority=top))
