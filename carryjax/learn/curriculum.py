"""The automatic curriculum's bands: which starts each of its stages draws.

    bands(cfg)         # ((1, 8), (1, 16)): inclusive optimal path lengths, one per band stage
    band_tables(cfg)   # each band stage's EnvParams with its start table

A ``schedule="auto"`` run (``config.AutoConfig``) is ``auto.stages`` band stages on the
hard stage's map, then the hard stage itself. Band stage i (1..n) draws its start
uniformly from the map's valid starts whose exact optimal path length
(``optimal.path_lengths``) lies in its band: ``auto.bands[i - 1]``, or, with no bands
given, [1, ceil(L * i / (n + 1))], where L is the longest optimal path from the hard
stage's start distribution (its one start's path, for a fixed start). Everything here
runs on the host, once per config (``runspec.make_spec``).
"""

from __future__ import annotations

import math

import numpy as np

from carryjax import env
from carryjax.env import optimal
from carryjax.learn import config


def _task_starts(stage: config.StageConfig) -> tuple[str, tuple[int, int]]:
    """A stage's own start distribution: its named task's, else its one fixed start."""
    if not stage.task:
        return "fixed", (0, 0)
    task = env.TASKS[stage.task]
    return task.starts, task.band


def longest_path(cfg: config.TrainConfig) -> int:
    """L: the longest exact optimal path (steps, no slip) from any start of the hard
    stage's distribution.

    Raises:
      config.ConfigError: no start of it reaches the target along its optimal path.
    """
    params = config.env_params(cfg.env, cfg.hard)
    lengths = np.asarray(optimal.path_lengths(optimal.solution(params), params)).reshape(-1)
    starts, band = _task_starts(cfg.hard)
    drawn = optimal.with_starts(params, starts, band)
    if drawn.start_table is None:  # a fixed start
        index = np.asarray([int(optimal.state_index(params.start, params))])
    else:
        index = np.asarray(drawn.start_table)[: int(drawn.n_start_table)]
    longest = int(lengths[index].max())
    if longest < 1:
        raise config.ConfigError("auto.bands: no start of the hard stage reaches the target")
    return longest


def bands(cfg: config.TrainConfig) -> tuple[tuple[int, int], ...]:
    """The inclusive (lo, hi) optimal path lengths of each band stage: ``auto.bands``, or
    the automatic [1, ceil(L * i / (n + 1))] for i = 1..n (L: ``longest_path``)."""
    if cfg.auto.bands:
        return tuple(tuple(b) for b in cfg.auto.bands)
    n, longest = cfg.auto.stages, longest_path(cfg)
    return tuple((1, math.ceil(longest * i / (n + 1))) for i in range(1, n + 1))


def band_tables(cfg: config.TrainConfig) -> list[env.EnvParams]:
    """Each band stage's ``EnvParams`` with its start table (``optimal.with_starts``).

    Raises:
      config.ConfigError: no valid start of the map qualifies for a band (named).
    """
    params = config.env_params(cfg.env, cfg.hard)
    out = []
    for i, band in enumerate(bands(cfg)):
        try:
            out.append(optimal.with_starts(params, "band", band))
        except ValueError:
            raise config.ConfigError(
                f"auto.bands[{i}]: no valid start has an optimal path of {band[0]} to "
                f"{band[1]} steps on the hard stage's map"
            ) from None
    return out


def check(cfg: config.TrainConfig) -> config.TrainConfig:
    """``config.validate``, then (for ``schedule="auto"``) that a start qualifies for each
    band (this solves the map, cached); returns ``cfg``."""
    config.validate(cfg)
    if cfg.schedule == "auto":
        band_tables(cfg)
    return cfg
