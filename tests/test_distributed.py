"""Runs sharded across the processes of a ``jax.distributed`` cluster (two on localhost)."""

import os
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from carryjax.learn import config
from carryjax.run import fit

OVERRIDES = [
    "easy.episodes=6",
    "easy.max_steps=60",
    "dqn.capacity=500",
    "dqn.learning_starts=20",
    "chunk_steps=50",
    "eval_horizon=30",
]

WORKER = textwrap.dedent(
    """
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    import jax
    jax.distributed.initialize(
        coordinator_address=sys.argv[1], num_processes=2, process_id=int(sys.argv[2])
    )
    import numpy as np
    from carryjax.learn import config
    from carryjax.run import fit
    assert jax.process_count() == 2 and len(jax.devices()) == 2
    cfg = config.apply_overrides(config.TrainConfig(schedule="easy"), sys.argv[4:])
    result = fit.fit([cfg] * 2, [0, 1], progress=False, checkpoint=sys.argv[3] + ".ckpt.npz")
    np.save(sys.argv[3], result.metrics["discounted_return"])
    # Past the result: skip the exit-time shutdown of the coordinator's gRPC service,
    # which jaxlib 0.10.2 can abort in (a race in ~RealRequestMatcher, SIGABRT).
    os._exit(0)
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_fit__two_processes_equal_one_process_bit_for_bit(tmp_path):
    address = f"127.0.0.1:{_free_port()}"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    outs = [tmp_path / f"process{i}.npy" for i in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, address, str(i), str(outs[i]), *OVERRIDES],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(2)
    ]
    logs = [p.communicate(timeout=240)[0] for p in procs]
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, log[-2000:]

    cfg = config.apply_overrides(config.TrainConfig(schedule="easy"), OVERRIDES)
    single = fit.fit([cfg] * 2, [0, 1], progress=False).metrics["discounted_return"]
    for out in outs:  # every process gathered the whole result, equal to one process's
        np.testing.assert_array_equal(np.load(out), single)
    assert np.isfinite(single).any()
