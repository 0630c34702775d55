"""Property tests of every public boundary an action crosses (issue 41): a valid action
gives what the env itself gives, anything else a clear ``ValueError``, never a wrong answer.

- The numpy adapters (Gymnasium, PettingZoo) check every action: actions of every type and
  range, and PettingZoo's action dicts with missing, extra and dead agents.
- The JAX side (``env.checked_step``, gymnax's and JaxMARL's ``checked=True``) checks in
  its debugging mode, with ``jax.experimental.checkify``; ``env.step`` stays unchecked.

What an action is, written out again here (the tests do not trust the checker): an
integer in ``[0, n)``, a Python int, a NumPy integer of any width or a 0-d integer array;
not a bool, a float (even 2.0), a string, None or an array of another shape. Each adapter
test skips when its extra is missing.
"""

from __future__ import annotations

import contextlib
import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from carryjax import env

AGENTS = ("robot_1", "robot_2")
SLIP = 0.3  # the executed action depends on the key: a wrong key stream shows
EXAMPLES = settings(max_examples=50, deadline=None)

step = jax.jit(env.step)

# ------------------------------------------------------------------------ strategies

INT_DTYPES = (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64)


@st.composite
def numpy_ints(draw: st.DrawFn) -> np.integer:
    """A NumPy integer of any width: mostly small (in and out of range), some anywhere."""
    dtype = draw(st.sampled_from(INT_DTYPES))
    info = np.iinfo(dtype)
    small = st.integers(max(int(info.min), -40), 40)
    return dtype(draw(st.one_of(small, st.integers(int(info.min), int(info.max)))))


# Six kinds drawn equally often, each with its own range of values.
ANY_ACTION = st.one_of(
    st.one_of(st.integers(-40, 40), st.integers()),  # Python ints: in and out of range, any size
    st.one_of(numpy_ints(), numpy_ints().map(np.asarray)),  # NumPy integers, 0-d arrays
    st.one_of(st.booleans(), st.booleans().map(np.bool_)),  # bools: not actions
    st.one_of(  # floats: not actions, even 3.0 (nothing is rounded)
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-3, 30).map(float),
        st.floats(width=32).map(np.float32),
    ),
    st.one_of(st.integers(0, 9).map(str), st.text(max_size=3), st.none()),  # strings, None
    st.one_of(  # sequences and arrays of another shape
        st.lists(st.integers(0, 4), max_size=2),
        st.lists(st.integers(0, 4), min_size=1, max_size=2).map(np.array),
    ),
)
# Each test also runs these, whatever it draws.
EDGE_ACTIONS = (True, np.True_, 2.0, "3", None, [3], np.array([3]), -1, np.uint8(255))


def with_examples(make_example):
    """A decorator: the test also runs ``make_example(a)`` for each of ``EDGE_ACTIONS``."""

    def decorate(test):
        for action in EDGE_ACTIONS:
            test = make_example(action)(test)
        return test

    return decorate


def actions_of(n: int) -> st.SearchStrategy:
    """An action of ``Discrete(n)``, as any of the types that are actions."""
    index = st.integers(0, n - 1)
    numpy_int = st.sampled_from(INT_DTYPES).flatmap(lambda dtype: index.map(dtype))
    return st.one_of(index, numpy_int, numpy_int.map(np.asarray))


def as_action(value: object) -> int | None:
    """The integer ``value`` is, if it is an integer at all (the spec above), else None."""
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iu":
        return int(value)
    return None


def space_words(n: int) -> str:
    return f"is not in Discrete({n}): expected an integer in [0, {n})"


def assert_rejected(error: pytest.ExceptionInfo, action: object, n: int, agent: str | None):
    """The message names the value (its type too, when not an integer) and the range."""
    message = str(error.value)
    who = "" if agent is None else f" for {agent}"
    value = as_action(action)
    if value is not None:  # an integer out of range: the exact words
        assert message == f"action {value}{who} {space_words(n)}"
    else:
        assert message.startswith("action ") and message.endswith(f"{who} {space_words(n)}")
        assert f"({type(action).__name__}" in message, message


# ----------------------------------------------------------------- Gymnasium adapter


