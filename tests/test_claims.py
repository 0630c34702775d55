"""The claims' metrics and the verdict rule."""

from pathlib import Path

import numpy as np
import pytest

from carryjax.analysis import claims, stats
from carryjax.learn import config
from carryjax.run import io, results


@pytest.mark.slow
def test_compute_seconds__group_cost_times_the_run_steps(smoke_runs):
    res = results.load_results(smoke_runs)
    for arm in res.arms.values():
        group = arm.run["group"]
        per_step = group["run_seconds"] / group["lane_steps"]
        seconds = claims.compute_seconds(arm)
        assert seconds.shape == (len(arm.seeds), len(arm.stage_names))
        np.testing.assert_allclose(seconds.sum(axis=1), per_step * arm.results["env_steps"])
        assert np.all(seconds > 0)


def _values(lo: float, hi: float) -> np.ndarray:
    """Resampled differences spread evenly from lo to hi: their 95% interval is about
    [lo + 2.5%, hi - 2.5%] of the range."""
    return np.linspace(lo, hi, 2_001)


@pytest.mark.parametrize(
    ("lo", "hi", "direction", "expected"),
    [
        (0.05, 0.5, +1, "reproduced"),  # beyond the margin 0.02 in the paper's direction
        (0.001, 0.5, +1, "inconclusive"),  # beyond 0, not beyond the margin
        (-0.015, 0.015, +1, "no meaningful effect"),  # inside +-0.02
        (-0.5, -0.05, +1, "opposite"),
        (-0.015, -0.001, +1, "no meaningful effect"),  # the other way, but inside the margin
        (-0.5, -0.05, -1, "reproduced"),
        (0.05, 0.5, -1, "opposite"),
        (-0.1, 0.5, -1, "inconclusive"),
        (-0.015, 0.015, 0, "reproduced"),  # "differs little": inside the margin
        (0.05, 0.4, 0, "opposite"),  # a meaningful difference
        (-0.4, -0.05, 0, "opposite"),
        (0.0, 0.2, 0, "inconclusive"),
    ],
)
def test_verdict__rule_as_stated(lo, hi, direction, expected):
    name, p = claims.verdict(claims.outcome_p_values(_values(lo, hi), direction, 0.02))
    assert name == expected
    assert (p < claims.ALPHA) == (expected != "inconclusive")


def test_outcome_p_values__match_the_interval():
    # 4% of the resamples at or below the margin: the 95% interval's lower end (2.5%) is
    # below it, the 90% interval's (5%) above it.
    values = np.concatenate([np.full(40, 0.0), np.full(960, 1.0)])
    p = claims.outcome_p_values(values, +1, 0.5)["reproduced"]
    assert p == pytest.approx(0.08)
    assert claims.verdict({"reproduced": p})[0] == "inconclusive"
    assert claims.verdict({"reproduced": p}, level=0.10)[0] == "reproduced"


def test_converged_at__three_evaluations_in_a_row_or_all_that_are_left():
    hi, lo = 0.95, 0.1
    assert claims.converged_at(np.array([lo, hi, lo, hi, hi, hi, lo])) == 3
    assert claims.converged_at(np.array([lo, lo, hi, hi])) == 2  # the last two: all left
    assert claims.converged_at(np.array([hi, lo, hi, lo])) == -1
    assert claims.converged_at(np.array([lo, lo])) == -1


def _side(values, seeds, censored=None) -> claims.Side:
    return claims.Side("x", np.asarray(values, np.float64), np.asarray(seeds), censored)


