"""The Gymnasium environment's inputs (issue 19): every argument of the constructor, of
``reset`` and of ``step`` is checked, and bad input is an :class:`~illusion.errors.InputError`
naming the argument, never a raw ``ValueError``/``TypeError`` of NumPy or Gymnasium.

Before: ``step(np.zeros(3))``, a scalar, ``None``, a string, a dict raised NumPy's errors; a
NaN action ended the episode ``infeasible`` on limits-mpc (with a reason ending in an empty
``": "``) and ``numerical`` on paper-mpc; ``penalty = "x"`` raised NumPy's ``TypeError``.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from illusion.config.scenario import Scenario, load_scenario
from illusion.errors import InputError, ScenarioError
from illusion.gym import ProducerEnv

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))

SHAPE = r"expected u\^p, 2 finite numbers \(an array of shape \(2,\)\), got "

# (the action, what the message says it was)
BAD_ACTIONS = [
    (np.zeros(3), SHAPE + r"an array of shape \(3,\) and dtype float64$"),
    (np.zeros((2, 1)), SHAPE + r"an array of shape \(2, 1\) and dtype float64$"),
    (np.zeros((1, 2)), SHAPE + r"an array of shape \(1, 2\) and dtype float64$"),
    (np.zeros(0), SHAPE + r"an array of shape \(0,\) and dtype float64$"),
    (1.0, SHAPE + r"the number 1.0$"),
    (np.float64(2.0), SHAPE + r"the number 2.0$"),
    (None, SHAPE + r"None \(dtype object: not numbers\)$"),
    ("ab", SHAPE + r'a string "ab" \(dtype <U2: not numbers\)$'),
    ({"a": 1}, SHAPE + r"a dict \(dtype object: not numbers\)$"),
    ([1.0, "x"], SHAPE + r"an array of shape \(2,\) and dtype <U32 \(not numbers\)$"),
    ([[1.0], [1.0, 2.0]], SHAPE + r"a list of 2 item\(s\)$"),  # ragged
    ([0.1, 0.2, 0.3], SHAPE + r"an array of shape \(3,\) and dtype float64$"),
    (np.array([True, False]), SHAPE + r"an array of shape \(2,\) and dtype bool \(not numbers\)"),
    (np.array([1j, 0]), SHAPE + r"an array of shape \(2,\) and dtype complex128 \(not numbers\)"),
    (np.array([1, None]), SHAPE + r"an array of shape \(2,\) and dtype object \(not numbers\)"),
    (np.array([np.nan, 0.0]), SHAPE + r"\[nan, 0.0\]: a non-finite action changes no I-state$"),
    (np.array([0.0, np.inf]), SHAPE + r"\[0.0, inf\]: a non-finite action changes no I-state$"),
    ([-np.inf, np.nan], SHAPE + r"\[-inf, nan\]: a non-finite action changes no I-state$"),
    (np.array([np.nan, 1.0], dtype=np.float32), SHAPE + r"\[nan, 1.0\]: a non-finite"),
]


def _quiet_env(name, **kwargs) -> ProducerEnv:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # shipped scenarios' fields a model ignores
        return ProducerEnv(name, **kwargs)


@pytest.mark.parametrize("name", SHIPPED)
def test_a_bad_action_is_an_input_error_on_every_scenario(name):
    """Every bad action of the table, on every shipped scenario (one reset: a refused action
    changes nothing, and the episode then goes on as a fresh one)."""
    env = _quiet_env(name)
    _, info = env.reset(seed=0)
    for action, message in BAD_ACTIONS:
        with pytest.raises(InputError, match=message) as err:
            env.step(action)
        assert type(err.value) is InputError and err.value.path == "action"
    good = info.get("expert_action", np.zeros(2))
    after = env.step(good)
    fresh = _quiet_env(name)
    fresh.reset(seed=0)
    again = fresh.step(good)
    np.testing.assert_array_equal(after[0], again[0])
    assert after[1:4] == again[1:4]


def test_a_list_or_integers_are_actions_as_floats():
    env = _quiet_env("paper-mpc")
    env.reset(seed=0)
    as_list = env.step([1, -1])
    env.reset(seed=0)
    as_array = env.step(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(as_list[0], as_array[0])
    assert as_list[1] == as_array[1]
    assert env.unwrapped.run().actions.dtype == np.float64


@pytest.mark.parametrize(
    ("kwargs", "path", "message"),
    [
        ({"penalty": "x"}, "penalty", r'finite number >= 0, got a string "x"$'),
        ({"penalty": None}, "penalty", r"got None$"),
        ({"penalty": True}, "penalty", r"got a boolean True$"),
        ({"penalty": math.nan}, "penalty", r"got the number nan$"),
        ({"penalty": math.inf}, "penalty", r"got the number inf$"),
        ({"penalty": -1}, "penalty", r"got the number -1$"),
        ({"penalty": [1.0]}, "penalty", r"got a list of 1 item\(s\)$"),
        ({"penalty": 1 + 2j}, "penalty", r"got a complex$"),
        ({"scenario": None}, "scenario", r"a Scenario or a mapping of its tables, got None$"),
        ({"scenario": 5}, "scenario", r"got the number 5$"),
        ({"scenario": b"paper-mpc"}, "scenario", r"got a bytes$"),
        ({"scenario": ["paper-mpc"]}, "scenario", r"got a list of 1 item\(s\)$"),
        ({"scenario": object()}, "scenario", r"got a object$"),
        ({"render_mode": "human"}, "render_mode", r"renders nothing \(no render modes\), got a"),
    ],
)
def test_a_bad_constructor_argument_is_an_input_error(kwargs, path, message):
    with pytest.raises(InputError, match=message) as err:
        _quiet_env(**{"name": kwargs.pop("scenario", "paper-mpc"), **kwargs})
    assert type(err.value) is InputError and err.value.path == path


def test_the_scenario_is_a_name_a_path_a_scenario_or_a_mapping_and_is_built_at_once(tmp_path):
    file = ROOT / "scenarios" / "paper-mpc.toml"
    loaded = load_scenario("paper-mpc")
    envs = [
        _quiet_env("paper-mpc"),
        _quiet_env(str(file)),
        _quiet_env(file),
        _quiet_env(loaded),
        _quiet_env(loaded.to_dict()),
    ]
    steps = []
    for env in envs:
        assert isinstance(env.scenario, Scenario)
        _, info = env.reset(seed=1)
        steps.append(env.step(info["expert_action"])[:2])
    assert all(np.array_equal(s[0], steps[0][0]) and s[1] == steps[0][1] for s in steps)
    # a file or a name that is no scenario, a field that is wrong: at the field
    with pytest.raises(ScenarioError, match="no such file"):
        _quiet_env(str(tmp_path / "missing.toml"))
    with pytest.raises(ScenarioError) as err:
        _quiet_env({**loaded.to_dict(), "receiver": {**loaded.to_dict()["receiver"], "gain": 0}})
    assert err.value.path.startswith("receiver")
    # a Scenario changed after it was validated is validated again
    broken = loaded.model_copy(deep=True)
    object.__setattr__(broken.run, "max_stages", -3)
    with pytest.raises(ScenarioError) as err:
        _quiet_env(broken)
    assert err.value.path == "run.max_stages"
    # what run refuses once the parts are built is refused when the environment is made
    data = loaded.to_dict()
    data["detectors"] = [{"kind": "chi-square", "false_alarm": 0.01}]  # no filter to test
    with pytest.raises(ScenarioError) as err:
        _quiet_env(data)
    assert err.value.path == "detectors.0.kind"


@pytest.mark.parametrize(
    ("kwargs", "path", "message"),
    [
        ({"seed": -1}, "seed", r"integer in \[0, 2\^63\) \(the run's \[run\] seed\), got the "),
        ({"seed": 2**63}, "seed", r"got the number 9223372036854775808$"),
        ({"seed": 1.5}, "seed", r"got the number 1.5$"),
        ({"seed": 2.0}, "seed", r"got the number 2.0$"),
        ({"seed": "3"}, "seed", r'got a string "3"$'),
        ({"seed": True}, "seed", r"got a boolean True$"),
        ({"seed": np.int64(-4)}, "seed", r"got the number -4$"),
        ({"options": 5}, "options", r"must be None or a dict, got the number 5$"),
        ({"options": []}, "options", r"got a list of 0 item\(s\)$"),
        ({"options": {"x": 1}}, "options", r'takes no options, got "x"$'),
    ],
)
def test_a_bad_reset_argument_is_an_input_error(kwargs, path, message):
    env = _quiet_env("paper-mpc")
    with pytest.raises(InputError, match=message) as err:
        env.reset(**kwargs)
    assert type(err.value) is InputError and err.value.path == path


def test_gymnasium_make_passes_render_mode_none():
    import gymnasium

    env = gymnasium.make("illusion/Producer-v0", scenario="paper-mpc", render_mode=None)
    assert env.unwrapped.render_mode is None
    with pytest.raises(InputError) as err:
        gymnasium.make("illusion/Producer-v0", scenario="paper-mpc", render_mode="rgb_array")
    assert err.value.path == "render_mode"


def test_good_reset_arguments():
    env = _quiet_env("paper-mpc")
    a = env.reset(seed=np.int64(7), options={})[0]
    b = env.reset(seed=7, options=None)[0]
    np.testing.assert_array_equal(a, b)
    env.reset(seed=2**63 - 1)  # the largest [run] seed


_ENVS: dict[str, ProducerEnv] = {}


def _env(name: str) -> ProducerEnv:
    if name not in _ENVS:
        _ENVS[name] = _quiet_env(name)
    return _ENVS[name]


DTYPES = st.sampled_from(
    [np.float64, np.float32, np.float16, np.int64, np.int8, np.uint16, np.bool_, np.complex128]
)
SHAPES = st.one_of(st.just((2,)), hnp.array_shapes(min_dims=0, max_dims=3, max_side=3))


@st.composite
def actions(draw):
    dtype = np.dtype(draw(DTYPES))
    shape = draw(SHAPES)
    elements = None
    if dtype.kind == "f":
        elements = st.floats(width=8 * dtype.itemsize, allow_nan=True, allow_infinity=True)
    return draw(hnp.arrays(dtype, shape, elements=elements))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(st.sampled_from(["paper-mpc", "paper-lqr", "limits-mpc"]), actions())
def test_any_array_is_a_step_or_an_input_error(name, action):
    """An array of shape (2,) whose dtype casts safely to float64 (not booleans) and whose
    entries are finite is a normal step, whatever its size; anything else is an InputError
    at ``action``, and changes nothing."""
    env = _env(name)
    if env._loop is None or env._ended is not None:
        env.reset(seed=0)
    finite_numbers = (
        action.shape == (2,)
        and action.dtype.kind in "fiu"
        and bool(np.all(np.isfinite(action.astype(np.float64))))
    )
    event("a step" if finite_numbers else "an InputError")
    if finite_numbers:
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.shape == (4,) and obs.dtype == np.float64 and isinstance(reward, float)
        assert isinstance(terminated, bool) and isinstance(truncated, bool)
        if terminated or truncated:
            ends = {"terminated", "budget", "implausible", "infeasible", "numerical"}
            reason = env.unwrapped.run().reason
            assert info["outcome"] in ends and (reason is None or not reason.endswith(": "))
    else:
        stage = env._k
        with pytest.raises(InputError) as err:
            env.step(action)
        assert type(err.value) is InputError and err.value.path == "action"
        assert env._k == stage and env._ended is None
