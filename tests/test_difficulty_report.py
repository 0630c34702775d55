"""Tests for ``carryjax.analysis.report.difficulty``: the IQM and its interval, censored runs
counted, the study's family judged by the project's rule with Holm across it, the
figures and the section written, and the study's sweep file."""

from __future__ import annotations

import types
from pathlib import Path

import numpy as np
import pytest

from carryjax.analysis import figures, stats
from carryjax.analysis.report import difficulty
from carryjax.learn import config, runspec
from carryjax.run import results, sweep

ROOT = Path(__file__).resolve().parents[1]

# --------------------------------------------------------------------- measures


def test_interval__iqm_drops_the_quartiles_and_brackets_it():
    skewed = np.array([0.0] * 8 + [1.0, 100.0])  # mean 10.1, IQM 0: the outliers trimmed
    got = difficulty.interval(skewed)
    assert got.point == 0.0
    assert got.lo <= got.point <= got.hi <= 100.0
    flat = difficulty.interval(np.full(10, 0.7))
    assert (flat.point, flat.lo, flat.hi) == pytest.approx((0.7, 0.7, 0.7))
    # Same numbers as the project's bootstrap (stats.iqm_ci: 2,000 resamples, seed 0).
    values = np.random.default_rng(3).normal(0.8, 0.1, size=10)
    ref = stats.iqm_ci(values)
    assert tuple(difficulty.interval(values)) == pytest.approx(tuple(ref))
    assert ref.lo < np.mean(values) < ref.hi


def _arm(frac: np.ndarray, eval_steps: np.ndarray, env_steps, final) -> results.ArmData:
    """A one-stage arm's results as ``results.load_results`` gives them."""
    n = len(frac)
    arrays = {
        "seeds": np.arange(n),
        "eval_env_steps": np.asarray(eval_steps, np.int64),
        "eval_greedy_fraction": np.asarray(frac, np.float32)[..., None],
        "metrics_env_steps": np.tile(np.arange(1, 6) * 1000, (n, 1)),
        "env_steps": np.asarray(env_steps, np.int64),
        "final_greedy_fraction": np.asarray(final, np.float32)[:, None],
    }
    return results.ArmData("arm", [("lvl", "random")], config.TrainConfig(), {}, arrays,
                           np.ones(n, bool), [], np.array([951.5]), "k")  # fmt: skip


def test_cell_of__censored_runs_counted_and_valued_at_their_budget():
    steps = np.tile([1000, 2000, 3000, 4000, 5000], (3, 1))
    frac = np.array([
        [0.1, 0.95, 0.92, 0.91, 0.97],  # holds 0.9 from its second evaluation
        [0.1, 0.95, 0.20, 0.95, 0.30],  # reaches it, never holds it: censored
        [0.0, 0.10, 0.20, 0.30, 0.40],  # never reaches it: censored
    ])  # fmt: skip
    cell = difficulty.cell_of(_arm(frac, steps, [5200, 5100, 5300], [0.97, 0.3, 0.4]))
    np.testing.assert_array_equal(cell.censored, [False, True, True])
    np.testing.assert_array_equal(cell.steps, [2000, 5100, 5300])  # censored: the run's total
    np.testing.assert_allclose(cell.greedy, [0.97, 0.3, 0.4], rtol=1e-6)


# --------------------------------------------------------------------- verdicts


def _cell(greedy, steps, censored=None) -> difficulty.Cell:
    greedy, steps = np.asarray(greedy, float), np.asarray(steps, float)
    censored = np.zeros(len(steps), bool) if censored is None else np.asarray(censored)
    return difficulty.Cell(np.arange(len(steps)), greedy, steps, censored,
                                  np.full(len(steps), 60_000.0))  # fmt: skip


def _level(name: str, cells: dict) -> difficulty.Level:
    labels = {m: m for m in cells}
    return difficulty.Level(name, f"level {name}", "hard", 951.5, cells, labels)


