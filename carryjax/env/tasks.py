"""The named carry tasks, in map units: the paper's two and a family of harder ones.

Every task is an ``EnvConfig`` (the defaults of ``docs/task.md``) with a task's overrides, a
start, a step limit and a start distribution. ``carryjax.env`` builds the lattice
parameters from them (``env.EnvParams.create(task=name)``; ``env.TASKS`` and
``env.EnvConfig`` are these) and ``optimal.with_starts`` adds a drawn start's table.
The package's own module holds data and exact map-unit arithmetic only, below ``env``;
``python -m carryjax tasks`` (``carryjax/env/catalogue.py``) lists the tasks, solved.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from fractions import Fraction
from typing import Any, NamedTuple

import numpy as np


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The task's geometry, rewards and modes in map units; ``docs/task.md`` gives each
    default and whether it is the paper's or ours.

    ``EnvParams.from_config`` turns it, with a start and a step limit, into the lattice
    parameters the pure functions take.
    """

    width: float = 7.0
    height: float = 7.0
    cell: float = 0.5  # lattice spacing = velocity x dt
    target: tuple[float, float] = (6.0, 6.0)
    obstacles: tuple[tuple[float, float], ...] = ((4.0, 5.0), (3.0, 3.0))
    reach_radius: float = 0.5
    max_separation: float = 2.0
    obstacle_radius: float = 0.5
    success_reward: float = 1000.0
    shaping_scale: float = 100.0
    separation_scale: float = 2.0
    obstacle_penalty: float = 1.0
    out_of_map_penalty: float = 50.0
    slip: float = 0.0  # probability the executed action is uniform
    discount: float = 0.98
    bounds: str = "clamp"  # static: "clamp" | "penalty"
    action_set: str = "joint"  # static: "joint" (25) | "reduced" (10)
    scale_obs: bool = True  # static: positions divided by the map size
    fail: bool = False  # static: a drop ends the episode as a failure (ours)
    failure_penalty: float = 100.0  # a failure step's reward is -failure_penalty (ours)
    object_radius: float = 0.0  # the carried segment's half-thickness (ours)


STARTS = ("fixed", "uniform", "band")


class Task(NamedTuple):
    """A named task: its ``EnvConfig`` overrides, start, step limit and start distribution.

    ``starts`` is "fixed" (always ``start``), "uniform" (every valid start, as
    ``env.valid_start``) or "band" (the valid starts whose exact optimal path length
    lies in ``band``, inclusive); ``start`` is then the one greedy evaluation uses.
    """

    start: tuple[tuple[float, float], tuple[float, float]]  # robot positions, map units
    max_steps: int
    env: tuple[tuple[str, Any], ...] = ()  # EnvConfig overrides, (field, value) pairs
    starts: str = "fixed"  # "fixed" | "uniform" | "band"
    band: tuple[int, int] = (0, 0)  # optimal path lengths of a "band" start, steps
    about: str = ""

    def config(self, base: EnvConfig | None = None) -> EnvConfig:
        """``base`` (default ``EnvConfig()``) with this task's overrides."""
        return dataclasses.replace(base or EnvConfig(), **dict(self.env))


def _wall(y: float, xs: Sequence[int], gap: Sequence[int]) -> tuple:
    """Obstacles along ``y`` at ``xs`` but ``gap``, one map unit apart: with radius 0.5
    their discs cover every cell of the row between them, and moves are along the axes,
    so the wall is crossed only through its gap without touching it."""
    return tuple((float(x), float(y)) for x in xs if x not in gap)


_PAPER_HARD = ((2.0, 4.0), (2.0, 5.0))
_FAR = ((0.0, 0.5), (0.5, 0.0))  # the paper map's far corner
_FAIL = (("fail", True), ("object_radius", 0.25))
_SPARSE = (("shaping_scale", 0.0), ("separation_scale", 0.0), ("obstacle_penalty", 0.0))
_LARGE = (("width", 14.0), ("height", 14.0), ("target", (12.0, 12.0)))
_LARGE_OBSTACLES = (("obstacles", ((8.0, 10.0), (6.0, 6.0), (10.0, 4.0), (4.0, 10.0))),)

