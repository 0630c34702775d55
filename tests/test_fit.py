"""Tests for ``carryjax.run.fit``: many runs in lockstep of different schedules and budgets,
seeds, budgets in episodes, stages, metrics, learning, and resuming from a checkpoint
(on another device count and tile, or refused when damaged or foreign).

Budget: every ``fit`` call here has four runs, the same static shape and ``M`` episodes
of metrics, so all of them lower to one program; the session's persistent compilation
cache (tests/conftest.py) turns every compile after the first into a load. Every test
here needs a fit: all are marked slow, but those at the end, which check ``fit``'s
helpers and arguments without training.
"""

from __future__ import annotations

import functools
import time

import chex
import jax
import numpy as np
import pytest

from carryjax.learn import config, evaluate, records, runspec, train
from carryjax.run import fit, io, progress

M = 60  # length of every fit's per-episode metric arrays
SMALL = [
    "dqn.capacity=2000",
    "dqn.learning_starts=50",
    "chunk_steps=500",
    "easy.max_steps=200",
    "hard.max_steps=200",
]
LEARNING_STARTS = 50


def small(schedule: str, *extra: str) -> config.TrainConfig:
    return config.apply_overrides(config.TrainConfig(schedule=schedule), [*SMALL, *extra])


EASY = small("easy", "easy.episodes=20")
CURRICULUM = small("curriculum", "easy.episodes=20", "hard.episodes=10")
# A uniformly random policy two moves from the target: the midpoint (5.5, 5.5) is one
# joint move from reach of (6, 6) by 4 of the 25 actions (RR, UU, RU, UR), so about one
# episode in six ends in one step.
NEAR = small(
    "easy",
    "easy.start=((5.0,5.5),(6.0,5.5))",
    "easy.max_steps=2",
    f"easy.episodes={M}",
    "dqn.eps_end=1.0",
)
LEARN = small("easy", f"easy.episodes={M}")

# The lockstep call: runs of different schedules and budgets side by side.
LOCKSTEP = [EASY, CURRICULUM, EASY, NEAR]
SEEDS = [0, 0, 1, 0]
RUN_EASY, RUN_CURRICULUM, RUN_EASY_SEED1, RUN_NEAR = range(4)


def run_fit(configs, seeds, **kwargs) -> fit.FitResult:
    return fit.fit(configs, seeds, max_episodes=M, progress=False, **kwargs)


def assert_results_equal(
    a: fit.FitResult, b: fit.FitResult, rows_a=slice(None), rows_b=slice(None)
):
    """Bit-identical results (NaNs in the same places) for the given rows of each."""
    for name in records.METRICS:
        np.testing.assert_array_equal(a.metrics[name][rows_a], b.metrics[name][rows_b], name)
    for name in a.final:
        np.testing.assert_array_equal(a.final[name][rows_a], b.final[name][rows_b], name)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x[rows_a], y[rows_b])
    np.testing.assert_array_equal(a.updates[rows_a], b.updates[rows_b])
    np.testing.assert_array_equal(a.env_steps[rows_a], b.env_steps[rows_b])
    np.testing.assert_array_equal(a.all_starts_success[rows_a], b.all_starts_success[rows_b])


def assert_same_fit(a: fit.FitResult, b: fit.FitResult) -> None:
    """Bit-identical results, chunk count and per-chunk evaluations of two fits."""
    assert a.chunks == b.chunks
    assert_results_equal(a, b)
    for name in a.evals:
        np.testing.assert_array_equal(b.evals[name], a.evals[name], name)


def recorded(result: fit.FitResult, run: int) -> np.ndarray:
    return ~np.isnan(result.metrics["length"][run])


class Interrupted(Exception):
    """Stands in for a kill between chunks."""


