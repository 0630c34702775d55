"""Property tests of the shape checks on an arm's files (``results.check_results``,
``results.check_params``): any shape written for any array of a smoke arm's results.npz
or params.npz loads if it is the shape the arm's run.json gives (its seeds, its config's
episodes and stages, its evaluation chunks, its network) and otherwise raises
``results.WrongShape``, one line naming the file, the array, the shape found and the one
expected; never a wrong answer."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from carryjax.run import io, results

pytestmark = pytest.mark.slow  # the smoke sweep's results

# Two-stage arms of the joint and the reduced network, and a one-stage arm.
ARMS = (("curriculum", "curriculum"), ("actions", "reduced"), ("bounds", "penalty"))
FILES = ("results.npz", "params.npz")


def _key(runs: Path, ablation: str, label: str) -> str:
    summary = io.load_json(runs / "sweep.json")
    return next(a for a in summary["ablations"] if a["name"] == ablation)["arms"][label]


@pytest.fixture(scope="module")
def arms(smoke_runs) -> dict[str, dict[tuple[str, str], np.ndarray]]:
    """Each arm's key -> (file, array name) -> the array as the sweep wrote it."""
    keys = [_key(smoke_runs, *arm) for arm in ARMS]
    return {
        key: {(f, k): v for f in FILES for k, v in io.load_npz(smoke_runs / key / f).items()}
        for key in keys
    }


def _axes(file: str, name: str, original: tuple[int, ...]) -> str:
    """What the axes of an array are, as its error says (``write_results``' layout)."""
    if file == "params.npz":
        return f"one per seed of the network's {original[1:]}"
    if name in results.PER_SEED:
        return "one per seed"
    if name.startswith(("metrics_", "constraints_")):
        return "seed, episode"
    if name == "eval_env_steps":
        return "seed, chunk"
    if name.startswith("eval_"):
        return "seed, chunk, stage"
    assert name.startswith("final_") or name == "stage_env_steps", name
    return "seed, stage"


def _one_arm_sweep(runs: Path, key: str, into: Path) -> None:
    """A sweep directory of arm ``key`` of ``runs`` alone, at ``into``."""
    summary = io.load_json(runs / "sweep.json")
    one = {**summary, "ablations": [], "arms": {key: summary["arms"][key]}, "groups": []}
    io.atomic_write_json(into / "sweep.json", one)
    shutil.copytree(runs / key, into / key)


def _shapes(original: tuple[int, ...], own: bool = True) -> st.SearchStrategy[tuple[int, ...]]:
    """The array's own shape (with ``own``), any shape (ranks 0 to 4, sizes 0 to 5), or
    its own with one axis one longer or shorter, one axis more or one fewer."""
    anything = st.lists(st.integers(0, 5), max_size=4).map(tuple)
    axis = st.integers(0, max(len(original) - 1, 0))
    nudged = st.tuples(axis, st.sampled_from((-1, 1))).map(
        lambda a: tuple(max(n + a[1], 0) if i == a[0] else n for i, n in enumerate(original))
    )
    more = st.integers(0, 5).map(lambda n: (*original, n))
    shapes = st.one_of(anything, nudged, more, st.just(original[1:]))
    return st.one_of(st.just(original), shapes) if own else shapes


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_any_shape_of_any_array_loads_if_the_runs_own_else_raises_naming_it(smoke_runs, arms, data):
    key = data.draw(st.sampled_from(sorted(arms)), label="arm")
    file, name = data.draw(st.sampled_from(sorted(arms[key])), label="array")
    original = arms[key][file, name]
    shape = data.draw(_shapes(original.shape), label="shape")
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        _one_arm_sweep(smoke_runs, key, runs)
        path = runs / key / file
        written = {k: v for (f, k), v in arms[key].items() if f == file}
        if shape != original.shape:
            written[name] = np.zeros(shape, original.dtype)
        io.atomic_savez(path, written)
        if shape == original.shape:  # the right shape: it loads, every array as written
            event("the arm's own shape: loads")
            arm = results.load_results(runs).arms[key]
            assert not arm.excluded and arm.kept.all()
            for (f, k), v in arms[key].items():
                if f == "results.npz":
                    np.testing.assert_array_equal(arm.results[k], v, err_msg=k)
            flat = results.load_params(runs, arm)
            for (f, k), v in arms[key].items():
                if f == "params.npz":
                    leaf = flat
                    for part in k.split("/"):
                        leaf = leaf[part]
                    np.testing.assert_array_equal(leaf, v, err_msg=k)
            return
        event(f"another shape of {file}: raises")
        with pytest.raises(results.WrongShape) as err:
            results.load_results(runs)
    assert str(err.value) == (
        f"{path}: {name} has shape {shape}, expected {original.shape} "
        f"({_axes(file, name, original.shape)})"
    )


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_weights_of_any_shape_raise_in_the_readers_after_load_results(smoke_runs, arms, data):
    """``load_params`` (the path figures' and constraint counts' reader) checks a
    params.npz changed after ``load_results`` read the arm."""
    key = data.draw(st.sampled_from(sorted(arms)), label="arm")
    names = sorted(k for f, k in arms[key] if f == "params.npz")
    name = data.draw(st.sampled_from(names), label="leaf")
    original = arms[key]["params.npz", name]
    shape = data.draw(_shapes(original.shape, own=False).filter(lambda s: s != original.shape))
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        _one_arm_sweep(smoke_runs, key, runs)
        arm = results.load_results(runs).arms[key]
        weights = {k: v for (f, k), v in arms[key].items() if f == "params.npz"}
        io.atomic_savez(runs / key / "params.npz", {**weights, name: np.zeros(shape)})
        with pytest.raises(results.WrongShape) as err:
            results.load_params(runs, arm)
    assert str(err.value) == (
        f"{runs / key / 'params.npz'}: {name} has shape {shape}, expected {original.shape} "
        f"(one per seed of the network's {original.shape[1:]})"
    )
