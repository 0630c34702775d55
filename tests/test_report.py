"""REPORT.md from a smoke sweep: one row per claim, the excluded runs, the section
writers' markdown."""

import re
import shutil
import types
from pathlib import Path

import numpy as np
import pytest
import smoke

from carryjax.analysis import claims, decide, plan, stats
from carryjax.analysis.report import paper, text, verdicts
from carryjax.run import results

PLAN = Path(__file__).resolve().parents[1] / "sweeps" / "plan.toml"

VERDICTS = tuple(f"**{v}**" for v in claims.VERDICTS)


@pytest.fixture(scope="module")
def failed_report(smoke_runs, tmp_path_factory) -> tuple[str, str]:
    """REPORT.md of a copy of the smoke results in which the bounds ablation's clamp arm
    lost its seed 0 to a non-finite loss, and that arm's key."""
    runs = tmp_path_factory.mktemp("failed") / "runs"
    shutil.copytree(smoke_runs, runs)
    key = smoke.mark_failed(runs, "bounds", "clamp")
    res = results.load_results(runs)
    rows = claims.evaluate_claims(res)
    out = tmp_path_factory.mktemp("report")
    return paper.write_report(res, rows, [], out, paths=None).read_text(), key


def _claim_rows(text: str) -> dict[str, list[str]]:
    ids = [c.id for c in claims.CLAIMS]
    rows: dict[str, list[str]] = {i: [] for i in ids}
    for line in text.splitlines():
        m = re.match(r"\| ([\w-]+) \|", line)
        if m and m.group(1) in rows:
            rows[m.group(1)].append(line)
    return rows


@pytest.mark.slow
def test_report__one_row_per_claim_each_with_a_verdict(failed_report):
    text, _ = failed_report
    assert "# Reproduction report: sweep `smoke`" in text
    assert "## Verdict rule" in text
    table = _claim_rows(text)
    assert len(table) == 24  # every claim of Sec. V-VI
    lines_ = text.splitlines()
    header = next(x for x in lines_ if x.startswith("| claim | Sec. |"))
    for claim, lines in table.items():
        assert len(lines) == 1, f"{claim}: {len(lines)} rows"
        # The raw verdict and the Holm-adjusted one.
        assert sum(lines[0].count(v) for v in VERDICTS) == 2, lines[0]
        # Every row has the header's cells: no unescaped "|" inside a cell.
        cells = lambda line: len(re.split(r"(?<!\\)\|", line))
        assert cells(lines[0]) == cells(header), lines[0]


@pytest.mark.slow
def test_report__failed_run_listed_and_its_claims_count_one_seed_less(failed_report):
    text, key = failed_report
    excluded = f"excluded: `{key}` seed {smoke.FAILED_SEED}, non-finite at episode "
    assert excluded + f"{smoke.FAILED_EPISODE}" in text
    # The claims on that arm count one seed: clamp (A) lost one, penalty (B) kept both.
    row = _claim_rows(text)["bounds-converge"][0]
    assert "clamp (n=1)" in row and "penalty (n=2)" in row and "**inconclusive**" in row


@pytest.mark.slow
def test_report__says_so_when_nothing_was_excluded(smoke_runs, tmp_path):
    res = results.load_results(smoke_runs)
    rows = claims.evaluate_claims(res)
    text = paper.write_report(res, rows, [], tmp_path, paths=None).read_text()
    assert "None: every run's loss and weights stayed finite." in text
    assert "excluded: `" not in text


def test_fmt__significant_digits_by_magnitude():
    assert paper._fmt(1234.5) == "1234"
    assert paper._fmt(12.34) == "12.3"
    assert paper._fmt(0.12345) == "0.123"
    assert paper._fmt(0.0) == "0"
    assert paper._fmt(0.001234) == "1.23e-03"
    assert paper._fmt(float("nan")) == "n/a"


def test_ci__point_and_interval_or_percent():
    ci = stats.Interval(np.float64(0.05), np.float64(-0.02), np.float64(0.125))
    assert paper._ci(ci) == "0.05 [-0.02, 0.125]"
    assert paper._ci(ci, pct=True) == "+5.0% [-2.0%, +12.5%]"
    assert paper._ci(None) == "n/a"


def test_cell__escapes_the_column_bar():
    assert text.cell("a | b") == "a \\| b"


def _row(claim_id: str, verdict: str, adjusted: str) -> claims.Row:
    claim = next(c for c in claims.CLAIMS if c.id == claim_id)
    diff = stats.Interval(np.float64(0.1), np.float64(0.05), np.float64(0.2))
    return claims.Row(claim, None, None, None, None, diff, (10, 10), True, 0.5, 0.01, verdict,
                      0.04, adjusted)  # fmt: skip


