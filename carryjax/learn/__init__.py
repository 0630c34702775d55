"""The learning layer: networks, replay, losses and the pure training program.

Above ``carryjax.env``, below ``carryjax.run``: everything here is a pure function of its
inputs, jitted and vmapped by the caller. Bottom up: ``networks`` (the Q-network),
``dqn`` (TD loss, epsilon, target copies), ``buffer`` and ``per`` (replay, revised and
prioritised sampling), ``losses`` (the learners' minibatch losses), ``config`` (typed,
frozen training configs and their overrides), ``curriculum`` (the automatic
curriculum's start tables), ``runspec`` (a run's static shape and traced numbers),
``records`` (the per-episode columns), ``train`` (``make_train``: the pure
``init / step / run_chunk / train``), ``evaluate`` (greedy evaluation).
"""
