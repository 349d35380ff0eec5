"""Issue 9 red-team findings: inputs `check` accepted that failed at run time, a diverging
run's diagnosis, and rough edges of the Python API (numpy inputs, replacement parts)."""

from __future__ import annotations

import copy
import math
import tomllib
import warnings

import numpy as np
import pytest

from illusion import ScenarioError, load_scenario, scenario_from_dict, simulate
from illusion.loop import build_producer, build_receiver
from illusion.producers.model import MAX_WEIGHT_CONDITION
from illusion.producers.producer import Producer

from .conftest import SCENARIOS

EPS = np.finfo(float).eps


def _doc(name: str) -> dict:
    with open(SCENARIOS / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def _with(name: str, section: str, **fields) -> dict:
    doc = copy.deepcopy(_doc(name))
    doc.setdefault(section, {}).update(fields)
    return doc


def _refused(doc: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as info, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario_from_dict(doc)
    return info.value


def _quiet(doc: dict):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return scenario_from_dict(doc)


# --- tolerance below float64's resolution (before: check ok, run exit 1 at stage 1) -------


def _floor_by_hand(towers: np.ndarray) -> float:
    """16 eps (sqrt(n) (1 + max rho) / sigma_min + ||c||) / 1e-3, from an SVD of its own."""
    c = towers.mean(axis=0)
    Tc = towers - c
    sigma_min = np.linalg.svd(Tc, compute_uv=False)[-1]
    rho = (Tc**2).sum(axis=1)
    bound = 16 * EPS * (math.sqrt(len(towers)) * (1 + rho.max()) / sigma_min + np.hypot(*c))
    return bound / 1e-3


@pytest.mark.parametrize("tolerance", [1e-300, 1e-320, 1e-12])
def test_a_tolerance_float64_cannot_resolve_is_refused(tolerance):
    err = _refused(_with("paper-mpc", "run", tolerance=tolerance))
    assert err.path == "run.tolerance"
    floor = _floor_by_hand(np.array(_doc("paper-mpc")["towers"]["positions"], dtype=float))
    assert f"{floor:.3g}" in err.message


def test_the_tolerance_bound_is_where_the_hand_formula_puts_it():
    floor = _floor_by_hand(np.array(_doc("paper-mpc")["towers"]["positions"], dtype=float))
    _refused(_with("paper-mpc", "run", tolerance=floor * 0.99))
    assert _quiet(_with("paper-mpc", "run", tolerance=floor * 1.01)).run.tolerance > floor


# --- weights (before: check ok; MPC KKT failure at stage 64, LQR "not stable") -------------


def test_weights_of_tiny_scale_next_to_the_others_are_refused():
    err = _refused(_with("paper-mpc", "producer", R=[1e-300, 1e-300]))
    assert err.path == "producer.R" and "1e+300" in err.message and "diag(Q, R)" in err.message


def test_a_subnormal_weight_entry_is_refused():
    err = _refused(_with("paper-lqr", "producer", Q=[1e-320, 1.0, 1.0, 1.0]))
    assert err.path == "producer.Q" and "subnormal" in err.message
    assert 1e-320 < np.finfo(float).tiny  # it is subnormal indeed


@pytest.mark.parametrize(("small", "ok"), [(1e-11, True), (1e-13, False), (1e-300, False)])
def test_the_condition_number_bound(small, ok):
    doc = _with("paper-lqr", "producer", Q=[small, 1.0, 1.0, 1.0])
    assert np.linalg.cond(np.diag([small, 1, 1, 1])) == pytest.approx(1 / small)
    if ok:
        assert simulate(_quiet(doc)).stages > 0
    else:
        err = _refused(doc)
        assert err.path == "producer.Q" and f"{MAX_WEIGHT_CONDITION:g}" in err.message


def test_a_full_ill_conditioned_weight_is_refused():
    """A rotated diag(1, 1e-14): its entries look harmless, its eigenvalues do not."""
    c, s = math.cos(0.3), math.sin(0.3)
    rot = np.array([[c, -s], [s, c]])
    R = rot @ np.diag([1.0, 1e-14]) @ rot.T
    R = 0.5 * (R + R.T)
    err = _refused(_with("paper-lqr", "producer", R=R.tolist()))
    assert err.path == "producer.R"


# --- a diverging run (before: "bring the scene closer to its towers") ----------------------


def test_an_unstable_motion_aware_receiver_is_diagnosed():
    scenario = _quiet(_with("paper-mpc-motion-aware", "receiver", gain=-1.5))
    run = simulate(scenario)
    assert run.outcome == "numerical"
    assert "bring the scene closer" not in run.reason
    assert "|1 - K_r| = 2.5 > 1" in run.reason and "unstable" in run.reason
    # The distance it names is the robot's last true position to the farthest tower.
    towers = np.array(scenario.towers.positions)
    far = np.max(np.linalg.norm(towers - run.positions[-1], axis=1))
    start = np.max(np.linalg.norm(towers - np.array(scenario.receiver.start), axis=1))
    assert f"the robot {far:.6g} from the farthest tower, {start:.6g} at the start" in run.reason
    assert far > 1000 * start


def test_a_scene_placed_far_still_says_bring_it_closer():
    """The receiver starts 4e5 from towers ~60 apart: the fix's round-off, ~16 eps 1.7 d^2 /
    sigma_min ~ 5e-5, exceeds 1e-3 x 0.005 at the first stage."""
    doc = _with("paper-lqr", "receiver", start=[3e5, 3e5], goal=[3e5 + 20, 3e5 + 10])
    run = simulate(_quiet(doc))
    assert run.outcome == "numerical" and run.stages == 0
    assert "precision lost at stage 1" in run.reason
    assert "bring the scene closer" in run.reason and "diverged" not in run.reason


# --- the Python API -------------------------------------------------------------------------


def _paper_mpc() -> dict:
    return load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("receiver", "start", np.array([20.0, 30.0])),
        ("towers", "positions", np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])),
        ("producer", "Q", np.eye(4)),
        ("receiver", "gain", np.float64(0.5)),
    ],
)
def test_numpy_inputs_are_taken_as_lists_and_numbers(section, key, value):
    doc = _paper_mpc()
    plain = copy.deepcopy(doc)
    plain[section][key] = value.tolist()
    doc[section][key] = value
    assert _quiet(doc) == _quiet(plain)


