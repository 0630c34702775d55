"""Benchmark: carryjax beside the systems a researcher would use instead.

    python -m carryjax.bench            # full run
    python -m carryjax.bench --quick    # tiny sizes, for a smoke test
    python -m carryjax.bench --no-peers # carryjax only
    python -m carryjax.bench --rate     # the full rate alone -> runs/rate.json
    python -m carryjax.bench --utilisation runs/paper [--rate REPORT]  # measures nothing

Measured in one run, on the paper's settings (MLP 16 -> 32, batch 50, one update per
environment step, one env per run, hard task):

- environment steps per second under random actions, ``env.step_autoreset`` vmapped
  over 1 / 1,024 / 16,384 episodes, on one and on two host devices (``env_steps``);
- training updates per second of ``fit.fit`` for 1, 8 and 32 seeds on one and two
  host devices, with the compile time apart from the run time (``training``);
- the full rate a sweep's utilisation divides by (``training.bench_rate``, alone with
  ``--rate``): two tiles of runs a device, each 40,000 steps long so that nearly every
  step updates, as in a sweep's runs (``--utilisation DIR [--rate REPORT]`` measures
  nothing: it divides a finished sweep's steps by a report's full rate);
- the same training workload in rejax (DQN, through ``carryjax.compat.gymnax``), in
  Stable-Baselines3 (DQN, through ``carryjax.compat.gymnasium``, one process per core)
  and in a plain sequential numpy DQN loop (``numpy_dqn``), each peer in its own
  process (``peers``);
- the ratios carryjax / peer (``table``), the FLOPs of one update against the machine's
  measured peak (a large float32 matmul), and peak resident memory (``machine``);
- the update's matrix products alone (``flops.measure_products``: the compiled step's
  13 products, at its shapes, on a tile of runs on every device): the rate a fit would
  reach if all else in a step were free, and the fraction of it the best fit reaches.

Fixed work per run: every training workload runs ``steps`` environment steps in
episodes of ``workload.EPISODE_STEPS`` (the hard task's start, target period and
network, a shorter step limit), so every system does the same number of updates.
carryjax's runs act uniformly at random (epsilon 1 throughout): its lockstep step
computes the greedy action and the update in every step anyway, so this costs the same
as the paper's schedule, and no run reaches the target early and leaves its batch
waiting. The peers keep the paper's schedule (1.0 -> 0.1 over the first 10% of steps);
that only saves them forward passes. Rates are updates / wall time of the whole
``steps``-step loop (the first ``learning_starts`` steps store transitions without an
update), the same definition for every system. Medians over repeats.

Results go to ``figures/bench.json`` (atomic); ``python -m carryjax figures --bench
figures/bench.json`` draws its chart.

This package imports nothing at load time, so that ``__main__`` can set ``XLA_FLAGS``
before jax starts.
"""
