"""Tests for ``carryjax.run.results``: a ``FitResult``'s rows become results.npz, params.npz
and run.json, with the versions and machine they ran on; reading a sweep back drops failed
seeds with a note, names missing files, and names an array of the wrong shape (against the
arm's run.json) or weights not of the arm's network, which ``figures`` and ``report``
turn into exit 2 and one line (property tests: test_results_shapes.py)."""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest
import smoke
from flax import traverse_util

from carryjax.analysis import figures, paths
from carryjax.learn import config, records, runspec, train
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


# ------------------------------------------------------------ the shapes of an arm's files


def _written(tmp_path, n_chunks: int = 2) -> dict[str, np.ndarray]:
    """The arrays ``write_results`` writes for two seeds of ``CFG`` (3 episodes, 2
    stage columns) over ``n_chunks`` evaluation points."""
    per_stage = ("greedy_return", "greedy_fraction", "greedy_success", "greedy_steps")
    result = dataclasses.replace(
        fake_result(n_runs=2, n_episodes=5, n_chunks=n_chunks),
        constraints={name: np.zeros((2, 5), np.float32) for name in records.CONSTRAINTS},
        evals={
            **{k: np.zeros((2, n_chunks, 4)) for k in per_stage},  # a group of 4 stages
            "env_steps": np.zeros((2, n_chunks), int),
        },
        stage_env_steps=np.zeros((2, 4), int),
    )
    results.write_results(tmp_path, CFG, result, slice(0, 2), [7, 8], {})
    return io.load_npz(tmp_path / "results.npz")


def test_check_results__the_arrays_write_results_writes_fit_their_run(tmp_path):
    arrays = _written(tmp_path)
    results.check_results(tmp_path / "results.npz", arrays, CFG, {"seeds": [7, 8]})
    with_chunks = {"seeds": [7, 8], "group": {"chunks": 2}}
    results.check_results(tmp_path / "results.npz", arrays, CFG, with_chunks)
    assert results.n_chunks(arrays, {"seeds": [7, 8]}) == 2  # from the file's eval arrays


@pytest.mark.parametrize(
    ("name", "shape", "expected"),
    [
        ("all_starts_success", (1,), "(2,) (one per seed)"),
        ("seeds", (2, 1), "(2,) (one per seed)"),
        ("failed_episode", (), "(2,) (one per seed)"),
        ("metrics_success", (2, 5), "(2, 3) (seed, episode)"),
        ("constraints_drops", (3, 3), "(2, 3) (seed, episode)"),
        ("eval_greedy_return", (2, 2, 4), "(2, 2, 2) (seed, chunk, stage)"),
        ("eval_greedy_return", (2, 3, 2), "(2, 2, 2) (seed, chunk, stage)"),
        ("eval_env_steps", (2, 1), "(2, 2) (seed, chunk)"),
        ("final_greedy_success", (2,), "(2, 2) (seed, stage)"),
        ("stage_env_steps", (2, 2), "(2, 1) (seed, stage)"),
    ],
)
def test_check_results__a_wrong_shape_raises_one_line_naming_file_array_and_both_shapes(
    tmp_path, name, shape, expected
):
    arrays = _written(tmp_path)
    arrays[name] = np.zeros(shape, arrays[name].dtype)
    path = tmp_path / "results.npz"
    with pytest.raises(results.WrongShape) as err:
        results.check_results(path, arrays, CFG, {"seeds": [7, 8]})
    assert str(err.value) == f"{path}: {name} has shape {shape}, expected {expected}"
    assert isinstance(err.value, results.MissingResults)  # `figures` and `report` exit 2
    assert isinstance(err.value, io.CorruptFileError)


def test_check_results__chunks_from_the_run_json_else_from_most_eval_arrays(tmp_path):
    arrays, path = _written(tmp_path, n_chunks=3), tmp_path / "results.npz"
    with pytest.raises(results.WrongShape) as err:  # the group ran 4 chunks: all disagree
        results.check_results(path, arrays, CFG, {"seeds": [7, 8], "group": {"chunks": 4}})
    assert str(err.value) == (
        f"{path}: eval_greedy_return has shape (2, 3, 2), expected (2, 4, 2) (seed, chunk, stage)"
    )
    arrays["eval_env_steps"] = np.zeros((2, 2))  # no record: the others' 3 chunks win
    with pytest.raises(results.WrongShape) as err:
        results.check_results(path, arrays, CFG, {"seeds": [7, 8]})
    assert str(err.value) == (
        f"{path}: eval_env_steps has shape (2, 2), expected (2, 3) (seed, chunk)"
    )


