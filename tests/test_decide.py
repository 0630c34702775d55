"""Decisive verdicts: the judge against the verdict's own bootstrap, the power table,
the stability of a verdict, Holm within families, the threshold and margin variants."""

import numpy as np
import pytest

from carryjax.analysis import claims, decide, power, stats

CLAIM = claims.CLAIMS[0]  # a difference claim: direction +1, margin 0.02


def paired_rows(rng, n: int, effect: float, sd: float = 0.05, k: int = 1) -> np.ndarray:
    """`[n, 2, k]` rows: A = B + effect + noise."""
    b = rng.normal(0.5, sd, size=(n, k))
    a = b + effect + rng.normal(0.0, sd, size=(n, k))
    return np.stack([a, b], axis=1)


def test_statistic__is_the_verdicts_point_estimate():
    rng = np.random.default_rng(0)
    x = paired_rows(rng, 30, 0.03, k=2)
    for relative in (False, True):
        want = stats.paired_difference(x[:, 0], x[:, 1], relative=relative, reps=10).interval
        assert decide.statistic(x, relative) == pytest.approx(float(want.point))


def test_judge__agrees_with_the_percentile_bootstrap_of_the_verdict():
    rng = np.random.default_rng(1)
    for effect in (0.0, 0.02, 0.04):
        x = paired_rows(rng, 40, effect)
        boot = stats.paired_difference(x[:, 0], x[:, 1], reps=20_000)
        want = claims.outcome_p_values(boot.values, CLAIM.direction, CLAIM.margin)
        got = decide.judge_p(x[None], CLAIM, 2_000, np.random.default_rng(2))[0]
        for j, outcome in enumerate(decide.OUTCOMES):
            assert got[j] == pytest.approx(want[outcome], abs=0.05), (effect, outcome)


def test_outcome_p__reads_each_outcome_in_the_claims_direction():
    one = lambda point, d: decide.outcome_p(np.array([point]), np.array([0.01]), d, 0.02)[0]
    rep, none, opp = one(0.08, +1)
    assert rep < 1e-6 and none > 0.5 and opp == pytest.approx(1.0)
    rep, none, opp = one(-0.08, +1)
    assert rep == pytest.approx(1.0) and opp < 1e-6
    rep, none, opp = one(-0.08, -1)  # the same effect, the paper's direction reversed
    assert rep < 1e-6
    inside, na, outside = one(0.0, 0)  # "differs little": inside the margin reproduces
    assert inside < 0.1 and np.isnan(na) and outside > 0.9
    zero_se = decide.outcome_p(np.array([0.08]), np.array([0.0]), +1, 0.02)[0]
    assert zero_se[0] == 0.0 and zero_se[2] == 1.0


def test_pilot_target__the_outcome_the_point_lies_in():
    assert decide.pilot_target(0.05, +1, 0.02) == "reproduced"
    assert decide.pilot_target(0.01, +1, 0.02) == "no meaningful effect"
    assert decide.pilot_target(-0.05, +1, 0.02) == "opposite"
    assert decide.pilot_target(-0.05, -1, 0.02) == "reproduced"
    assert decide.pilot_target(0.01, 0, 0.02) == "reproduced"
    assert decide.pilot_target(0.05, 0, 0.02) == "opposite"


def family_of(*ids: str) -> tuple[claims.Claim, ...]:
    return tuple(CLAIM._replace(id=i) for i in ids)


