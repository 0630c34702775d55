"""The paper's DQN as a plain sequential numpy loop: the benchmark's reference peer."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from carryjax.bench.workload import (
    BATCH,
    CAPACITY,
    EPS_END,
    EPS_FRACTION,
    EPS_START,
    GAMMA,
    HIDDEN,
    LEARNING_STARTS,
    LR,
    TARGET_PERIOD,
)

_B1, _B2, _ADAM_EPS = 0.9, 0.999, 1e-8


def _np_init(rng: np.random.Generator, sizes: Sequence[int]) -> list[np.ndarray]:
    """LeCun-normal weights and zero biases (flax's defaults): ``[W1, b1, W2, b2, ...]``."""
    params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
        w = rng.standard_normal((fan_in, fan_out)).astype(np.float32) / np.sqrt(fan_in)
        params += [w.astype(np.float32), np.zeros(fan_out, np.float32)]
    return params


def _np_forward(params: list[np.ndarray], x: np.ndarray) -> list[np.ndarray]:
    """Activations of every layer for `[B, obs_dim]` input; the last is Q `[B, A]`."""
    acts = [x]
    n_layers = len(params) // 2
    for k in range(n_layers):
        z = acts[-1] @ params[2 * k] + params[2 * k + 1]
        acts.append(np.maximum(z, 0.0) if k < n_layers - 1 else z)
    return acts


def _np_grads(params: list[np.ndarray], acts: list[np.ndarray], dq: np.ndarray) -> list:
    """Backward pass: gradients of every parameter given ``dL/dQ`` `[B, A]`."""
    grads: list[np.ndarray] = [None] * len(params)  # type: ignore[list-item]
    delta = dq
    for k in reversed(range(len(params) // 2)):
        grads[2 * k] = acts[k].T @ delta
        grads[2 * k + 1] = delta.sum(axis=0)
        if k > 0:
            delta = (delta @ params[2 * k].T) * (acts[k] > 0)
    return grads


class _Replay:
    """Uniform replay of `[CAPACITY]` transitions, the oldest overwritten first."""

    def __init__(self, obs_dim: int):
        self.obs = np.zeros((CAPACITY, obs_dim), np.float32)
        self.next = np.zeros((CAPACITY, obs_dim), np.float32)
        self.act = np.zeros(CAPACITY, np.int64)
        self.rew = np.zeros(CAPACITY, np.float32)
        self.term = np.zeros(CAPACITY, np.float32)
        self.size = self.pos = 0

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        pos = self.pos
        self.obs[pos], self.act[pos], self.rew[pos] = obs, action, reward
        self.next[pos], self.term[pos] = next_obs, float(terminated)
        self.pos, self.size = (pos + 1) % CAPACITY, min(self.size + 1, CAPACITY)


def _td_grad(params, target, replay: _Replay, idx: np.ndarray, rows: np.ndarray) -> list:
    """Gradients of the mean squared TD error on the transitions ``idx`` `[BATCH]`."""
    acts = _np_forward(params, replay.obs[idx])
    q_next = _np_forward(target, replay.next[idx])[-1].max(axis=1)
    y = replay.rew[idx] + GAMMA * (1.0 - replay.term[idx]) * q_next
    td = y - acts[-1][rows, replay.act[idx]]
    dq = np.zeros_like(acts[-1])
    dq[rows, replay.act[idx]] = -2.0 * td / BATCH  # d mean(td^2) / d q_tm1[a]
    return _np_grads(params, acts, dq)


def _adam(params: list, grads: list, m: list, v: list, t: int) -> None:
    """Adam's ``t``-th step, in place on ``params`` and its moments ``m``, ``v``."""
    for k, g in enumerate(grads):
        m[k] = _B1 * m[k] + (1 - _B1) * g
        v[k] = _B2 * v[k] + (1 - _B2) * g * g
        m_hat = m[k] / (1 - _B1**t)
        v_hat = v[k] / (1 - _B2**t)
        params[k] = params[k] - LR * m_hat / (np.sqrt(v_hat) + _ADAM_EPS)


def numpy_dqn(env: Any, steps: int, seed: int) -> dict[str, Any]:
    """The paper's Algorithm 1 as a plain sequential loop: numpy MLP, Adam, one env,
    uniform replay. ``env`` is a Gymnasium-style env with `[obs_dim]` observations.

    Returns:
      ``updates``, ``seconds`` (wall time of the ``steps``-step loop), ``cpu_seconds``.
    """
    rng = np.random.default_rng(seed)
    obs_dim = env.observation_space.shape[0]
    n_actions = env.action_space.n
    params = _np_init(rng, (obs_dim, *HIDDEN, n_actions))
    target = [p.copy() for p in params]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    replay = _Replay(obs_dim)
    updates = 0
    rows = np.arange(BATCH)
    horizon = EPS_FRACTION * steps
    obs, _ = env.reset(seed=seed)
    t0, cpu0 = time.perf_counter(), time.process_time()
    for t in range(steps):
        eps = EPS_START + min(t / horizon, 1.0) * (EPS_END - EPS_START)
        if rng.random() < eps:
            action = int(rng.integers(n_actions))
        else:
            action = int(np.argmax(_np_forward(params, obs[None])[-1]))
        next_obs, reward, terminated, truncated, _ = env.step(action)
        replay.add(obs, action, reward, next_obs, terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
        if replay.size < LEARNING_STARTS:
            continue
        idx = rng.integers(0, replay.size, BATCH)
        updates += 1
        _adam(params, _td_grad(params, target, replay, idx, rows), m, v, updates)
        if updates % TARGET_PERIOD == 0:
            target = [p.copy() for p in params]
    return {
        "updates": updates,
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - cpu0,
    }