def test_check_results__an_array_carryjax_does_not_write_raises(tmp_path):
    arrays = {**_written(tmp_path), "extra": np.zeros(2)}
    with pytest.raises(results.WrongShape) as err:
        results.check_results("runs/x/arm/results.npz", arrays, CFG, {"seeds": [7, 8]})
    assert str(err.value) == (
        "runs/x/arm/results.npz: has an array 'extra', which carryjax does not write"
    )


def _weights(cfg: config.TrainConfig, n_seeds: int) -> dict[str, np.ndarray]:
    """params.npz of ``n_seeds`` seeds of the network ``cfg`` trains (zeros)."""
    return {k: np.zeros((n_seeds, *s), np.float32) for k, s in results.param_shapes(cfg).items()}


def test_param_shapes__the_networks_own_init_tree_flattened_as_params_npz_keys():
    trainer = train.make_train(CFG)
    obs = np.zeros(2 * (3 + runspec.static_of(CFG).n_obstacles), np.float32)
    tree = jax.eval_shape(trainer.network.init, jax.random.PRNGKey(0), obs)
    want = {"/".join(k): v.shape for k, v in traverse_util.flatten_dict(tree).items()}
    assert results.param_shapes(CFG) == want
    assert want["params/Dense_0/kernel"][1] == 16 and want["params/Dense_2/bias"] == (25,)
    reduced = config.apply_overrides(CFG, ["env.action_set=reduced"])
    assert results.param_shapes(reduced)["params/Dense_2/bias"] == (10,)


def test_check_params__the_networks_weights_pass_and_any_other_tree_raises_one_line():
    path = "runs/x/arm/params.npz"
    flat = _weights(CFG, 3)
    results.check_params(path, flat, CFG, 3)
    with pytest.raises(results.WrongShape) as err:
        results.check_params(path, flat, CFG, 2)
    n_in = flat["params/Dense_0/kernel"].shape[1]
    assert str(err.value) == (  # the file's order: Dense_0's bias first
        f"{path}: params/Dense_0/bias has shape (3, 16), expected (2, 16) (one per seed of "
        "the network's (16,))"
    )
    wrong = {**flat, "params/Dense_0/kernel": np.zeros((3, n_in, 17), np.float32)}
    with pytest.raises(results.WrongShape) as err:
        results.check_params(path, wrong, CFG, 3)
    assert str(err.value) == (
        f"{path}: params/Dense_0/kernel has shape (3, {n_in}, 17), expected (3, {n_in}, 16) "
        f"(one per seed of the network's ({n_in}, 16))"
    )
    lacking = {k: v for k, v in flat.items() if k != "params/Dense_2/bias"}
    with pytest.raises(results.WrongShape) as err:
        results.check_params(path, lacking, CFG, 3)
    assert str(err.value) == f"{path}: lacks params/Dense_2/bias of the arm's network"
    more = {**flat, "params/Dense_3/kernel": np.zeros((3, 25, 1), np.float32)}
    with pytest.raises(results.WrongShape) as err:
        results.check_params(path, more, CFG, 3)
    assert str(err.value) == f"{path}: has params/Dense_3/kernel, not a weight of the arm's network"
    reduced = config.apply_overrides(CFG, ["env.action_set=reduced"])
    with pytest.raises(results.WrongShape) as err:  # another network's weights
        results.check_params(path, flat, reduced, 3)
    assert str(err.value) == (
        f"{path}: params/Dense_2/bias has shape (3, 25), expected (3, 10) (one per seed of "
        "the network's (10,))"
    )


def _arm_key(runs, ablation: str, label: str) -> str:
    summary = io.load_json(runs / "sweep.json")
    return next(a for a in summary["ablations"] if a["name"] == ablation)["arms"][label]


