"""Typed, frozen configuration: the environment, the DQN, the stages of a run.

Every default is SPEC.md's. A config is built in code, from a sweep file, or from
``--set section.key=value`` overrides (``apply_overrides``); a wrong key, type or value
raises ``ConfigError`` with one line naming the key.

Fields that change the program's shape (action set, bounds mode, network widths, batch,
capacity, number of parallel envs) are *static*: runs that differ in them compile to
different programs. Every other number is traced and can vary across a vmapped grid.
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from carryjax import env
from carryjax.env import EnvConfig


class ConfigError(ValueError):
    """A config key, type or value is wrong; the message is one line naming the key."""


@dataclass(frozen=True)
class StageConfig:
    """One stage of training on one task (paper Sec. IV-D)."""

    start: tuple[tuple[float, float], tuple[float, float]]  # robot positions, map units
    episodes: int
    max_steps: int
    target_period: int  # updates between hard target-network copies
    # A named task (env.TASKS), or "" for none: it fixes the stage's start, step limit,
    # start distribution and its EnvConfig overrides (over the run's env), and then
    # ``start`` and ``max_steps`` above are not used.
    task: str = ""
    # Environment-step budget (0: none): the stage ends once its recorded episodes reach
    # ``episodes`` or its env steps reach this, whichever comes first, at that very step
    # (episodes in flight are left unrecorded); epsilon (and PER's beta) then anneal over
    # ``eps_fraction`` of these steps instead of the episodes.
    env_steps: int = 0


EASY = StageConfig(
    start=env.TASKS["easy"].start,
    episodes=500,
    max_steps=env.TASKS["easy"].max_steps,
    target_period=100,
)
HARD = StageConfig(
    start=env.TASKS["hard"].start,
    episodes=3_000,
    max_steps=env.TASKS["hard"].max_steps,
    target_period=1_000,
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
    sampling: str = "random"  # "random" | "revised" (traced: both share a program) | "prioritised"
    # static: "central" (one Q-network over env.action_set's actions, the paper's),
    # "iql" or "vdn" (a head of 5 moves per robot, both robots moving at once)
    learner: str = "central"
    # revised sampling's dose: success rows per minibatch, traced (-1: 1 for "revised",
    # 0 for "random"); needs sampling="revised" when > 0
    success_k: int = -1
    # sampling="prioritised" (static: its own program): proportional PER (carryjax.learn.per)
    per_alpha: float = 0.6  # priority exponent
    per_beta: float = 0.4  # importance-weight exponent at a stage's start, annealed to 1
    per_eps: float = 1e-6  # added to |TD error|
    # static: False resets epsilon at each stage (the paper's); True carries it over
    # (the first stage's schedule over the run's episodes)
    eps_carry: bool = False


@dataclass(frozen=True)
class AutoConfig:
    """The automatic curriculum (``schedule="auto"``): ``stages`` band stages on the hard
    stage's map, each drawing its starts by exact optimal path length, then the hard stage.

    Band stage i (1..n) draws uniformly from the map's valid starts whose optimal path
    length lies in ``bands[i - 1]`` (inclusive), or, with ``bands`` empty, in
    [1, ceil(L * i / (n + 1))], where L is the longest optimal path of the hard stage's
    start distribution (``carryjax.learn.curriculum``).
    """

    stages: int = 2  # band stages before the hard stage
    episodes: int = 100  # episode budget of each band stage
    env_steps: int = 0  # env-step budget of each band stage (0: none)
    bands: tuple[tuple[int, int], ...] = ()  # (lo, hi) optimal path lengths; (): automatic


SCHEDULES = ("easy", "hard", "curriculum", "auto")
LEARNERS = ("central", "iql", "vdn")
SAMPLINGS = ("random", "revised", "prioritised")


@dataclass(frozen=True)
class TrainConfig:
    """A run: environment, DQN, the stages, and how the program is laid out.

    ``schedule`` picks the stages: "easy" or "hard" alone, "curriculum" (easy, then
    hard from the easy-trained weights; buffer, epsilon and Adam state start afresh), or
    "auto" (``auto.stages`` band stages on the hard stage's map, then hard; ``AutoConfig``).
    """

    env: EnvConfig = field(default_factory=EnvConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    easy: StageConfig = EASY
    hard: StageConfig = HARD
    auto: AutoConfig = field(default_factory=AutoConfig)
    schedule: str = "hard"
    n_envs: int = 1  # static: parallel episodes per run, one update per vector step
    chunk_steps: int = 5_000  # environment steps per jitted chunk (progress, evaluation)
    eval_horizon: int = 200  # static: greedy evaluation rollout length

    @property
    def stages(self) -> tuple[StageConfig, ...]:
        if self.schedule == "auto":  # band stages: the hard stage's map, their own budgets
            band = dataclasses.replace(
                self.hard, episodes=self.auto.episodes, env_steps=self.auto.env_steps
            )
            return (band,) * self.auto.stages + (self.hard,)
        return {"easy": (self.easy,), "hard": (self.hard,), "curriculum": (self.easy, self.hard)}[
            self.schedule
        ]

    @property
    def stage_names(self) -> tuple[str, ...]:
        """A name per stage: "easy", "hard", or "band1".."bandN" before "hard" ("auto")."""
        if self.schedule == "auto":
            return tuple(f"band{i + 1}" for i in range(self.auto.stages)) + ("hard",)
        return {"easy": ("easy",), "hard": ("hard",), "curriculum": ("easy", "hard")}[self.schedule]

    @property
    def step_budget(self) -> int:
        """The run's environment steps when every stage has a step budget (their sum),
        else 0."""
        steps = [s.env_steps for s in self.stages]
        return sum(steps) if all(steps) else 0

    @property
    def total_episodes(self) -> int:
        """The most episodes the run can record: each stage's episode budget, or its env
        steps where that is smaller (an episode lasts at least one step)."""
        return sum(min(s.episodes, s.env_steps) if s.env_steps else s.episodes for s in self.stages)


def env_params(env_cfg: EnvConfig, stage: StageConfig) -> env.EnvParams:
    """``EnvParams`` for one stage of a run: its named task's, if it names one, over
    ``env_cfg`` (the start fixed; ``runspec.make_spec`` adds a start distribution)."""
    if stage.task:
        task = env.TASKS[stage.task]
        return env.EnvParams.from_config(task.config(env_cfg), task.start, task.max_steps)
    return env.EnvParams.from_config(env_cfg, stage.start, stage.max_steps)


def stage_env_config(env_cfg: EnvConfig, stage: StageConfig) -> EnvConfig:
    """The ``EnvConfig`` of one stage: ``env_cfg`` with its named task's overrides."""
    return env.TASKS[stage.task].config(env_cfg) if stage.task else env_cfg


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
    """Check every value's range; raise ``ConfigError`` naming the first wrong key.

    Returns ``config``. A config that passed once is not checked again (configs are
    frozen; an unhashable one, e.g. with a list for a tuple, is checked every time).
    """
    try:
        hash(config)
    except TypeError:
        _check(config)
    else:
        _check_once(config)
    _check_budgets(config)
    return config


def _check(config: TrainConfig) -> None:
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
    need(d.sampling in SAMPLINGS, "dqn.sampling", f"must be one of {SAMPLINGS}")
    need(
        -1 <= d.success_k <= d.batch_size,
        "dqn.success_k",
        f"must be in [0, dqn.batch_size={d.batch_size}] (or -1), got {d.success_k}",
    )
    need(
        d.success_k <= 0 or d.sampling == "revised",
        "dqn.success_k",
        f"{d.success_k} success rows need dqn.sampling='revised', got {d.sampling!r}",
    )
    need(0 <= d.per_alpha, "dqn.per_alpha", f"must be >= 0, got {d.per_alpha}")
    need(0 <= d.per_beta <= 1, "dqn.per_beta", f"must be in [0, 1], got {d.per_beta}")
    need(0 < d.per_eps, "dqn.per_eps", f"must be > 0, got {d.per_eps}")
    need(
        d.sampling != "prioritised" or d.learner == "central",
        "dqn.sampling",
        "'prioritised' is built for the central learner only",
    )
    need(d.learner in LEARNERS, "dqn.learner", f"must be one of {LEARNERS}, got {d.learner!r}")
    need(
        d.learner == "central" or e.action_set == "joint",
        "dqn.learner",
        f"{d.learner!r} moves both robots at once: needs env.action_set='joint'",
    )
    need(e.bounds in env.BOUNDS, "env.bounds", f"must be one of {env.BOUNDS}")
    need(e.action_set in env.ACTION_SETS, "env.action_set", f"must be one of {env.ACTION_SETS}")
    need(0 <= e.slip <= 1, "env.slip", f"must be in [0, 1], got {e.slip}")
    need(0 <= e.discount < 1, "env.discount", f"must be in [0, 1), got {e.discount}")
    for name in ("width", "height", "cell", "reach_radius", "max_separation"):
        need(getattr(e, name) > 0, f"env.{name}", f"must be > 0, got {getattr(e, name)}")
    need(e.obstacle_radius >= 0, "env.obstacle_radius", "must be >= 0")
    for stage_name in ("easy", "hard"):
        s = getattr(config, stage_name)
        need(
            not s.task or s.task in env.TASKS,
            f"{stage_name}.task",
            f"{s.task!r} is unknown; choose one of {sorted(env.TASKS)}",
        )
        need(s.episodes >= 1, f"{stage_name}.episodes", f"must be >= 1, got {s.episodes}")
        need(s.max_steps >= 1, f"{stage_name}.max_steps", f"must be >= 1, got {s.max_steps}")
        need(s.target_period >= 1, f"{stage_name}.target_period", "must be >= 1")
        try:
            params = env_params(e, s)
        except ValueError as err:
            raise ConfigError(f"{_env_key(str(err), stage_name)}: {err}") from None
        try:
            env.check_start(params)
        except ValueError as err:
            name, _, message = str(err).partition(": ")
            raise ConfigError(
                f"{_key(name, stage_name)}: {_keys_in(message, stage_name)}"
            ) from None

    _check_stage_envs(config)


def _check_budgets(config: TrainConfig) -> None:
    """The stages' env-step budgets and the automatic curriculum's numbers
    (``carryjax.learn.curriculum`` checks that a start qualifies for each band, which needs
    the exact solution)."""
    for stage_name in ("easy", "hard"):
        steps = getattr(config, stage_name).env_steps
        _check_env_steps(steps, config.n_envs, f"{stage_name}.env_steps")
    _check_auto(config.auto, config.n_envs)


def _check_env_steps(steps: int, n_envs: int, key: str) -> None:
    """A step budget is 0 (none) or a positive multiple of ``n_envs`` (a vector step
    makes ``n_envs`` env steps, so the stage then ends at exactly that many)."""
    if steps < 0:
        raise ConfigError(f"{key}: must be >= 0 (0: no step budget), got {steps}")
    if steps % n_envs:
        raise ConfigError(f"{key}: {steps} is not a multiple of n_envs={n_envs}")


def _check_auto(auto: AutoConfig, n_envs: int) -> None:
    """The ``auto`` section's numbers (``_check_budgets``)."""
    if auto.stages < 1:
        raise ConfigError(f"auto.stages: must be >= 1, got {auto.stages}")
    if auto.episodes < 1:
        raise ConfigError(f"auto.episodes: must be >= 1, got {auto.episodes}")
    _check_env_steps(auto.env_steps, n_envs, "auto.env_steps")
    if auto.bands and len(auto.bands) != auto.stages:
        raise ConfigError(
            f"auto.bands: {len(auto.bands)} bands for auto.stages={auto.stages} (one per stage)"
        )
    for i, (lo, hi) in enumerate(auto.bands):
        if lo < 0 or lo > hi:
            raise ConfigError(f"auto.bands[{i}]: need 0 <= lo <= hi, got ({lo}, {hi})")


def _check_stage_envs(config: TrainConfig) -> None:
    """The stages of a run share one environment (one V*, one program): only the start,
    its distribution and the step limit may differ from stage to stage."""
    stages = {"easy": ["easy"], "hard": ["hard"], "curriculum": ["easy", "hard"]}.get(
        config.schedule,
        ["hard"],  # "auto": every stage is on the hard stage's map
    )
    first = stage_env_config(config.env, getattr(config, stages[0]))
    for name in stages[1:]:
        other = stage_env_config(config.env, getattr(config, name))
        if other != first:
            differ = [
                f.name
                for f in dataclasses.fields(first)
                if getattr(first, f.name) != getattr(other, f.name)
            ]
            raise ConfigError(
                f"{name}.task: the stages of a run must share one env; "
                f"{stages[0]}'s and {name}'s differ in {', '.join(differ)}"
            )


_check_once = functools.lru_cache(maxsize=1024)(_check)


def _key(name: str, stage_name: str) -> str:
    """The config key of an ``EnvParams.create`` argument: ``start`` and ``max_steps`` are
    the stage's, the others ``env``'s."""
    if name in ("start", "max_steps"):
        return f"{stage_name}.{name}"
    return f"env.{name}" if name else "env"


def _env_key(message: str, stage_name: str) -> str:
    """The config key an ``EnvParams.create`` error is about: its message starts with the
    argument's name (``target=...``, ``obstacles[1]=...``, ``start[0].x=...``)."""
    return _key(re.match(r"[a-z_]*", message).group(0), stage_name)


_ARGUMENTS = ("start", "max_steps", *(f.name for f in dataclasses.fields(EnvConfig)))


def _keys_in(message: str, stage_name: str) -> str:
    """``message`` with every ``EnvParams.create`` argument it names as its config key."""
    names = "|".join(_ARGUMENTS)
    return re.sub(rf"\b({names})\b", lambda m: _key(m.group(1), stage_name), message)
