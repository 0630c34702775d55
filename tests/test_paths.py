"""Greedy paths of the trained and untrained networks and of the exact optimum."""

import jax
import numpy as np
import pytest

from carryjax import env
from carryjax.analysis import paths
from carryjax.env import optimal
from carryjax.learn import config, evaluate, train
from carryjax.run import results


@pytest.mark.slow
def test_paths__trained_greedy_rollout_matches_the_trainers_evaluation(smoke_runs):
    # The path figures restore params.npz and roll out the greedy policy of Q tabulated
    # over the lattice: the same rollout the trainer evaluated with the network itself.
    res = results.load_results(smoke_runs)
    path_set = paths.compute_paths(res)
    arm = path_set.arm
    assert arm.name("combined") == "combined"
    stage = arm.stage_index("hard")
    final = {k[len("final_") :]: v[:, stage] for k, v in arm.results.items() if "final_" in k}
    assert len(path_set.before) == len(path_set.after) == min(paths.PATH_SEEDS, len(arm.seeds))
    for i, (seed, path) in enumerate(path_set.after):
        assert seed == arm.seeds[i]
        assert path.steps == int(final["greedy_steps"][i])
        np.testing.assert_allclose(
            path.discounted_return, final["greedy_return"][i], rtol=1e-4, atol=1e-3
        )
    np.testing.assert_allclose(path_set.after_fraction, final["greedy_fraction"])
    np.testing.assert_allclose(
        path_set.before_fraction[0], path_set.before[0][1].discounted_return / arm.v_start[stage]
    )
    # The exact optimum from the hard start: SPEC.md's 11 steps with joint actions.
    assert path_set.optimal.steps == 11


def test_network_q_table__is_the_network_at_each_lattice_state():
    train_config = config.TrainConfig()
    env_params = config.env_params(train_config.env, train_config.hard)
    trainer = train.make_train(train_config)
    params = trainer.network.init(jax.random.PRNGKey(0), np.zeros(10, np.float32))
    table = np.asarray(paths.network_q_table(trainer, env_params)(params))
    assert table.shape == env_params.lattice_shape + (25,)
    cells = np.random.default_rng(0).integers(0, 15, size=(20, 2, 2))
    for c in cells:
        q = trainer.network.apply(params, env.observation(c, env_params))
        at = table[c[0, 0], c[0, 1], c[1, 0], c[1, 1]]  # [cx1, cy1, cx2, cy2]
        np.testing.assert_allclose(at, q, rtol=1e-5, atol=1e-6)


def test_greedy_path__stops_at_the_first_repeated_state_of_a_loop():
    # A constant Q table: the same action everywhere, so the pair drifts to a wall
    # (or stays) and the greedy policy cycles without reaching the target.
    train_config = config.TrainConfig()
    env_params = config.env_params(train_config.env, train_config.hard)
    q_table = np.zeros(env_params.lattice_shape + (25,), np.float32)
    path = paths.greedy_path(q_table, env_params, horizon=train_config.eval_horizon)
    assert path.steps == -1 and path.loops
    seen = [c.tobytes() for c in path.cells]
    assert seen[-1] in seen[:-1] and len(set(seen[:-1])) == len(seen) - 1


def test_count_constraints__separation_and_obstacle_steps_of_a_hand_path():
    train_config = config.TrainConfig()
    env_params = config.env_params(train_config.env, train_config.hard)
    # Cells are half map units: the obstacle at (3, 3) is cell (6, 6); the limit is 2.0
    # map units = 4 cells.
    cells = np.array(
        [
            [[6, 6], [11, 5]],  # the start: not counted (though on an obstacle and apart)
            [[6, 6], [6, 8]],  # robot 1 on the obstacle
            [[5, 8], [10, 8]],  # 5 cells apart: beyond the limit
            [[6, 6], [11, 6]],  # both at once
            [[7, 7], [8, 7]],
        ]
    )
    beyond, touch, length = paths.count_constraints(cells, steps=4, env_params=env_params)
    assert (beyond, touch, length) == (2, 2, 4)
    # Never reaching, with a repeat at t = 3: the path is counted to it (3 steps).
    looped = np.concatenate([cells[:3], cells[1:2], cells[4:]])
    assert paths.path_length(looped, -1) == 3
    assert paths.count_constraints(looped, -1, env_params) == (1, 2, 3)
    # Without a repeat, the whole rollout.
    assert paths.path_length(cells, -1) == 4


