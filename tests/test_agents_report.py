"""Tests for ``carryjax.analysis.report.agents``: its claims under the verdict rule, the Q and
value errors of each learner against the exact solution, and the section and figure
written from a tiny sweep of the agents arms."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from carryjax import env
from carryjax.analysis import claims, figures, report, stats
from carryjax.analysis.report import agents, text
from carryjax.env import optimal
from carryjax.run import sweep

# --------------------------------------------------------------------- verdicts


def _metrics(rng, steps, greedy, starts, value, reached=None, v_own=951.5) -> agents.ArmMetrics:
    n = len(steps)
    return agents.ArmMetrics(
        seeds=np.arange(n), greedy_fraction=np.asarray(greedy, float),
        all_starts=np.asarray(starts, float), value_error=np.asarray(value, float),
        q_error=np.zeros(n), steps_to_joint=np.asarray(steps, float),
        reached=np.ones(n, bool) if reached is None else np.asarray(reached),
        env_steps=np.full(n, 2e5), curve_steps=np.zeros((n, 2)), curve_fraction=np.zeros((n, 2)),
        v_own=v_own,
    )  # fmt: skip


@pytest.fixture(scope="module")
def two_tasks():
    rng = np.random.default_rng(0)
    base = rng.normal(1e5, 3e4, size=10)  # a spread across seeds that both arms share
    noise = lambda: rng.normal(0, 1e3, size=10)
    arms = {
        "joint": _metrics(rng, base + noise(), 0.95 + 0 * base, 0.90 + 0 * base, 40 + 0 * base),
        "reduced": _metrics(rng, 2 * base + noise(), 0.83 + 0 * base, 0.95 + 0 * base,
                            27 + 0 * base, reached=np.arange(10) < 3),
        "iql": _metrics(rng, base + noise(), 0.96 + 0 * base, 0.93 + 0 * base, 280 + noise()),
        "vdn": _metrics(rng, 0.5 * base + noise(), 0.95 + rng.normal(0, 1e-3, 10),
                        0.93 + 0 * base, 40 + noise() / 1e3),
    }  # fmt: skip
    return [
        agents.Task("agents", arms, 951.5, 900.0),
        agents.Task("agents_far", arms, 757.4, 700.0),
    ]


def test_family__every_hypothesis_on_every_task_as_a_claim(two_tasks):
    family = agents.family(two_tasks)
    assert len(family) == 2 * len(agents.HYPOTHESES)
    assert [c.id for c in family[:2]] == ["hard: vdn-reduced-steps", "hard: iql-reduced-steps"]
    assert family[len(agents.HYPOTHESES)].id == "far: vdn-reduced-steps"
    a, b = family[0].measure(None, None)
    assert (a.label, b.label) == ("VDN", "reduced 5+5")
    np.testing.assert_array_equal(b.censored, np.arange(10) >= 3)
    assert family[0].time_to_threshold and family[0].relative
    assert family[3].direction == 0 and family[3].margin == 0.02  # vdn-joint-greedy


def test_family__what_the_action_sets_decide_is_shown_not_tested(two_tasks):
    # The reduced set's own optimum (798.07, 0.839 of the joint V*) lies below the joint
    # arm's final return (900): reaching that return, or a greedy / joint V* above 0.839,
    # is out of its reach whatever it learns.
    arms = dict(two_tasks[0].metrics)
    arms["reduced"] = dataclasses.replace(arms["reduced"], v_own=798.07)
    tasks = [agents.Task("agents", arms, 951.5, 900.0)]
    ids = [c.id for c in agents.family(tasks)]
    decided = {cid for cid, _, _ in agents.built_ins(tasks)}
    assert decided == {"hard: vdn-reduced-steps", "hard: iql-reduced-steps",
                       "hard: vdn-reduced-greedy"}  # fmt: skip
    assert not decided & set(ids) and len(ids) == len(agents.HYPOTHESES) - 3
    why = dict((cid, w) for cid, _, w in agents.built_ins(tasks))["hard: vdn-reduced-steps"]
    assert "798.07" in why and "900.00" in why
    lines = agents.section_built_ins(tasks)
    assert lines[0].startswith("Built in, not tested") and len(lines) == 2 + 3 + 1  # head, 3, gap


def test_judge__the_claims_rule_paired_and_holm_across_the_family(two_tasks):
    rows = agents.judge(None, two_tasks)
    by_id = {r.claim.id: r for r in rows}
    # VDN needs half of reduced's steps: beyond the 20% margin, in the direction stated.
    assert by_id["hard: vdn-reduced-steps"].verdict == "reproduced"
    assert by_id["hard: vdn-reduced-steps"].paired
    # VDN's greedy / V* equals joint's within 0.02: the "differs little" claim holds.
    assert by_id["hard: vdn-joint-greedy"].verdict == "reproduced"
    # IQL is as fast as joint; vs reduced it needs half: reproduced.
    assert by_id["far: iql-reduced-steps"].verdict == "reproduced"
    # VDN starts equal IQL's: no meaningful effect (inside the margin).
    assert by_id["hard: vdn-iql-starts"].verdict == "no meaningful effect"
    # The row is the claims module's: the same paired bootstrap and outcome p-values.
    h = by_id["hard: vdn-reduced-steps"]
    m = two_tasks[0].metrics
    boot = stats.paired_difference(m["vdn"].steps_to_joint, m["reduced"].steps_to_joint,
                                   relative=True, reps=claims.CLAIM_REPS)  # fmt: skip
    assert h.diff == boot.interval
    assert (h.verdict, h.p) == claims.verdict(claims.outcome_p_values(boot.values, -1, 0.2))
    np.testing.assert_array_equal([r.p_adjusted for r in rows], stats.holm([r.p for r in rows]))


def test_section__a_table_per_task_and_one_row_per_claim(two_tasks):
    rows = agents.judge(None, two_tasks)
    res = type(
        "R",
        (),
        {
            "summary": {"seeds": list(range(10)), "env_steps": 5, "wall_seconds": 1.0},
            "directory": "runs/agents",
            "arm": lambda self, ab, label: _FakeArm(),
        },
    )()
    lines = agents.section(res, two_tasks, rows)
    text = "\n".join(lines)
    assert sum(x.startswith("| VDN |") for x in lines) == 2  # one arm table per task
    assert "### The family's far task, one stage" in text
    claim_rows = [x for x in lines if x.startswith("| hard: ") or x.startswith("| far: ")]
    assert len(claim_rows) == 2 * len(agents.HYPOTHESES)
    assert "**reproduced** | **reproduced** (<1e-4) |" in claim_rows[0]
    assert f"Holm-adjusted verdicts of the {len(rows)} claims:" in text


class _FakeArm:
    stage_names = ("hard",)
    config = type("C", (), {"stages": (type("S", (), {"episodes": 200})(),)})()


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
    value, q_err = agents.q_errors("central", q_star, solution, valid)
    np.testing.assert_allclose([value[0], q_err[0]], 0.0, atol=1e-4)
    pair = q_star.reshape(*q_star.shape[:-1], 5, 5)
    # IQL heads equal to the partner-optimal marginals: no error, V = max of each head.
    iql = np.concatenate([pair.max(-1), pair.max(-2)], axis=-1)
    value, q_err = agents.q_errors("iql", iql, solution, valid)
    np.testing.assert_allclose([value[0], q_err[0]], 0.0, atol=1e-3)
    # VDN with Q2 = 0 and Q1 = Q*(s, a1, STOP): its error is that of the sum.
    vdn = np.concatenate([pair[..., :, 4], np.zeros_like(pair[..., 0, :])], axis=-1)
    value, q_err = agents.q_errors("vdn", vdn, solution, valid)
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
    assert figures.agents_main([str(runs), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "AGENTS.md").read_text()
    for h in agents.HYPOTHESES:
        assert f"| hard: {h.id} | {h.text} |" in text
    for label in agents.LABELS.values():
        assert f"| {label} |" in text
    assert (tmp_path / "out" / "fig_agents.png").stat().st_size > 10_000
    # The figures command puts the same section into REPORT.md (--agents).
    report_out = tmp_path / "report"
    assert figures.main([str(runs), "--out", str(report_out), "--agents", str(runs)]) == 0
    report_text = (report_out / "REPORT.md").read_text()
    assert text.strip() in report_text and (report_out / "fig_agents.png").is_file()
    assert figures.agents_main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
    # Weights of another network (joint's 25 outputs where vdn's head has 10): one line
    # naming the file (every reader of the weights goes through results.load_params).
    import shutil

    from carryjax.run import io

    arms = {a["name"]: a["arms"] for a in io.load_json(runs / "sweep.json")["ablations"]}
    joint, vdn = (runs / arms["agents"][k] / "params.npz" for k in ("joint", "vdn"))
    shutil.copy(joint, vdn)
    assert figures.agents_main([str(runs), "--out", str(tmp_path / "again")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "params.npz" in err and "expected" in err


def test_machine_text__names_the_cpu_and_counts_the_devices():
    summary = {"machine": {"cpu": "Some CPU", "cores": 2}, "devices": ["cpu:0", "cpu:1"]}
    assert text.machine_text(summary) == "Some CPU, 2 JAX devices"
    assert text.machine_text({"devices": ["gpu:0"]}) == "unknown CPU, 1 JAX device"


def test_report_command__each_study_runs_through_the_figures_module(tmp_path, capsys):
    for study in report.STUDIES:  # missing results: its own one-line error, exit 2
        assert figures.report_main([study, str(tmp_path / "missing")]) == 2
        assert "error:" in capsys.readouterr().err
