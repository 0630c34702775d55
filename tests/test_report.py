"""REPORT.md from a smoke sweep: one row per claim, the excluded runs, the section
writers' markdown."""

import re
import shutil

import numpy as np
import pytest
import smoke

from carryjax import claims, report, results, stats

VERDICTS = ("**reproduced**", "**not reproduced**", "**inconclusive**")


@pytest.fixture(scope="module")
def failed_report(smoke_runs, tmp_path_factory) -> tuple[str, str]:
    """REPORT.md of a copy of the smoke results in which the bounds ablation's clamp arm
    lost its seed 0 to a non-finite loss, and that arm's key."""
    runs = tmp_path_factory.mktemp("failed") / "runs"
    shutil.copytree(smoke_runs, runs)
    key = smoke.mark_failed(runs, "bounds", "clamp")
    res = results.load_results(runs)
    rows = claims.evaluate_claims(res, paths=None)
    out = tmp_path_factory.mktemp("report")
    return report.write_report(res, rows, [], out, paths=None).read_text(), key


def _claim_rows(text: str) -> dict[str, list[str]]:
    ids = [c.id for c in claims.CLAIMS] + [claims.PATH_CLAIM.id]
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
    assert len(table) == 9  # 8 rows for SPEC.md's four ablations, 1 for Fig. 10/11
    header = text.splitlines()[text.splitlines().index("## The paper's claims") + 2]
    for claim, lines in table.items():
        assert len(lines) == 1, f"{claim}: {len(lines)} rows"
        assert sum(v in lines[0] for v in VERDICTS) == 1, lines[0]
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
    rows = claims.evaluate_claims(res, paths=None)
    text = report.write_report(res, rows, [], tmp_path, paths=None).read_text()
    assert "None: every run's loss and weights stayed finite." in text
    assert "excluded: `" not in text


def test_fmt__significant_digits_by_magnitude():
    assert report._fmt(1234.5) == "1234"
    assert report._fmt(12.34) == "12.3"
    assert report._fmt(0.12345) == "0.123"
    assert report._fmt(0.0) == "0"
    assert report._fmt(0.001234) == "1.23e-03"
    assert report._fmt(float("nan")) == "n/a"


def test_ci__point_and_interval_or_percent():
    ci = stats.Interval(np.float64(0.05), np.float64(-0.02), np.float64(0.125))
    assert report._ci(ci) == "0.05 [-0.02, 0.125]"
    assert report._ci(ci, pct=True) == "+5.0% [-2.0%, +12.5%]"
    assert report._ci(None) == "n/a"


def test_cell__escapes_the_column_bar():
    assert report._cell("a | b") == "a \\| b"
