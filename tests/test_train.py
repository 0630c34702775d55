"""Tests for ``carryjax.train``: target copies, seeds, learning, budgets, stages, metrics,
checkpoints and the CLI, through the public API only (``make_train``, ``make_spec``,
``fit``, ``save_checkpoint``/``load_checkpoint``, ``main``).

Budget: every ``fit`` call here has four runs, the same static shape and ``M`` episodes
of metrics, so all of them lower to one program; the session's persistent compilation
cache (tests/conftest.py) turns every compile after the first into a load.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import chex
import jax
import jax.extend.core
import numpy as np
import pytest

from carryjax import config as C
from carryjax import env as E
from carryjax import io
from carryjax import train as T

M = 60  # length of every fit's per-episode metric arrays
SMALL = [
    "dqn.capacity=2000",
    "dqn.learning_starts=50",
    "chunk_steps=500",
    "easy.max_steps=200",
    "hard.max_steps=200",
]
LEARNING_STARTS = 50


def small(schedule: str, *extra: str) -> C.TrainConfig:
    return C.apply_overrides(C.TrainConfig(schedule=schedule), [*SMALL, *extra])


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


def fit(configs, seeds, **kwargs) -> T.FitResult:
    return T.fit(configs, seeds, max_episodes=M, progress=False, **kwargs)


def assert_results_equal(a: T.FitResult, b: T.FitResult, rows_a=slice(None), rows_b=slice(None)):
    """Bit-identical results (NaNs in the same places) for the given rows of each."""
    for name in T.METRICS:
        np.testing.assert_array_equal(a.metrics[name][rows_a], b.metrics[name][rows_b], name)
    for name in a.final:
        np.testing.assert_array_equal(a.final[name][rows_a], b.final[name][rows_b], name)
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_array_equal(x[rows_a], y[rows_b])
    np.testing.assert_array_equal(a.updates[rows_a], b.updates[rows_b])
    np.testing.assert_array_equal(a.env_steps[rows_a], b.env_steps[rows_b])
    np.testing.assert_array_equal(a.all_starts_success[rows_a], b.all_starts_success[rows_b])


def assert_same_fit(a: T.FitResult, b: T.FitResult) -> None:
    """Bit-identical results, chunk count and per-chunk evaluations of two fits."""
    assert a.chunks == b.chunks
    assert_results_equal(a, b)
    for name in a.evals:
        np.testing.assert_array_equal(b.evals[name], a.evals[name], name)


def recorded(result: T.FitResult, run: int) -> np.ndarray:
    return ~np.isnan(result.metrics["length"][run])


class Interrupted(Exception):
    """Stands in for a kill between chunks."""


# ------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def lockstep() -> T.FitResult:
    return fit(LOCKSTEP, SEEDS)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A checkpoint left by a run killed after chunk 2, and a copy of its bytes."""
    path = tmp_path_factory.mktemp("resume") / "run.npz"

    def kill(chunk: int) -> None:
        if chunk == 2:
            raise Interrupted

    with pytest.raises(Interrupted):
        fit(LOCKSTEP, SEEDS, checkpoint=path, on_chunk=kill)
    return path, path.read_bytes()


@pytest.fixture(scope="module")
def resumed(interrupted):
    path, _ = interrupted
    chunks: list[int] = []
    result = fit(LOCKSTEP, SEEDS, checkpoint=path, on_chunk=chunks.append)
    return result, chunks


@pytest.fixture(scope="module")
def learned() -> T.FitResult:
    """Three seeds learning the easy task, and one whose learning rate is ~0."""
    frozen = small("easy", f"easy.episodes={M}", "dqn.lr=1e-12")
    return fit([LEARN, LEARN, LEARN, frozen], [0, 1, 2, 0])


# ------------------------------------------------------------- one run, step by step

STEPPED = small(
    "easy",
    "easy.target_period=7",
    "dqn.learning_starts=10",
    "easy.max_steps=20",
    "easy.episodes=100",
)
N_STEPS = 300


@pytest.fixture(scope="module")
def stepped():
    """``N_STEPS`` jitted ``trainer.step`` calls of one run: the state after each."""
    trainer = T.make_train(STEPPED)
    spec = T.make_spec(STEPPED)
    step = jax.jit(trainer.step)
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0), spec)
    states = [state]
    for _ in range(N_STEPS):
        state = step(state, spec)
        states.append(jax.device_get(state))
    return states