TASKS: dict[str, Task] = {
    "easy": Task(((2.0, 5.0), (3.0, 6.0)), 2_000, about="paper (Sec. IV-D)"),
    "hard": Task(_PAPER_HARD, 10_000, about="paper (Sec. IV-D)"),
    "far": Task(_FAR, 2_000, about="paper map, start in the far corner"),
    "slip": Task(_PAPER_HARD, 2_000, (("slip", 0.2),), about="hard, 20% of actions random"),
    "sparse": Task(_PAPER_HARD, 2_000, _SPARSE, about="hard, the success reward only"),
    "sparse_far": Task(_FAR, 2_000, _SPARSE, about="far start, the success reward only"),
    "sparse_far_short": Task(_FAR, 40, _SPARSE, about="sparse_far with episodes of 40 steps"),
    "random": Task(_PAPER_HARD, 2_000, starts="uniform", about="paper map, uniform starts"),
    "fragile": Task(_PAPER_HARD, 2_000, _FAIL, about="hard, the carry can fail"),
    "wall": Task(
        ((2.0, 1.0), (2.5, 1.0)),
        2_000,
        (*_FAIL, ("obstacles", _wall(3.5, range(8), gap=(4, 5)))),
        about="a wall with a gap; the carry can fail",
    ),
    "large": Task(
        ((2.0, 2.0), (2.5, 2.0)), 4_000, _LARGE + _LARGE_OBSTACLES, about="29 x 29 cells, far start"
    ),
    "large_band": Task(
        ((2.0, 2.0), (2.5, 2.0)),
        4_000,
        _LARGE + _LARGE_OBSTACLES,
        starts="band",
        band=(20, 30),
        about="29 x 29, starts 20 to 30 optimal steps away",
    ),
    "large_wall": Task(
        ((1.0, 1.0), (1.5, 1.0)),
        4_000,
        (*_LARGE, *_FAIL, ("obstacles", _wall(7.0, range(15), gap=(10, 11)))),
        about="29 x 29, a wall with a gap; the carry can fail",
    ),
}


def env_id(name: str) -> str:
    """The adapters' id of a task: "large_wall" is ``CarryJax-LargeWall-v0``."""
    return "CarryJax-" + "".join(part.capitalize() for part in name.split("_")) + "-v0"


# ----------------------------------------------------------- exact map-unit arithmetic


def lattice_index(value: float, cell: float, what: str) -> int:
    """Exact conversion of a map coordinate to a lattice index, or a clear error."""
    ratio = Fraction(repr(float(value))) / Fraction(repr(float(cell)))
    if ratio.denominator != 1:
        raise ValueError(f"{what}={value} is not on the lattice of spacing cell={cell}")
    return int(ratio)


def squared_threshold(radius: float, cell: float, scale: int = 1) -> int:
    """Largest integer ``q`` with ``q <= (scale * radius / cell) ** 2``, exactly.

    ``dist2 <= q`` for an integer ``dist2`` is then the same test as
    ``sqrt(dist2) <= scale * radius / cell`` on the reals, with no float comparison.
    """
    ratio = Fraction(repr(float(radius))) * scale / Fraction(repr(float(cell)))
    return math.floor(ratio * ratio)


def object_reach2(config: EnvConfig, nx: int, ny: int) -> Fraction:
    """``((obstacle_radius + object_radius) / cell) ** 2``, exactly, for the object test.

    Raises:
      ValueError: ``object_radius`` is negative, or the fraction's denominator is so
        large that the exact test (``env.object_over_obstacle``) would overflow int32
        on an ``nx`` x ``ny`` lattice (even the penalty world box).
    """
    if not config.object_radius >= 0:
        raise ValueError(f"object_radius={config.object_radius} must be >= 0")
    radius = Fraction(repr(float(config.obstacle_radius))) + Fraction(
        repr(float(config.object_radius))
    )
    reach2 = (radius / Fraction(repr(float(config.cell)))) ** 2
    if reach2.denominator * 81 * (nx * nx + ny * ny) ** 2 >= 2**31:
        raise ValueError(
            f"object_radius={config.object_radius}: ((obstacle_radius + object_radius) / "
            f"cell)^2 = {reach2} has too large a denominator for the exact test"
        )
    return reach2


# ----------------------------------------------------------------------------- listing


def ascii_map(params: Any, cells: Any = None) -> str:
    """The lattice as text, y up: ``#`` a cell a robot may not touch (an obstacle's
    disc), ``T`` the target cell, ``1`` and ``2`` the robots at ``cells`` (default the
    start), ``.`` free. Host only (numpy)."""

    cells = np.asarray(params.start if cells is None else cells)
    obstacles, target = np.asarray(params.obstacles), np.asarray(params.target)
    xs, ys = np.meshgrid(np.arange(params.nx), np.arange(params.ny), indexing="ij")
    near = ((xs[..., None] - obstacles[:, 0]) ** 2 + (ys[..., None] - obstacles[:, 1]) ** 2) <= int(
        params.obstacle_q
    )
    grid = np.where(near.any(-1), "#", ".").astype("<U1")
    grid[tuple(target)] = "T"
    for i, (cx, cy) in enumerate(cells):
        grid[cx, cy] = str(i + 1)
    return "\n".join("".join(grid[:, y]) for y in range(params.ny - 1, -1, -1))