def test_grids_section__both_grids_side_by_side_and_the_flips_counted():
    first = [_row("bounds-fast", "reproduced", "reproduced"),
             _row("sampling-stable", "opposite", "inconclusive")]  # fmt: skip
    second = [_row("bounds-fast", "opposite", "reproduced"),
              _row("sampling-stable", "opposite", "reproduced")]  # fmt: skip
    grid = paper.Grid(type("R", (), {"summary": {"seeds": [10, 11]}})(), second)
    lines = paper._grids_section(first, grid)
    table = [x for x in lines if x.startswith("| bounds-fast") or x.startswith("| sampling-")]
    assert table[0].endswith("| raw |") and table[1].endswith("| adjusted |")
    assert "Raw verdicts flip in 1 of 2 claims; Holm-adjusted verdicts in 1 of 2." in lines
    same = [_row("bounds-fast", "opposite", "reproduced")] * 2
    lines = paper._grids_section(same[:1] + first[1:], paper.Grid(grid.res, same))
    assert "Raw verdicts flip in 0 of 2 claims; Holm-adjusted verdicts in 1 of 2." in lines
    assert "No replication grid" in paper._grids_section(first, None)[2]


def test_count_line__every_verdict_counted():
    rows = [_row("bounds-fast", "reproduced", "inconclusive")] * 2
    assert paper._count_line(rows, "raw") == (
        "- Raw verdicts of the 2 claims: 2 reproduced, 0 no meaningful effect, 0 opposite, "
        "0 inconclusive."
    )


@pytest.mark.slow
def test_report__the_agents_section_after_the_final_policies(smoke_runs, tmp_path):
    res = results.load_results(smoke_runs)
    rows = claims.evaluate_claims(res)
    section = ["## The robots as two agents: a section", "", "| hard: vdn-reduced-steps |"]
    text = paper.write_report(res, rows, [], tmp_path, paths=None, agents=section).read_text()
    at = text.index(section[0])
    assert text.index("## Final policies") < at < text.index("## Caveats")
    assert section[2] in text
    plain = paper.write_report(res, rows, [], tmp_path, paths=None).read_text()
    assert section[0] not in plain and plain == text.replace("\n\n" + "\n".join(section), "")


@pytest.mark.slow
def test_report__names_the_command_with_every_folder_it_read(smoke_runs, tmp_path):
    res = results.load_results(smoke_runs)
    rows = claims.evaluate_claims(res)
    text = paper.write_report(
        res, rows, [], tmp_path, paths=None, agents=["## agents"], agents_dir="runs/agents"
    ).read_text()
    assert f"Written by `python -m carryjax figures {res.directory} --agents runs/agents`" in text
    plain = paper.write_report(res, rows, [], tmp_path, paths=None).read_text()
    assert f"Written by `python -m carryjax figures {res.directory}`." in plain


def test_header__cites_the_paper_by_title_and_author_and_the_task_by_its_page():
    res = types.SimpleNamespace(directory="runs/x", arms={}, summary={"name": "x", "seeds": [0]})
    line = paper._header(res, "paper grid")[2]
    assert line.startswith("Written by `python -m carryjax figures runs/x`. Paper: ")
    title = (
        "Reinforcement Learning for multi-mobile manipulators cooperation with obstacle avoidance"
    )
    assert f'"{title}" (Hotae Lee)' in line
    assert "every number of the task: `docs/task.md`." in line and "../shared" not in line


def test_claims_section__a_claim_not_run_shown_and_counted():
    not_run = _row("sampling-stable", claims.NOT_RUN, claims.NOT_RUN)
    not_run = not_run._replace(diff=None, p=np.nan, p_adjusted=np.nan)
    lines = paper._claims_section([_row("bounds-fast", "reproduced", "reproduced"), not_run], [])
    row = next(x for x in lines if x.startswith("| sampling-stable |"))
    assert "| **not run** | **not run** (n/a) |" in row
    counts = "1 reproduced, 0 no meaningful effect, 0 opposite, 0 inconclusive, 1 not run."
    assert f"- Raw verdicts of the 2 claims: {counts}" in lines
    assert f"- Adjusted verdicts of the 2 claims: {counts}" in lines
    assert any(x.startswith("- Not run ") and x.endswith(": sampling-stable.") for x in lines)