def test_paired_rows__match_seeds_and_need_three_in_common():
    a = _side([1.0, 2.0, 3.0, 4.0], [0, 1, 2, 3])
    b = _side([30.0, 10.0, 20.0], [2, 0, 1])
    pa, pb = claims._paired_rows(a, b)
    np.testing.assert_array_equal(pa, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(pb, [10.0, 20.0, 30.0])
    assert claims._paired_rows(a, _side([1.0, 2.0], [0, 1])) is None


def test_evaluate__holm_adjusts_a_family_and_flips_count_differences():
    row = lambda v, p: claims.Row(claims.CLAIMS[0], None, None, None, None, None, (10, 10),
                                  True, 0.0, p, v, np.nan, v)  # fmt: skip
    rows = [row("reproduced", 0.001), row("reproduced", 0.02), row("inconclusive", 0.3)]
    assert claims.flips(rows, rows) == 0
    other = [rows[0], rows[2], row("reproduced", 0.3)._replace(adjusted="inconclusive")]
    other[2] = other[2]._replace(verdict="inconclusive", adjusted="reproduced")
    assert claims.flips(rows, other) == 1  # row 1
    assert claims.flips(rows, other, adjusted=True) == 2  # rows 1 and 2


def test_time_bootstrap__steps_times_step_cost_paired_over_repeats():
    a = _side(np.full(5, 200.0), range(5))
    b = _side(np.full(5, 100.0), range(5))
    a = a._replace(label="reduced")
    b = b._replace(label="joint")
    # Repeat r of both programs ran side by side: reduced's step costs half of joint's.
    joint = np.linspace(1.0, 3.0, 9)
    boot = claims._time_bootstrap(a, b, {"reduced": joint / 2, "joint": joint})
    # 200 steps x t/2 against 100 steps x t: the same cost, in every resample.
    np.testing.assert_allclose(boot.values, 0.0, atol=1e-12)


def test_smoothing_window__five_percent_between_1_and_50():
    assert claims.smoothing_window(10) == 1
    assert claims.smoothing_window(200) == 10
    assert claims.smoothing_window(3_000) == 50


@pytest.mark.slow
def test_measure_step_seconds__every_repeat_of_every_program_timed(smoke_runs):
    res = results.load_results(smoke_runs)
    configs = {label: res.arm("actions", label).config for label in ("joint", "reduced")}
    configs = {k: config.apply_overrides(c, {"hard.episodes": 40}) for k, c in configs.items()}
    times = claims.measure_step_seconds(configs, width=2, steps=20, repeats=3)
    assert set(times) == {"joint", "reduced"}
    assert all(len(v) == 3 and all(t > 0 for t in v) for v in times.values())


@pytest.mark.slow
def test_evaluate_claims__every_claim_a_row_with_raw_and_adjusted_verdicts(smoke_runs):
    res = results.load_results(smoke_runs)
    rows = claims.evaluate_claims(res)
    assert [r.claim.id for r in rows] == [c.id for c in claims.CLAIMS]
    for r in rows:
        assert r.verdict in claims.VERDICTS and r.adjusted in claims.VERDICTS
        # Holm never turns an inconclusive raw verdict into a decisive one.
        assert r.adjusted in (r.verdict, "inconclusive")
    fast = next(r for r in rows if r.claim.id == "bounds-fast")
    assert fast.a.censored is not None and fast.n == (2, 2)  # 2 seeds: no verdict
    assert fast.verdict == "inconclusive" and not fast.paired


def test_step_timing__reused_on_this_cpu_and_measured_again_elsewhere(tmp_path, monkeypatch):
    arm = lambda key: type("Arm", (), {"key": key, "config": None})()
    res = type("Res", (), {"arm": lambda self, ablation, label: arm(f"{label}-key")})()
    keys = {"joint": "joint-key", "reduced": "reduced-key"}
    path = tmp_path / "step_timing.json"
    measured = {"joint": [2.0], "reduced": [1.0]}
    monkeypatch.setattr(claims, "measure_step_seconds", lambda configs: measured)
    saved = {"joint": [9.0], "reduced": [9.0]}
    io.atomic_write_json(path, {"arms": keys, "machine": results.machine(),
                                "seconds_per_run_step": saved})  # fmt: skip
    assert claims.step_timing(res, path) == saved
    same_name = {"cpu": results.cpu_model(), "cpu_id": "another CPU of the same name"}
    io.atomic_write_json(path, {"arms": keys, "machine": same_name,
                                "seconds_per_run_step": saved})  # fmt: skip
    assert claims.step_timing(res, path) == measured
    assert io.load_json(path)["seconds_per_run_step"] == measured
    assert io.load_json(path)["machine"]["cpu_id"] == results.cpu_id()


def test_stage_steps__under_step_budgets_are_the_recorded_env_steps_of_each_stage():
    cfg = config.apply_overrides(
        config.TrainConfig(schedule="auto"), ["auto.stages=1", "hard.env_steps=500"]
    )
    recorded = np.array([[120, 500], [80, 500]])
    ends = np.array([[50.0, 110.0, 400.0], [70.0, 300.0, 480.0]])  # episodes end mid-stage
    arm = results.ArmData(
        "k", [], cfg, {}, {"stage_env_steps": recorded, "metrics_env_steps": ends,
                           "env_steps": recorded.sum(1)},
        np.ones(2, bool), [], np.zeros(2), "tab:blue",
    )  # fmt: skip
    np.testing.assert_array_equal(claims._stage_steps(arm), recorded)


def _bounds_arm(key: str, label: str, final, converged_eval: int | None) -> results.ArmData:
    """A bounds arm (easy task only) of 10 seeds as ``results.load_results`` gives it: its
    final greedy / V* ``final`` `[S]`, and five evaluations that hold 0.9 V* from
    ``converged_eval`` on (None: never, so every run is censored)."""
    overrides = {"schedule": "easy"} | ({"env.bounds": "penalty"} if label == "penalty" else {})
    cfg = config.apply_overrides(config.TrainConfig(), overrides)
    n = len(final)
    steps = np.tile(np.arange(1, 6) * 1000, (n, 1)) + np.arange(n)[:, None] * 10
    frac = np.full((n, 5), 0.2)
    if converged_eval is not None:
        frac[:, converged_eval:] = 0.95
    arrays = {
        "seeds": np.arange(n),
        "eval_env_steps": steps,
        "eval_greedy_fraction": frac[..., None],
        "metrics_env_steps": steps,
        "env_steps": steps[:, -1] + 100,
        "final_greedy_fraction": np.asarray(final, np.float64)[:, None],
    }
    return results.ArmData(key, [("bounds", label)], cfg, {}, arrays, np.ones(n, bool), [],
                           np.array([951.5]), "tab:blue")  # fmt: skip


def _bounds_only(clamp_seeds: int = 10) -> results.Results:
    """The results of a custom sweep that ran the bounds ablation alone."""
    rng = np.random.default_rng(0)
    final = 0.3 + rng.normal(0, 0.05, 10)  # penalty's; clamp's a little better (p > 0)
    clamp = _bounds_arm("c", "clamp", final + 0.06 + rng.normal(0, 0.02, 10), 1)
    clamp.results = {k: v[:clamp_seeds] for k, v in clamp.results.items()}
    penalty = _bounds_arm("p", "penalty", final, None)
    summary = {"ablations": [{"name": "bounds", "arms": {"clamp": "c", "penalty": "p"}}]}
    return results.Results(Path("runs/bounds"), summary, {"c": clamp, "p": penalty})


def test_evaluate_claims__a_sweep_of_one_ablation_leaves_the_others_not_run():
    res = _bounds_only()
    rows = claims.evaluate_claims(res)
    assert [r.claim.id for r in rows] == [c.id for c in claims.CLAIMS]
    present = [r for r in rows if r.claim.id.startswith("bounds-")]
    absent = [r for r in rows if not r.claim.id.startswith("bounds-")]
    assert len(present) == 3 and len(absent) == len(claims.CLAIMS) - 3
    # The other ablations' claims (and the paths', with no arm on the hard task; and
    # actions-time's) were not run: no test, raw and adjusted, outside Holm's family.
    for r in absent:
        assert (r.verdict, r.adjusted) == (claims.NOT_RUN, claims.NOT_RUN), r.claim.id
        assert np.isnan(r.p) and np.isnan(r.p_adjusted) and r.diff is None
    # The bounds claims read as they do judged on their own: the same rows, Holm's
    # adjustment across those three alone.
    alone = claims.evaluate_claims(res, family=tuple(r.claim for r in present))
    assert [r.verdict for r in present] == ["reproduced"] * 3
    for got, want in zip(present, alone, strict=True):
        assert (got.verdict, got.adjusted, got.diff, got.n) == (
            want.verdict, want.adjusted, want.diff, want.n)  # fmt: skip
        assert got.p == want.p and got.p_adjusted == want.p_adjusted
    np.testing.assert_array_equal(
        [r.p_adjusted for r in present], stats.holm([r.p for r in present])
    )


def test_evaluate_claims__an_arm_run_without_a_usable_seed_is_inconclusive_not_not_run():
    rows = claims.evaluate_claims(_bounds_only(clamp_seeds=0))
    by_id = {r.claim.id: r for r in rows}
    for claim_id in ("bounds-converge", "bounds-fast"):  # the comparisons with clamp
        assert (by_id[claim_id].verdict, by_id[claim_id].adjusted) == ("inconclusive",) * 2
    assert by_id["bounds-penalty"].verdict == "reproduced"  # penalty against 0.9 V*
    assert by_id["sampling-stable"].verdict == claims.NOT_RUN
