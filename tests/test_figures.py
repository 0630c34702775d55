"""The figures command end to end on a smoke sweep (files, links, failed runs, exit
codes), the arm colours, and the bench chart from the committed bench.json."""

import shutil
from pathlib import Path

import matplotlib.colors
import matplotlib.pyplot as plt
import numpy as np
import pytest
import smoke

from carryjax.analysis import claims, figures, paths
from carryjax.analysis import plan as plan_file
from carryjax.learn import config
from carryjax.run import io, results

ROOT = Path(__file__).resolve().parent.parent
FIGURES = (
    "fig5_bounds",
    "fig6_sampling_return",
    "fig7_sampling_maxq",
    "fig8_curriculum",
    "fig9_actions",
    "fig10_paths_before",
    "fig11_paths_after",
    "fig_greedy_fraction",
)


@pytest.fixture(scope="module")
def drawn(smoke_runs, tmp_path_factory):
    """The figures command on a copy of the smoke results in which the bounds
    ablation's clamp arm lost its seed 0 to a non-finite loss (one drawing serves all
    the tests: the sweep and the figures are the slow part)."""
    runs = tmp_path_factory.mktemp("failed") / "runs"
    shutil.copytree(smoke_runs, runs)
    key = smoke.mark_failed(runs, "bounds", "clamp")
    conf = confirmation_of(runs, tmp_path_factory.mktemp("confirmation") / "runs", PLAN)
    out = tmp_path_factory.mktemp("figures")
    write_step_timing(runs, out / "step_timing.json")
    argv = [str(runs), "--out", str(out), "--replication", str(runs)]
    argv += ["--confirmation", str(conf), "--plan", str(PLAN)]
    assert figures.main(argv) == 0
    return out, runs, key


PLAN = ROOT / "sweeps" / "plan.toml"


def write_step_timing(runs: Path, path: Path) -> None:
    """The actions arms' step timings, measured as ``claims.step_timing`` does but with
    few repeats of few steps (the report reads the file; test_claims times the
    measurement itself)."""
    res = results.load_results(runs)
    arms = {label: res.arm("actions", label) for label in ("joint", "reduced")}
    configs = {label: a.config for label, a in arms.items()}
    io.atomic_write_json(path, {
        "arms": {label: a.key for label, a in arms.items()},
        "machine": results.machine(),
        "seconds_per_run_step": claims.measure_step_seconds(configs, width=2, steps=50, repeats=3),
        "seconds_per_env_step_single": claims.measure_single_step_seconds(
            configs, steps=20, repeats=3),
    })  # fmt: skip


def confirmation_of(runs: Path, out: Path, plan: Path) -> Path:
    """A copy of ``runs`` as if swept under ``plan`` (its sweep.json names the hash)."""
    shutil.copytree(runs, out)
    summary = io.load_json(out / "sweep.json")
    summary["plan"], summary["plan_sha256"] = str(plan), plan_file.sha256(plan)
    io.atomic_write_json(out / "sweep.json", summary)
    return out


