"""Typed, frozen configuration: the environment, the DQN, the stages of a run.

Every default is SPEC.md's. A config is built in code, from a sweep file, or from
``--set section.key=value`` overrides (``apply_overrides``); a wrong key, type or value
raises ``ConfigError`` with one line naming the key.

Fields that change the program's shape (action set, bounds mode, network widths, batch,
capacity, number of parallel envs) are *static*: runs that differ in them compile to
different programs. Every other number is traced and can vary across a vmapped grid.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from carryjax import env as E


class ConfigError(ValueError):
    """A config key, type or value is wrong; the message is one line naming the key."""


@dataclass(frozen=True)
class EnvConfig:
    """The task geometry and rewards in map units (see ``env.EnvParams.create``)."""

    width: float = 7.0
    height: float = 7.0
    cell: float = 0.5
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
    slip: float = 0.0
    discount: float = 0.98
    bounds: str = "clamp"  # static: "clamp" | "penalty"
    action_set: str = "joint"  # static: "joint" (25) | "reduced" (10)
    scale_obs: bool = True  # static


@dataclass(frozen=True)
class StageConfig:
    """One stage of training on one task (paper Sec. IV-D)."""

    start: tuple[tuple[float, float], tuple[float, float]]  # robot positions, map units
    episodes: int
    max_steps: int
    target_period: int  # updates between hard target-network copies


EASY = StageConfig(start=((2.0, 5.0), (3.0, 6.0)), episodes=500, max_steps=2_000, target_period=100)
HARD = StageConfig(
    start=((2.0, 4.0), (2.0, 5.0)), episodes=3_000, max_steps=10_000, target_period=1_000
)


@dataclass(frozen=True)
class DQNConfig:
    """DQN 2015 (paper Algorithm 1) with the paper's revised sampling."""

    hidden: tuple[int, ...] = (16, 32)  # static
    lr: float = 1e-3
    batch_size: int = 50  # static
    capacity: int = 100_000  # static
    learning_starts: int = 1_000  # transitions in the buffer before the first update
    eps_start: float = 1.0
    eps_end: float = 0.1
    eps_fraction: float = 0.1  # of a stage's episodes, annealed linearly
    sampling: str = "random"  # "random" | "revised" (traced: both share a program)


SCHEDULES = ("easy", "hard", "curriculum")


