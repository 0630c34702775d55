"""The claims' metrics and the verdict rule."""

import types
from pathlib import Path

import numpy as np
import pytest

from carryjax.analysis import claims, paths, stats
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
    pa, pb = claims.paired_rows(a, b)
    np.testing.assert_array_equal(pa, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(pb, [10.0, 20.0, 30.0])
    assert claims.paired_rows(a, _side([1.0, 2.0], [0, 1])) is None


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
    single = {"joint": [4.0], "reduced": [3.0]}
    monkeypatch.setattr(claims, "measure_step_seconds", lambda configs: measured)
    monkeypatch.setattr(claims, "measure_single_step_seconds", lambda configs: single)
    both = lambda vec, one: {**vec, "joint/single": one["joint"], "reduced/single": one["reduced"]}
    saved = {"joint": [9.0], "reduced": [9.0]}
    saved_single = {"joint": [8.0], "reduced": [7.0]}
    io.atomic_write_json(path, {"arms": keys, "machine": results.machine(),
                                "seconds_per_run_step": saved,
                                "seconds_per_env_step_single": saved_single})  # fmt: skip
    assert claims.step_timing(res, path) == both(saved, saved_single)
    # A file of this CPU from before the unvectorised timings: those measured and added,
    # the vectorised ones kept.
    io.atomic_write_json(path, {"arms": keys, "machine": results.machine(),
                                "seconds_per_run_step": saved})  # fmt: skip
    assert claims.step_timing(res, path) == both(saved, single)
    assert io.load_json(path)["seconds_per_run_step"] == saved
    assert io.load_json(path)["seconds_per_env_step_single"] == single
    # And the other way round: the unvectorised ones kept, the vectorised ones measured.
    io.atomic_write_json(path, {"arms": keys, "machine": results.machine(),
                                "seconds_per_env_step_single": saved_single})  # fmt: skip
    assert claims.step_timing(res, path) == both(measured, saved_single)
    same_name = {"cpu": results.cpu_model(), "cpu_id": "another CPU of the same name"}
    io.atomic_write_json(path, {"arms": keys, "machine": same_name,
                                "seconds_per_run_step": saved,
                                "seconds_per_env_step_single": saved_single})  # fmt: skip
    assert claims.step_timing(res, path) == both(measured, single)
    assert io.load_json(path)["seconds_per_run_step"] == measured
    assert io.load_json(path)["machine"]["cpu_id"] == results.cpu_id()


@pytest.mark.slow
def test_measure_single_step_seconds__one_run_one_step_at_a_time(smoke_runs):
    res = results.load_results(smoke_runs)
    configs = {label: res.arm("actions", label).config for label in ("joint", "reduced")}
    times = claims.measure_single_step_seconds(configs, steps=20, repeats=3)
    assert set(times) == {"joint", "reduced"}
    assert all(len(v) == 3 and all(t > 0 for t in v) for v in times.values())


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
    """A bounds arm (easy task only, 5 episodes) of 10 seeds as ``results.load_results``
    gives it: its final greedy / V* ``final`` `[S]`, five evaluations that hold 0.9 V*
    from ``converged_eval`` on (None: never, so every run is censored), and training
    returns of ``final`` V* in its last episode (the last 10% of 5 episodes)."""
    overrides = {"schedule": "easy", "easy.episodes": 5}
    overrides |= {"env.bounds": "penalty"} if label == "penalty" else {}
    cfg = config.apply_overrides(config.TrainConfig(), overrides)
    n = len(final)
    steps = np.tile(np.arange(1, 6) * 1000, (n, 1)) + np.arange(n)[:, None] * 10
    frac = np.full((n, 5), 0.2)
    if converged_eval is not None:
        frac[:, converged_eval:] = 0.95
    returns = np.full((n, 5), -100.0)  # early episodes: not in the last 10%
    returns[:, -1] = 951.5 * np.asarray(final, np.float64)
    arrays = {
        "seeds": np.arange(n),
        "eval_env_steps": steps,
        "eval_greedy_fraction": frac[..., None],
        "metrics_env_steps": steps,
        "metrics_discounted_return": returns,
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
    for claim_id in ("bounds-train-return", "bounds-converge", "bounds-fast"):  # vs clamp
        assert (by_id[claim_id].verdict, by_id[claim_id].adjusted) == ("inconclusive",) * 2
    assert by_id["sampling-stable"].verdict == claims.NOT_RUN


# ------------------------------------------------- the measures, on small fake arms by hand


def _arm(key, ablation, label, overrides, v_start, **arrays) -> results.ArmData:
    """A fake arm of ``len(arrays["seeds"])`` seeds (default: the first array's rows)."""
    cfg = config.apply_overrides(config.TrainConfig(), overrides)
    n = len(next(iter(arrays.values())))
    data = {"seeds": np.arange(n)} | {k: np.asarray(v) for k, v in arrays.items()}
    return results.ArmData(key, [(ablation, label)], cfg, {}, data, np.ones(n, bool), [],
                           np.asarray(v_start, np.float64), "tab:blue")  # fmt: skip


def _results(ablation: str, arms: dict[str, results.ArmData]) -> results.Results:
    summary = {"ablations": [{"name": ablation, "arms": {k: a.key for k, a in arms.items()}}]}
    return results.Results(Path(f"runs/{ablation}"), summary, {a.key: a for a in arms.values()})


def _claim(claim_id: str) -> claims.Claim:
    return next(c for c in claims.CLAIMS if c.id == claim_id)


def _judge(claim_id: str, res, **kw) -> claims.Row:
    (row,) = claims.evaluate_claims(res, family=(_claim(claim_id),), **kw)
    return row


V_HARD = 951.5  # a V*(start) to scale the fakes' metrics by (any value does)


def _max_q_arm(key: str, label: str, curves) -> results.ArmData:
    """A sampling arm (hard task, 40 episodes: 2-episode windows) whose per-episode
    mean max-Q / V* is ``curves`` `[S, 40]`."""
    curves = np.asarray(curves, np.float64)
    return _arm(key, "sampling", label, {"schedule": "hard", "hard.episodes": 40}, [V_HARD],
                metrics_mean_max_q=V_HARD * curves)  # fmt: skip


RAMP = np.minimum(np.arange(40) / 10, 1.0)  # 0, 0.1, ..., 0.9, then 1 from episode 10 on
JUMP = np.array([0.0, 0.5] + [1.0] * 38)


def test_rise_time__episodes_until_the_trailing_average_holds_90pct_of_the_late_level():
    # Late level (episodes 20-39): 1.0, so the rise is to 0.9. RAMP's 2-episode trailing
    # means: (0.8 + 0.9) / 2 = 0.85 at episode 10 (1-based), (0.9 + 1) / 2 = 0.95 at 11.
    # JUMP's: 0.25 at 2, 0.75 at 3, 1.0 at 4. A curve whose late level is -0.5 has no rise:
    # censored at the stage's 40 episodes.
    arm = _max_q_arm("r", "revised", [RAMP, JUMP, 2 * RAMP, -0.5 * RAMP])
    rise, censored = claims.rise_time(arm, "mean_max_q", "hard")
    np.testing.assert_array_equal(rise, [11, 4, 11, 40])  # 2 x RAMP: same rise, own level
    np.testing.assert_array_equal(censored, [False, False, False, True])


def test_rise_fluctuation__detrended_spread_over_the_rise_at_least_its_first_tenth():
    # RAMP minus its centred 2-episode mean (of episodes t-1 and t): 0 at t = 0, then
    # (x_t - x_{t-1}) / 2 = 0.05 for t = 1..10, 0 after. Over its rise (11 episodes, more
    # than the first 10% = 4): one 0 and ten 0.05s, std = 0.05 sqrt(10) / 11.
    # JUMP rises in 4 episodes (= 10%): residuals 0, 0.25, 0.25, 0: std 0.125.
    # FLAT (1 +- 0.1, already at its level) rises in 2 episodes, so the first 10% counts:
    # residuals 0, -0.1, 0.1, -0.1 (mean -0.025): std 0.1 sqrt(11) / 4.
    flat = 1.0 + 0.1 * (-1.0) ** np.arange(40)
    arm = _max_q_arm("r", "revised", [RAMP, JUMP, flat])
    np.testing.assert_array_equal(claims.rise_time(arm, "mean_max_q", "hard")[0], [11, 4, 2])
    spread = claims.rise_fluctuation(arm, "mean_max_q", "hard")
    np.testing.assert_allclose(spread, [0.05 * np.sqrt(10) / 11, 0.125, 0.1 * np.sqrt(11) / 4])


def _alternating(n: int, amplitude: float, level: float = 0.6) -> np.ndarray:
    """level + amplitude (-1)^t: minus its centred 2-episode mean, amplitude (-1)^t for
    t >= 1 (and 0 at t = 0)."""
    return level + amplitude * (-1.0) ** np.arange(n)


def test_sampling_stable__judged_on_the_log_ratio_of_the_spreads():
    # Hard task's last half (episodes 20-39): residuals +-amplitude, 10 of each sign: the
    # fluctuation is the amplitude. Revised's seed i: 0.05 k_i, random's 0.1 k_i, so every
    # seed's log ratio is log(0.5), and so is IQM(log A) - IQM(log B) in every resample.
    k = np.array([1.0, 1.2, 0.8, 1.1, 0.9])
    revised = _max_q_arm("v", "revised", np.zeros((5, 40)))
    random = _max_q_arm("n", "random", np.zeros((5, 40)))
    revised.results["metrics_discounted_return"] = V_HARD * np.stack(
        [_alternating(40, 0.05 * x) for x in k])  # fmt: skip
    random.results["metrics_discounted_return"] = V_HARD * np.stack(
        [_alternating(40, 0.1 * x) for x in k])  # fmt: skip
    res = _results("sampling", {"revised": revised, "random": random})
    row = _judge("sampling-stable", res)
    assert row.paired and row.claim.log_ratio
    np.testing.assert_allclose(row.a.values, 0.05 * k)
    np.testing.assert_allclose([row.diff.point, row.diff.lo, row.diff.hi], np.log(0.5))
    assert row.verdict == "reproduced"  # ratio 0.5, beyond 0.8 (log margin log 1.25)
    # The sides' IQMs: exp(IQM(log x)); of 5 seeds the middle 3 (k = 0.9, 1, 1.1).
    np.testing.assert_allclose(row.a_iqm.point, 0.05 * (0.9 * 1.0 * 1.1) ** (1 / 3))
    np.testing.assert_allclose(row.a_iqm.point / row.b_iqm.point, 0.5)


def test_sampling_maxq_rise_and_smooth__revised_against_random():
    # Revised rises like RAMP (11 episodes), random like JUMP (4): +175%, the paper's way
    # (revised slower) beyond the 20% margin. Spreads over the rise: revised
    # 0.05 sqrt(10) / 11 = 0.01437, random 0.125: revised smoother, ratio 0.115.
    res = _results("sampling", {"revised": _max_q_arm("v", "revised", [RAMP] * 4),
                                "random": _max_q_arm("n", "random", [JUMP] * 4)})  # fmt: skip
    rise = _judge("sampling-maxq-rise", res)
    assert rise.diff.point == pytest.approx(11 / 4 - 1) and rise.verdict == "reproduced"
    assert claims.censored_counts(rise) == (0, 0)
    smooth = _judge("sampling-maxq-smooth", res)
    ratio = 0.05 * np.sqrt(10) / 11 / 0.125
    assert np.exp(smooth.diff.point) == pytest.approx(ratio)
    assert smooth.verdict == "reproduced"


def _actions_arm(key: str, label: str, returns) -> results.ArmData:
    """An actions arm (curriculum: easy 40 episodes, hard 48; 2-episode windows both)
    with per-episode discounted returns / V* ``returns`` `[S, 88]`."""
    overrides = {"schedule": "curriculum", "easy.episodes": 40, "hard.episodes": 48}
    return _arm(key, "actions", label, overrides, [V_HARD, V_HARD],
                metrics_discounted_return=V_HARD * np.asarray(returns))  # fmt: skip


def _settling(n: int, settle: int, before: float, after: float) -> np.ndarray:
    """Alternating by ``before`` up to episode ``settle``, by ``after`` from it on, around
    a level shifted there so that each episode's residual (x_t - x_{t-1}) / 2 is
    +-before for 1 <= t < settle and +-after from ``settle`` on."""
    sign = (-1.0) ** np.arange(n)
    shift = (-1.0) ** (settle - 1) * (before - after)
    return np.where(np.arange(n) < settle, 0.5 + before * sign, 0.5 + shift + after * sign)


def test_actions_settle__the_reduced_arm_after_against_before_paired_by_seed():
    # The settle points: 400/500 of 40 easy episodes = 32, 2500/3000 of 48 hard = 40.
    # After them: 8 residuals +-0.05 each stage, std 0.05. Before: a 0 (t = 0), then
    # +-0.2 alternating from t = 1 with one more minus: easy 31 values (16 minus) over
    # 32: mean -0.2/32, std 0.2 sqrt(991) / 32; hard 39 (20 minus) over 40:
    # std 0.2 sqrt(1559) / 40.
    easy, hard = _settling(40, 32, 0.2, 0.05), _settling(48, 40, 0.2, 0.05)
    reduced = _actions_arm("r", "reduced", [np.concatenate([easy, hard])] * 4)
    joint = _actions_arm("j", "joint", np.zeros((4, 88)))
    row = _judge("actions-settle", _results("actions", {"reduced": reduced, "joint": joint}))
    assert (row.a.label, row.b.label) == ("reduced, after", "reduced, before") and row.paired
    np.testing.assert_allclose(row.a.values, 0.05)
    before = [0.2 * np.sqrt(991) / 32, 0.2 * np.sqrt(1559) / 40]
    np.testing.assert_allclose(row.b.values, [before] * 4)
    # The two stages pooled (8 values a side, the IQM's middle 4: two of each stage).
    want = np.log(0.05) - np.mean(np.log(before))
    np.testing.assert_allclose(row.diff.point, want)
    assert row.verdict == "reproduced"  # about a quarter of the spread: lower after


def test_actions_fluctuate__reduced_against_joint_before_the_settle_points():
    # Before the settle points: reduced alternates by 0.2, joint by 0.1 (after: both 0.05):
    # the same shape, so each stage's before-spread is twice joint's: ratio 2.
    reduced = np.concatenate([_settling(40, 32, 0.2, 0.05), _settling(48, 40, 0.2, 0.05)])
    joint = np.concatenate([_settling(40, 32, 0.1, 0.05), _settling(48, 40, 0.1, 0.05)])
    res = _results("actions", {"reduced": _actions_arm("r", "reduced", [reduced] * 4),
                               "joint": _actions_arm("j", "joint", [joint] * 4)})  # fmt: skip
    row = _judge("actions-fluctuate", res)
    assert np.exp(row.diff.point) == pytest.approx(2.0) and row.verdict == "reproduced"


def _curriculum_arm(key: str, label: str, fractions) -> results.ArmData:
    """A curriculum ablation arm of 4 seeds with six greedy evaluations from the hard
    start at env steps 400, 800, ..., 2400 of ``fractions`` `[6]`. The curriculum arm's
    easy stage (2 episodes) ends at 1,000 steps, its hard stage (3) at 2,600; the normal
    arm's 5 hard episodes end at the same steps."""
    schedule = "curriculum" if label == "curriculum" else "hard"
    overrides = {"schedule": schedule, "easy.episodes": 2, "hard.episodes": 3}
    if label == "normal":
        overrides["hard.episodes"] = 5
    n_stages = 2 if label == "curriculum" else 1
    frac = np.zeros((4, 6, n_stages))
    frac[..., -1] = fractions
    ends = np.tile([500, 1000, 1500, 2000, 2600], (4, 1))
    return _arm(key, "curriculum", label, overrides, [V_HARD] * n_stages,
                eval_env_steps=np.tile(np.arange(1, 7) * 400, (4, 1)),
                eval_greedy_fraction=frac, metrics_env_steps=ends,
                env_steps=np.full(4, 2600))  # fmt: skip


def test_final_stage_time__the_hard_stage_alone_on_its_own_evaluations():
    # Evaluations: 0.2, then 0.95 at 800 (easy stage), 1200, 1600 (hard), 0.2 at 2000,
    # 0.95 at 2400. Counted from the start (both stages): 3 in a row from 800 on.
    # The hard stage's own evaluations (after its start at 1,000): 0.95, 0.95, 0.2, 0.95:
    # converged only at the last (all that is left), 2400 - 1000 = 1,400 steps.
    arm = _curriculum_arm("c", "curriculum", [0.2, 0.95, 0.95, 0.95, 0.2, 0.95])
    np.testing.assert_array_equal(claims.greedy_time(arm, "steps")[0], 800)
    steps, censored = claims.final_stage_time(arm)
    np.testing.assert_array_equal(steps, 1400)
    assert not censored.any()
    # Never converged in the hard stage: its 2600 - 1000 = 1,600 steps, censored.
    never = _curriculum_arm("c", "curriculum", [0.95] * 3 + [0.2] * 3)
    steps, censored = claims.final_stage_time(never)
    np.testing.assert_array_equal(steps, 1600)
    assert censored.all()
    # A run of one stage: the same as greedy_time.
    normal = _curriculum_arm("n", "normal", [0.2, 0.95, 0.95, 0.95, 0.2, 0.95])
    np.testing.assert_array_equal(claims.final_stage_time(normal)[0], 800)


def test_curriculum_fast__hard_stage_primary_total_secondary():
    curriculum = _curriculum_arm("c", "curriculum", [0.2, 0.2, 0.95, 0.95, 0.95, 0.95])
    normal = _curriculum_arm("n", "normal", [0.2, 0.2, 0.2, 0.95, 0.95, 0.95])
    res = _results("curriculum", {"curriculum": curriculum, "normal": normal})
    hard, total = _judge("curriculum-fast-hard", res), _judge("curriculum-fast-total", res)
    assert hard.claim.primary and not total.claim.primary
    # Hard stage: 1200 - 1000 = 200 against 1,600 steps: -87.5%. Total: 1,200 vs 1,600.
    assert hard.diff.point == pytest.approx(200 / 1600 - 1) and hard.verdict == "reproduced"
    assert total.diff.point == pytest.approx(1200 / 1600 - 1) and total.verdict == "reproduced"


def test_bounds_train_return__clamp_against_penalty_on_the_last_tenth_of_training():
    # 20 easy episodes: the last 10% are episodes 18 and 19.
    clamp = np.full((4, 20), 0.1)
    clamp[:, 18:] = [[0.9, 1.0]]  # mean 0.95
    penalty = np.full((4, 20), 0.9)
    penalty[:, 18:] = [[0.5, 0.6]]  # mean 0.55: Fig. 5's curve that never settles high
    arm = lambda key, label, r, extra: _arm(
        key, "bounds", label, {"schedule": "easy", "easy.episodes": 20} | extra, [V_HARD],
        metrics_discounted_return=V_HARD * r)  # fmt: skip
    res = _results("bounds", {"clamp": arm("c", "clamp", clamp, {}),
                              "penalty": arm("p", "penalty", penalty,
                                             {"env.bounds": "penalty"})})  # fmt: skip
    row = _judge("bounds-train-return", res)
    np.testing.assert_allclose(row.a.values, 0.95)
    np.testing.assert_allclose(row.b.values, 0.55)
    assert row.diff.point == pytest.approx(0.4) and row.verdict == "reproduced"


def test_paths_claims__the_trained_count_against_the_optimal_paths_own():
    seeds = np.arange(10)
    arm = types.SimpleNamespace(key="k", seeds=seeds)
    c = lambda sep, obs: paths.Constraints(np.asarray(sep), np.asarray(obs), np.full(
        len(sep), 11), np.ones(len(sep), bool))  # fmt: skip
    trained = c([0] * 10, [1] * 9 + [2])  # one seed's path clips an obstacle twice
    ctx = dict(path_set=types.SimpleNamespace(arm=arm),
               constraints={"k": (trained, c([0], [1]))})  # fmt: skip
    res = types.SimpleNamespace(arms={})
    obstacles = _judge("paths-obstacles", res, **ctx)
    assert obstacles.b.values is None and obstacles.b.reference == 1.0  # the optimum's once
    # IQM of the counts (the middle 6 of 10: all 1) minus 1: 0, inside +-0.5. Against 0
    # steps (before) it read a meaningful difference.
    assert obstacles.diff.point == 0.0 and obstacles.verdict == "reproduced"
    separation = _judge("paths-separation", res, **ctx)
    assert separation.b.reference == 0.0 and separation.verdict == "reproduced"


def test_actions_step_cost__the_timing_repeats_paired_unvectorised_and_vectorised():
    arm = lambda key, label: _arm(key, "actions", label, {"schedule": "curriculum"},
                                  [V_HARD] * 2, env_steps=np.ones(3))  # fmt: skip
    res = _results("actions", {"reduced": arm("r", "reduced"), "joint": arm("j", "joint")})
    joint = np.linspace(70e-6, 80e-6, 9)  # repeat r of both ran side by side
    timing = {
        "joint": joint,
        "reduced": joint * 1.02,  # vectorised: 2% dearer
        "joint/single": joint * 10,
        "reduced/single": joint * 5,
    }  # unvectorised: half
    single = _judge("actions-step-cost", res, timing=timing)
    np.testing.assert_allclose(single.a.values, 1e6 * joint * 5)  # µs per step
    assert single.paired and single.diff.point == pytest.approx(-0.5)
    assert single.verdict == "reproduced"
    vmap = _judge("actions-step-cost-vmap", res, timing=timing)
    assert vmap.diff.point == pytest.approx(0.02) and vmap.verdict == "no meaningful effect"
    # Without the unvectorised timings: inconclusive; without the actions arms: not run.
    old = {k: v for k, v in timing.items() if "/" not in k}
    assert _judge("actions-step-cost", res, timing=old).verdict == "inconclusive"
    assert _judge("actions-step-cost", _bounds_only(), timing=timing).verdict == claims.NOT_RUN


def test_claims__ids_unique_and_every_spread_claim_on_the_log_scale():
    ids = [c.id for c in claims.CLAIMS]
    assert len(set(ids)) == len(ids) == 24
    spreads = {c.id for c in claims.CLAIMS if "fluctuation" in c.metric}
    assert spreads == {c.id for c in claims.CLAIMS if c.log_ratio} == {
        "sampling-stable", "sampling-early", "sampling-maxq-stable", "sampling-maxq-smooth",
        "curriculum-stable", "actions-fluctuate", "actions-settle"}  # fmt: skip
    for c in claims.CLAIMS:
        assert claims.margin_reason(c)
        if c.log_ratio:
            assert c.margin == pytest.approx(np.log(1.25)) and c.units == claims.RATIO
    primary = {c.id for c in claims.CLAIMS if c.primary}
    assert {"bounds-train-return", "curriculum-fast-hard", "actions-time"} <= primary
    assert not {"bounds-converge", "curriculum-fast-total", "actions-step-cost"} & primary


def test_fluctuation__a_stage_under_40_episodes_has_none_so_its_ratio_is_inconclusive():
    # 20 episodes: a 1-episode window takes each value out whole (residual 0 up to
    # rounding), so there is no spread to compare: NaN, and the ratio claim inconclusive
    # rather than a ratio of rounding errors.
    arm = lambda key, label, amplitude: _arm(
        key, "sampling", label, {"schedule": "hard", "hard.episodes": 20}, [V_HARD],
        metrics_discounted_return=V_HARD * np.stack([_alternating(20, amplitude)] * 4),
        metrics_mean_max_q=V_HARD * np.stack([_alternating(20, amplitude)] * 4))  # fmt: skip
    revised, random = arm("v", "revised", 0.1), arm("n", "random", 0.3)
    assert np.isnan(claims.fluctuation(revised, "discounted_return", "hard", 0.5, 1.0)).all()
    assert np.isnan(claims.rise_fluctuation(revised, "mean_max_q", "hard")).all()
    row = _judge("sampling-stable", _results("sampling", {"revised": revised, "random": random}))
    assert row.verdict == "inconclusive" and not np.isfinite(row.diff.point)