@functools.cache
def gymnasium_adapter(action_set: str):
    from carryjax.compat.gymnasium import CarryJaxEnv

    return CarryJaxEnv("hard", action_set=action_set, slip=SLIP)


@st.composite
def gymnasium_cases(draw: st.DrawFn) -> tuple[str, object]:
    action_set = draw(st.sampled_from(env.ACTION_SETS))
    n = env.num_actions(action_set)
    return action_set, draw(st.one_of(actions_of(n), ANY_ACTION))  # about half valid


@EXAMPLES
@given(case=gymnasium_cases(), seed=st.integers(0, 2**31 - 1))
@with_examples(lambda a: example(case=("joint", a), seed=0))
def test_gymnasium_step__an_action_of_the_space_is_the_envs_step_anything_else_raises(case, seed):
    pytest.importorskip("gymnasium")
    action_set, action = case
    adapter = gymnasium_adapter(action_set)
    adapter.reset(seed=seed)
    key, state, n = adapter._key, adapter._state, env.num_actions(action_set)
    value = as_action(action)
    if value is None or not 0 <= value < n:
        with pytest.raises(ValueError) as error:
            adapter.step(action)
        assert_rejected(error, action, n, None)
        assert adapter._key is key and adapter._state is state  # nothing ran
        return
    obs, reward, terminated, truncated, info = adapter.step(action)
    next_key, step_key = jax.random.split(key)
    ref = step(step_key, state, jnp.int32(value), adapter.params)
    np.testing.assert_array_equal(obs, ref[0])
    np.testing.assert_array_equal(adapter._state.cells, ref[1].cells)
    assert (reward, terminated, truncated) == (float(ref[2]), bool(ref[3]), bool(ref[4]))
    assert info["executed_action"] == int(ref[5]["executed_action"])
    np.testing.assert_array_equal(adapter._key, next_key)


# ---------------------------------------------------------------- PettingZoo adapter

AGENT_KEYS = st.sampled_from(["robot_1", "robot_2", "robot_3", "agent_0", 0, None])
MOVE = st.one_of(actions_of(5), ANY_ACTION)  # valid moves often, anything else too
ACTION_DICTS = st.one_of(
    st.fixed_dictionaries({a: actions_of(5) for a in AGENTS}),  # valid: drawn twice as
    st.fixed_dictionaries({a: actions_of(5) for a in AGENTS}),  # often as each other kind
    st.fixed_dictionaries({a: MOVE for a in AGENTS}),  # the live agents
    st.fixed_dictionaries(
        {a: MOVE for a in AGENTS}, optional={"robot_3": MOVE, "agent_0": MOVE, 0: MOVE}
    ),  # the live agents and extra keys
    st.dictionaries(AGENT_KEYS, MOVE, max_size=4),  # missing agents, extra keys
    ANY_ACTION,  # not a dict at all
)


@functools.cache
def pettingzoo_adapter():
    from carryjax.compat.pettingzoo import CarryParallelEnv

    return CarryParallelEnv("hard", max_steps=1, slip=SLIP)  # one step ends it


@settings(max_examples=100, deadline=None)  # no compile: a hundred take a second
@given(
    seed=st.integers(0, 2**31 - 1),
    ended=st.sampled_from([False, False, False, True]),
    actions=ACTION_DICTS,
)
@with_examples(lambda a: example(seed=0, ended=False, actions={"robot_1": 0, "robot_2": a}))
def test_pettingzoo_step__exactly_the_live_agents_moves_or_a_value_error_naming_the_agent(
    seed, ended, actions
):
    pytest.importorskip("pettingzoo")
    adapter = pettingzoo_adapter()
    adapter.reset(seed=seed)
    if ended:  # both agents are done: every dict names dead agents, or none
        adapter.step(dict.fromkeys(AGENTS, 4))
        assert adapter.agents == []
        with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
            adapter.step(actions)
        return
    gym = adapter._env
    key, state = gym._key, gym._state
    with pytest.raises(ValueError) if _rejects(actions) else contextlib.nullcontext() as error:
        obs, rewards, terms, truncs, infos = adapter.step(actions)
    if error is not None:
        _assert_dict_rejected(error, actions)
        assert gym._key is key and gym._state is state and adapter.agents == list(AGENTS)
        return
    joint = 5 * as_action(actions["robot_1"]) + as_action(actions["robot_2"])
    ref = step(jax.random.split(key)[1], state, jnp.int32(joint), adapter.params)
    for agent in AGENTS:
        np.testing.assert_array_equal(obs[agent], ref[0])
        assert rewards[agent] == float(ref[2]) and terms[agent] == bool(ref[3])
        assert truncs[agent] == bool(ref[4])
        assert infos[agent]["executed_action"] == int(ref[5]["executed_action"])