def test_count_constraints__a_path_that_ends_in_a_drop_counts_the_drop_once():
    # fragile: the hard start (2, 4), (2, 5) = cells (4, 8), (4, 10); the carry fails
    # beyond the separation limit (2.0 map units = 4 cells: |c1 - c2|^2 > 16 cells^2).
    # Joint action 13 = 5 x LEFT + RIGHT: robot 1 left, robot 2 right, each step.
    params = env.make_task("fragile")
    # Step 1: (3, 8), (5, 10): apart by (2, 2), 8 <= 16; nearest obstacle cells (8, 10)
    # and (6, 6) are 3 and more cells away (radius 1 cell): an ordinary step.
    # Step 2: (2, 8), (6, 10): apart by (4, 2), 20 > 16: beyond the limit, a drop; the
    # rollout then repeats that state (steps -1), which is no step of the path.
    cells = np.array(
        [
            [[4, 8], [4, 10]],
            [[3, 8], [5, 10]],
            [[2, 8], [6, 10]],
            [[2, 8], [6, 10]],
            [[2, 8], [6, 10]],
        ]
    )
    rollout = optimal.rollout(lambda c: np.int32(13), params.start, params, horizon=4)
    np.testing.assert_array_equal(np.asarray(rollout.cells), cells)
    assert int(rollout.steps) == -1
    assert paths.first_drop(cells, params) == 2
    assert paths.path_length(cells, -1, params) == 2
    # 1 step beyond the limit (the drop), none on an obstacle, 2 steps: not (2, 0, 3).
    assert paths.count_constraints(cells, -1, params) == (1, 0, 2)
    # On hard (no drop) the same cells loop from t = 3 on: counted to the repeat.
    hard = env.make_task("hard")
    assert paths.first_drop(cells, hard) == -1
    assert paths.count_constraints(cells, -1, hard) == (2, 0, 3)
    # The path the figures draw ends at the drop and is not a loop.
    q = np.zeros(params.lattice_shape + (25,), np.float32)
    q[..., 13] = 1.0  # greedy: action 13 everywhere
    path = paths.greedy_path(q, params, horizon=4)
    np.testing.assert_array_equal(path.cells, cells[:3])
    assert (path.steps, path.loops) == (-1, False)


@pytest.mark.slow
def test_constraint_counts__every_arm_trained_and_exact(smoke_runs):
    res = results.load_results(smoke_runs)
    counts = paths.constraint_counts(res)
    assert set(counts) == set(res.arms)
    for key, (learned, exact) in counts.items():
        n = len(res.arms[key].seeds)
        assert learned.beyond_separation.shape == learned.on_obstacle.shape == (n,)
        assert np.all(learned.beyond_separation <= learned.length)
        assert np.all(learned.on_obstacle <= learned.length)
        assert exact.success.all()
    # The exact optimum from the hard start with joint actions: SPEC.md's 11 steps, within
    # the separation limit, and it clips an obstacle once (the -1 costs less than a detour).
    hard = next(k for k, a in res.arms.items() if a.name("sampling") == "random")
    exact = counts[hard][1]
    assert (int(exact.length[0]), int(exact.beyond_separation[0]), int(exact.on_obstacle[0])) == (
        11, 0, 1,
    )  # fmt: skip


def test_greedy_path__a_factorised_table_moves_each_robot_by_its_own_head():
    # A VDN network's outputs are two heads of 5 moves: its greedy path follows
    # networks.greedy (each head's argmax, both robots at once), the action the trainer
    # evaluates with, not the argmax over its 10 outputs (a reduced-set index).
    train_config = config.apply_overrides(config.TrainConfig(), {"dqn.learner": "vdn"})
    env_params = config.env_params(train_config.env, train_config.hard)
    trainer = train.make_train(train_config)
    assert trainer.network.heads == 2
    params = trainer.network.init(jax.random.PRNGKey(3), np.zeros(10, np.float32))
    table = paths.network_q_table(trainer, env_params)(params)
    horizon = train_config.eval_horizon
    path = paths.greedy_path(table, env_params, horizon, heads=2)
    policy = lambda c: evaluate.greedy_action(trainer.network, params, c, env_params)
    direct = optimal.rollout(policy, env_params.start, env_params, horizon)
    length = len(path.cells)
    np.testing.assert_array_equal(path.cells, np.asarray(direct.cells)[:length])
    assert path.steps == int(direct.steps)
    np.testing.assert_allclose(path.discounted_return, direct.discounted_return, rtol=1e-5)
    plain = paths.greedy_path(table, env_params, horizon)  # argmax over all 10 outputs
    assert not np.array_equal(plain.cells[:length], path.cells[: len(plain.cells)])