@pytest.fixture(scope="module")
def levels():
    rng = np.random.default_rng(0)
    base = rng.normal(30_000, 5_000, size=10)  # a spread that the arms share (paired)
    noise = lambda s: rng.normal(0, s, size=10)
    g = lambda mu: np.clip(mu + noise(0.005), None, 1.0)
    easy = _level("easy", {
        "random": _cell(g(0.95), base + noise(500)),
        "revised": _cell(g(0.951), base + noise(500)),  # no difference on either metric
        "dose": _cell(g(0.80), 2 * base),  # hurts on both
        "per": _cell(g(0.995), 0.5 * base),  # helps on both
        "auto": _cell(g(0.995), 2 * base),  # helps on one, hurts on the other: mixed
        "combo": _cell(g(0.95), base + noise(500)),
    })  # fmt: skip
    never = np.ones(10, bool)
    hard = _level("hard", {
        "random": _cell(g(0.1), np.full(10, 60_000.0), never),
        "revised": _cell(g(0.1), np.full(10, 60_000.0), never),  # steps untested
        "auto": _cell(g(0.95), 0.5 * base, np.arange(10) < 2),
    })  # fmt: skip
    return [easy, hard]


def test_family__every_comparison_on_both_metrics_all_censored_left_untested(levels):
    family, untested = difficulty.family(levels)
    assert len(family) == 6 * 2 + 2 * 2 - 1  # easy: 6 comparisons; hard: revised, auto
    assert untested == ["hard: revised vs random (steps)"]
    first = family[0]
    assert first.id == "easy: revised vs random (greedy)"
    assert (first.direction, first.margin, first.relative) == (+1, 0.02, False)
    steps = family[1]
    assert (steps.direction, steps.margin, steps.relative) == (-1, 0.2, True)
    assert steps.time_to_threshold
    a, b = family[-1].measure(None, None)  # hard: auto vs random (steps)
    np.testing.assert_array_equal(a.censored, np.arange(10) < 2)
    assert b.censored.all()
    # More than half censored on both sides: both medians are the budget, not tested.
    half = lambda n: _cell(np.zeros(10), np.full(10, 6e4), np.arange(10) < n)
    for n_a, n_b, tested in ((6, 10, False), (6, 6, False), (5, 10, True), (6, 5, True)):
        lvl = _level("x", {"random": half(n_b), "revised": half(n_a)})
        ids = [c.id for c in difficulty.family([lvl])[0]]
        assert ("x: revised vs random (steps)" in ids) == tested, (n_a, n_b)


def test_judge__verdicts_by_the_claims_rule_holm_across_the_whole_study(levels):
    rows, untested = difficulty.judge(levels)
    by_id = {r.claim.id: r for r in rows}
    assert len(rows) == 15 and len(untested) == 1
    assert all(r.paired for r in rows)
    np.testing.assert_allclose([r.p_adjusted for r in rows], stats.holm([r.p for r in rows]))
    for r in rows:
        assert r.adjusted in (r.verdict, "inconclusive")
        assert (r.adjusted == r.verdict) == (r.verdict != "inconclusive" and r.p_adjusted < 0.05)
    assert by_id["easy: per vs random (greedy)"].adjusted == "reproduced"
    assert by_id["easy: per vs random (steps)"].adjusted == "reproduced"
    assert by_id["easy: dose vs random (steps)"].adjusted == "opposite"
    assert by_id["easy: revised vs random (greedy)"].adjusted == "no meaningful effect"
    assert by_id["hard: auto vs random (greedy)"].adjusted == "reproduced"
    reading = difficulty.readings(levels, rows)
    assert list(reading) == levels[0].comparisons()
    assert levels[0].comparisons()[-1] == ("combo", "dose")  # the partner by default
    assert reading["per", "random"]["easy"] == "helps"
    assert reading["dose", "random"]["easy"] == "hurts"
    assert reading["auto", "random"] == {"easy": "mixed", "hard": "helps"}
    assert reading["revised", "random"]["easy"] == "no difference"
    assert list(reading["combo", "dose"]) == ["easy"]