def is_move(value: object) -> bool:
    return as_action(value) is not None and 0 <= as_action(value) < 5


def _rejects(actions: object) -> bool:
    if not isinstance(actions, dict) or set(actions) != set(AGENTS):
        return True
    return not all(is_move(actions[a]) for a in AGENTS)


def _assert_dict_rejected(error: pytest.ExceptionInfo, actions: object) -> None:
    message = str(error.value)
    if not isinstance(actions, dict):
        assert message == (
            f"actions of type {type(actions).__name__} are not a dict: expected one action "
            f"for each live agent, {list(AGENTS)}"
        )
        return
    missing = [a for a in AGENTS if a not in actions]
    extra = [k for k in actions if k not in AGENTS]
    if missing:
        assert message.startswith(f"actions lack {', '.join(missing)}: "), message
    elif extra:
        assert message.startswith(f"actions name {', '.join(map(repr, extra))}, not "), message
        assert message.endswith(f"expected exactly the live agents {list(AGENTS)}")
    else:
        bad = next(a for a in AGENTS if not is_move(actions[a]))  # the first is reported
        assert_rejected(error, actions[bad], 5, bad)


# ------------------------------------------------- JAX side: checked steps (checkify)

# Each dtype compiles the step again: a few, each with values in and out of range.
TRACED_ACTIONS = st.one_of(
    st.integers(-40, 40),  # a Python int: a weakly typed int32 under jit
    st.integers(-40, 40).map(jnp.int32),
    st.integers(-(2**31), 2**31 - 1).map(jnp.int32),
    st.integers(0, 255).map(jnp.uint8),
    st.booleans().map(jnp.bool_),  # refused as traced: no compile
    st.floats(-30, 30, width=32).map(jnp.float32),
)


def traced_value(action: object) -> int | None:
    """The integer a traced action is (its dtype an integer, not bool), else None."""
    dtype = jnp.result_type(action)
    return int(action) if jnp.issubdtype(dtype, jnp.integer) else None


def assert_checked_rejects(run, action: object, n: int, agent: str | None = None) -> None:
    """``run()`` raises ``ValueError``: checkify's for a value out of range, the trace's for a
    dtype that is not an integer."""
    who = "" if agent is None else f" for {agent}"
    value = traced_value(action)
    with pytest.raises(ValueError) as error:
        run()
    message = str(error.value).splitlines()[0]
    if value is None:
        dtype = jnp.result_type(action)
        assert message == f"action{who} of dtype {dtype} {space_words(n)}"
    else:
        assert message == f"action {value}{who} {space_words(n)} (`check` failed)"


def assert_same(got, want) -> None:
    jax.tree.map(np.testing.assert_array_equal, got, want)


@functools.cache
def task(action_set: str) -> env.EnvParams:
    return jax.device_put(env.make_task("fragile", action_set=action_set, slip=SLIP))


@EXAMPLES
@given(
    action_set=st.sampled_from(env.ACTION_SETS),
    fold=st.integers(0, 2**16),
    action=st.one_of(st.integers(0, 9).map(jnp.int32), TRACED_ACTIONS),
)
def test_env_checked_step__is_step_for_a_valid_action_and_raises_for_any_other(
    action_set, fold, action
):
    params = task(action_set)
    key = jax.random.fold_in(jax.random.PRNGKey(0), fold)
    _, state = env.reset(key, params)
    n = params.n_actions
    value = traced_value(action)
    if value is None or not 0 <= value < n:
        assert_checked_rejects(lambda: env.checked_step(key, state, action, params), action, n)
        return
    assert_same(env.checked_step(key, state, action, params), step(key, state, action, params))


