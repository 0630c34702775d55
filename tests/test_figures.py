"""The figures command end to end on a smoke sweep: files, report rows, failed runs.

The smoke sweep (``sweeps/smoke.toml``) takes one to two minutes, so it runs once per
module (``smoke_runs``); ``run_smoke_sweep`` is the same for other test modules. Set
``CARRYJAX_SMOKE_RUNS`` to an existing smoke results directory to skip the sweep while
iterating locally (it is copied, never modified).
"""

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from carryjax import figures, io, stats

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
VERDICTS = ("**reproduced**", "**not reproduced**", "**inconclusive**")


def run_smoke_sweep(out: Path) -> Path:
    """Results of ``sweeps/smoke.toml`` under ``out`` (or a copy of $CARRYJAX_SMOKE_RUNS)."""
    cached = os.environ.get("CARRYJAX_SMOKE_RUNS")
    if cached:
        shutil.copytree(cached, out)
        return out
    from carryjax import sweep

    root = Path(__file__).resolve().parent.parent
    sweep.run_sweep(sweep.load_sweep(root / "sweeps" / "smoke.toml"), out, progress=False)
    return out


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> Path:
    return run_smoke_sweep(tmp_path_factory.mktemp("smoke") / "runs")


FAILED_SEED, FAILED_EPISODE = 0, 3


def mark_failed(runs: Path, ablation: str, label: str) -> str:
    """Mark the first seed of an arm as failed, as the trainer would; returns its key."""
    summary = io.load_json(runs / "sweep.json")
    key = next(a for a in summary["ablations"] if a["name"] == ablation)["arms"][label]
    path = runs / key / "results.npz"
    arrays = io.load_npz(path)
    arrays["failed_episode"] = arrays["failed_episode"].copy()
    arrays["failed_episode"][FAILED_SEED] = FAILED_EPISODE
    io.atomic_savez(path, arrays)
    return key


@pytest.fixture(scope="module")
def drawn(smoke_runs, tmp_path_factory):
    """The figures command on a copy of the smoke results in which the bounds
    ablation's clamp arm lost its seed 0 to a non-finite loss (one drawing serves all
    the tests: the sweep and the figures are the slow part)."""
    runs = tmp_path_factory.mktemp("failed") / "runs"
    shutil.copytree(smoke_runs, runs)
    key = mark_failed(runs, "bounds", "clamp")
    out = tmp_path_factory.mktemp("figures")
    assert figures.main([str(runs), "--out", str(out)]) == 0
    return out, runs, key


def _claim_rows(report: str) -> dict[str, list[str]]:
    ids = [c.id for c in figures.CLAIMS] + [figures.PATH_CLAIM.id]
    rows: dict[str, list[str]] = {i: [] for i in ids}
    for line in report.splitlines():
        m = re.match(r"\| ([\w-]+) \|", line)
        if m and m.group(1) in rows:
            rows[m.group(1)].append(line)
    return rows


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


def test_report__one_row_per_claim_each_with_a_verdict(drawn):
    out, _, _ = drawn
    report = (out / "REPORT.md").read_text()
    assert "# Reproduction report: sweep `smoke`" in report
    assert "## Verdict rule" in report
    table = _claim_rows(report)
    assert len(table) == 9  # 8 rows for SPEC.md's four ablations, 1 for Fig. 10/11
    header = report.splitlines()[report.splitlines().index("## The paper's claims") + 2]
    for claim, lines in table.items():
        assert len(lines) == 1, f"{claim}: {len(lines)} rows"
        assert sum(v in lines[0] for v in VERDICTS) == 1, lines[0]
        # Every row has the header's cells: no unescaped "|" inside a cell.
        cells = lambda line: len(re.split(r"(?<!\\)\|", line))
        assert cells(lines[0]) == cells(header), lines[0]
    for name in FIGURES:
        assert f"]({name}.png)" in report


def test_failed_run__excluded_from_statistics_and_listed(drawn, capsys):
    out, runs, key = drawn
    report = (out / "REPORT.md").read_text()
    assert f"excluded: `{key}` seed {FAILED_SEED}, non-finite at episode {FAILED_EPISODE}" in report
    # The claims on that arm count one seed: clamp (A) lost one, penalty (B) kept both.
    row = _claim_rows(report)["bounds-converge"][0]
    assert "clamp (n=1)" in row and "penalty (n=2)" in row and "**inconclusive**" in row

    res = figures.load_results(runs)
    assert f"excluding {key} seed {FAILED_SEED}" in capsys.readouterr().err
    arrays = io.load_npz(runs / key / "results.npz")
    keep = arrays["seeds"] != arrays["seeds"][FAILED_SEED]
    np.testing.assert_array_equal(res.arms[key].seeds, arrays["seeds"][keep])
    for name in ("metrics_discounted_return", "eval_greedy_fraction", "all_starts_success"):
        np.testing.assert_array_equal(res.arms[key].results[name], arrays[name][keep])
    untouched = [a for k, a in res.arms.items() if k != key]
    assert all(len(a.seeds) == 2 and not a.excluded for a in untouched)


