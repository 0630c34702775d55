"""The benchmark's workload: the paper's settings every system runs, and how much to measure."""

from __future__ import annotations

import dataclasses

from carryjax import env
from carryjax.learn import config

EPISODE_STEPS = 50  # step limit of a benchmark episode (hard task's start and target)
# The paper's settings, from the defaults every peer is measured against (config.py).
_DQN, _ENV = config.DQNConfig(), config.EnvConfig()
OBS_DIM = 2 * (3 + len(_ENV.obstacles))
N_ACTIONS = env.num_actions(_ENV.action_set)
HIDDEN = _DQN.hidden
BATCH = _DQN.batch_size
CAPACITY = _DQN.capacity
LEARNING_STARTS = _DQN.learning_starts
TARGET_PERIOD = config.HARD.target_period
LR = _DQN.lr
GAMMA = _ENV.discount
EPS_START, EPS_END, EPS_FRACTION = _DQN.eps_start, _DQN.eps_end, _DQN.eps_fraction
SCHEMA = 2  # of bench.json (2: the full rate's own "rate" row)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much to measure. ``FULL`` is ``make bench``; ``QUICK`` is a smoke test."""

    env_episodes: tuple[int, ...] = (1, 1_024, 16_384)
    env_devices: tuple[int, ...] = (1, 2)
    env_call_steps: int = 2**20  # env steps (episodes x scan length) per jitted call
    env_seconds: float = 1.0  # per repeat
    seeds: tuple[int, ...] = (1, 8, 32)
    devices: tuple[int, ...] = (1, 2)
    calibration_steps: int = 3_000  # per run, first (cold-compile) fit of a config
    train_seconds: float = 3.0  # target length of a timed fit
    min_steps: int = 5_000  # per run: updates are >= 80% of the steps
    max_steps: int = 100_000  # per run
    repeats: int = 3  # timed fits after the calibration fit (0: report the calibration)
    # per run of the full-rate fits (``training.bench_rate``): the update then runs in
    # >= 97% of the steps, as in a sweep's runs (a stage's first learning_starts skip it)
    rate_steps: int = 40_000
    peak_n: int = 4_096  # square matmul for the machine's peak
    floor_steps: int = 5_000  # per timed call of the matrix products alone
    floor_repeats: int = 5
    peer_steps: int = 5_000
    peer_repeats: int = 3
    rejax_seeds_per_process: int = 4
    rejax_vmap_repeats: int = 3
    peer_timeout: float = 900.0


FULL = Sizes()
QUICK = Sizes(
    env_episodes=(1_024,),
    env_devices=(1,),
    env_call_steps=2**12,
    env_seconds=0.1,
    seeds=(2,),
    devices=(2,),
    calibration_steps=1_500,
    train_seconds=0.5,
    min_steps=1_500,
    max_steps=1_500,
    repeats=0,
    rate_steps=2_000,
    peak_n=256,
    floor_steps=20,
    floor_repeats=1,
    peer_steps=1_500,
    peer_repeats=1,
    rejax_seeds_per_process=2,
    rejax_vmap_repeats=1,
    peer_timeout=300.0,
)


def workload_config(steps: int) -> config.TrainConfig:
    """The benchmark's training run: paper settings, hard task, ``steps`` env steps."""
    overrides = {
        "schedule": "hard",
        "n_envs": 1,
        "dqn.hidden": HIDDEN,
        "dqn.batch_size": BATCH,
        "dqn.capacity": CAPACITY,
        "dqn.learning_starts": LEARNING_STARTS,
        "dqn.lr": LR,
        "dqn.eps_start": 1.0,
        "dqn.eps_end": 1.0,
        "env.discount": GAMMA,
        "hard.max_steps": EPISODE_STEPS,
        "hard.episodes": max(1, steps // EPISODE_STEPS),
        "hard.target_period": TARGET_PERIOD,
    }
    return config.apply_overrides(config.TrainConfig(), overrides)


def settings(sizes: Sizes) -> dict:
    """The workload as the report's ``settings``."""
    return {
        "task": "hard",
        "hidden": list(HIDDEN),
        "batch_size": BATCH,
        "updates_per_step": 1,
        "n_envs": 1,
        "capacity": CAPACITY,
        "learning_starts": LEARNING_STARTS,
        "target_period": TARGET_PERIOD,
        "episode_steps": EPISODE_STEPS,
        "peer_steps_per_seed": sizes.peer_steps,
        "sizes": dataclasses.asdict(sizes),
    }
