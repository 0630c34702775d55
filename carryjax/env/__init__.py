"""The environment layer: the task as pure functions, its named tasks, the exact solver.

The ground floor of carryjax: it imports nothing else of the package, and nothing in it
trains. ``carryjax.env`` itself is the environment (``carry.py``, gymnax 1.0 signature)::

    from carryjax import env
    params = env.make_task("hard")
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

``env.step`` does not check its action (an index out of range is another move, docs/task.md
"What may surprise you" (f)); ``env.checked_step`` does, for debugging, and raises.

Its modules, bottom up: ``rng`` (threefry words as straight-line ops), ``tasks`` (the
named tasks and their defaults, ``EnvConfig``), ``carry`` (the environment), ``optimal``
(value iteration to V* and Q*, rollouts of any policy), ``catalogue`` (the ``tasks``
command: every task solved). The rules of the task are written out in ``docs/task.md``.
"""

from carryjax.env.carry import (
    ACTION_SETS,
    BOUNDS,
    MOVE_NAMES,
    MOVES,
    N_MOVES,
    EnvParams,
    EnvState,
    action_moves,
    beyond_separation,
    cells_of_index,
    check_action,
    check_start,
    checked,
    checked_step,
    checked_step_autoreset,
    is_failure,
    is_success,
    is_terminal,
    make_task,
    num_actions,
    object_over_obstacle,
    observation,
    observation_size,
    on_map,
    on_obstacle,
    reset,
    reward_terms,
    step,
    step_autoreset,
    steps_to_reach,
    target_reachable,
    transition,
    valid_start,
)
from carryjax.env.tasks import TASKS, EnvConfig, Task

__all__ = [
    "ACTION_SETS",
    "BOUNDS",
    "MOVE_NAMES",
    "MOVES",
    "N_MOVES",
    "TASKS",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "Task",
    "action_moves",
    "beyond_separation",
    "cells_of_index",
    "check_action",
    "check_start",
    "checked",
    "checked_step",
    "checked_step_autoreset",
    "is_failure",
    "is_success",
    "is_terminal",
    "make_task",
    "num_actions",
    "object_over_obstacle",
    "observation",
    "observation_size",
    "on_map",
    "on_obstacle",
    "reset",
    "reward_terms",
    "step",
    "step_autoreset",
    "steps_to_reach",
    "target_reachable",
    "transition",
    "valid_start",
]