def test_judge__holm_turns_a_lone_raw_verdict_inconclusive_in_a_large_family():
    rng = np.random.default_rng(5)
    rows = None
    for _ in range(50):  # find paired data with a raw p-value between 0.005 and 0.05
        base = rng.normal(0.8, 0.05, size=10)
        lvl = _level("x", {"random": _cell(base, np.full(10, 1e4)),
                           "revised": _cell(base + 0.035 + rng.normal(0, 0.03, 10),
                                            np.full(10, 1e4))})  # fmt: skip
        row = difficulty.judge([lvl])[0][0]
        if row.verdict == "reproduced" and 0.005 < row.p < 0.05:
            rows = (lvl, row)
            break
    assert rows is not None
    lvl, alone = rows
    assert alone.adjusted == "reproduced"  # in a family of two (its steps tie: p = 0)
    fillers = []  # no effect, wide spread: inconclusive greedy tests with large p-values
    for i in range(10):
        noisy = rng.normal(0.8, 0.2, size=10)
        fillers.append(
            _level(
                f"z{i}",
                {
                    "random": _cell(noisy, np.full(10, 1e4)),
                    "revised": _cell(noisy[::-1], np.full(10, 1e4)),
                },
            )
        )
    rows = difficulty.judge([lvl] + fillers)[0]
    row = next(r for r in rows if r.claim.id == "x: revised vs random (greedy)")
    assert row.verdict == "reproduced" and row.p == alone.p
    assert row.adjusted == "inconclusive" and row.p_adjusted > 0.05


# --------------------------------------------------------------------- outputs


def _res(tmp_path: Path, name: str = "difficulty"):
    summary = {"name": name, "seeds": list(range(10)), "env_steps": 1_234_567,
               "wall_seconds": 321.0, "machine": {"cpu": "Test CPU"}}  # fmt: skip
    return types.SimpleNamespace(directory=tmp_path / "runs", summary=summary)


def test_section__both_measures_per_level_the_verdicts_and_a_sentence_per_method(tmp_path, levels):
    rows, untested = difficulty.judge(levels)
    text = "\n".join(difficulty.section(_res(tmp_path), levels, rows, untested))
    assert text.startswith("## Where the paper's methods matter")
    assert text.count("`sweeps/difficulty.toml` (results") == 1  # the sweep named in sweep.json
    again = difficulty.section(_res(tmp_path, "regime"), levels, rows, untested)
    assert "`sweeps/regime.toml` (results" in again[2]
    assert "2 difficulty levels x 6 methods x 10 seeds" in text and "321 s" in text
    assert "| hard | " in text and "(10/10 never)" in text and "(2/10 never)" in text
    assert text.count("| easy | ") == 3 + 12  # levels, two matrices; 12 verdict rows
    assert "Holm's correction across the study's 15 tests" in text
    assert "so both medians are the budget): hard: revised vs random (steps)." in text
    assert "- **per** against random: helps on easy (+0.05 V*, -50% steps)." in text
    assert "- **auto** against random: helps on hard (+0.85 V*, -75% steps); helps on one " in text
    assert "- **dose** against random: hurts on easy (-0.15 V*, +99% steps)." in text
    assert "- **revised** against random: makes no difference on easy" in text
    assert "- **combo** against dose: " in text


def test_figures__each_written_as_png_and_pdf(tmp_path, levels):
    figures.fig_difficulty_greedy(levels, tmp_path)
    figures.fig_difficulty_steps(levels, tmp_path)
    for name in ("fig_difficulty_greedy", "fig_difficulty_steps"):
        png, pdf = (tmp_path / f"{name}.{ext}" for ext in ("png", "pdf"))
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
        assert pdf.read_bytes()[:5] == b"%PDF-"


def test_splice__replaces_its_section_or_goes_before_the_caveats(tmp_path):
    report = tmp_path / "REPORT.md"
    report.write_text("# R\n\n## A\n\na\n\n## Caveats\n\nc\n")
    new = [difficulty.HEADING, "", "first", ""]
    difficulty.splice(report, new)
    assert report.read_text() == (
        "# R\n\n## A\n\na\n\n## Where the paper's methods matter\n\nfirst\n\n## Caveats\n\nc\n"
    )
    difficulty.splice(report, [difficulty.HEADING, "", "second", ""])
    text = report.read_text()
    assert "second" in text and "first" not in text and text.count("## Where") == 1
    assert text.endswith("## Caveats\n\nc\n")


# --------------------------------------------------------------------- the sweep file


