"""Tests for ``carryjax.run.results``: a ``FitResult``'s rows become results.npz, params.npz
and run.json, with the versions and machine they ran on; reading a sweep back drops failed
seeds with a note and names missing files."""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil

import jax
import numpy as np
import pytest
import smoke

from carryjax.learn import config, records, runspec
from carryjax.run import fit, io, results

CFG = config.apply_overrides(config.TrainConfig(schedule="easy"), ["easy.episodes=3"])


def fake_result(n_runs: int, n_episodes: int, n_chunks: int = 2) -> fit.FitResult:
    """A ``FitResult`` of ``n_runs`` runs, each number its run index."""
    runs = np.arange(n_runs)
    per_run = lambda *shape: np.broadcast_to(runs.reshape(-1, *[1] * len(shape)), (n_runs, *shape))
    stage = runspec.N_STAGES
    return fit.FitResult(
        metrics={name: per_run(n_episodes).astype(np.float32) for name in records.METRICS},
        evals={"greedy_return": per_run(n_chunks, stage), "env_steps": per_run(n_chunks)},
        final={"greedy_success": per_run(stage) > 0},
        all_starts_success=runs / 10,
        failed_episode=np.full(n_runs, -1),
        finished_at=runs * 1.5,
        env_steps=runs * 100,
        updates=runs * 90,
        compile_seconds=1.0,
        run_seconds=2.0,
        chunks=n_chunks,
        moves=0,
        lane_steps=0,
        tile_widths=[8] * n_chunks,
        params={"params": {"Dense_0": {"kernel": per_run(3, 4), "bias": per_run(4)}}},
    )


def test_write_results__rows_of_one_config_as_seed_by_episode_arrays(tmp_path):
    result = fake_result(n_runs=4, n_episodes=5)
    meta = {"arm": "a"}
    results.write_results(tmp_path, CFG, result, slice(1, 3), [7, 8], meta)
    arrays = io.load_npz(tmp_path / "results.npz")
    np.testing.assert_array_equal(arrays["seeds"], [7, 8])
    for name in records.METRICS:  # cut to the config's own budget
        np.testing.assert_array_equal(arrays[f"metrics_{name}"], [[1] * 3, [2] * 3])
    assert arrays["eval_greedy_return"].shape == (2, 2, runspec.N_STAGES)
    np.testing.assert_array_equal(arrays["final_greedy_success"], [[True, True]] * 2)
    for name in ("all_starts_success", "failed_episode", "finished_at", "env_steps", "updates"):
        np.testing.assert_array_equal(arrays[name], getattr(result, name)[1:3], name)
    params = io.load_npz(tmp_path / "params.npz")
    assert set(params) == {"params/Dense_0/kernel", "params/Dense_0/bias"}
    assert params["params/Dense_0/kernel"].shape == (2, 3, 4)
    assert io.load_json(tmp_path / "run.json") == meta


def test_run_metadata__rebuilds_the_config_and_names_versions_and_machine():
    overrides = ["schedule=easy", "easy.episodes=3"]
    meta = results.run_metadata(CFG, (0, 1), overrides, ["cpu:0"])
    assert json.loads(json.dumps(meta["config"])) == json.loads(json.dumps(dataclasses.asdict(CFG)))
    assert config.apply_overrides(config.TrainConfig(), meta["overrides"]) == CFG
    assert meta["seeds"] == [0, 1] and meta["devices"] == ["cpu:0"]
    assert meta["processes"] == jax.process_count()
    assert meta["versions"]["jax"] == jax.__version__
    assert set(meta["machine"]) == {"cpu", "cpu_id", "cores", "platform"}


def test_versions__given_names_and_python_and_absent_packages_say_so():
    found = results.versions(["numpy", "no-such-package-carryjax"])
    assert found == {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "no-such-package-carryjax": "not installed",
    }
    assert set(results.versions()) == {"python", *results.VERSIONS}
    assert results.cpu_model()


_CPUINFO = """\
processor\t: {n}
vendor_id\t: AuthenticAMD
cpu family\t: {family}
model\t\t: 2
model name\t: AMD EPYC
stepping\t: 1
cache size\t: 1024 KB

"""


def test_cpu_id__tells_apart_cpus_of_one_model_name_by_the_first_processors_fields(tmp_path):
    zen5, other = tmp_path / "zen5", tmp_path / "other"
    zen5.write_text(_CPUINFO.format(n=0, family=26) + _CPUINFO.format(n=1, family=99))
    other.write_text(_CPUINFO.format(n=0, family=23))
    assert results.cpu_model(zen5) == results.cpu_model(other) == "AMD EPYC"
    assert results.cpu_id(zen5) == (
        "AMD EPYC (cpu family 26, model 2, stepping 1, cache size 1024 KB)"
    )
    assert results.cpu_id(other) != results.cpu_id(zen5)
    missing = tmp_path / "missing"  # not Linux: the model name alone
    assert results.cpu_id(missing) == results.cpu_model(missing)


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


def _run_json(change=lambda c: None) -> dict:
    meta = json.loads(json.dumps(results.run_metadata(CFG, (0,), {}, ["cpu:0"])))
    change(meta["config"])
    return meta


