"""Power and stability by resampling (carryjax.analysis.power) with a toy judge.

The toy judge is a one-sided one-sample t-test per claim (mean > 0) on per-seed values
`[..., n]`, so it judges one resample (`[n]`) or all of them at once (`[reps, n]`).
"""

import numpy as np
import pytest
import scipy.stats

from carryjax.analysis import power

ALPHA = 0.05


def t_p(x: np.ndarray) -> np.ndarray:
    """One-sided p of mean > 0 along the last axis (Student's t, n - 1 df)."""
    x = np.asarray(x, np.float64)
    n = x.shape[-1]
    t = x.mean(axis=-1) / (x.std(axis=-1, ddof=1) / np.sqrt(n))
    return scipy.stats.t.sf(t, n - 1)


def judge(samples, target):
    return {claim: t_p(x) for claim, x in samples.items()}


def pilot_of(effects, m=200, seed=0, centre=False):
    """``{claim_j: [m] normal values with mean effects[j]}`` (exactly that mean if centre)."""
    rng = np.random.default_rng(seed)
    out = {}
    for j, effect in enumerate(effects):
        x = rng.normal(size=m)
        out[f"c{j}"] = (x - x.mean() if centre else x) + effect
    return out


def binomial_tolerance(rate: float, reps: int, z: float = 4.0) -> float:
    """``z`` standard errors of a rate estimated from ``reps`` independent resamples."""
    return z * np.sqrt(rate * (1 - rate) / reps)


def test_power_at__grows_with_n():
    pilot = pilot_of([0.5])
    powers = [
        power.power_at(pilot, judge, None, n, reps=400, batched=True)["c0"] for n in (5, 10, 20, 40)
    ]
    assert powers == sorted(powers) and len(set(powers)) == 4
    # A one-sided t-test of d = 0.5 at n = 40 has power 0.94; at n = 5 about 0.27.
    assert powers[-1] > 0.85 and powers[0] < 0.5


def test_power_at__no_effect_rejects_at_about_alpha():
    # A pilot centred on 0 exactly: the resampled truth is the null. One claim, so Holm
    # changes nothing; 2,000 resamples: the rate is within 4 standard errors (0.0195) of
    # 0.05 (a false failure about 1 run in 15,000), plus the t-test's own error on
    # resamples of a normal sample, far smaller.
    reps = 2_000
    pilot = pilot_of([0.0], m=300, centre=True)
    rate = power.power_at(pilot, judge, None, 30, reps=reps, seed=1, batched=True)["c0"]
    assert abs(rate - ALPHA) <= binomial_tolerance(ALPHA, reps)


def test_power_at__holm_lowers_power_and_controls_a_null_family():
    pilot = pilot_of([0.4, 0.4, 0.4, 0.4, 0.4], seed=2)
    kw = dict(reps=500, seed=3, batched=True)
    raw = power.power_at(pilot, judge, None, 20, holm=False, **kw)
    adjusted = power.power_at(pilot, judge, None, 20, **kw)
    # The same resamples, adjusted p >= raw p: never more power, and here strictly less.
    assert all(adjusted[c] < raw[c] for c in pilot)
    # Five null claims: raw, each rejects at about alpha; with Holm the family-wise rate is
    # <= alpha, each claim's about alpha / 5 = 0.01. Tolerances: 4 standard errors.
    reps = 2_000
    null = pilot_of([0.0] * 5, m=300, seed=4, centre=True)
    kw = dict(reps=reps, seed=5, batched=True)
    raw = power.power_at(null, judge, None, 30, holm=False, **kw)
    adjusted = power.power_at(null, judge, None, 30, **kw)
    for c in null:
        assert abs(raw[c] - ALPHA) <= binomial_tolerance(ALPHA, reps)
        assert adjusted[c] <= ALPHA / 5 + binomial_tolerance(ALPHA / 5, reps)


def test_power_at__batched_and_per_resample_judges_agree_and_a_seed_fixes_the_result():
    pilot = pilot_of([0.3, 0.0, 0.6], m=40, seed=6)
    kw = dict(reps=200, seed=7)
    one = power.power_at(pilot, judge, None, 12, **kw)
    assert one == power.power_at(pilot, judge, None, 12, batched=True, **kw)
    assert one == power.power_at(pilot, judge, None, 12, **kw)
    assert one != power.power_at(pilot, judge, None, 12, reps=200, seed=8)


def test_power_at__rows_tuples_shared_seeds_and_target_reach_the_judge():
    rng = np.random.default_rng(9)
    base = rng.normal(size=30)
    seen = []

    def recording(samples, target):
        seen.append((samples, target))
        paired = samples["paired"]
        assert paired.shape == (8, 2)
        np.testing.assert_allclose(paired[:, 1] - paired[:, 0], 1.0)  # rows kept whole
        a, b = samples["unpaired"]
        assert a.shape == b.shape == (8,)
        return {c: 0.01 for c in samples}

    pilot = {
        "paired": np.stack([base, base + 1], axis=1),  # [30, 2]
        "unpaired": (base, rng.normal(size=30)),
        "again": base.copy(),
    }
    target = {"paired": "reproduced", "unpaired": "reproduced", "again": "opposite"}
    out = power.power_at(pilot, recording, target, 8, reps=5, shared_seeds=True)
    assert out == {"paired": 1.0, "unpaired": 1.0, "again": 1.0}  # Holm: 3 * 0.01 < 0.05
    assert len(seen) == 5 and all(t is target for _, t in seen)
    # One seed axis: every claim and arm drew the same seeds in each resample.
    for samples, _ in seen:
        np.testing.assert_array_equal(samples["paired"][:, 0], samples["again"])
        np.testing.assert_array_equal(samples["unpaired"][0], samples["again"])
    # Each on its own (the default): different draws.
    seen.clear()
    power.power_at(pilot, recording, target, 8, reps=5)
    assert not all(np.array_equal(s["paired"][:, 0], s["again"]) for s, _ in seen)


