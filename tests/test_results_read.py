"""Reading a sweep's results: failed seeds removed with a note, missing files named."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import smoke

from carryjax import io, results


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> Path:
    return smoke.run_smoke_sweep(tmp_path_factory.mktemp("smoke") / "runs")


@pytest.mark.slow
def test_load_results__drops_failed_seeds_with_a_note(smoke_runs, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    key = smoke.mark_failed(runs, "bounds", "clamp")
    res = results.load_results(runs)
    assert f"excluding {key} seed {smoke.FAILED_SEED}" in capsys.readouterr().err
    arrays = io.load_npz(runs / key / "results.npz")
    keep = arrays["seeds"] != arrays["seeds"][smoke.FAILED_SEED]
    np.testing.assert_array_equal(res.arms[key].seeds, arrays["seeds"][keep])
    for name in ("metrics_discounted_return", "eval_greedy_fraction", "all_starts_success"):
        np.testing.assert_array_equal(res.arms[key].results[name], arrays[name][keep])
    untouched = [a for k, a in res.arms.items() if k != key]
    assert all(len(a.seeds) == 2 and not a.excluded for a in untouched)
    assert res.excluded == [(key, smoke.FAILED_SEED, smoke.FAILED_EPISODE)]


@pytest.mark.slow
def test_load_results__missing_files_raise_one_line_naming_them(smoke_runs, tmp_path):
    with pytest.raises(results.MissingResults, match="nowhere"):
        results.load_results(tmp_path / "nowhere")
    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    key = next(iter(io.load_json(runs / "sweep.json")["arms"]))
    (runs / key / "params.npz").unlink()
    with pytest.raises(results.MissingResults) as err:
        results.load_results(runs)
    assert f"{key}/params.npz" in str(err.value) and len(str(err.value).splitlines()) == 1


def test_arm_order__paper_order_then_the_rest():
    summary = {
        "ablations": [
            {"name": "extra", "arms": {"b": "k5", "a": "k4"}},
            {"name": "bounds", "arms": {"clamp": "k1", "penalty": "k0"}},
        ],
        "arms": {"k9": [], "k1": [], "k0": []},
    }
    assert results._arm_order(summary) == ["k0", "k1", "k4", "k5", "k9"]