def test_ratio_text__a_log_ratio_as_the_ratio_and_its_percentage():
    d = stats.Interval(np.log(0.78), np.log(0.7), np.log(0.9))
    assert text.ratio_text(d) == "×0.78 [×0.70, ×0.90] (-22%)"
    row = _row("sampling-stable", "reproduced", "reproduced")._replace(diff=d)
    assert text.interval_text(row) == paper._diff(row) == "×0.78 [×0.70, ×0.90] (-22%)"
    claim = row.claim
    assert claim.log_ratio and text.margin_text(claim) == "×0.80-×1.25"
    # A relative claim stays a percentage of B's, an absolute one a difference.
    assert paper._diff(_row("bounds-fast", "reproduced", "reproduced")) == (
        "+10.0% [+5.0%, +20.0%]"
    )
    assert text.margin_text(_row("bounds-fast", "x", "x").claim) == "±20%"


def test_claims_section__primary_and_secondary_tables_each_counted():
    rows = [_row("bounds-train-return", "reproduced", "reproduced"),
            _row("bounds-converge", "opposite", "inconclusive"),
            _row("sampling-stable", "reproduced", "inconclusive")]  # fmt: skip
    rows[2] = rows[2]._replace(diff=stats.Interval(np.log(0.5), np.log(0.4), np.log(0.6)))
    lines = paper._claims_section(rows, [])
    primary, secondary = lines.index("### Primary claims"), lines.index("### Secondary claims")
    at = {r.claim.id: next(i for i, x in enumerate(lines) if x.startswith(f"| {r.claim.id} |"))
          for r in rows}  # fmt: skip
    assert primary < at["bounds-train-return"] < at["sampling-stable"] < secondary
    assert secondary < at["bounds-converge"]
    assert "×0.50 [×0.40, ×0.60] (-50%)" in lines[at["sampling-stable"]]
    assert "×0.80-×1.25 (ratio A / B)" in lines[at["sampling-stable"]]
    assert ("- Raw verdicts of the 2 primary claims: 2 reproduced, 0 no meaningful effect, "
            "0 opposite, 0 inconclusive.") in lines  # fmt: skip
    assert ("- Adjusted verdicts of the 2 primary claims: 1 reproduced, 0 no meaningful "
            "effect, 0 opposite, 1 inconclusive.") in lines  # fmt: skip
    assert any(x.startswith("- sampling-stable: log(1.25)") for x in lines)


def test_timing_section__vectorised_and_unvectorised_tables():
    timing = {"joint": [70e-6, 80e-6], "reduced": [72e-6, 74e-6],
              "joint/single": [300e-6], "reduced/single": [290e-6]}  # fmt: skip
    lines = paper._timing_section(timing)
    vectorised = lines.index(next(x for x in lines if x.startswith("**Vectorised**")))
    single = lines.index(next(x for x in lines if x.startswith("**Unvectorised**")))
    rows = [(i, x) for i, x in enumerate(lines) if x.startswith(("| joint |", "| reduced |"))]
    assert [i < single for i, _ in rows] == [True, True, False, False]
    assert all(i > vectorised for i, _ in rows)
    assert rows[0][1] == "| joint | 75.00 µs | 72.50-77.50 µs | 70.00-80.00 µs | 2 |"
    assert rows[3][1] == "| reduced | 290.00 µs | 290.00-290.00 µs | 290.00-290.00 µs | 1 |"
    # A timing file from before the unvectorised timings: the vectorised table alone.
    old = paper._timing_section({"joint": [1e-6], "reduced": [1e-6]})
    assert not any(x.startswith("**Unvectorised**") for x in old)


def test_verdicts_section__the_plans_hash_and_one_row_per_claim_in_its_role(smoke_runs):
    # The smoke sweep's 2 seeds are under claims.MIN_RUNS: no claim is tested, so each
    # reads "underpowered" where the plan declared it so, else "inconclusive" (no paths,
    # timings or confirmation seeds are given here: the cheap end of the section).
    res = results.load_results(smoke_runs)
    p = plan.load(PLAN)
    conf = decide.confirm(res, claims.Context(), p)
    section = "\n".join(verdicts.section(conf, res, []))
    assert p.sha256 in section and str(p.path) in section
    for c in claims.CLAIMS:
        want = decide.UNDERPOWERED if p.entries[c.id].underpowered else "inconclusive"
        line = next(x for x in section.splitlines() if x.startswith(f"| {c.id} | "))
        assert line.startswith(f"| {c.id} | {text.role_text(c)} |")
        assert f"| **{want}** |" in line, line
        assert f"{p.entries[c.id].power_at_n:.2f}" in line
    n_under = sum(e.underpowered for e in p.entries.values())
    assert (
        f"All claims: 0 of 24 decided ({n_under} underpowered, {24 - n_under} inconclusive)"
        in section
    )
    for title in ("### Sensitivity", "### Power table", "### Success and failure rates"):
        assert title in section