def test_n_for_power__smallest_n_reaching_the_target():
    pilot = pilot_of([0.8, 0.0], seed=10)
    ns = [64, 4, 8, 16, 32, 128]  # any order
    kw = dict(reps=300, seed=11, batched=True)
    found = power.n_for_power(pilot, judge, ns, target_power=0.8, **kw)
    assert found["c1"] is None  # no effect: never powered
    n = found["c0"]
    assert n in ns and 4 < n < 64  # the pilot's mean is 0.56: 80% power near n = 25
    assert power.power_at(pilot, judge, None, 64, **kw)["c0"] >= 0.8  # larger n also reach it
    ns = sorted(ns)
    assert power.power_at(pilot, judge, None, n, **kw)["c0"] >= 0.8
    before = ns[ns.index(n) - 1]
    assert power.power_at(pilot, judge, None, before, **kw)["c0"] < 0.8


def test_stability__one_for_a_huge_effect():
    values = pilot_of([10.0, 10.0], m=30, seed=12)
    assert power.stability(values, judge, 10, reps=200, batched=True) == {"c0": 1.0, "c1": 1.0}


def test_stability__no_effect_and_a_borderline_effect():
    rng = np.random.default_rng(13)
    n = 40
    x = rng.normal(size=n)
    null = x - x.mean()  # t = 0 on the full sample: not rejected
    # A full-sample t of 2.5 exactly (p = 0.008, rejected).
    border = null + 2.5 * null.std(ddof=1) / np.sqrt(n)
    values = {"null": null, "border": border}
    kw = dict(reps=1_000, seed=14, batched=True, holm=False)
    out = power.stability(values, judge, n // 2, **kw)
    # Null: a half subset's t is about N(0, 1/2) around the full sample's t = 0, so it
    # rejects (t > 1.73) with probability about 0.007: agreement near 1, not 0.5. Bound
    # 0.95 leaves room for the t tails.
    assert out["null"] >= 0.95
    # Borderline: a half subset's t is about N(2.5 / sqrt 2 = 1.77, 1/2): it rejects with
    # probability about P(Z > (1.73 - 1.77) / 0.71) = 0.52. Wide bounds for the
    # approximation (the spread of s, the t tails): 0.3 to 0.75.
    assert 0.3 <= out["border"] <= 0.75
    assert out == power.stability(values, judge, n // 2, **kw)  # reproducible
    # Subsets are distinct seeds: n_subset = n gives the full sample back every time.
    assert power.stability(values, judge, n, **kw) == {"null": 1.0, "border": 1.0}


def test_power__reject_bad_input():
    pilot = pilot_of([0.5], m=10)
    with pytest.raises(ValueError, match="n=0"):
        power.power_at(pilot, judge, None, 0)
    with pytest.raises(ValueError, match="alpha"):
        power.power_at(pilot, judge, None, 5, alpha=1.0)
    with pytest.raises(ValueError, match="reps"):
        power.power_at(pilot, judge, None, 5, reps=0)
    with pytest.raises(ValueError, match="empty"):
        power.power_at({}, judge, None, 5)
    with pytest.raises(ValueError, match="row"):
        power.power_at({"c0": np.ones(0)}, judge, None, 5)
    with pytest.raises(ValueError, match="one seed axis"):
        power.power_at({"a": np.ones(5), "b": np.ones(6)}, judge, None, 5, shared_seeds=True)
    with pytest.raises(ValueError, match="p-value for each claim"):
        power.power_at(pilot, lambda s, t: {}, None, 5, reps=2)
    with pytest.raises(ValueError, match="shape"):
        power.power_at(pilot, lambda s, t: {"c0": np.ones(3)}, None, 5, reps=2, batched=True)
    with pytest.raises(ValueError, match="ns is empty"):
        power.n_for_power(pilot, judge, [])
    with pytest.raises(ValueError, match="target_power"):
        power.n_for_power(pilot, judge, [5], target_power=0.0)
    with pytest.raises(ValueError, match="subsets of 11"):
        power.stability(pilot, judge, 11)
    with pytest.raises(ValueError, match="n_subset"):
        power.stability(pilot, judge, 0)


def test_power_at__a_nan_p_never_rejects_and_is_outside_holms_family():
    pilot = pilot_of([0.0, 0.0, 0.0], m=10)
    nan_judge = lambda samples, target: {"c0": float("nan"), "c1": 0.02, "c2": 0.02}
    # Holm over the two finite p-values: 2 * 0.02 = 0.04 < 0.05 (over three it would be 0.06).
    out = power.power_at(pilot, nan_judge, None, 5, reps=3)
    assert out == {"c0": 0.0, "c1": 1.0, "c2": 1.0}
