"""Tests for ``carryjax.agents_report``: the paired bootstrap and verdict rule, the Q and
value errors of each learner against the exact solution, and the section and figure
written from a tiny sweep of the agents arms."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from carryjax import agents_report, env, optimal, sweep

# --------------------------------------------------------------------- verdicts


def test_paired_bootstrap__pairs_by_seed_and_brackets_the_mean_difference():
    rng = np.random.default_rng(0)
    b = rng.normal(size=10) * 100  # a large spread across seeds, shared by both arms
    a = b - 1.0 + rng.normal(size=10) * 0.01
    mean, lo, hi = agents_report.paired_bootstrap(a, b, reps=2000)
    assert lo <= mean <= hi < 0  # unpaired, the seeds' spread would hide the difference
    np.testing.assert_allclose(mean, np.mean(a - b))
    assert agents_report.paired_bootstrap(a, b, reps=2000) == (mean, lo, hi)  # seeded


@pytest.mark.parametrize(
    ("direction", "lo", "hi", "expected"),
    [
        ("less", -3.0, -1.0, "supported"),
        ("less", 1.0, 3.0, "contradicted"),
        ("less", -1.0, 1.0, "inconclusive"),
        ("greater", 1.0, 3.0, "supported"),
        ("greater", -3.0, -1.0, "contradicted"),
        ("equivalent", -0.01, 0.02, "supported"),
        ("equivalent", 0.06, 0.2, "contradicted"),
        ("equivalent", -0.01, 0.2, "inconclusive"),
    ],
)
def test_verdict__interval_against_zero_or_the_margin(direction, lo, hi, expected):
    assert agents_report.verdict(direction, lo, hi, margin=0.05) == expected


# ------------------------------------------------------------------- Q errors


@pytest.fixture(scope="module")
def joint_solution():
    params = env.make_task("hard")
    solution = optimal.solution(params)
    cells = optimal.all_cells(params)
    valid = np.asarray(jax.vmap(env.valid_start, (0, None))(cells, params))
    return solution, valid.reshape(params.lattice_shape)


def test_q_errors__zero_for_the_exact_q_of_each_decomposition(joint_solution):
    solution, valid = joint_solution
    q_star = np.asarray(solution.q)[None]  # one "seed"
    value, q_err = agents_report.q_errors("central", q_star, solution, valid)
    np.testing.assert_allclose([value[0], q_err[0]], 0.0, atol=1e-4)
    pair = q_star.reshape(*q_star.shape[:-1], 5, 5)
    # IQL heads equal to the partner-optimal marginals: no error, V = max of each head.
    iql = np.concatenate([pair.max(-1), pair.max(-2)], axis=-1)
    value, q_err = agents_report.q_errors("iql", iql, solution, valid)
    np.testing.assert_allclose([value[0], q_err[0]], 0.0, atol=1e-3)
    # VDN with Q2 = 0 and Q1 = Q*(s, a1, STOP): its error is that of the sum.
    vdn = np.concatenate([pair[..., :, 4], np.zeros_like(pair[..., 0, :])], axis=-1)
    value, q_err = agents_report.q_errors("vdn", vdn, solution, valid)
    want = np.abs(pair[..., :, 4:5] - pair)[0][valid].mean()
    np.testing.assert_allclose(q_err[0], want, rtol=1e-5)


# ----------------------------------------------------------------- end to end

TINY = """
name = "agents"
seeds = 2
[base]
schedule = "curriculum"
"easy.episodes" = 3
"easy.max_steps" = 40
"hard.episodes" = 3
"hard.max_steps" = 40
"dqn.capacity" = 300
"dqn.learning_starts" = 20
"chunk_steps" = 50
"eval_horizon" = 30
[[ablation]]
name = "agents"
claim = "tiny"
arms.joint = { "env.action_set" = "joint" }
arms.reduced = { "env.action_set" = "reduced" }
arms.iql = { "dqn.learner" = "iql" }
arms.vdn = { "dqn.learner" = "vdn" }
"""


@pytest.mark.slow
def test_main__writes_the_section_and_the_figure_from_a_sweep(tmp_path, capsys):
    (tmp_path / "agents.toml").write_text(TINY)
    runs = tmp_path / "runs"
    sweep.run_sweep(sweep.load_sweep(tmp_path / "agents.toml"), runs, progress=False)
    assert agents_report.main([str(runs), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "AGENTS.md").read_text()
    for claim in agents_report.CLAIMS:
        assert claim.text in text
    for label in agents_report.LABELS.values():
        assert f"| {label} |" in text
    assert (tmp_path / "out" / "fig_agents.png").stat().st_size > 10_000
    assert agents_report.main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