def test_numpy_integers_and_booleans():
    doc = _paper_mpc()
    doc["run"]["max_stages"] = np.int64(5)
    run = simulate(_quiet(doc))
    assert run.stages == 5 and run.outcome == "budget"
    doc = _paper_mpc()
    doc["receiver"]["gain"] = np.bool_(True)
    err = _refused(doc)
    assert err.path == "receiver.gain" and "boolean" in err.message


@pytest.mark.parametrize("start", [[], [1.0], [1.0, 2.0, 3.0]])
def test_a_point_of_the_wrong_length(start):
    doc = _paper_mpc()
    doc["receiver"]["start"] = start
    err = _refused(doc)
    assert (err.path, err.message) == ("receiver.start", f"expected 2 numbers, got {len(start)}")


@pytest.mark.parametrize("name", ["", "   "])
def test_an_empty_name_is_refused(name):
    doc = _paper_mpc()
    doc["name"] = name
    assert _refused(doc).path == "name"


def test_a_replacement_that_is_not_a_part_is_a_type_error():
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml")
    with pytest.raises(TypeError, match="receiver must be"):
        simulate(scenario, receiver="x")
    with pytest.raises(TypeError, match="producer must be"):
        simulate(scenario, producer=3)


def _parts(policy):
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml")
    receiver = build_receiver(scenario)
    goal = build_producer(scenario, receiver).goal
    return scenario, receiver, Producer(receiver, policy, goal)


@pytest.mark.parametrize(
    ("action", "words"),
    [
        (np.zeros(3), "shape (3,), expected (2,)"),
        (np.array([1e300, 0.0]), "too large for the scene"),
    ],
)
def test_a_bad_producer_action_is_named(action, words):
    scenario, receiver, producer = _parts(lambda z: action)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning leaks
        run = simulate(scenario, receiver=receiver, producer=producer)
    assert run.outcome == "numerical" and words in run.reason
    assert "not positive" not in run.reason


def test_a_bad_receiver_action_is_named():
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml")
    base = build_receiver(scenario)

    class Wide(type(base)):
        def policy(self, istate):
            return np.zeros(3)

    receiver = Wide(
        sensor=base.sensor, gain=base.gain, goal=base.goal, disturbance=base.disturbance
    )
    run = simulate(scenario, receiver=receiver)
    assert run.outcome == "numerical" and "u^r at stage 1 has shape (3,)" in run.reason


def test_component_indices_are_zero_based_like_field_paths():
    scenario, receiver, producer = _parts(lambda z: np.array([0.0, np.inf]))
    run = simulate(scenario, receiver=receiver, producer=producer)
    assert "u^p[1] = inf (of [0.0, inf])" in run.reason