def test_difficulty_toml__levels_x_the_six_methods_x_ten_seeds_at_equal_step_budgets():
    study = sweep.load_sweep(ROOT / "sweeps" / "difficulty.toml")
    assert len(study.seeds) >= 10
    assert len(study.ablations) >= 4
    tasks = []
    for ablation in study.ablations:
        assert tuple(ablation.arms) == difficulty.METHODS, ablation.name
        arms = {m: study.arms[key].config for m, key in ablation.arms.items()}
        budgets = {m: sum(s.env_steps for s in c.stages) for m, c in arms.items()}
        assert len(set(budgets.values())) == 1 and min(budgets.values()) > 0, budgets
        for m, c in arms.items():
            assert all(s.env_steps > 0 for s in c.stages), (ablation.name, m)
        k = {m: runspec.success_k(c.dqn) for m, c in arms.items()}
        assert (k["random"], k["revised"], k["per"], k["auto"], k["combo"]) == (0, 1, 0, 0, 0)
        assert k["dose"] > 1
        assert arms["per"].dqn.sampling == arms["combo"].dqn.sampling == "prioritised"
        assert arms["auto"].schedule == arms["combo"].schedule == "auto"
        assert arms["random"].schedule == "hard"
        tasks.append(arms["random"].hard.task)
    assert tasks[0] == "hard"  # the paper's hard task first


def _tiny_level(name: str, task: str) -> str:
    common = f'"hard.task" = "{task}", "hard.env_steps" = 1500, "hard.episodes" = 200'
    auto = (f'schedule = "auto", "hard.task" = "{task}", "auto.env_steps" = 500, '
            '"auto.episodes" = 500, "hard.env_steps" = 500, "hard.episodes" = 100')  # fmt: skip
    return f"""
[[ablation]]
name = "{name}"
claim = "tiny {task}"
arms.random = {{ {common} }}
arms.revised = {{ {common}, "dqn.sampling" = "revised", "dqn.success_k" = 1 }}
arms.dose = {{ {common}, "dqn.sampling" = "revised", "dqn.success_k" = 5 }}
arms.per = {{ {common}, "dqn.sampling" = "prioritised" }}
arms.auto = {{ {auto} }}
arms.combo = {{ {auto}, "dqn.sampling" = "revised", "dqn.success_k" = 5 }}
"""


TINY = (
    'name = "tiny"\nseeds = 3\n\n[base]\nchunk_steps = 500\n"dqn.learning_starts" = 200\n'
    + _tiny_level("paper", "hard")
    + _tiny_level("corner", "far")
)


@pytest.mark.slow
def test_main__writes_the_page_the_figures_and_the_report_section_from_a_sweep(tmp_path, capsys):
    (tmp_path / "tiny.toml").write_text(TINY)
    runs = tmp_path / "runs"
    sweep.run_sweep(sweep.load_sweep(tmp_path / "tiny.toml"), runs, progress=False)
    report = tmp_path / "REPORT.md"
    report.write_text("# R\n\n## Caveats\n\nc\n")
    out = tmp_path / "out"
    assert figures.difficulty_main([str(runs), "--out", str(out), "--report", str(report)]) == 0
    text = (out / "DIFFICULTY.md").read_text()
    assert "2 difficulty levels x 6 methods x 3 seeds" in text
    assert "| paper | `hard` |" in text and "| corner | `far` |" in text
    assert "| revised k = 5 |" in text or "revised k = 5 |" in text
    for name in ("fig_difficulty_greedy", "fig_difficulty_steps"):
        assert (out / f"{name}.png").is_file() and (out / f"{name}.pdf").is_file()
    assert text.strip() in report.read_text() and report.read_text().endswith("c\n")
    # The budget of every method on a level is the same, a curriculum's stages counted.
    res = results.load_results(runs)
    for level in difficulty.measure(res):
        assert {float(c.env_steps.max()) for c in level.cells.values()} == {1500.0}
    assert figures.difficulty_main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err


def test_regime_levels__random_mostly_censored_and_a_curriculum_mostly_not(levels):
    assert difficulty.regime_levels(levels) == ["hard"]  # random 10/10, auto 2/10
    text = "\n".join(difficulty._regime_lines(levels[:1]))
    assert text.endswith("at most half of a curriculum arm's runs: none of the levels.\n")
