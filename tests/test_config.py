"""Tests for ``carryjax.learn.config``: overrides are typed, validated, and every error is one
line that names the full dotted key the user wrote (``dqn.lrr``, not ``lrr``)."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from carryjax import env
from carryjax.learn import config


def names_key(message: str, key: str) -> bool:
    """Whether ``message`` names ``key`` as a whole dotted key: ``capacity`` alone does
    not name ``dqn.capacity``, nor does ``dqn.lrr`` name ``dqn.lr``."""
    return re.search(rf"(?<![\w.]){re.escape(key)}(?![\w])", message) is not None


# (overrides, key the message must name, a further phrase it must contain)
BAD_OVERRIDES = [
    pytest.param(["dqn.lrr=1"], "dqn.lrr", "did you mean 'lr'", id="unknown-key-did-you-mean"),
    pytest.param(["shedule=easy"], "shedule", "did you mean 'schedule'", id="unknown-top-key"),
    pytest.param(["dqn.batch_size=abc"], "dqn.batch_size", "abc", id="int-not-a-literal"),
    pytest.param(["dqn.capacity=1.5"], "dqn.capacity", "integer", id="int-given-float"),
    pytest.param(["dqn.batch_size=True"], "dqn.batch_size", "integer", id="int-given-bool"),
    pytest.param(["env.scale_obs=1"], "env.scale_obs", "true/false", id="bool-given-int"),
    pytest.param(["dqn.hidden=16"], "dqn.hidden", "sequence", id="tuple-given-int"),
    pytest.param(["env.target=(6.0,)"], "env.target", "2 values", id="pair-given-one"),
    pytest.param(["dqn.lr"], "dqn.lr", "key=value", id="missing-equals"),
    pytest.param(["env.bounds.x=1"], "env.bounds.x", "no sub-keys", id="sub-key-of-a-leaf"),
    pytest.param(["dqn=1"], "dqn", "table", id="section-given-a-value"),
    pytest.param(["dqn.lr=-1"], "dqn.lr", "> 0", id="negative-lr"),
    pytest.param(["dqn.capacity=0"], "dqn.capacity", ">= 1", id="zero-capacity"),
    pytest.param(["dqn.capacity=40"], "dqn.batch_size", "larger than", id="batch-above-capacity"),
    pytest.param(
        ["dqn.learning_starts=200000"], "dqn.learning_starts", "capacity", id="starts-above-cap"
    ),
    pytest.param(["dqn.learning_starts=0"], "dqn.learning_starts", "[1,", id="zero-starts"),
    pytest.param(["dqn.hidden=(16,0)"], "dqn.hidden", ">= 1", id="zero-width"),
    pytest.param(
        ["dqn.eps_end=0.5", "dqn.eps_start=0.2"], "dqn.eps_start", "eps_end", id="eps-end-above"
    ),
    pytest.param(["dqn.eps_start=1.5"], "dqn.eps_start", "<= 1", id="eps-start-above-one"),
    pytest.param(["dqn.eps_fraction=0"], "dqn.eps_fraction", "(0, 1]", id="zero-eps-fraction"),
    pytest.param(["dqn.sampling=prioritized"], "dqn.sampling", "revised", id="unknown-sampling"),
    pytest.param(["schedule=medium"], "schedule", "curriculum", id="unknown-schedule"),
    pytest.param(["n_envs=0"], "n_envs", ">= 1", id="zero-envs"),
    pytest.param(["chunk_steps=0"], "chunk_steps", ">= 1", id="zero-chunk"),
    pytest.param(["env.bounds=wall"], "env.bounds", "penalty", id="unknown-bounds"),
    pytest.param(["env.action_set=single"], "env.action_set", "reduced", id="unknown-actions"),
    pytest.param(["env.slip=1.5"], "env.slip", "[0, 1]", id="slip-above-one"),
    pytest.param(["env.slip=-0.1"], "env.slip", "[0, 1]", id="negative-slip"),
    pytest.param(["env.discount=1.0"], "env.discount", "[0, 1)", id="discount-one"),
    pytest.param(["env.width=-1"], "env.width", "> 0", id="negative-width"),
    pytest.param(["env.reach_radius=0"], "env.reach_radius", "> 0", id="zero-reach-radius"),
    pytest.param(["env.target=(9.0,1.0)"], "env.target", "off the", id="target-off-map"),
    pytest.param(["env.target=(6.25,6.0)"], "env.target", "lattice", id="target-off-lattice"),
    pytest.param(
        ["env.obstacles=((3.0,3.0),(9.0,9.0))"], "env.obstacles", "off the", id="obstacle-off-map"
    ),
    pytest.param(["hard.start=((9.0,4.0),(2.0,5.0))"], "hard.start", "off the", id="start-off-map"),
    pytest.param(
        ["hard.start=((2.25,4.0),(2.0,5.0))"], "hard.start", "lattice", id="start-off-lattice"
    ),
    pytest.param(
        ["hard.start=((3.0,3.0),(3.0,4.0))"], "hard.start", "obstacle", id="start-on-obstacle"
    ),
    pytest.param(
        # Midpoint (5.75, 6.0) is 0.25 from the target (6, 6): already a success.
        ["easy.start=((5.5,6.0),(6.0,6.0))"],
        "easy.start",
        "reach",
        id="start-within-reach",
    ),
    pytest.param(["easy.start=((2.0,5.0),)"], "easy.start", "2 values", id="start-one-robot"),
    pytest.param(["easy.episodes=0"], "easy.episodes", ">= 1", id="zero-episodes"),
    pytest.param(["hard.max_steps=0"], "hard.max_steps", ">= 1", id="zero-max-steps"),
    pytest.param(["easy.target_period=0"], "easy.target_period", ">= 1", id="zero-period"),
    pytest.param(["dqn.learner=qmix"], "dqn.learner", "one of", id="unknown-learner"),
    pytest.param(
        ["dqn.learner=vdn", "env.action_set=reduced"], "dqn.learner", "joint", id="vdn-reduced"
    ),
    pytest.param(["dqn.success_k=2"], "dqn.success_k", "revised", id="k-with-random"),
    pytest.param(
        ["dqn.sampling=revised", "dqn.success_k=51"], "dqn.success_k", "[0,", id="k-over-batch"
    ),
    pytest.param(["dqn.sampling=prioritized"], "dqn.sampling", "one of", id="unknown-sampling"),
    pytest.param(["dqn.per_beta=1.5"], "dqn.per_beta", "[0, 1]", id="per-beta"),
    pytest.param(["dqn.per_eps=0"], "dqn.per_eps", "> 0", id="per-eps"),
    pytest.param(
        ["dqn.sampling=prioritised", "dqn.learner=vdn", "env.action_set=joint"],
        "dqn.sampling",
        "central",
        id="per-factorised",
    ),
]


@pytest.mark.parametrize(("overrides", "key", "phrase"), BAD_OVERRIDES)
def test_apply_overrides__bad_value_raises_one_line_naming_the_key(overrides, key, phrase):
    with pytest.raises(config.ConfigError) as info:
        config.apply_overrides(config.TrainConfig(), overrides)
    message = str(info.value)
    assert "\n" not in message
    assert names_key(message, key), f"{message!r} does not name {key!r}"
    assert phrase in message, f"{message!r} lacks {phrase!r}"


def test_apply_overrides__errors_are_value_errors():
    # Callers that catch ValueError (argument checks everywhere) also catch ConfigError.
    with pytest.raises(ValueError):
        config.apply_overrides(config.TrainConfig(), ["dqn.lr=0"])


def test_apply_overrides__nested_dict_unknown_key_names_full_path():
    with pytest.raises(config.ConfigError) as info:
        config.apply_overrides(config.TrainConfig(), {"dqn": {"lrr": 1}})
    assert names_key(str(info.value), "dqn.lrr"), str(info.value)
    assert "did you mean 'lr'" in str(info.value)


def test_apply_overrides__strings_are_coerced_to_field_types():
    cfg = config.apply_overrides(
        config.TrainConfig(),
        [
            "dqn.lr=3e-4",
            "dqn.batch_size=32",
            "dqn.hidden=(8, 8, 8)",
            "schedule=curriculum",
            "env.bounds=penalty",
            "env.scale_obs=False",
            "env.target=(5, 5)",
            "hard.start=((2.0, 4.0), (2.5, 4.0))",
        ],
    )
    assert cfg.dqn.lr == 3e-4 and type(cfg.dqn.lr) is float
    assert cfg.dqn.batch_size == 32 and type(cfg.dqn.batch_size) is int
    assert cfg.dqn.hidden == (8, 8, 8)
    assert cfg.schedule == "curriculum"
    assert cfg.stages == (cfg.easy, cfg.hard)
    assert cfg.total_episodes == 500 + 3_000
    assert cfg.env.bounds == "penalty"
    assert cfg.env.scale_obs is False
    assert cfg.env.target == (5.0, 5.0) and all(type(v) is float for v in cfg.env.target)
    assert cfg.hard.start == ((2.0, 4.0), (2.5, 4.0))
    # Untouched fields keep SPEC.md's defaults.
    assert cfg.dqn.capacity == 100_000
    assert cfg.easy == config.EASY


def test_apply_overrides__python_values_and_int_for_float():
    cfg = config.apply_overrides(config.TrainConfig(), {"dqn.lr": 1, "env.slip": 0.25})
    assert cfg.dqn.lr == 1.0 and type(cfg.dqn.lr) is float
    assert cfg.env.slip == 0.25


def test_apply_overrides__leaves_the_input_config_unchanged():
    base = config.TrainConfig()
    config.apply_overrides(base, ["dqn.lr=0.5", "schedule=easy"])
    assert base == config.TrainConfig()
    assert base.dqn.lr == 1e-3


def test_replace_path__nested_dict_sets_several_keys_of_a_section():
    cfg = config.replace_path(config.TrainConfig(), "dqn", {"lr": "3e-4", "batch_size": 32})
    assert cfg.dqn.lr == 3e-4
    assert cfg.dqn.batch_size == 32
    assert cfg.dqn.capacity == 100_000


def test_replace_path__dict_with_dotted_keys_reaches_deeper_sections():
    cfg = config.replace_path(
        config.TrainConfig(), "easy", {"episodes": 7, "start": [[2, 5], [2.5, 5]]}
    )
    assert cfg.easy.episodes == 7
    assert cfg.easy.start == ((2.0, 5.0), (2.5, 5.0))
    assert cfg.hard == config.HARD


def test_defaults_match_spec():
    cfg = config.validate(config.TrainConfig())
    e, d = cfg.env, cfg.dqn
    assert (e.width, e.height, e.cell, e.target) == (7.0, 7.0, 0.5, (6.0, 6.0))
    assert e.obstacles == ((4.0, 5.0), (3.0, 3.0))
    assert (e.reach_radius, e.max_separation, e.obstacle_radius) == (0.5, 2.0, 0.5)
    assert (e.discount, e.slip, e.bounds, e.action_set) == (0.98, 0.0, "clamp", "joint")
    assert (d.hidden, d.lr, d.batch_size, d.capacity) == ((16, 32), 1e-3, 50, 100_000)
    assert (d.learning_starts, d.eps_start, d.eps_end, d.eps_fraction) == (1_000, 1.0, 0.1, 0.1)
    assert d.sampling == "random"
    assert cfg.easy == config.StageConfig(((2.0, 5.0), (3.0, 6.0)), 500, 2_000, 100)
    assert cfg.hard == config.StageConfig(((2.0, 4.0), (2.0, 5.0)), 3_000, 10_000, 1_000)


@pytest.mark.parametrize(
    ("schedule", "n_stages", "episodes"),
    [("easy", 1, 500), ("hard", 1, 3_000), ("curriculum", 2, 3_500)],
)
def test_train_config__schedule_picks_stages(schedule, n_stages, episodes):
    cfg = config.TrainConfig(schedule=schedule)
    assert len(cfg.stages) == n_stages
    assert cfg.total_episodes == episodes
    assert cfg.stages[-1] == (config.EASY if schedule == "easy" else config.HARD)


def test_env_params__stage_start_and_max_steps_in_cells():
    params = config.env_params(config.EnvConfig(), config.HARD)
    assert params.start.tolist() == [[4, 8], [4, 10]]
    assert params.target.tolist() == [12, 12]
    assert params.max_steps == 10_000
    assert (params.nx, params.ny) == (15, 15)


# ------------------------------------------------------------ single homes, one check


def test_env_config__is_the_environments():
    assert config.EnvConfig is env.EnvConfig
    assert config.TrainConfig().env == env.EnvConfig()


def test_stages__take_start_and_max_steps_from_env_tasks():
    for stage, name in ((config.EASY, "easy"), (config.HARD, "hard")):
        assert (stage.start, stage.max_steps) == tuple(env.TASKS[name])[:2]


def test_train_config__every_field_is_in_asdict_which_names_a_run():
    # Arm directories and fingerprints hash dataclasses.asdict(config): every field,
    # those at their defaults too (no shim leaves any out any more).
    assert not hasattr(config, "identity") and not hasattr(config, "ADDED_FIELDS")
    named = dataclasses.asdict(config.TrainConfig())
    assert set(named) == {f.name for f in dataclasses.fields(config.TrainConfig)}
    assert named["dqn"]["per_alpha"] == 0.6 and named["auto"]["bands"] == ()
    assert named["env"]["fail"] is False and named["hard"]["env_steps"] == 0


def test_validate__checks_an_equal_config_once():
    cfg = config.TrainConfig(schedule="easy", n_envs=3)
    config.validate(cfg)
    before = config._check_once.cache_info()
    assert config.validate(config.TrainConfig(schedule="easy", n_envs=3)) is not cfg
    after = config._check_once.cache_info()
    assert (after.hits, after.misses) == (before.hits + 1, before.misses)


def test_validate__an_unhashable_config_is_still_checked():
    bad = config.TrainConfig(dqn=config.DQNConfig(hidden=[16, 0]))
    with pytest.raises(config.ConfigError, match="dqn.hidden"):
        config.validate(bad)
    ok = config.TrainConfig(dqn=config.DQNConfig(hidden=[16, 32]))
    assert config.validate(ok) is ok


def test_validate__start_errors_name_config_keys():
    with pytest.raises(config.ConfigError) as info:
        config.apply_overrides(config.TrainConfig(), ["easy.max_steps=6"])
    assert str(info.value) == (
        "easy.max_steps: 6 steps cannot reach env.target from easy.start (at least 7 needed)"
    )
    with pytest.raises(config.ConfigError) as info:
        config.apply_overrides(config.TrainConfig(), ["easy.start=((5.5,6.0),(6.0,6.0))"])
    assert str(info.value) == "easy.start: already within env.reach_radius of env.target"


def test_stage_task__fixes_start_step_limit_and_env():
    cfg = config.apply_overrides(config.TrainConfig(), ["schedule=hard", "hard.task=wall"])
    params = config.env_params(cfg.env, cfg.hard)
    assert params.fail and params.obstacles.shape == (6, 2)
    assert int(params.max_steps) == env.TASKS["wall"].max_steps
    np.testing.assert_array_equal(params.start, [[4, 2], [5, 2]])
    assert dataclasses.asdict(cfg)["hard"]["task"] == "wall"  # a task arm has a name of its own


@pytest.mark.parametrize(
    "overrides, phrase",
    [
        (["hard.task=walls"], "hard.task: 'walls' is unknown"),
        (["schedule=curriculum", "hard.task=large"], "hard.task: the stages of a run must share"),
    ],
)
def test_stage_task__bad_task_raises_one_line(overrides, phrase):
    with pytest.raises(config.ConfigError, match=phrase) as err:
        config.apply_overrides(config.TrainConfig(), overrides)
    assert "\n" not in str(err.value)


# --------------------------------- the automatic curriculum and env-step budgets

BAD_AUTO = [
    pytest.param(["auto.stages=0"], "auto.stages", ">= 1", id="no-band-stage"),
    pytest.param(["auto.episodes=0"], "auto.episodes", ">= 1", id="zero-band-episodes"),
    pytest.param(["auto.bands=[(5, 3), (1, 4)]"], "auto.bands[0]", "lo <= hi", id="lo-above-hi"),
    pytest.param(["auto.bands=[(1, 4), (-1, 4)]"], "auto.bands[1]", "0 <= lo", id="negative-lo"),
    pytest.param(["auto.bands=[(1, 4)]"], "auto.bands", "one per stage", id="bands-not-stages"),
    pytest.param(["auto.bands=[(1, 4, 5), (1, 2)]"], "auto.bands[0]", "2 values", id="band-3"),
    pytest.param(["auto.env_steps=-5"], "auto.env_steps", ">= 0", id="negative-band-steps"),
    pytest.param(["hard.env_steps=-1"], "hard.env_steps", ">= 0", id="negative-steps"),
    pytest.param(["n_envs=4", "hard.env_steps=10"], "hard.env_steps", "n_envs=4", id="steps-not-x"),
    pytest.param(["auto.stagez=3"], "auto.stagez", "did you mean 'stages'", id="auto-typo"),
]


@pytest.mark.parametrize(("overrides", "key", "phrase"), BAD_AUTO)
def test_apply_overrides__bad_auto_or_step_budget_raises_one_line_naming_it(overrides, key, phrase):
    with pytest.raises(config.ConfigError) as err:
        config.apply_overrides(config.TrainConfig(schedule="auto"), overrides)
    message = str(err.value)
    assert "\n" not in message and names_key(message, key), message
    assert phrase in message, message


def test_apply_overrides__auto_keys_and_step_budgets_from_the_command_line_and_toml():
    cfg = config.apply_overrides(
        config.TrainConfig(),
        [
            "schedule=auto",
            "auto.stages=3",
            "auto.bands=[(1,4),(2,8),(3,12)]",
            "hard.env_steps=3000",
        ],
    )
    assert cfg.auto.bands == ((1, 4), (2, 8), (3, 12)) and cfg.hard.env_steps == 3000
    as_toml = config.apply_overrides(  # a sweep file's arm: lists, and a table of keys
        config.TrainConfig(),
        {"schedule": "auto", "auto": {"stages": 3, "bands": [[1, 4], [2, 8], [3, 12]]},
         "hard.env_steps": 3000},
    )  # fmt: skip
    assert as_toml == cfg and hash(as_toml) == hash(cfg)
    assert cfg.stage_names == ("band1", "band2", "band3", "hard")
    assert cfg.total_episodes == 3 * 100 + 3000  # hard's 3000 episodes within 3000 steps