def test_check_run_config__this_carryjaxs_config_passes():
    results.check_run_config("run.json", _run_json())


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda c: c["env"].pop("fail"), "an older carryjax (config lacks env.fail)"),
        (lambda c: c.pop("auto"), "an older carryjax (config lacks auto)"),
        (lambda c: c.update(auto=3), "an older carryjax (config lacks auto)"),
        (
            lambda c: [c["dqn"].pop(k) for k in ("learner", "success_k", "per_alpha", "per_beta")],
            "an older carryjax (config lacks dqn.learner, dqn.success_k, dqn.per_alpha and 1 more)",
        ),
        (lambda c: c["hard"].update(lr=1.0), "another carryjax (config has hard.lr, unknown here)"),
        (lambda c: c.clear(), "an older carryjax (config lacks env, dqn, easy and 6 more)"),
    ],
)
def test_check_run_config__another_carryjaxs_config_raises_one_line_saying_what_to_do(change, says):
    with pytest.raises(results.OldRunError) as err:
        results.check_run_config("runs/x/arm/run.json", _run_json(change))
    assert str(err.value) == (
        f"runs/x/arm/run.json: written by {says}; rerun the sweep into a new directory"
    )
    assert isinstance(err.value, results.MissingResults)  # `figures` and `report` exit 2
    with pytest.raises(results.OldRunError, match="no config"):
        results.check_run_config("run.json", {"seeds": [0]})


def test_load_results__an_arm_of_an_older_carryjax_raises_naming_its_run_json(tmp_path):
    key = "easy-clamp-random-joint-cb5eb2"
    summary = {"name": "old", "seeds": [0], "ablations": [], "arms": {key: []}, "groups": []}
    io.atomic_write_json(tmp_path / "sweep.json", summary)
    io.atomic_write_json(tmp_path / key / "run.json", _run_json(lambda c: c["dqn"].pop("learner")))
    with pytest.raises(results.OldRunError) as err:
        results.load_results(tmp_path)
    assert str(err.value) == (
        f"{tmp_path / key / 'run.json'}: written by an older carryjax (config lacks "
        "dqn.learner); rerun the sweep into a new directory"
    )


def test_arm_order__paper_order_then_the_rest():
    summary = {
        "ablations": [
            {"name": "extra", "arms": {"b": "k5", "a": "k4"}},
            {"name": "bounds", "arms": {"clamp": "k1", "penalty": "k0"}},
        ],
        "arms": {"k9": [], "k1": [], "k0": []},
    }
    assert results._arm_order(summary) == ["k0", "k1", "k4", "k5", "k9"]


def test_write_results__per_stage_arrays_keep_the_arms_own_stages(tmp_path):
    # a 1-stage arm (2 stage columns, as alone) that ran in a group of 4-stage runs
    result = dataclasses.replace(
        fake_result(n_runs=2, n_episodes=5),
        evals={"greedy_return": np.zeros((2, 3, 4)), "env_steps": np.zeros((2, 3))},
        final={"greedy_success": np.zeros((2, 4), bool)},
        stage_env_steps=np.array([[30, 0, 0, 0], [40, 0, 0, 0]]),
    )
    results.write_results(tmp_path, CFG, result, slice(0, 2), [0, 1], {})
    arrays = io.load_npz(tmp_path / "results.npz")
    assert arrays["eval_greedy_return"].shape == (2, 3, runspec.N_STAGES)
    assert arrays["eval_env_steps"].shape == (2, 3)
    assert arrays["final_greedy_success"].shape == (2, runspec.N_STAGES)
    np.testing.assert_array_equal(arrays["stage_env_steps"], [[30], [40]])  # one per stage
    four = config.apply_overrides(CFG, ["schedule=auto", "auto.stages=3"])
    results.write_results(tmp_path, four, result, slice(0, 2), [0, 1], {})
    assert io.load_npz(tmp_path / "results.npz")["final_greedy_success"].shape == (2, 4)


def test_arm_metric__under_step_budgets_each_seeds_stage_rows_come_first():
    cfg = config.apply_overrides(
        config.TrainConfig(schedule="curriculum"),
        ["easy.episodes=4", "easy.env_steps=100", "hard.episodes=3"],
    )
    stage = np.array([[0, 0, 1, 1, 1, np.nan, np.nan], [0, 0, 0, 0, 1, 1, 1]])
    value = np.arange(14.0).reshape(2, 7)
    arm = results.ArmData(
        "k", [], cfg, {}, {"metrics_stage": stage, "metrics_x": value}, np.ones(2, bool), [],
        np.zeros(2), "tab:blue",
    )  # fmt: skip
    assert arm.step_budgets and arm.stage_names == ("easy", "hard")
    np.testing.assert_array_equal(arm.metric("x", 0), [[0, 1, np.nan, np.nan], [7, 8, 9, 10]])
    np.testing.assert_array_equal(arm.metric("x", 1), [[2, 3, 4], [11, 12, 13]])
    plain = dataclasses.replace(arm, config=config.apply_overrides(cfg, ["easy.env_steps=0"]))
    np.testing.assert_array_equal(plain.metric("x", 1), value[:, 4:7])  # by budgets, as before