def trees_equal(a, b) -> bool:
    return all(
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def test_step__target_copied_exactly_every_target_period_updates(stepped):
    copies = 0
    for state in stepped:
        updates = int(state.updates)
        same = trees_equal(state.params, state.target_params)
        if updates == 0:
            assert same, "the target starts as a copy of the online network"
        elif updates % 7 == 0:
            assert same, f"no target copy at update {updates}"
            copies += 1
        else:
            assert not same, f"target equals online at update {updates}, not a multiple of 7"
    assert copies == (N_STEPS - 10 + 1) // 7  # first update at the 10th transition


def test_step__one_update_per_env_step_after_learning_starts(stepped):
    updates = np.array([int(s.updates) for s in stepped])
    env_steps = np.array([int(s.env_steps) for s in stepped])
    np.testing.assert_array_equal(env_steps, np.arange(N_STEPS + 1))
    # No update before learning_starts transitions are stored, then one per step.
    np.testing.assert_array_equal(updates, np.maximum(env_steps - 10 + 1, 0))


def test_step__only_successes_are_stored_as_terminal_not_truncations(stepped):
    # SPEC: truncation is not a terminal state; the TD target must still bootstrap.
    state = stepped[-1]
    size = int(state.buffer.size)
    assert size == N_STEPS
    data = jax.tree.map(lambda x: np.asarray(x[:size]), state.buffer.data)
    params = C.env_params(STEPPED.env, STEPPED.easy)
    is_success = jax.vmap(E.is_success, (0, None))
    success = np.asarray(is_success(data.next_cells.astype(np.int32), params))
    np.testing.assert_array_equal(data.terminated, success)
    n_truncated = int(state.episodes) - int(success.sum())
    assert n_truncated >= 3, "want truncated episodes to check"


def test_run_chunk__leaves_out_no_update_and_equals_the_state_step_by_step(stepped):
    # run_chunk skips the loss, gradient and Adam in steps where no run learns (here the
    # first learning_starts - 1 = 9): the states must still be those of trainer.step.
    trainer = T.make_train(STEPPED)
    spec = T.stack([T.make_spec(STEPPED)])
    first = jax.jit(jax.vmap(trainer.init))(jax.random.PRNGKey(0)[None], spec)
    chunk = jax.jit(trainer.run_chunk)
    for n_steps in (9, 10, 11, N_STEPS):
        state = jax.device_get(chunk(first, spec, n_steps))
        expected = stepped[n_steps]
        assert int(state.updates[0]) == int(expected.updates) == max(n_steps - 9, 0)
        chex.assert_trees_all_equal(jax.tree.map(lambda x: x[0], state), expected)


def _random_primitives(jaxpr) -> int:
    """``jax.random`` draws in a jaxpr (``random_bits``, ``random_split``, ``random_fold_in``
    and the ``threefry2x32`` hash), nested jaxprs (jit, vmap, custom VJPs, loops) included."""
    names = ("random_bits", "random_split", "random_fold_in", "threefry2x32")
    count = 0
    for eqn in jaxpr.eqns:
        count += eqn.primitive.name in names
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            count += _random_primitives(sub)
    return count


def test_step__makes_one_jax_random_draw_the_environments_slip_noise():
    # On CPU each threefry call of jax.random is a rolled loop of ~60 small XLA ops run
    # one by one; the step once made 19 (jax.random.randint alone makes 3). It draws
    # with carryjax.rng instead (JAX's words as straight-line ops XLA fuses), but for the
    # environment's slip noise: the environment is also stepped over thousands of
    # episodes at once, where JAX's loop is the faster (carryjax.env._executed_action).
    trainer = T.make_train(STEPPED)
    spec = T.make_spec(STEPPED)
    state = trainer.init(jax.random.PRNGKey(0), spec)
    assert _random_primitives(jax.make_jaxpr(trainer.step)(state, spec).jaxpr) == 1
    params = C.env_params(STEPPED.env, STEPPED.easy)
    env_state = jax.tree.map(lambda x: x[0], state.env_state)  # one of its n_envs
    env_step = jax.make_jaxpr(E.step)(state.key, env_state, 0, params).jaxpr
    assert _random_primitives(env_step) == 1


def test_make_train__network_has_one_output_per_action():
    assert T.make_train(EASY).network.n_actions == 25
    reduced = C.apply_overrides(EASY, ["env.action_set=reduced"])
    assert T.make_train(reduced).network.n_actions == 10
    assert tuple(T.make_train(EASY).network.hidden) == (16, 32)


# ------------------------------------------------------------------- lockstep fit


def test_fit__result_shapes(lockstep):
    n = len(LOCKSTEP)
    for name in T.METRICS:
        chex.assert_shape(lockstep.metrics[name], (n, M))
    for value in lockstep.final.values():
        chex.assert_shape(value, (n, T.N_STAGES))
    for name, value in lockstep.evals.items():
        expected = (n, lockstep.chunks) if name == "env_steps" else (n, lockstep.chunks, T.N_STAGES)
        chex.assert_shape(value, expected)
    for value in (lockstep.all_starts_success, lockstep.failed_episode, lockstep.updates):
        chex.assert_shape(value, (n,))
    chex.assert_shape(lockstep.env_steps, (n,))
    for leaf in jax.tree.leaves(lockstep.params):
        assert leaf.shape[0] == n
    np.testing.assert_array_equal(lockstep.failed_episode, -1)


def test_fit__two_seeds_give_different_results(lockstep):
    a, b = RUN_EASY, RUN_EASY_SEED1
    assert not np.array_equal(
        lockstep.metrics["episode_return"][a], lockstep.metrics["episode_return"][b]
    )
    leaves = jax.tree.leaves(lockstep.params)
    assert all(not np.array_equal(x[a], x[b]) for x in leaves), "same weights for two seeds"


def test_fit__same_seed_is_bit_identical_in_another_call_and_order(lockstep):
    # The runs of LOCKSTEP in another order (so on other devices and lanes).
    order = [RUN_EASY_SEED1, RUN_NEAR, RUN_EASY, RUN_CURRICULUM]
    again = fit([LOCKSTEP[i] for i in order], [SEEDS[i] for i in order])
    assert_results_equal(lockstep, again, rows_a=order)


def test_fit__budgets_in_episodes_each_run_records_exactly_its_budget(lockstep):
    for run, config in enumerate(LOCKSTEP):
        mask = recorded(lockstep, run)
        assert mask.sum() == config.total_episodes
        assert mask[: config.total_episodes].all(), "episodes must fill the front"
        for name in T.METRICS:
            assert np.isnan(lockstep.metrics[name][run][config.total_episodes :]).all(), name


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


def test_fit__env_steps_metric_is_cumulative_episode_length(lockstep):
    for run in range(len(LOCKSTEP)):
        mask = recorded(lockstep, run)
        lengths = lockstep.metrics["length"][run][mask]
        np.testing.assert_array_equal(lockstep.metrics["env_steps"][run][mask], np.cumsum(lengths))


# --------------------------------------------------------------------- curriculum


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


def test_fit__curriculum_first_stage_is_the_easy_run_of_the_same_seed(lockstep):
    n_easy = CURRICULUM.easy.episodes
    for name in T.METRICS:
        np.testing.assert_array_equal(
            lockstep.metrics[name][RUN_CURRICULUM][:n_easy],
            lockstep.metrics[name][RUN_EASY][:n_easy],
            name,
        )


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


def test_fit__episode_ends_in_success_or_truncation_at_max_steps(lockstep):
    n_truncated = 0
    for run, config in enumerate(LOCKSTEP):
        mask = recorded(lockstep, run)
        length = lockstep.metrics["length"][run][mask]
        success = lockstep.metrics["success"][run][mask]
        stage = lockstep.metrics["stage"][run][mask].astype(int)
        max_steps = np.array([s.max_steps for s in config.stages])[stage]
        assert set(np.unique(success)) <= {0.0, 1.0}
        assert np.all((length >= 1) & (length <= max_steps))
        # Not a success: the episode was cut at exactly max_steps.
        np.testing.assert_array_equal(length[success == 0], max_steps[success == 0])
        n_truncated += int(np.sum(success == 0))
    assert n_truncated > 0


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


def test_fit__overestimation_is_max_q_minus_exact_value_of_visited_states(lockstep):
    mask = recorded(lockstep, RUN_NEAR)
    m = {k: v[RUN_NEAR][mask] for k, v in lockstep.metrics.items()}
    one = m["length"] == 1
    assert one.sum() >= 1
    # One step visits only the start: mean max Q - mean overestimation = V*(start).
    v_start = float(T.make_spec(NEAR).v_start[0])
    np.testing.assert_allclose(
        m["mean_max_q"][one] - m["mean_overestimation"][one], v_start, rtol=1e-5
    )


def test_fit__q_statistics_are_finite_in_clamp_mode(lockstep):
    for run in range(len(LOCKSTEP)):
        mask = recorded(lockstep, run)
        for name in T.METRICS:
            assert np.isfinite(lockstep.metrics[name][run][mask]).all(), name


# ----------------------------------------------------------------------- learning


def test_fit__learns_the_easy_task(learned):
    fraction = learned.final["greedy_fraction"][:3, 0]
    success = learned.final["greedy_success"][:3, 0]
    assert success.sum() >= 2, fraction
    assert np.median(fraction) > 0.8, fraction
    assert np.all(fraction[success] > 0.8), fraction
    # The greedy path is near the optimal one (8 steps from the easy start).
    steps = learned.final["greedy_steps"][:3, 0][success]
    assert np.all(steps <= 2 * learned.final["optimal_steps"][0, 0])


def test_fit__without_learning_the_greedy_policy_fails(learned):
    fraction = learned.final["greedy_fraction"][:, 0]
    assert not learned.final["greedy_success"][3, 0]
    assert fraction[3] < 0.5
    assert fraction[3] < fraction[:3].min() - 0.3


# ----------------------------------------------------------------------- resume


def test_fit__resumed_after_kill_equals_uninterrupted_bit_for_bit(lockstep, resumed):
    result, chunks = resumed
    assert lockstep.chunks > 2, "the kill must fall before the end"
    # It carried on from chunk 3, not from scratch...
    assert chunks == list(range(3, lockstep.chunks + 1))
    # ...and ended exactly where the uninterrupted run did.
    assert_same_fit(lockstep, result)


def test_fit__resumed_on_another_device_count_and_tile_equals_uninterrupted(
    lockstep, interrupted, tmp_path
):
    # Written on two devices (two runs each, no pads); resumed on one device in tiles of
    # three, so two pads start afresh beside the four restored runs.
    _, data = interrupted
    path = tmp_path / "moved.npz"
    path.write_bytes(data)
    result = fit(LOCKSTEP, SEEDS, checkpoint=path, devices=jax.devices()[:1], tile=3)
    assert_same_fit(lockstep, result)


def test_fit__truncated_checkpoint_raises_corrupt_file_error_naming_it(interrupted, tmp_path):
    _, data = interrupted
    path = tmp_path / "cut.npz"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(io.CorruptFileError, match="cut.npz") as info:
        fit(LOCKSTEP, SEEDS, checkpoint=path)
    assert str(path) in str(info.value)


def test_fit__checkpoint_of_other_seeds_raises_instead_of_resuming(interrupted, tmp_path):
    _, data = interrupted
    path = tmp_path / "other.npz"
    path.write_bytes(data)
    with pytest.raises(io.CorruptFileError, match="another config"):
        fit(LOCKSTEP, [5, 0, 1, 0], checkpoint=path)


def test_checkpoint__round_trip_and_truncation(stepped, tmp_path):
    state = stepped[-1]
    path = tmp_path / "state.npz"
    host = {"chunk": 3, "elapsed": 1.5}
    T.save_checkpoint(path, state, host, "abc")
    loaded, host_back = T.load_checkpoint(path, state, "abc")
    for x, y in zip(jax.tree.leaves(loaded), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(x, y)  # metrics hold NaNs: equal where both are
    assert int(host_back["chunk"]) == 3 and float(host_back["elapsed"]) == 1.5
    with pytest.raises(io.CorruptFileError):
        T.load_checkpoint(path, state, "other")
    shutil.copy(path, tmp_path / "cut.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(io.CorruptFileError, match="cut.npz"):
        T.load_checkpoint(tmp_path / "cut.npz", state, "abc")


# --------------------------------------------------------------------------- CLI

CLI_SETS = [
    f"easy.episodes={M}",
    "easy.max_steps=20",
    "dqn.capacity=2000",
    "dqn.learning_starts=50",
    "chunk_steps=500",
]


def test_main__trains_prints_summary_and_writes_a_rerunnable_result(capsys, tmp_path):
    out = tmp_path / "run"
    argv = ["--task", "easy", "--seeds", "4", "--out", str(out)]
    for item in CLI_SETS:
        argv += ["--set", item]
    assert T.main(argv) == 0
    stdout = capsys.readouterr().out
    assert "schedule=easy" in stdout and "runs=4" in stdout
    assert "greedy return / V*(start)" in stdout
    results = io.load_npz(out / "results.npz")
    assert {f"metrics_{name}" for name in T.METRICS} <= set(results)
    chex.assert_shape(results["metrics_length"], (4, M))
    np.testing.assert_array_equal(results["seeds"], np.arange(4))
    meta = io.load_json(out / "run.json")
    rebuilt = C.apply_overrides(C.TrainConfig(), meta["overrides"])
    assert json.loads(json.dumps(dataclasses.asdict(rebuilt))) == meta["config"]
    assert meta["versions"]["jax"] and meta["devices"]


def test_main__bad_override_exits_2_with_one_line_naming_the_key(capsys):
    assert T.main(["--task", "easy", "--set", "dqn.lrr=1"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "dqn.lrr" in lines[0], lines[0]
    assert "did you mean 'lr'" in lines[0]
    assert captured.out == ""


def test_main__zero_seeds_exits_2(capsys):
    assert T.main(["--task", "easy", "--seeds", "0"]) == 2
    assert "--seeds" in capsys.readouterr().err