def test_report__says_so_when_nothing_was_excluded(smoke_runs, tmp_path):
    res = figures.load_results(smoke_runs)
    rows = figures.evaluate_claims(res, paths=None)
    report = figures.write_report(res, rows, [], tmp_path, paths=None).read_text()
    assert "None: every run's loss and weights stayed finite." in report
    assert "excluded: `" not in report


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


def test_compute_seconds__group_cost_times_the_run_steps(smoke_runs):
    res = figures.load_results(smoke_runs)
    for arm in res.arms.values():
        group = arm.run["group"]
        per_step = group["run_seconds"] / group["lane_steps"]
        seconds = figures.compute_seconds(arm)
        assert seconds.shape == (len(arm.seeds), len(arm.stage_names))
        np.testing.assert_allclose(seconds.sum(axis=1), per_step * arm.results["env_steps"])
        assert np.all(seconds > 0)


def test_paths__trained_greedy_rollout_matches_the_trainers_evaluation(smoke_runs):
    # The path figures restore params.npz and roll out the greedy policy of Q tabulated
    # over the lattice: the same rollout the trainer evaluated with the network itself.
    res = figures.load_results(smoke_runs)
    paths = figures.compute_paths(res)
    arm = paths.arm
    assert arm.name("combined") == "combined"
    stage = arm.stage_index("hard")
    final = {k[len("final_") :]: v[:, stage] for k, v in arm.results.items() if "final_" in k}
    assert len(paths.before) == len(paths.after) == min(figures.PATH_SEEDS, len(arm.seeds))
    for i, (seed, path) in enumerate(paths.after):
        assert seed == arm.seeds[i]
        assert path.steps == int(final["greedy_steps"][i])
        np.testing.assert_allclose(
            path.discounted_return, final["greedy_return"][i], rtol=1e-4, atol=1e-3
        )
    np.testing.assert_allclose(paths.after_fraction, final["greedy_fraction"])
    np.testing.assert_allclose(
        paths.before_fraction[0], paths.before[0][1].discounted_return / arm.v_start[stage]
    )
    # The exact optimum from the hard start: SPEC.md's 11 steps with joint actions.
    assert paths.optimal.steps == 11


def test_network_q_table__is_the_network_at_each_lattice_state():
    import jax

    from carryjax import config as C
    from carryjax import env as E
    from carryjax.train import make_train

    config = C.TrainConfig()
    env_params = C.env_params(config.env, config.hard)
    trainer = make_train(config)
    params = trainer.network.init(jax.random.PRNGKey(0), np.zeros(10, np.float32))
    table = np.asarray(figures.network_q_table(trainer, env_params)(params))
    assert table.shape == env_params.lattice_shape + (25,)
    cells = np.random.default_rng(0).integers(0, 15, size=(20, 2, 2))
    for c in cells:
        q = trainer.network.apply(params, E.observation(c, env_params))
        at = table[c[0, 0], c[0, 1], c[1, 0], c[1, 1]]  # [cx1, cy1, cx2, cy2]
        np.testing.assert_allclose(at, q, rtol=1e-5, atol=1e-6)


def _interval(lo: float, hi: float) -> stats.Interval:
    return stats.Interval(np.float64((lo + hi) / 2), np.float64(lo), np.float64(hi))


@pytest.mark.parametrize(
    ("lo", "hi", "direction", "expected"),
    [
        (0.1, 0.5, +1, "reproduced"),
        (-0.5, -0.1, +1, "not reproduced"),
        (-0.1, 0.5, +1, "inconclusive"),
        (-0.5, -0.1, -1, "reproduced"),
        (0.1, 0.5, -1, "not reproduced"),
        (-0.05, 0.08, 0, "reproduced"),
        (0.15, 0.4, 0, "not reproduced"),
        (-0.3, -0.12, 0, "not reproduced"),
        (0.05, 0.2, 0, "inconclusive"),
    ],
)
def test_verdict__rule_as_stated(lo, hi, direction, expected):
    assert figures.verdict(_interval(lo, hi), direction, (10, 10)) == expected


def test_verdict__too_few_runs_is_inconclusive():
    assert figures.verdict(_interval(0.1, 0.5), +1, (2, 10)) == "inconclusive"