@pytest.mark.slow
def test_figures__every_png_pdf_and_gif_written(drawn):
    out, _, _ = drawn
    for name in FIGURES:
        for ext in ("png", "pdf"):
            path = out / f"{name}.{ext}"
            assert path.is_file() and path.stat().st_size > 1000, path
    assert (out / "fig5_bounds.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "fig5_bounds.pdf").read_bytes()[:5] == b"%PDF-"
    gif = out / "paths_after.gif"
    assert gif.is_file() and gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


@pytest.mark.slow
def test_figures__report_links_every_figure_and_lists_the_failed_run(drawn):
    out, _, key = drawn
    report = (out / "REPORT.md").read_text()
    assert "# Reproduction report: sweep `smoke`" in report
    for name in FIGURES:
        assert f"]({name}.png)" in report
    excluded = f"excluded: `{key}` seed {smoke.FAILED_SEED}, non-finite at episode "
    assert excluded + f"{smoke.FAILED_EPISODE}" in report


@pytest.mark.slow
def test_figures__report_sets_the_replication_grid_beside_and_keeps_the_timing(drawn):
    out, _, _ = drawn
    report = (out / "REPORT.md").read_text()
    assert "## The verdicts in two grids" in report
    # The same results given twice: no claim flips.
    n = len(claims.CLAIMS)
    assert f"Raw verdicts flip in 0 of {n} claims; Holm-adjusted verdicts in 0 of {n}." in report
    assert "## Constraints along the greedy paths" in report
    timing = io.load_json(out / "step_timing.json")  # the fixture's, read and kept
    assert set(timing["seconds_per_run_step"]) == {"joint", "reduced"}
    section = report.split("## Step timing of the two action sets")[1].split("\n## ")[0]
    for label in ("joint", "reduced"):  # each program's row gives the file's 3 repeats
        assert any(
            r.startswith(f"| {label} |") and r.endswith("| 3 |") for r in section.splitlines()
        )


@pytest.mark.slow
def test_figures__report_opens_with_the_confirmation_under_its_plan(drawn):
    out, _, _ = drawn
    report = (out / "REPORT.md").read_text()
    head, pilot = report.split("# The pilot (exploratory)")
    assert "## Verdicts: the confirmation grid under the frozen plan" in head
    assert plan_file.sha256(PLAN) in head  # the hash the run and the plan share
    for claim in claims.CLAIMS:  # one row per claim in the one table
        assert f"| {claim.id} | {'primary' if claim.primary else 'secondary'} |" in head
    for part in ("### Sensitivity", "### Power table", "McNemar", "log-rank"):
        assert part in head
    assert "## The paper's claims (paper grid)" in pilot


def test_cli__a_plan_other_than_the_runs_exits_2_and_writes_nothing(smoke_runs, tmp_path, capsys):
    other = tmp_path / "plan.toml"
    other.write_text(PLAN.read_text().replace("target_power = 0.8", "target_power = 0.9"))
    conf = confirmation_of(smoke_runs, tmp_path / "conf", PLAN)
    out = tmp_path / "figs"
    argv = [str(smoke_runs), "--out", str(out), "--confirmation", str(conf), "--plan", str(other)]
    assert figures.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ran under plan" in err and str(other) in err
    assert not out.exists()
    # A run under no plan, and a plan without its run, are refused alike.
    bare = tmp_path / "bare"
    shutil.copytree(smoke_runs, bare)
    argv[4] = str(bare)
    argv[6] = str(PLAN)
    assert figures.main(argv) == 2
    assert "ran under no plan" in capsys.readouterr().err
    assert figures.main([str(smoke_runs), "--out", str(out), "--plan", str(PLAN)]) == 2
    assert "go together" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_cli__missing_or_incomplete_results_exit_2_with_one_line(smoke_runs, tmp_path, capsys):
    assert figures.main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nowhere" in err

    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    key = next(iter(io.load_json(runs / "sweep.json")["arms"]))
    (runs / key / "results.npz").unlink()
    assert figures.main([str(runs), "--out", str(tmp_path / "figs")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{key}/results.npz" in err

    (runs / "sweep.json").unlink()
    assert figures.main([str(runs)]) == 2
    assert "sweep.json" in capsys.readouterr().err


def test_bench__chart_drawn_from_the_committed_bench_json(tmp_path):
    png = tmp_path / "bench.png"
    assert figures.main(["--bench", str(ROOT / "figures" / "bench.json"), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_bench__png_defaults_to_beside_the_json(tmp_path):
    bench = tmp_path / "bench.json"
    shutil.copy(ROOT / "figures" / "bench.json", bench)
    assert figures.main(["--bench", str(bench)]) == 0
    assert (tmp_path / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench__missing_json_exits_2_with_one_line(tmp_path, capsys):
    assert figures.main(["--bench", str(tmp_path / "nowhere.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nowhere.json" in err


def test_cli__results_and_bench_together_or_neither_is_a_usage_error(tmp_path):
    for argv in ([], [str(tmp_path), "--bench", str(tmp_path / "bench.json")]):
        with pytest.raises(SystemExit) as exit_:
            figures.main(argv)
        assert exit_.value.code == 2


def test_arm_colours__are_matplotlibs_tab10_in_order():
    tab10 = plt.get_cmap("tab10").colors
    assert len(results.PALETTE) == len(tab10)
    for name, rgb in zip(results.PALETTE, tab10, strict=True):
        assert matplotlib.colors.to_rgba(name) == matplotlib.colors.to_rgba(rgb)


class _Arm:
    def __init__(self, error):
        self.error = np.asarray(error, np.float64)

    def stage_index(self, task):
        return 0

    def metric(self, name, stage):
        return self.error


def test_error_sign__fig7b_title_follows_the_sign_of_max_q_minus_v_star():
    below, above = _Arm([[-5.0, -1.0]] * 3), _Arm([[2.0, 1.0]] * 3)
    assert figures._error_sign(None, [below, below]).startswith("underestimation")
    assert figures._error_sign(None, [above]).startswith("overestimation")
    assert figures._error_sign(None, [below, above]) == "over- and underestimation"


def test_path_drawing__walls_drawn_and_large_maps_scaled():
    cfg = config.apply_overrides(config.TrainConfig(), ["hard.task=large_wall"])
    path = paths.Path2D(np.array([[[2, 2], [3, 2]], [[2, 3], [3, 3]]]), -1, False, 0.0)
    fig, ax = plt.subplots()
    figures._draw_map(ax, cfg)
    figures._draw_path(ax, path, cfg)
    circles = [p for p in ax.patches if isinstance(p, matplotlib.patches.Circle)]
    assert len(circles) == 13 + 1  # the wall's obstacles and the target
    assert ax.get_xlim()[1] > 14.0 and ax.get_ylim()[1] > 14.0
    robots = [line.get_markersize() for line in ax.lines if line.get_marker() in ("o", "s")]
    assert robots and set(robots) == {3.5}  # 7 map units / 14
    plt.close(fig)