def test_power_table__grows_with_n_for_the_outcome_the_pilot_points_to():
    rng = np.random.default_rng(3)
    pilot = {"strong": paired_rows(rng, 20, 0.06), "null": paired_rows(rng, 20, 0.0, sd=0.002)}
    fam = family_of("strong", "null")
    table = decide.power_table(pilot, fam, dict.fromkeys(pilot, "f"), ns=(5, 20, 60),
                               settings=decide.Judge(200, 100, 0))  # fmt: skip
    strong, null = table
    assert strong.target == "reproduced" and null.target == "no meaningful effect"
    assert strong.power[5] < strong.power[60] and strong.power[60] > 0.95
    assert power.smallest_n(strong.power, 0.8) in (20, 60)
    assert power.smallest_n(strong.power, 1.01) is None
    assert null.power[60] > 0.95  # a tight zero effect: "no meaningful effect" decided
    # A claim held at its own n (timing repeats) has about the same power at every
    # candidate (other draws of the same size).
    fixed = decide.power_table(pilot, fam, dict.fromkeys(pilot, "f"), ns=(5, 60),
                               fixed={"strong": 5}, settings=decide.Judge(200, 100, 0))  # fmt: skip
    assert fixed[0].power[5] == pytest.approx(fixed[0].power[60], abs=0.1)
    assert fixed[0].power[60] < 0.9 < strong.power[60]


def test_power_table__holm_within_a_family_only():
    rng = np.random.default_rng(4)
    pilot = {f"c{i}": paired_rows(rng, 20, 0.035) for i in range(6)}
    fam = family_of(*pilot)
    kw = dict(ns=(20,), settings=decide.Judge(200, 100, 0))
    together = decide.power_table(pilot, fam, dict.fromkeys(pilot, "one"), **kw)
    apart = decide.power_table(pilot, fam, {c: c for c in pilot}, **kw)
    assert sum(r.power[20] for r in apart) > sum(r.power[20] for r in together) + 0.5


def test_verdicts__first_outcome_then_holm_within_each_family():
    p = np.array([[[0.01, 0.5, 1.0], [0.03, 0.5, 1.0], [0.5, 0.5, 0.04]]])  # [1, 3 claims, 3]
    one = decide._verdicts(p, ["f", "f", "f"], 0.05)[0]
    assert list(one) == [0, 3, 3]  # Holm: 0.01 x 3 kept; 0.03 x 2 is not, nor 0.04 after it
    apart = decide._verdicts(p, ["f", "g", "h"], 0.05)[0]
    assert list(apart) == [0, 0, 2]


def test_stability__a_strong_effect_holds_in_every_subset_a_weak_one_does_not():
    rng = np.random.default_rng(5)
    rows = {"strong": paired_rows(rng, 50, 0.15), "weak": paired_rows(rng, 50, 0.025)}
    fam = family_of("strong", "weak")
    verdicts = {"strong": "reproduced", "weak": "reproduced"}
    got = decide.stability(rows, fam, dict.fromkeys(rows, "f"), verdicts, 10, reps=100)
    assert got["strong"] == 1.0 and got["weak"] < 0.5
    with pytest.raises(ValueError, match="subsets of 60 seeds from 50"):
        decide.stability(rows, fam, dict.fromkeys(rows, "f"), verdicts, 60, reps=10)


def test_final_verdict__an_inconclusive_underpowered_claim_says_so():
    row = claims.Row(CLAIM, None, None, None, None, None, (50, 50), True, np.nan, 0.2,
                     "inconclusive", 0.4, "inconclusive")  # fmt: skip
    assert decide.final_verdict(row, underpowered=True) == decide.UNDERPOWERED
    assert decide.final_verdict(row, underpowered=False) == "inconclusive"
    decided = row._replace(adjusted="reproduced")
    assert decide.final_verdict(decided, underpowered=True) == "reproduced"


def test_converged_threshold__moves_the_convergence_point_and_resets():
    frac = np.array([0.80, 0.86, 0.87, 0.88, 0.91, 0.92, 0.96, 0.97, 0.98])
    assert claims.converged_at(frac) == 4
    with claims.converged_threshold(0.85):
        assert claims.threshold() == 0.85 and claims.converged_at(frac) == 1
    with claims.converged_threshold(0.95):
        assert claims.converged_at(frac) == 6
    assert claims.threshold() == claims.CONVERGED
    with pytest.raises(ValueError, match="threshold"):
        with claims.converged_threshold(1.5):
            pass


def test_with_margins__scales_every_margin():
    got = decide.with_margins(claims.CLAIMS, 2.0)
    assert [c.margin for c in got] == [2 * c.margin for c in claims.CLAIMS]
