"""Tests for ``carryjax.run.checkpoint``: a state round-trips bit for bit, a foreign or
truncated file raises ``io.CorruptFileError`` naming it, and the fingerprint tells
configs and seed sets apart. Resuming a fit from a checkpoint is in test_fit.py."""

from __future__ import annotations

import shutil

import jax
import numpy as np
import pytest

from carryjax.learn import config, runspec, train
from carryjax.run import checkpoint, io

SMALL = config.apply_overrides(
    config.TrainConfig(schedule="easy"), ["dqn.capacity=2000", "easy.episodes=20"]
)


@pytest.fixture(scope="module")
def state() -> train.TrainState:
    """A run's first state on the host (its metrics hold NaNs)."""
    trainer = train.make_train(SMALL)
    spec = runspec.make_spec(SMALL)
    return jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(0), spec))


def test_checkpoint__round_trip_and_truncation(state, tmp_path):
    path = tmp_path / "state.npz"
    host = {"chunk": 3, "elapsed": 1.5}
    checkpoint.save_checkpoint(path, state, host, "abc")
    loaded, host_back = checkpoint.load_checkpoint(path, state, "abc")
    for x, y in zip(jax.tree.leaves(loaded), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(x, y)  # metrics hold NaNs: equal where both are
    assert int(host_back["chunk"]) == 3 and float(host_back["elapsed"]) == 1.5
    with pytest.raises(io.CorruptFileError):
        checkpoint.load_checkpoint(path, state, "other")
    shutil.copy(path, tmp_path / "cut.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(io.CorruptFileError, match="cut.npz"):
        checkpoint.load_checkpoint(tmp_path / "cut.npz", state, "abc")


def test_restore_checkpoint__another_shape_raises_naming_the_leaf(state, tmp_path):
    path = tmp_path / "state.npz"
    checkpoint.save_checkpoint(path, state, {}, "abc")
    other = state.replace(metrics=np.zeros((5, 8), np.float32))
    with pytest.raises(io.CorruptFileError, match="leaf"):
        checkpoint.load_checkpoint(path, other, "abc")


def test_fingerprint_of__depends_on_configs_and_seeds_in_order():
    other = config.apply_overrides(SMALL, ["dqn.lr=1e-2"])
    base = checkpoint.fingerprint_of([SMALL, other], [0, 1])
    assert base == checkpoint.fingerprint_of([SMALL, other], [0, 1])
    assert base != checkpoint.fingerprint_of([SMALL, other], [1, 0])
    assert base != checkpoint.fingerprint_of([other, SMALL], [0, 1])
    assert base != checkpoint.fingerprint_of([SMALL, SMALL], [0, 1])


def test_fingerprint_of__a_paper_arm_hashes_every_field_of_its_config():
    # The clamp arm of sweeps/paper.toml on seeds 0-9: the hash of its whole config
    # (dataclasses.asdict), fields at their defaults included. A change here orphans every
    # stored checkpoint and run.json; before the identity shim went it was 659e0df9...
    cfg = config.TrainConfig(schedule="easy")
    assert checkpoint.fingerprint_of([cfg] * 10, range(10)) == (
        "e91f10c45190c0c501d2be62d28eb03a0dbc2921f63024c7281286f6ef19e2d9"
    )
    explicit = config.apply_overrides(cfg, ["dqn.per_alpha=0.6"])  # the default, spelt out
    assert checkpoint.fingerprint_of([explicit], [0]) == checkpoint.fingerprint_of([cfg], [0])
    other = config.apply_overrides(cfg, ["dqn.per_alpha=0.7"])  # inert under random sampling
    assert checkpoint.fingerprint_of([other], [0]) != checkpoint.fingerprint_of([cfg], [0])


def test_read_checkpoint__another_fingerprint_raises_naming_the_file(state, tmp_path):
    path = tmp_path / "old.npz"
    checkpoint.save_checkpoint(path, state, {}, "written-by-an-older-carryjax")
    with pytest.raises(io.CorruptFileError) as err:
        checkpoint.read_checkpoint(path, checkpoint.fingerprint_of([SMALL], [0]))
    message = str(err.value)
    assert message.startswith(f"{path}: ") and "older carryjax" in message
    assert "\n" not in message
