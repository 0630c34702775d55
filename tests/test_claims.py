"""The claims' metrics and the verdict rule."""

import numpy as np
import pytest

from carryjax import claims, results, stats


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
    assert claims.verdict(_interval(lo, hi), direction, (10, 10)) == expected


def test_verdict__too_few_runs_is_inconclusive():
    assert claims.verdict(_interval(0.1, 0.5), +1, (2, 10)) == "inconclusive"


def test_smoothing_window__five_percent_between_1_and_50():
    assert claims.smoothing_window(10) == 1
    assert claims.smoothing_window(200) == 10
    assert claims.smoothing_window(3_000) == 50