# ------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def lockstep() -> fit.FitResult:
    return run_fit(LOCKSTEP, SEEDS)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A checkpoint left by a run killed after chunk 2, and a copy of its bytes."""
    path = tmp_path_factory.mktemp("resume") / "run.npz"

    def kill(chunk: int) -> None:
        if chunk == 2:
            raise Interrupted

    with pytest.raises(Interrupted):
        run_fit(LOCKSTEP, SEEDS, checkpoint=path, on_chunk=kill)
    return path, path.read_bytes()


@pytest.fixture(scope="module")
def resumed(interrupted):
    path, _ = interrupted
    chunks: list[int] = []
    result = run_fit(LOCKSTEP, SEEDS, checkpoint=path, on_chunk=chunks.append)
    return result, chunks


@pytest.fixture(scope="module")
def learned() -> fit.FitResult:
    """Three seeds learning the easy task, and one whose learning rate is ~0."""
    frozen = small("easy", f"easy.episodes={M}", "dqn.lr=1e-12")
    return run_fit([LEARN, LEARN, LEARN, frozen], [0, 1, 2, 0])


# ------------------------------------------------------------------- lockstep fit


@pytest.mark.slow
def test_fit__result_shapes(lockstep):
    n = len(LOCKSTEP)
    for name in records.METRICS:
        chex.assert_shape(lockstep.metrics[name], (n, M))
    for value in lockstep.final.values():
        chex.assert_shape(value, (n, runspec.N_STAGES))
    for name, value in lockstep.evals.items():
        expected = (
            (n, lockstep.chunks) if name == "env_steps" else (n, lockstep.chunks, runspec.N_STAGES)
        )
        chex.assert_shape(value, expected)
    for value in (lockstep.all_starts_success, lockstep.failed_episode, lockstep.updates):
        chex.assert_shape(value, (n,))
    chex.assert_shape(lockstep.env_steps, (n,))
    for leaf in jax.tree.leaves(lockstep.params):
        assert leaf.shape[0] == n
    np.testing.assert_array_equal(lockstep.failed_episode, -1)


@pytest.mark.slow
def test_fit__two_seeds_give_different_results(lockstep):
    a, b = RUN_EASY, RUN_EASY_SEED1
    assert not np.array_equal(
        lockstep.metrics["episode_return"][a], lockstep.metrics["episode_return"][b]
    )
    leaves = jax.tree.leaves(lockstep.params)
    assert all(not np.array_equal(x[a], x[b]) for x in leaves), "same weights for two seeds"


@pytest.mark.slow
def test_fit__same_seed_is_bit_identical_in_another_call_and_order(lockstep):
    # The runs of LOCKSTEP in another order (so on other devices and lanes).
    order = [RUN_EASY_SEED1, RUN_NEAR, RUN_EASY, RUN_CURRICULUM]
    again = run_fit([LOCKSTEP[i] for i in order], [SEEDS[i] for i in order])
    assert_results_equal(lockstep, again, rows_a=order)


@pytest.mark.slow
def test_fit__budgets_in_episodes_each_run_records_exactly_its_budget(lockstep):
    for run, cfg in enumerate(LOCKSTEP):
        mask = recorded(lockstep, run)
        assert mask.sum() == cfg.total_episodes
        assert mask[: cfg.total_episodes].all(), "episodes must fill the front"
        for name in records.METRICS:
            assert np.isnan(lockstep.metrics[name][run][cfg.total_episodes :]).all(), name


@pytest.mark.slow
def test_fit__a_run_stops_stepping_and_learning_at_its_own_budget(lockstep):
    lengths = lockstep.metrics["length"]
    assert lockstep.env_steps[RUN_EASY] < lockstep.env_steps[RUN_CURRICULUM]
    for run in (RUN_EASY, RUN_EASY_SEED1, RUN_NEAR):
        steps = int(np.nansum(lengths[run]))
        # No step after the budget: the run's step count is its episodes' lengths...
        assert lockstep.env_steps[run] == steps
        assert lockstep.evals["env_steps"][run][-1] == steps
        # ...and one update per step once learning_starts transitions are stored.
        assert abs(int(lockstep.updates[run]) - (steps - LEARNING_STARTS)) <= 1


@pytest.mark.slow
def test_fit__env_steps_metric_is_cumulative_episode_length(lockstep):
    for run in range(len(LOCKSTEP)):
        mask = recorded(lockstep, run)
        lengths = lockstep.metrics["length"][run][mask]
        np.testing.assert_array_equal(lockstep.metrics["env_steps"][run][mask], np.cumsum(lengths))


# --------------------------------------------------------------------- curriculum


@pytest.mark.slow
def test_fit__curriculum_records_easy_then_hard_episodes(lockstep):
    stage = lockstep.metrics["stage"]
    n_easy, n_hard = CURRICULUM.easy.episodes, CURRICULUM.hard.episodes
    expected = np.full(M, np.nan)
    expected[:n_easy] = 0
    expected[n_easy : n_easy + n_hard] = 1
    np.testing.assert_array_equal(stage[RUN_CURRICULUM], expected)
    # The easy-only run beside it: its 20 episodes, stage 0, then NaN.
    expected_easy = np.full(M, np.nan)
    expected_easy[: EASY.easy.episodes] = 0
    np.testing.assert_array_equal(stage[RUN_EASY], expected_easy)


@pytest.mark.slow
def test_fit__stage_env_steps_end_at_each_stages_last_episode_under_episode_budgets(lockstep):
    # the recorded steps of each stage are those the episodes' env_steps imply
    chex.assert_shape(lockstep.stage_env_steps, (len(LOCKSTEP), runspec.N_STAGES))
    ends = lockstep.metrics["env_steps"][RUN_CURRICULUM]
    n_easy = CURRICULUM.easy.episodes
    easy_end, run_end = ends[n_easy - 1], lockstep.env_steps[RUN_CURRICULUM]
    np.testing.assert_array_equal(
        lockstep.stage_env_steps[RUN_CURRICULUM], [easy_end, run_end - easy_end]
    )
    np.testing.assert_array_equal(lockstep.stage_env_steps[RUN_EASY], [lockstep.env_steps[0], 0])


@pytest.mark.slow
def test_fit__curriculum_first_stage_is_the_easy_run_of_the_same_seed(lockstep):
    n_easy = CURRICULUM.easy.episodes
    for name in records.METRICS:
        np.testing.assert_array_equal(
            lockstep.metrics[name][RUN_CURRICULUM][:n_easy],
            lockstep.metrics[name][RUN_EASY][:n_easy],
            name,
        )


@pytest.mark.slow
def test_fit__curriculum_hard_stage_starts_with_a_fresh_buffer(lockstep):
    stage, lengths = lockstep.metrics["stage"][RUN_CURRICULUM], lockstep.metrics["length"]
    easy_steps = int(np.nansum(lengths[RUN_CURRICULUM][stage == 0]))
    hard_steps = int(np.nansum(lengths[RUN_CURRICULUM][stage == 1]))
    assert lockstep.env_steps[RUN_CURRICULUM] == easy_steps + hard_steps
    # Emptied at the switch, the buffer needs learning_starts new transitions again; a
    # kept buffer would give LEARNING_STARTS more updates.
    expected = (easy_steps - LEARNING_STARTS) + (hard_steps - LEARNING_STARTS)
    assert abs(int(lockstep.updates[RUN_CURRICULUM]) - expected) <= 2


# ------------------------------------------------------------------------ metrics


@pytest.mark.slow
def test_fit__episode_ends_in_success_or_truncation_at_max_steps(lockstep):
    n_truncated = 0
    for run, cfg in enumerate(LOCKSTEP):
        mask = recorded(lockstep, run)
        length = lockstep.metrics["length"][run][mask]
        success = lockstep.metrics["success"][run][mask]
        stage = lockstep.metrics["stage"][run][mask].astype(int)
        max_steps = np.array([s.max_steps for s in cfg.stages])[stage]
        assert set(np.unique(success)) <= {0.0, 1.0}
        assert np.all((length >= 1) & (length <= max_steps))
        # Not a success: the episode was cut at exactly max_steps.
        np.testing.assert_array_equal(length[success == 0], max_steps[success == 0])
        n_truncated += int(np.sum(success == 0))
    assert n_truncated > 0


@pytest.mark.slow
def test_fit__one_step_success_returns_exactly_1000(lockstep):
    mask = recorded(lockstep, RUN_NEAR)
    m = {k: v[RUN_NEAR][mask] for k, v in lockstep.metrics.items()}
    one = (m["success"] == 1) & (m["length"] == 1)
    assert one.sum() >= 1
    np.testing.assert_array_equal(m["episode_return"][one], 1000.0)
    np.testing.assert_array_equal(m["discounted_return"][one], 1000.0)
    # Two steps: r_0 + 1000 undiscounted, r_0 + 0.98 * 1000 discounted.
    two = (m["success"] == 1) & (m["length"] == 2)
    np.testing.assert_allclose(
        m["episode_return"][two] - m["discounted_return"][two], 1000 * (1 - 0.98), atol=1e-3
    )


@pytest.mark.slow
def test_fit__overestimation_is_max_q_minus_exact_value_of_visited_states(lockstep):
    mask = recorded(lockstep, RUN_NEAR)
    m = {k: v[RUN_NEAR][mask] for k, v in lockstep.metrics.items()}
    one = m["length"] == 1
    assert one.sum() >= 1
    # One step visits only the start: mean max Q - mean overestimation = V*(start).
    v_start = float(runspec.make_spec(NEAR).v_start[0])
    np.testing.assert_allclose(
        m["mean_max_q"][one] - m["mean_overestimation"][one], v_start, rtol=1e-5
    )


@pytest.mark.slow
def test_fit__q_statistics_are_finite_in_clamp_mode(lockstep):
    for run in range(len(LOCKSTEP)):
        mask = recorded(lockstep, run)
        for name in records.METRICS:
            assert np.isfinite(lockstep.metrics[name][run][mask]).all(), name


# ----------------------------------------------------------------------- learning


@pytest.mark.slow
def test_fit__learns_the_easy_task(learned):
    fraction = learned.final["greedy_fraction"][:3, 0]
    success = learned.final["greedy_success"][:3, 0]
    assert success.sum() >= 2, fraction
    assert np.median(fraction) > 0.8, fraction
    assert np.all(fraction[success] > 0.8), fraction
    # The greedy path is near the optimal one (8 steps from the easy start).
    steps = learned.final["greedy_steps"][:3, 0][success]
    assert np.all(steps <= 2 * learned.final["optimal_steps"][0, 0])


@pytest.mark.slow
def test_fit__without_learning_the_greedy_policy_fails(learned):
    fraction = learned.final["greedy_fraction"][:, 0]
    assert not learned.final["greedy_success"][3, 0]
    assert fraction[3] < 0.5
    assert fraction[3] < fraction[:3].min() - 0.3


# ----------------------------------------------------------------------- resume


@pytest.mark.slow
def test_fit__resumed_after_kill_equals_uninterrupted_bit_for_bit(lockstep, resumed):
    result, chunks = resumed
    assert lockstep.chunks > 2, "the kill must fall before the end"
    # It carried on from chunk 3, not from scratch...
    assert chunks == list(range(3, lockstep.chunks + 1))
    # ...and ended exactly where the uninterrupted run did.
    assert_same_fit(lockstep, result)


@pytest.mark.slow
def test_fit__resumed_on_another_device_count_and_tile_equals_uninterrupted(
    lockstep, interrupted, tmp_path
):
    # Written on two devices (two runs each, no pads); resumed on one device in tiles of
    # three, so two pads start afresh beside the four restored runs.
    _, data = interrupted
    path = tmp_path / "moved.npz"
    path.write_bytes(data)
    result = run_fit(LOCKSTEP, SEEDS, checkpoint=path, devices=jax.devices()[:1], tile=3)
    assert_same_fit(lockstep, result)


@pytest.mark.slow
def test_fit__truncated_checkpoint_raises_corrupt_file_error_naming_it(interrupted, tmp_path):
    _, data = interrupted
    path = tmp_path / "cut.npz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(io.CorruptFileError, match="cut.npz") as info:
        run_fit(LOCKSTEP, SEEDS, checkpoint=path)
    assert str(path) in str(info.value)


@pytest.mark.slow
def test_fit__checkpoint_of_other_seeds_raises_instead_of_resuming(interrupted, tmp_path):
    _, data = interrupted
    path = tmp_path / "other.npz"
    path.write_bytes(data)
    with pytest.raises(io.CorruptFileError, match="another config"):
        run_fit(LOCKSTEP, [5, 0, 1, 0], checkpoint=path)


# ------------------------------------------------------------- without training


def test_fit__one_seed_per_config_and_a_positive_tile_are_required():
    with pytest.raises(ValueError, match="one seed per config"):
        fit.fit([EASY, EASY], [0])
    with pytest.raises(ValueError, match="tile"):
        fit.fit([EASY], [0], tile=0)
    reduced = config.apply_overrides(EASY, ["env.action_set=reduced"])
    with pytest.raises(ValueError, match="static shape"):
        fit.fit([EASY, reduced], [0, 0])


def test_fit__validates_each_distinct_config_once(monkeypatch):
    calls = []

    def counting_check(cfg):
        calls.append(cfg)
        raise config.ConfigError("stop before compiling")

    monkeypatch.setattr(config, "_check_once", counting_check)
    with pytest.raises(config.ConfigError, match="stop"):
        fit.fit([EASY, EASY, EASY], [0, 1, 2])
    assert calls == [EASY]


def test_validate__checks_each_distinct_config_once_before_the_specs(monkeypatch):
    calls = []
    real = config._check
    monkeypatch.setattr(
        config, "_check_once", functools.lru_cache(lambda cfg: calls.append(cfg) or real(cfg))
    )
    fit._check([EASY, CURRICULUM, EASY, CURRICULUM], [0, 1, 2, 3], fit.TILE)
    train.make_train(EASY)
    runspec.make_spec(EASY)
    runspec.make_spec(CURRICULUM)
    assert calls == [EASY, CURRICULUM]


@pytest.mark.slow
def test_fit__narrower_tiles_for_the_last_runs_give_the_untiled_bits():
    # Dealt round-robin, each device holds one short and one long run (a tile of 2); once
    # the short ones end, each device's one long run is moved to its tile of one.
    short = config.apply_overrides(EASY, ["easy.episodes=2"])
    configs, seeds = [short, short, EASY, EASY], [0, 1, 2, 3]
    narrowed = run_fit(configs, seeds)
    untiled = run_fit(configs, seeds, tile=None)
    assert narrowed.tile_widths[0] == 2 and narrowed.tile_widths[-1] == 1
    assert narrowed.moves == 1 and set(untiled.tile_widths) == {2}
    assert narrowed.lane_steps < untiled.lane_steps
    for name in narrowed.metrics:
        np.testing.assert_array_equal(narrowed.metrics[name], untiled.metrics[name], err_msg=name)
    for a, b in zip(jax.tree.leaves(narrowed.params), jax.tree.leaves(untiled.params), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(narrowed.all_starts_success, untiled.all_starts_success)


@pytest.mark.slow
def test_fit__runs_moved_to_the_idle_device_keep_their_own_evaluations():
    # Dealt round-robin in tiles of one, one device holds both long runs and the other
    # both short ones; once the short runs end, one long run is moved to the idle
    # device. It must take its spec along, and every chunk's evaluations, before the
    # move and after it, must stay in its run's row.
    short = config.apply_overrides(EASY, ["easy.episodes=2"])
    configs, seeds = [EASY, short, EASY, short], [0, 1, 2, 3]
    moved = run_fit(configs, seeds, tile=1)
    untiled = run_fit(configs, seeds, tile=None)
    assert moved.moves == 1 and moved.chunks > 2
    assert_same_fit(moved, untiled)


# A 2-stage and a 4-stage automatic curriculum on the paper's hard map (one program).
AUTO_TWO = small("auto", "auto.stages=1", "auto.episodes=4", "hard.episodes=3", "hard.max_steps=50")
AUTO_FOUR = small(
    "auto", "auto.stages=3", "auto.episodes=3", "hard.episodes=3", "hard.max_steps=50"
)


@pytest.mark.slow
def test_fit__a_group_of_two_and_four_stage_runs_gives_each_its_bits_alone():
    mixed = run_fit([AUTO_TWO, AUTO_FOUR, AUTO_TWO], [0, 0, 1])
    alone_two = run_fit([AUTO_TWO, AUTO_TWO], [0, 1])
    alone_four = run_fit([AUTO_FOUR], [0])
    chex.assert_shape(mixed.final["greedy_return"], (3, 4))
    chex.assert_shape(alone_two.final["greedy_return"], (2, 2))
    for rows, alone in (([0, 2], alone_two), ([1], alone_four)):
        n = alone.final["greedy_return"].shape[1]
        for name in mixed.metrics:
            np.testing.assert_array_equal(mixed.metrics[name][rows], alone.metrics[name])
        for name in mixed.final:
            np.testing.assert_array_equal(mixed.final[name][rows, :n], alone.final[name])
        np.testing.assert_array_equal(mixed.stage_env_steps[rows, :n], alone.stage_env_steps)
        picked = jax.tree.map(lambda x, r=rows: x[r], mixed.params)
        chex.assert_trees_all_equal(picked, alone.params)
    # the 2-stage runs' padding stages never ran
    assert (mixed.stage_env_steps[[0, 2], 2:] == 0).all()
    assert (mixed.metrics["stage"][1, :12] == np.repeat([0, 1, 2, 3], 3)).all()


def test_progress_total__counts_steps_only_when_every_stage_has_a_step_budget():
    steps = small("hard", "hard.episodes=100", "hard.env_steps=300")
    auto = small("auto", "auto.env_steps=50", "hard.env_steps=300")  # 2 bands + hard
    assert steps.step_budget == 300 and auto.step_budget == 400
    assert fit.progress_total([steps, auto]) == ("step", 700)
    no_band_budget = small("auto", "hard.env_steps=300")
    assert no_band_budget.step_budget == 0
    assert fit.progress_total([steps, no_band_budget]) == (
        "ep", steps.total_episodes + no_band_budget.total_episodes
    )  # fmt: skip


def test_progress_bar__draws_on_stderr_and_a_disabled_one_draws_nothing_but_keeps_its_unit(
    capsys,
):
    shown = progress.bar(10, "episodes", "ep")
    shown.update(4)
    shown.close()
    drawn = capsys.readouterr()
    assert "episodes" in drawn.err and "4/10" in drawn.err and drawn.out == ""
    assert shown.unit == "ep" and shown.smoothing == progress.SMOOTHING
    hidden = progress.bar(10, "env steps", "step", enabled=False, smoothing=0.05)
    hidden.update(3)
    hidden.close()
    assert hidden.unit == "step" and capsys.readouterr() == ("", "")


@pytest.mark.parametrize(
    ("given", "label", "enabled"),
    [(True, "episodes", True), ("group 1/3", "group 1/3", True), (False, "episodes", False)],
)
def test_fit_progress__its_bar_is_progress_bar_labelled_by_the_caller_or_its_unit(
    monkeypatch, given, label, enabled
):
    made = []
    monkeypatch.setattr(fit, "progress_bar", lambda *args, **kw: made.append((args, kw)) or "bar")
    assert fit._progress(given, [EASY, EASY]) == "bar"
    assert made == [((2 * EASY.total_episodes, label, "ep"), {"enabled": enabled})]
    caller = _Bar("step")
    assert fit._progress(caller, [EASY]).bar is caller and len(made) == 1  # the caller's own


class _Bar:
    """A progress bar that keeps what it is given."""

    def __init__(self, unit: str) -> None:
        self.unit, self.counts = unit, []

    def update(self, n: int) -> None:
        self.counts.append(n)


@pytest.mark.slow
def test_fit__a_step_budget_bar_ends_at_the_runs_step_budgets():
    cfg = small("hard", f"hard.episodes={M}", "hard.env_steps=300")
    bar = _Bar("step")
    result = fit.fit([cfg, cfg], [0, 1], max_episodes=M, progress=bar)
    np.testing.assert_array_equal(result.env_steps, [300, 300])
    assert sum(bar.counts) == 600 and all(n >= 0 for n in bar.counts)
    episodes = _Bar("ep")
    result = fit.fit([cfg, cfg], [0, 1], max_episodes=M, progress=episodes)
    assert sum(episodes.counts) == int(np.isfinite(result.metrics["episode_return"]).sum())


@pytest.mark.slow
def test_fit__penalty_all_starts_rates_as_each_runs_alone():
    """The all-starts program vmaps penalty mode's search over the runs with a shared
    loop (``optimal.reaches_visited``'s axis name): each run's rate as asked alone."""
    cfg = small("easy", "env.bounds=penalty", f"easy.episodes={M}")
    result = run_fit([cfg] * 3, [0, 1, 2])
    trainer = train.make_train(cfg, max_episodes=M)
    rate = jax.jit(evaluate.make_evaluate(cfg, trainer.network).evaluate_all_starts)
    spec = runspec.make_spec(cfg)
    alone = [float(rate(jax.tree.map(lambda x, i=i: x[i], result.params), spec)) for i in range(3)]
    np.testing.assert_array_equal(result.all_starts_success, np.asarray(alone, np.float32))
    assert len(set(alone)) > 1  # the runs' policies differ


@pytest.mark.slow
def test_fit__compile_seconds_count_the_all_starts_and_run_inputs_compiles(monkeypatch):
    """Every program's compile (or load) is in ``compile_seconds``: the all-starts
    program's at the fit's end (the last compile, slowed by ``delay``) and those JAX
    reports while the run inputs are made (one of ``inputs`` seconds) add at least that."""
    delay, inputs, seconds = 2.0, 1.5, []
    compiled, run_inputs = fit._Compiler.compiled, fit._run_inputs

    class Slow:  # the all-starts program, its lowering ``delay`` slower
        def __init__(self, program):
            self.program = program

        def lower(self, *args):
            time.sleep(delay)
            return self.program.lower(*args)

    def timed(self, program, args):  # what each compile added to the fit's count
        before = self.seconds
        out = compiled(self, Slow(program) if program is last[0] else program, args)
        seconds.append(self.seconds - before)
        return out

    def made(*args):
        jax.monitoring.record_event_duration_secs(
            "/jax/core/compile/backend_compile_duration", inputs
        )
        return run_inputs(*args)

    programs = fit._programs
    last = [None]

    def named(*args):
        out = programs(*args)
        last[0] = out.all_starts
        return out

    monkeypatch.setattr(fit._Compiler, "compiled", timed)
    monkeypatch.setattr(fit, "_run_inputs", made)
    monkeypatch.setattr(fit, "_programs", named)
    result = run_fit(LOCKSTEP, SEEDS)
    assert len(seconds) >= 4  # init, a chunk program, the evaluation, all starts
    assert seconds[-1] >= delay, "the all-starts program's compile, counted last"
    assert min(seconds) > 0, "every compile counted"
    # and the run inputs' (the one recorded here and their own, if any):
    assert result.compile_seconds >= sum(seconds) + inputs - 1e-9
