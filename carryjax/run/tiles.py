"""Where a fit's runs sit and which tiles a chunk steps: host-side numpy, no JAX.

    plan = tiles.plan(n_runs=25, n_dev=1, tile=8)   # one device: tiles 8, 8, 8, 4, 2, 1
    order = tiles.layout(active, plan)              # the run in each slot
    tiles.cost(active[order], plan)                 # a step of the next chunk, in lanes
    tiles.stepped(active[order], plan)              # the segments that chunk steps

Each device's slots are cut into tiles by a fixed plan: as many tiles of the widest
width ``w`` (``tile`` runs, or a device's runs if fewer) as its runs fill, then one tile
of each power of two below ``w``. A chunk steps only the tiles that hold an active run,
each for as long as its runs need, and a tile-step costs about its width plus a fixed
``OVERHEAD`` whatever its active runs. So any count of active runs has a cover with no
more than one idle lane in a tile of ``w`` (25 runs: 8 + 8 + 8 + 1 lanes, against
four tiles of 8 or seven of 4 in tiles of one width), and as runs finish, ``layout``
moves the active ones into the cheapest cover (a move copies every state through the
host, so ``next_layout`` moves only when the next chunk is cheaper for it).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

TILE = 8  # most runs stepped together in one vmap

# A tile-step's fixed work, in lanes: about 26 us a tile-step plus 22.5 us a lane on one
# thread of a 2-core AVX2 AMD EPYC (the bench workload, tiles of 1 to 8 runs;
# docs/performance.md, "What limits it").
OVERHEAD = 1.16


@dataclasses.dataclass(frozen=True)
class Plan:
    """One device's tiles (every device has the same), in slot order, widest first."""

    widths: tuple[int, ...]
    n_dev: int

    @property
    def per_device(self) -> int:
        return sum(self.widths)

    @property
    def n_slots(self) -> int:
        return self.per_device * self.n_dev

    @property
    def starts(self) -> tuple[int, ...]:
        """Each tile's first slot on its device."""
        return tuple(itertools.accumulate(self.widths, initial=0))[:-1]

    @property
    def segments(self) -> tuple[tuple[int, int, int], ...]:
        """``(width, start, count)`` of each run of equal tiles: what one chunk program
        steps (``train.Trainer.run_chunk``'s ``tile``, ``start`` and ``count``)."""
        out, start = [], 0
        for width, group in itertools.groupby(self.widths):
            count = len(list(group))
            out.append((width, start, count))
            start += width * count
        return tuple(out)


def plan(n_runs: int, n_dev: int, tile: int | None) -> Plan:
    """The tiles of ``n_runs`` runs dealt over ``n_dev`` devices: tiles of ``tile`` runs
    (or of a device's runs, if fewer) and one of each power of two below that width;
    ``tile=None``: one tile of all a device's runs."""
    per_dev = -(-n_runs // n_dev)
    width = min(tile or per_dev, per_dev)
    if tile is None:
        return Plan((width,), n_dev)
    narrower = tuple(1 << i for i in reversed(range(width.bit_length())) if 1 << i < width)
    full = per_dev // width
    if full * width + sum(narrower) < per_dev:  # a ``tile`` that is not a power of two
        full = -(-per_dev // width)
    return Plan((width,) * full + narrower, n_dev)


def _busy(active_in_slots: np.ndarray, plan: Plan) -> np.ndarray:
    """`[device, tile]` whether the tile holds an active run."""
    by_dev = np.asarray(active_in_slots).reshape(plan.n_dev, plan.per_device)
    return np.stack(
        [by_dev[:, s : s + w].any(-1) for s, w in zip(plan.starts, plan.widths, strict=True)], -1
    )


def cost(active_in_slots: np.ndarray, plan: Plan) -> float:
    """A step of the next chunk, in lanes: a device steps its busy tiles one after
    another, and the slowest device sets the pace."""
    price = np.asarray(plan.widths) + OVERHEAD
    return float((_busy(active_in_slots, plan) * price).sum(-1).max())


def stepped(active_in_slots: np.ndarray, plan: Plan) -> list[tuple[int, int, int]]:
    """The segments (``Plan.segments``) with a busy tile on some device: what the next
    chunk runs, one program each."""
    busy = np.asarray(active_in_slots).reshape(plan.n_dev, -1).any(0)  # [slot of a device]
    return [(w, s, n) for w, s, n in plan.segments if busy[s : s + w * n].any()]


def _cover(n: int, widths: tuple[int, ...]) -> list[int]:
    """The cheapest tiles (indices into ``widths``) holding ``n`` runs: some of the
    widest (first) ones and any of the narrower ones."""
    width, full = widths[0], widths.count(widths[0])
    rest = range(full, len(widths))
    best = (np.inf, [])
    for k in range(full + 1):
        for r in range(len(rest) + 1):
            for extra in itertools.combinations(rest, r):
                lanes = k * width + sum(widths[i] for i in extra)
                if lanes >= n:
                    price = k * (width + OVERHEAD) + sum(widths[i] + OVERHEAD for i in extra)
                    best = min(best, (price, [*range(k), *extra]))
    return best[1]


def layout(active: np.ndarray, plan: Plan) -> np.ndarray:
    """The run in each slot: active runs dealt round-robin over the devices, and on each
    device into the cheapest tiles that hold them (``_cover``); the other runs and the
    pads in the slots left over.

    Args:
      active: `[slot]` bool in run order, pads included (``plan.n_slots`` of them).
    """
    active = np.asarray(active)
    runs = np.concatenate([np.flatnonzero(active), np.flatnonzero(~active)])
    dealt = runs.reshape(-1, plan.n_dev).T  # [device, its runs], active ones first
    order = np.empty_like(dealt)
    for d, mine in enumerate(dealt):
        n_active = int(active[mine].sum())
        chosen = sorted(_cover(n_active, plan.widths)) if n_active else []
        first = [s for i in chosen for s in range(plan.starts[i], plan.starts[i] + plan.widths[i])]
        taken = set(first)
        order[d, first + [s for s in range(plan.per_device) if s not in taken]] = mine
    return order.reshape(-1)


def next_layout(active: np.ndarray, order: np.ndarray, plan: Plan) -> np.ndarray | None:
    """The layout to move the runs into before the next chunk, or None to leave them
    where they are: moved only when that makes the next chunk cheaper (``cost``).

    Args:
      active: `[slot]` bool in run order, pads included.
      order: the run in each slot now.
    """
    packed = layout(active, plan)
    if cost(active[packed], plan) < cost(active[order], plan):
        return packed
    return None