@dataclass(frozen=True)
class TrainConfig:
    """A run: environment, DQN, the stages, and how the program is laid out.

    ``schedule`` picks the stages: "easy" or "hard" alone, or "curriculum" (easy, then
    hard from the easy-trained weights; buffer, epsilon and Adam state start afresh).
    """

    env: EnvConfig = field(default_factory=EnvConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    easy: StageConfig = EASY
    hard: StageConfig = HARD
    schedule: str = "hard"
    n_envs: int = 1  # static: parallel episodes per run, one update per vector step
    chunk_steps: int = 5_000  # environment steps per jitted chunk (progress, evaluation)
    eval_horizon: int = 200  # static: greedy evaluation rollout length

    @property
    def stages(self) -> tuple[StageConfig, ...]:
        return {"easy": (self.easy,), "hard": (self.hard,), "curriculum": (self.easy, self.hard)}[
            self.schedule
        ]

    @property
    def total_episodes(self) -> int:
        return sum(s.episodes for s in self.stages)


def env_params(env: EnvConfig, stage: StageConfig) -> E.EnvParams:
    """``EnvParams`` for one stage of a run."""
    return E.EnvParams.create(
        width=env.width,
        height=env.height,
        cell=env.cell,
        target=env.target,
        obstacles=env.obstacles,
        start=stage.start,
        max_steps=stage.max_steps,
        reach_radius=env.reach_radius,
        max_separation=env.max_separation,
        obstacle_radius=env.obstacle_radius,
        success_reward=env.success_reward,
        shaping_scale=env.shaping_scale,
        separation_scale=env.separation_scale,
        obstacle_penalty=env.obstacle_penalty,
        out_of_map_penalty=env.out_of_map_penalty,
        slip=env.slip,
        discount=env.discount,
        bounds=env.bounds,
        action_set=env.action_set,
        scale_obs=env.scale_obs,
    )


# ------------------------------------------------------------------------ overrides


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _did_you_mean(key: str, options: list[str]) -> str:
    close = difflib.get_close_matches(key, options, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """``value`` (a Python value or a string from the command line) as type ``hint``."""
    origin = typing.get_origin(hint)
    if isinstance(value, str) and hint is not str:
        import ast

        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise ConfigError(f"{key}: cannot read {value!r} as {_type_name(hint)}") from None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a sequence, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"{key}: unsupported type {hint}")
    return value


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", str(hint))


def replace_path(obj: Any, path: str, value: Any) -> Any:
    """A copy of nested frozen dataclass ``obj`` with dotted ``path`` set to ``value``.

    Raises:
      ConfigError: unknown key (with a did-you-mean), or a value of the wrong type; the
        message names the whole dotted key (``dqn.lrr``, not ``lrr``).
    """
    return _replace(obj, path, value, "")


def _replace(obj: Any, path: str, value: Any, where: str) -> Any:
    """``replace_path`` of ``obj``, which sits at dotted key ``where`` (``""`` or ``"dqn."``)."""
    head, _, rest = path.partition(".")
    key = f"{where}{head}"
    types_ = _field_types(type(obj))
    if head not in types_:
        raise ConfigError(f"{key}: unknown key{_did_you_mean(head, list(types_))}")
    current = getattr(obj, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"{where}{path}: {key} has no sub-keys")
        return dataclasses.replace(obj, **{head: _replace(current, rest, value, f"{key}.")})
    if dataclasses.is_dataclass(current):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table of keys, got {value!r}")
        for k, v in value.items():
            current = _replace(current, k, v, f"{key}.")
        return dataclasses.replace(obj, **{head: current})
    return dataclasses.replace(obj, **{head: _coerce(value, types_[head], key)})


def apply_overrides(config: TrainConfig, overrides: dict[str, Any] | list[str]) -> TrainConfig:
    """Apply ``{"dqn.lr": 3e-4}`` or ``["dqn.lr=3e-4", ...]`` to a config, then validate it."""
    if isinstance(overrides, list):
        pairs = {}
        for item in overrides:
            key, sep, value = item.partition("=")
            if not sep:
                raise ConfigError(f"{item}: expected key=value")
            pairs[key.strip()] = value.strip()
        overrides = pairs
    for key, value in overrides.items():
        config = replace_path(config, key, value)
    validate(config)
    return config


# ----------------------------------------------------------------------- validation


def validate(config: TrainConfig) -> TrainConfig:
    """Check every value's range; raise ``ConfigError`` naming the first wrong key."""
    d, e = config.dqn, config.env

    def need(ok: bool, key: str, message: str) -> None:
        if not ok:
            raise ConfigError(f"{key}: {message}")

    need(config.schedule in SCHEDULES, "schedule", f"must be one of {SCHEDULES}")
    need(config.n_envs >= 1, "n_envs", "must be >= 1")
    need(config.chunk_steps >= 1, "chunk_steps", "must be >= 1")
    need(config.eval_horizon >= 1, "eval_horizon", "must be >= 1")
    need(d.lr > 0, "dqn.lr", f"must be > 0, got {d.lr}")
    need(d.capacity >= 1, "dqn.capacity", f"must be >= 1, got {d.capacity}")
    need(d.batch_size >= 1, "dqn.batch_size", f"must be >= 1, got {d.batch_size}")
    need(
        d.batch_size <= d.capacity,
        "dqn.batch_size",
        f"{d.batch_size} is larger than dqn.capacity={d.capacity}",
    )
    need(d.capacity >= config.n_envs, "dqn.capacity", "must hold at least n_envs transitions")
    need(
        1 <= d.learning_starts <= d.capacity,
        "dqn.learning_starts",
        f"must be in [1, dqn.capacity={d.capacity}], got {d.learning_starts}",
    )
    need(all(h >= 1 for h in d.hidden) and len(d.hidden) >= 1, "dqn.hidden", "widths must be >= 1")
    need(0 <= d.eps_end <= d.eps_start <= 1, "dqn.eps_start", "need 0 <= eps_end <= eps_start <= 1")
    need(0 < d.eps_fraction <= 1, "dqn.eps_fraction", "must be in (0, 1]")
    need(d.sampling in ("random", "revised"), "dqn.sampling", "must be 'random' or 'revised'")
    need(e.bounds in E.BOUNDS, "env.bounds", f"must be one of {E.BOUNDS}")
    need(e.action_set in E.ACTION_SETS, "env.action_set", f"must be one of {E.ACTION_SETS}")
    need(0 <= e.slip <= 1, "env.slip", f"must be in [0, 1], got {e.slip}")
    need(0 <= e.discount < 1, "env.discount", f"must be in [0, 1), got {e.discount}")
    for name in ("width", "height", "cell", "reach_radius", "max_separation"):
        need(getattr(e, name) > 0, f"env.{name}", f"must be > 0, got {getattr(e, name)}")
    need(e.obstacle_radius >= 0, "env.obstacle_radius", "must be >= 0")
    for stage_name in ("easy", "hard"):
        s = getattr(config, stage_name)
        need(s.episodes >= 1, f"{stage_name}.episodes", f"must be >= 1, got {s.episodes}")
        need(s.max_steps >= 1, f"{stage_name}.max_steps", f"must be >= 1, got {s.max_steps}")
        need(s.target_period >= 1, f"{stage_name}.target_period", "must be >= 1")
        try:
            params = env_params(e, s)
        except ValueError as err:
            raise ConfigError(f"{_env_key(str(err), stage_name)}: {err}") from None
        _validate_start(params, stage_name)
        steps = _steps_to_reach(params)
        need(
            steps <= s.max_steps,
            f"{stage_name}.max_steps",
            f"{s.max_steps} steps cannot reach env.target from {stage_name}.start "
            f"(at least {steps} needed)",
        )
    return config


def _env_key(message: str, stage_name: str) -> str:
    """The config key an ``EnvParams.create`` error is about: its message starts with the
    argument's name (``target=...``, ``obstacles[1]=...``, ``start[0].x=...``)."""
    import re

    name = re.match(r"[a-z_]*", message).group(0)
    if name in ("start", "max_steps"):
        return f"{stage_name}.{name}"
    return f"env.{name}" if name else "env"


def _validate_start(params: E.EnvParams, stage_name: str) -> None:
    """A start must be off the obstacles, not already a success, and able to reach the target."""
    import numpy as np

    cells = np.asarray(params.start)
    obstacles = np.asarray(params.obstacles)
    hits = ((cells[:, None, :] - obstacles[None]) ** 2).sum(-1) <= int(params.obstacle_q)
    if hits.any():
        raise ConfigError(f"{stage_name}.start: a robot starts on an obstacle")
    doubled = cells.sum(0) - 2 * np.asarray(params.target)
    if int((doubled**2).sum()) <= int(params.reach_q):
        raise ConfigError(f"{stage_name}.start: already within env.reach_radius of env.target")
    if not _target_reachable(params):
        raise ConfigError("env.target: no pair of on-map cells puts the robots' midpoint in reach")


def _steps_to_reach(params: E.EnvParams) -> int:
    """A lower bound on the steps from the stage's start to a success.

    A step moves each robot by at most one cell (L1), so the doubled midpoint
    ``c1 + c2`` by at most 2 with joint actions and 1 with reduced ones (one robot
    moves), and a success needs ``|c1 + c2 - 2 target|^2 <= reach_q``. Obstacles and
    separation are penalties, not walls, so no start is cut off from the target: only a
    step limit shorter than this bound makes every episode fail.
    """
    import math

    import numpy as np

    r = math.isqrt(int(params.reach_q))
    ux, uy = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    inside = ux**2 + uy**2 <= int(params.reach_q)
    offset = np.asarray(params.start).sum(0) - 2 * np.asarray(params.target)
    l1 = np.abs(offset[0] - ux) + np.abs(offset[1] - uy)
    per_step = 2 if params.action_set == "joint" else 1
    return int(-(-int(l1[inside].min()) // per_step))


def _target_reachable(params: E.EnvParams) -> bool:
    """Whether some on-map midpoint lies within the reach radius (a target near a corner
    of a coarse lattice may have none)."""
    import numpy as np

    # Doubled midpoints c1 + c2 cover every integer in [0, 2(n-1)] per axis.
    sx = np.arange(2 * params.nx - 1) - 2 * int(params.target[0])
    sy = np.arange(2 * params.ny - 1) - 2 * int(params.target[1])
    return bool((sx[:, None] ** 2 + sy[None, :] ** 2 <= int(params.reach_q)).any())