def _rewrite(path, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Write array ``name`` of ``path`` as zeros of ``shape``; returns the one it was."""
    arrays = io.load_npz(path)
    original = arrays[name]
    arrays[name] = np.zeros(shape, original.dtype)
    io.atomic_savez(path, arrays)
    return original


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "shape", "says"),
    [
        ("all_starts_success", (1,), "expected (2,) (one per seed)"),
        ("metrics_discounted_return", (2, 7), "expected (2, 8) (seed, episode)"),
        ("eval_greedy_fraction", (2, "C", 3), "expected (2, C, 2) (seed, chunk, stage)"),
        ("eval_greedy_fraction", (2, "C+1", 2), "expected (2, C, 2) (seed, chunk, stage)"),
        ("final_greedy_success", (2, 1), "expected (2, 2) (seed, stage)"),
    ],
)
def test_load_results__a_wrong_shape_in_results_npz_raises_naming_file_array_and_shapes(
    smoke_runs, tmp_path, name, shape, says
):
    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    key = _arm_key(runs, "curriculum", "curriculum")  # 2 stages of 4 episodes, 2 seeds
    path = runs / key / "results.npz"
    chunks = io.load_json(runs / key / "run.json")["group"]["chunks"]
    assert io.load_npz(path)["eval_env_steps"].shape == (2, chunks)
    sizes = {"C": chunks, "C+1": chunks + 1}
    shape = tuple(sizes.get(n, n) for n in shape)
    _rewrite(path, name, shape)
    with pytest.raises(results.WrongShape) as err:
        results.load_results(runs)
    assert str(err.value) == f"{path}: {name} has shape {shape}, {says.replace('C', str(chunks))}"


@pytest.mark.slow
def test_load_results__a_params_npz_not_of_the_arms_network_raises_naming_the_leaf(
    smoke_runs, tmp_path
):
    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    joint, reduced = (_arm_key(runs, "actions", label) for label in ("joint", "reduced"))
    path = runs / joint / "params.npz"
    kernel = _rewrite(path, "params/Dense_1/kernel", (2, 16, 33))
    with pytest.raises(results.WrongShape) as err:
        results.load_results(runs)
    assert str(err.value) == (
        f"{path}: params/Dense_1/kernel has shape (2, 16, 33), expected (2, 16, 32) (one per "
        "seed of the network's (16, 32))"
    )
    arrays = io.load_npz(path)
    io.atomic_savez(path, {**arrays, "params/Dense_1/kernel": kernel})
    res = results.load_results(runs)  # whole again
    shutil.copy(path, runs / reduced / "params.npz")  # the joint network's weights
    with pytest.raises(results.WrongShape) as err:
        results.load_results(runs)
    assert str(err.value) == (
        f"{runs / reduced / 'params.npz'}: params/Dense_2/bias has shape (2, 25), expected "
        "(2, 10) (one per seed of the network's (10,))"
    )
    # The readers of weights after load_results (the path figures, the constraint
    # counts) check them again: a file changed since raises the same.
    with pytest.raises(results.WrongShape, match=r"Dense_2/bias has shape \(2, 25\)"):
        results.load_params(runs, res.arms[reduced])
    with pytest.raises(results.WrongShape, match=r"Dense_2/bias has shape \(2, 25\)"):
        paths.arm_constraints(res.arms[reduced], runs)


@pytest.mark.slow
def test_cli__a_wrong_shape_exits_2_with_one_line_naming_the_array(smoke_runs, tmp_path, capsys):
    runs = tmp_path / "runs"
    shutil.copytree(smoke_runs, runs)
    path = runs / _arm_key(runs, "bounds", "clamp") / "results.npz"
    _rewrite(path, "all_starts_success", (1,))
    line = f"error: {path}: all_starts_success has shape (1,), expected (2,) (one per seed)"
    assert figures.main([str(runs), "--out", str(tmp_path / "figs")]) == 2
    assert capsys.readouterr().err.strip() == line
    assert not (tmp_path / "figs" / "REPORT.md").exists()
    for study in ("agents", "difficulty"):
        assert figures.report_main([study, str(runs), "--out", str(tmp_path / study)]) == 2
        assert capsys.readouterr().err.strip() == line
    done = subprocess.run(
        [sys.executable, "-m", "carryjax", "figures", str(runs), "--out", str(tmp_path / "f")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and done.stderr.strip() == line