@functools.cache
def gymnax_adapters():
    from carryjax.compat.gymnax import CarryEnv

    return tuple(CarryEnv("fragile", checked=checked, slip=SLIP) for checked in (False, True))


@EXAMPLES
@given(fold=st.integers(0, 2**16), action=st.one_of(st.integers(0, 24), TRACED_ACTIONS))
def test_gymnax_checked_step__is_the_step_for_a_valid_action_and_raises_for_any_other(fold, action):
    pytest.importorskip("gymnax")
    plain, checked = gymnax_adapters()
    key = jax.random.fold_in(jax.random.PRNGKey(1), fold)
    _, state = plain.reset(key, plain.default_params)
    n = plain.num_actions
    value = traced_value(action)
    if value is None or not 0 <= value < n:
        assert_checked_rejects(lambda: checked.step(key, state, action), action, n)
        return
    assert_same(checked.step(key, state, action), plain.step(key, state, action))


@functools.cache
def jaxmarl_adapters():
    from carryjax.compat.jaxmarl import CarryMultiAgentEnv

    return tuple(
        CarryMultiAgentEnv("fragile", checked=checked, max_steps=2, slip=SLIP)
        for checked in (False, True)
    )


# int32 moves (each pair of dtypes would compile the step again), floats and bools
JAX_MOVE = st.one_of(
    st.integers(0, 4).map(jnp.int32),
    st.integers(-10, 10).map(jnp.int32),
    st.integers(-(2**31), 2**31 - 1).map(jnp.int32),
    st.booleans().map(jnp.bool_),
    st.floats(-30, 30, width=32).map(jnp.float32),
)
JAX_ACTION_DICTS = st.one_of(
    st.fixed_dictionaries({a: st.integers(0, 4).map(jnp.int32) for a in AGENTS}),  # valid
    st.fixed_dictionaries({a: st.integers(-10, 10).map(jnp.int32) for a in AGENTS}),  # ranges
    st.fixed_dictionaries({a: JAX_MOVE for a in AGENTS}),  # dtypes
    # string keys only: JAX sorts a dict's keys to flatten it
    st.dictionaries(st.sampled_from([*AGENTS, "robot_3", "agent_0"]), JAX_MOVE, max_size=4),
)


@EXAMPLES
@given(fold=st.integers(0, 2**16), actions=JAX_ACTION_DICTS)
@example(fold=0, actions={"robot_1": jnp.int32(0), "robot_2": jnp.int32(5)})
@example(fold=0, actions={"robot_1": jnp.int32(-1), "robot_2": jnp.float32(1.0)})
@example(fold=0, actions={"robot_1": jnp.int32(1)})
def test_jaxmarl_checked_step__exactly_the_agents_valid_moves_or_a_value_error(fold, actions):
    pytest.importorskip("jaxmarl")
    plain, checked = jaxmarl_adapters()
    key = jax.random.fold_in(jax.random.PRNGKey(2), fold)
    _, state = plain.reset(key)
    missing = [a for a in AGENTS if a not in actions]
    extra = sorted(k for k in actions if k not in AGENTS)  # JAX sorts a dict's keys
    if missing or extra:  # as traced, checked or not
        what = f"lack {', '.join(missing)}" if missing else f"name {', '.join(map(repr, extra))}"
        for adapter in (plain, checked):
            with pytest.raises(ValueError, match=f"^actions {re.escape(what)}"):
                adapter.step(key, state, actions)
        return
    # A dtype is checked as the step is traced, before any value is: the first agent with
    # a wrong dtype is reported, else the first with a move out of range.
    values = {a: traced_value(actions[a]) for a in AGENTS}
    wrong_dtype = [a for a in AGENTS if values[a] is None]
    bad = wrong_dtype or [a for a in AGENTS if not 0 <= values[a] < 5]
    if bad:
        agent = bad[0]
        assert_checked_rejects(lambda: checked.step(key, state, actions), actions[agent], 5, agent)
        return
    assert_same(checked.step(key, state, actions), plain.step(key, state, actions))
