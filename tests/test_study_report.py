"""The studies end to end (slow): a tiny pilot, the plan written from it, a confirmation
run under the plan, and the report judging it (STUDY.md, its figures, REPORT.md's
section); a run of another plan or of other seeds is refused before anything is
written."""

from __future__ import annotations

import shutil

import pytest

from carryjax.analysis import figures, plan, study, study_plan
from carryjax.analysis.report import study as study_report
from carryjax.run import io, sweep

pytestmark = pytest.mark.slow

_TINY = ('"hard.env_steps" = 400, "hard.episodes" = 400, "dqn.capacity" = 500, '
         '"dqn.learning_starts" = 20, chunk_steps = 100, eval_horizon = 30')  # fmt: skip
_AUTO = ('schedule = "auto", "auto.stages" = 2, "auto.env_steps" = 100, "auto.episodes" = 100, '
         '"hard.env_steps" = 200, "hard.episodes" = 200, "dqn.capacity" = 500, '
         '"dqn.learning_starts" = 20, chunk_steps = 100, eval_horizon = 30')  # fmt: skip
# the sparse rewards on the run's env: a run's stages share one env (sparse's task sets them)
_CURRICULUM = ('schedule = "curriculum", "env.shaping_scale" = 0.0, "env.separation_scale" = 0.0, '
               '"env.obstacle_penalty" = 0.0, "easy.env_steps" = 100, "easy.episodes" = 100, '
               + _TINY.replace("400", "300", 2))  # fmt: skip
_AGENT = ('"hard.episodes" = 3, "hard.max_steps" = 60, "dqn.capacity" = 500, '
          '"dqn.learning_starts" = 20, chunk_steps = 100, eval_horizon = 30')  # fmt: skip


def _sweep_text(name: str, seeds: int, first_seed: int, plan_file: str | None) -> str:
    lines = [f'name = "{name}"', f"seeds = {seeds}", f"first_seed = {first_seed}"]
    lines += [f'plan = "{plan_file}"'] if plan_file else []
    lines += ["", "[base]", 'schedule = "hard"']
    for level in ("hard", "far", "sparse"):
        task = f'"hard.task" = "{level}"'
        lines += ["", "[[ablation]]", f'name = "{level}"', f'claim = "{level}"',
                  f"arms.random = {{ {task}, {_TINY} }}",
                  f'arms.revised = {{ {task}, "dqn.sampling" = "revised", {_TINY} }}',
                  f"arms.auto = {{ {task}, {_AUTO} }}",
                  f"arms.curriculum = {{ {task}, {_CURRICULUM} }}"]  # fmt: skip
    for ablation, task in (("agents", "hard"), ("agents_far", "far")):
        arms = {"joint": "", "reduced": '"env.action_set" = "reduced", ',
                "iql": '"dqn.learner" = "iql", ', "vdn": '"dqn.learner" = "vdn", '}  # fmt: skip
        lines += ["", "[[ablation]]", f'name = "{ablation}"', f'claim = "{ablation}"']
        lines += [f'arms.{a} = {{ "hard.task" = "{task}", {o}{_AGENT} }}' for a, o in arms.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def studied(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    sweeps = root / "sweeps"
    sweeps.mkdir()
    (sweeps / "pilot.toml").write_text(_sweep_text("pilot", 3, 0, None))
    pilot = root / "runs" / "pilot"
    sweep.run_sweep(sweep.load_sweep(sweeps / "pilot.toml"), pilot, progress=False)
    plan_path = sweeps / "study_plan.toml"
    p = study_plan.write_plan(pilot, plan_path, max_n=4, sweep=str(sweeps / "study.toml"),
                              first_seed=100, reps=5, ns=(4,))  # fmt: skip
    (sweeps / "study.toml").write_text(_sweep_text("study", p.seeds, 100, "study_plan.toml"))
    runs = root / "runs" / "study"
    sweep.run_sweep(sweep.load_sweep(sweeps / "study.toml"), runs, progress=False)
    return root, pilot, p, runs


def test_plan__written_from_the_pilot_and_rewritten_byte_for_byte(studied, tmp_path):
    root, pilot, p, _ = studied
    assert len(p.levels) == 3 and p.regime in p.levels
    primary = [e for e in p.endpoints(["difficulty"]) if e.role == "primary"]
    assert len(primary) == 6
    again = study_plan.write_plan(pilot, tmp_path / "again.toml", max_n=4, sweep=p.sweep,
                                  first_seed=100, reps=5, ns=(4,))  # fmt: skip
    assert again.sha256 == p.sha256
    assert (p.seeds, p.max_seeds) == (4, 4)


def test_report__study_md_figures_and_the_report_section(studied, tmp_path):
    _, _, p, runs = studied
    report = tmp_path / "REPORT.md"
    report.write_text("# Report\n\n## Verdicts\n\n# The pilot (exploratory)\n\n## Verdict rule\n"
                      "\n## Caveats\n\n- none\n")  # fmt: skip
    out = tmp_path / "figures"
    assert figures.study_main([str(runs), "--plan", str(p.path), "--out", str(out),
                               "--report", str(report)]) == 0  # fmt: skip
    page = (out / "STUDY.md").read_text()
    assert p.sha256[:16] in page
    for name in study.STUDIES:
        assert study_report.TITLES[name] in page
    for eid, entry in p.entries.items():
        assert f"| {eid} |" in page  # every endpoint of the plan judged, once
        assert page.count(f"| {eid} |") == 1, eid
        assert entry.endpoint.role in ("primary", "secondary")
    assert "Fisher" in page and "log-rank" in page
    assert "reduced 5+5 against joint 25, success against the joint V*: built in" in page
    for fig in ("fig_dose_response", "fig_regime_km"):
        assert (out / f"{fig}.png").stat().st_size > 1000
    text = report.read_text()
    assert "## Verdicts" in text and "## Verdict rule" in text  # nothing else lost
    at = text.index(study_report.HEADING)
    assert text.index("## Verdicts") < at < text.index("# The pilot (exploratory)")
    assert "[STUDY.md](STUDY.md)" in text
    assert figures.study_main([str(runs), "--plan", str(p.path), "--out", str(out),
                               "--report", str(report)]) == 0  # fmt: skip
    assert report.read_text() == text  # in place, once


def test_report__refuses_a_run_of_another_plan_or_other_seeds(studied, tmp_path, capsys):
    _, _, p, runs = studied
    other = tmp_path / "other.toml"
    other.write_text(p.path.read_text().replace("seed = 0", "seed = 1"))
    out = tmp_path / "figures"
    assert figures.study_main([str(runs), "--plan", str(other), "--out", str(out)]) == 2
    assert "ran under plan" in capsys.readouterr().err
    assert not out.exists()  # nothing written
    fewer = tmp_path / "fewer"
    shutil.copytree(runs, fewer)
    summary = io.load_json(fewer / "sweep.json")
    summary["seeds"] = summary["seeds"][:2]
    io.atomic_write_json(fewer / "sweep.json", summary)
    with pytest.raises(plan.PlanMismatch, match="ran seeds 100-101"):
        study_report.judge(fewer, p.path)
