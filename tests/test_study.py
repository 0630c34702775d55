"""Tests for ``carryjax.analysis.study``: the endpoints' tests (Fisher's exact test with
Newcombe's interval, the log-rank test with the RMST ratio, the Mann-Whitney test with the
ratio of medians), the verdict rule, Holm within each study's families, the comparisons
the action sets decide, and the power simulation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from carryjax.analysis import stats, study


def _outcome(success, time=None, observed=None, *, budget=50_000.0, v_own=1.0, v_joint=1.0,
             value_error=None) -> study.Outcome:  # fmt: skip
    success = np.asarray(success, bool)
    n = len(success)
    time = np.full(n, budget / 2) if time is None else np.asarray(time, float)
    observed = np.ones(n, bool) if observed is None else np.asarray(observed, bool)
    return study.Outcome(
        seeds=np.arange(n),
        success=success,
        fraction=np.where(success, 0.95, 0.5),
        time=time,
        observed=observed,
        env_steps=np.full(n, budget),
        v_own=v_own,
        v_joint=v_joint,
        value_error=None if value_error is None else np.asarray(value_error, float),
    )


def _flags(k: int, n: int) -> np.ndarray:
    return np.arange(n) < k


SUCCESS = study.Endpoint("lvl: m success", "difficulty", "lvl", "m", "random", "success", +1,
                         0.2, "primary", "m succeeds more often")  # fmt: skip


# --------------------------------------------------------------------- the tests


def test_newcombe__his_worked_example():
    # Newcombe (1998), Statistics in Medicine 17:873, Table II example (56/70 vs 48/80):
    # method 10, the hybrid score interval, 0.0524 to 0.3339.
    got = study.newcombe(56, 70, 48, 80)
    assert float(got.point) == pytest.approx(0.2)
    assert (float(got.lo), float(got.hi)) == pytest.approx((0.0524, 0.3339), abs=5e-4)


def test_newcombe__stays_open_at_rates_of_zero_and_one():
    both = study.newcombe(40, 40, 40, 40)  # Wald's interval would be [0, 0]
    assert float(both.lo) < 0 < float(both.hi)
    assert float(both.hi) == pytest.approx(-float(both.lo))
    assert float(both.hi) < 0.2  # narrow enough to say "no meaningful effect" at 0.2


def test_success_test__fisher_p_and_the_rate_difference():
    a, b = _outcome(_flags(36, 40)), _outcome(_flags(16, 40))
    got = study.test(SUCCESS, a, b)
    ref = scipy.stats.fisher_exact([[36, 4], [16, 24]]).pvalue
    assert got.p == pytest.approx(ref)
    assert float(got.effect.point) == pytest.approx(0.5)
    assert float(got.effect.lo) < 0.5 < float(got.effect.hi)


def test_time_test__rmst_ratio_and_logrank():
    endpoint = SUCCESS._replace(kind="time", direction=-1)
    rng = np.random.default_rng(0)
    slow = rng.uniform(20_000, 40_000, 30)
    a = _outcome(_flags(30, 30), time=slow / 2)  # A takes half B's steps, all observed
    b = _outcome(_flags(30, 30), time=slow)
    got = study.test(endpoint, a, b)
    assert float(got.effect.point) == pytest.approx(-0.5)
    assert float(got.effect.lo) < -0.5 < float(got.effect.hi)
    assert got.p < 1e-6
    same = study.test(endpoint, b, b)
    assert float(same.effect.point) == pytest.approx(0.0)
    assert same.p == pytest.approx(1.0)


def test_time_test__censored_runs_count_at_the_budget():
    endpoint = SUCCESS._replace(kind="time", direction=-1)
    a = _outcome(_flags(0, 10), time=np.full(10, 50_000.0), observed=np.zeros(10, bool))
    b = _outcome(_flags(10, 10), time=np.full(10, 10_000.0))
    got = study.test(endpoint, a, b)
    assert float(got.effect.point) == pytest.approx(4.0)  # RMST 50k against 10k
    assert got.p < 1e-3


def test_value_test__mann_whitney_and_the_ratio_of_medians():
    endpoint = SUCCESS._replace(kind="value", direction=-1)
    a = _outcome(_flags(5, 10), value_error=np.arange(10) + 10.0)
    b = _outcome(_flags(5, 10), value_error=(np.arange(10) + 10.0) * 4)
    got = study.test(endpoint, a, b)
    assert float(got.effect.point) == pytest.approx(-0.75)
    ref = scipy.stats.mannwhitneyu(a.value_error, b.value_error).pvalue
    assert got.p == pytest.approx(ref)
    with pytest.raises(ValueError, match="value errors"):
        study.test(endpoint, _outcome(_flags(5, 10)), b)


# --------------------------------------------------------------------- verdicts


@pytest.mark.parametrize(
    ("point", "lo", "hi", "p", "direction", "underpowered", "want"),
    [
        (0.5, 0.3, 0.7, 0.001, +1, False, "reproduced"),
        (-0.5, -0.7, -0.3, 0.001, +1, False, "opposite"),
        (-0.5, -0.7, -0.3, 0.001, -1, False, "reproduced"),
        (0.02, -0.1, 0.12, 0.6, +1, False, "no meaningful effect"),
        (0.1, -0.1, 0.3, 0.3, +1, False, "inconclusive"),
        (0.1, -0.1, 0.3, 0.3, +1, True, "underpowered"),
        (0.02, -0.1, 0.12, 0.6, +1, True, "no meaningful effect"),  # decided all the same
    ],
)
def test_verdict__the_rule(point, lo, hi, p, direction, underpowered, want):
    iv = stats.Interval(np.float64(point), np.float64(lo), np.float64(hi))
    assert study.verdict(iv, p, direction, 0.2, underpowered) == want


def test_target_of__where_the_pilot_point_lies():
    assert study.target_of(SUCCESS, 0.5) == "reproduced"
    assert study.target_of(SUCCESS, -0.3) == "opposite"
    assert study.target_of(SUCCESS, 0.1) == "no meaningful effect"


def test_judge__holm_within_each_study_and_role_apart():
    e1 = SUCCESS
    e2 = SUCCESS._replace(id="lvl: n success", a="n")
    e3 = SUCCESS._replace(id="lvl: m time", kind="time", direction=-1, role="secondary")
    e4 = SUCCESS._replace(id="other", study="regime", a="n")
    data = {("lvl", "m"): _outcome(_flags(30, 40)), ("lvl", "n"): _outcome(_flags(20, 40)),
            ("lvl", "random"): _outcome(_flags(12, 40))}  # fmt: skip
    rows = study.judge([e1, e2, e3, e4], data, reps=200)
    raw = [r.test.p for r in rows]
    want = stats.holm(raw[:2])  # the difficulty study's primary pair alone
    assert [rows[0].p_holm, rows[1].p_holm] == pytest.approx(list(want))
    assert rows[2].p_holm == pytest.approx(raw[2])  # alone in its family
    assert rows[3].p_holm == pytest.approx(raw[3])
    assert rows[0].verdict == "reproduced"


def test_judge__an_underpowered_endpoint_reads_so_when_undecided():
    data = {("lvl", "m"): _outcome(_flags(6, 10)), ("lvl", "random"): _outcome(_flags(4, 10))}
    rows = study.judge([SUCCESS], data, underpowered={SUCCESS.id: True})
    assert rows[0].verdict == "underpowered"
    assert study.judge([SUCCESS], data)[0].verdict == "inconclusive"


def test_built_in__an_optimum_below_the_threshold_cannot_succeed():
    joint = _outcome(_flags(5, 10), v_own=951.54, v_joint=951.54)
    reduced = _outcome(_flags(5, 10), v_own=798.07, v_joint=951.54)  # 0.839 of the joint
    assert "0.839" in study.built_in(reduced, joint)
    assert study.built_in(joint, joint) == ""
    close = _outcome(_flags(5, 10), v_own=0.95, v_joint=1.0)  # 0.95 >= 0.9: it can
    assert study.built_in(close, joint) == ""


def test_endpoints__at_most_six_primary_in_the_difficulty_study():
    eps = study.difficulty_endpoints(["hard", "sparse", "sparse_far"])
    primary = [e for e in eps if e.role == "primary"]
    assert len(primary) == 6 and all(e.kind == "success" for e in primary)
    assert {e.b for e in eps} == {study.BASELINE}
    regime = study.regime_endpoints("sparse_far")
    assert [e.id for e in regime if e.role == "primary"] == [
        "sparse_far regime: curriculum success", "sparse_far regime: curriculum time"]  # fmt: skip
    ids = [e.id for e in [*eps, *regime, *study.agent_endpoints({})]]
    assert len(ids) == len(set(ids))  # one plan entry each
    agents = study.agent_endpoints({"far: iql vs joint success": -1})
    iql = next(e for e in agents if e.id == "far: iql vs joint success")
    assert iql.direction == -1 and "less often" in iql.text


# --------------------------------------------------------------------- power


def test_power__grows_with_n_and_stays_low_without_an_effect():
    pilot = {("lvl", "m"): _outcome(_flags(9, 10)), ("lvl", "random"): _outcome(_flags(4, 10)),
             ("lvl", "n"): _outcome(_flags(4, 10))}  # fmt: skip
    strong, null = SUCCESS, SUCCESS._replace(id="null", a="n")
    small = study.power_at([strong, null], pilot, 10, reps=200)
    large = study.power_at([strong, null], pilot, 40, reps=200)
    assert small["lvl: m success"] < large["lvl: m success"]
    assert large["lvl: m success"] > 0.75  # ~0.86 vs 0.41 (smoothed), 40 a side
    # null's pilot point is 0 (no meaningful effect): power is the chance of the interval
    # lying within +-0.2, rare at these n
    assert large["null"] < 0.5


def test_power__matches_fishers_exact_power_for_one_endpoint():
    pilot = {("lvl", "m"): _outcome(_flags(9, 10)), ("lvl", "random"): _outcome(_flags(4, 10))}
    got = study.power_at([SUCCESS], pilot, 30, reps=1000, seed=1)["lvl: m success"]
    pa, pb, n = 9.5 / 11, 4.5 / 11, 30  # the smoothed rates
    ka, kb = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    weight = scipy.stats.binom.pmf(ka, n, pa) * scipy.stats.binom.pmf(kb, n, pb)
    reject = np.vectorize(lambda x, y: scipy.stats.fisher_exact(
        [[x, n - x], [y, n - y]]).pvalue < 0.05 and x > y)(ka, kb)  # fmt: skip
    exact = float(np.sum(weight * reject))
    assert got == pytest.approx(exact, abs=0.04)  # 1,000 simulations: sd ~0.013


def test_power_table__the_target_is_the_likeliest_decided_outcome():
    # B at 0.4, A at 0.6 on the pilot: the point (+0.2) lies on the margin; the design is
    # most likely to decide "reproduced" (A succeeds more often), never "no meaningful
    # effect" at these n
    pilot = {("lvl", "m"): _outcome(_flags(6, 10)), ("lvl", "random"): _outcome(_flags(4, 10))}
    targets, curves = study.power_table([SUCCESS], pilot, (20, 80), reps=200)
    assert targets == {SUCCESS.id: "reproduced"}
    assert curves[SUCCESS.id][20] < curves[SUCCESS.id][80] < 1.0
    worse = {("lvl", "m"): _outcome(_flags(2, 10)), ("lvl", "random"): _outcome(_flags(8, 10))}
    assert study.power_table([SUCCESS], worse, (40,), reps=100)[0] == {SUCCESS.id: "opposite"}


def test_simulated__a_pilots_zero_or_all_is_not_taken_for_certain():
    rng = np.random.default_rng(0)
    none = study._simulated(_outcome(_flags(0, 10)), 4000, rng)
    every = study._simulated(_outcome(_flags(10, 10)), 4000, rng)
    assert none.success.mean() == pytest.approx(0.5 / 11, abs=0.01)  # (k + 1/2) / (n + 1)
    assert every.success.mean() == pytest.approx(10.5 / 11, abs=0.01)
    assert len(none.time) == 4000  # the runs themselves resampled, with their times
