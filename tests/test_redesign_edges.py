"""The edges of the redesigned core (issue 10), each a reproducer of a defect found in review:
the schema composed from the registry, the loop's endings, the run's record."""

from __future__ import annotations

import json
import pickle
import tomllib
from dataclasses import dataclass

import numpy as np
import pytest
from pydantic import BaseModel, Field

from illusion import (
    AdvancedReceiver,
    InputError,
    Region,
    ScenarioError,
    SignalLaw,
    build_receiver,
    load_scenario,
    register,
    registry,
    scenario_from_dict,
    simulate,
)
from illusion.viz.report import scenario_toml

from .conftest import paper_lqr_with

_lqr = paper_lqr_with


def _error(data) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, warn=False)
    return info.value


class Radius(BaseModel):
    radius: float = Field(gt=0)


class Window(BaseModel):
    window: int = Field(default=3, ge=1)


@dataclass(frozen=True)
class Constant:
    """A detector whose statistic is a given function of the record."""

    name: str
    of: object
    threshold: float = 1.0
    kind: str = "toy-constant"
    false_alarm: float | None = None

    def statistic(self, record):
        return self.of(record)


@pytest.fixture
def parts():
    """A toy receiver with its own field and a toy detector kind, removed afterwards."""

    def receiver(section, sensor):
        from illusion import Receiver

        return Receiver(sensor, section.gain, section.goal)

    register("receiver", "toy-round", receiver, schema=Radius)
    register(
        "detector", "toy-window", lambda s, r: Constant(s.name, lambda rec: 0.0), schema=Window
    )
    yield
    registry.unregister("receiver", "toy-round")
    registry.unregister("detector", "toy-window")


# --- the schema -------------------------------------------------------------------------------


def test_the_internal_options_key_is_not_a_key_of_the_file():
    err = _error(_lqr(receiver={"options": {"foo": 1}}))
    assert (err.path, err.message) == ("receiver.options", "unknown key 'options'")


def test_a_part_may_not_declare_a_shared_field_as_its_own():
    class Gain(BaseModel):
        gain: float = 0.9

    with pytest.raises(InputError, match="its own field 'gain', a shared field of"):
        register("receiver", "toy-shadow", lambda s, sensor: None, schema=Gain)
    assert "toy-shadow" not in registry.names("receiver")


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("2", "must be a number, not a string"),
        (True, "must be a number, not a boolean"),
        (float("nan"), "must be a finite number (not NaN or infinite)"),
        (-1.0, "greater than 0"),
    ],
)
def test_a_parts_own_fields_are_as_strict_as_the_shared_ones(parts, value, message):
    err = _error(_lqr(receiver={"model": "toy-round", "radius": value}))
    assert err.path == "receiver.radius" and message in err.message


def test_an_unknown_part_is_named_before_its_fields(parts):
    err = _error(_lqr(receiver={"model": "toy-rund", "radius": 2.0}))
    assert err.path == "receiver.model" and "did you mean 'toy-round'?" in err.message
    err = _error(_lqr(receiver={"model": "toy-round", "radius2": 2.0}))
    assert err.path == "receiver.radius2" and "did you mean 'radius'?" in err.message


def test_the_receivers_law_is_checked_at_load():
    err = _error(_lqr(receiver={"law": "nope"}))
    assert err.path == "receiver.law" and "unknown law" in err.message


def test_the_worlds_calibration_has_one_number_per_tower():
    err = _error(_lqr(world={"calibration": [1.0, 2.0]}))
    assert err.path == "world.calibration"
    assert err.message == "expected 3 numbers (one per tower), got 2"


def test_detectors_have_distinct_printable_names(parts):
    twice = [{"kind": "toy-window"}, {"kind": "toy-window", "window": 5}]
    err = _error(_lqr(detectors=twice))
    assert err.path == "detectors.1.name" and "also the name of detectors.0" in err.message
    err = _error(_lqr(detectors=[{"kind": "toy-window", "name": " "}]))
    assert err.path == "detectors.0.name"
    err = _error(_lqr(detectors=[{"kind": "toy-window", "window": "5"}]))
    assert err.path == "detectors.0.window"
    with pytest.raises(InputError, match="distinct names"):
        simulate(load_scenario("paper-lqr"), detectors=[Constant("a", len), Constant("a", len)])


def test_a_boolean_is_a_boolean():
    err = _error(_lqr(run={"stop_on_alarm": 1}))
    assert (err.path, err.message) == ("run.stop_on_alarm", "must be a boolean, not an integer 1")


def test_a_scenario_with_detectors_has_a_toml_form(parts):
    data = _lqr(detectors=[{"kind": "toy-window", "window": 4}])
    shown = scenario_from_dict(data).applied_dict()
    back = tomllib.loads(scenario_toml(shown))
    assert back["detectors"] == [{"kind": "toy-window", "name": "toy-window", "window": 4}]


# --- the loop's endings -----------------------------------------------------------------------


class _Duck:
    """A receiver written without the package's base class, whose ITF gives ``value``."""

    def __init__(self, scenario, value):
        base = build_receiver(scenario)
        self.sensor, self.gain, self.goal, self.gate = base.sensor, base.gain, base.goal, base.gate
        self.policy, self.value = base.policy, value

    def itf(self, istate_prev, action_prev, y):
        return self.value


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        (np.array([np.nan, 1.0]), "the receiver's I-state iota^r at stage 1: not finite"),
        (np.array([1.0, 2.0, 3.0]), "the receiver's I-state iota^r at stage 1 has shape (3,)"),
    ],
)
def test_a_custom_itf_giving_no_point_is_numerical_not_an_illusion_caught(value, reason):
    scenario = load_scenario("paper-lqr")
    seen = []
    run = simulate(scenario, receiver=_Duck(scenario, value), observers=[seen.append])
    assert run.outcome == "numerical" and run.reason.startswith(reason)
    assert [r.outcome for r in seen] == ["numerical"]


@dataclass(frozen=True)
class _Broken(SignalLaw):
    name: str = "toy-broken"

    def intensity(self, source, d2):
        return np.full_like(d2, np.nan)


def test_a_measurement_that_is_not_finite_is_numerical():
    register("law", "toy-broken", lambda section: _Broken())
    try:
        run = simulate(scenario_from_dict(_lqr(world={"law": "toy-broken"})))
    finally:
        registry.unregister("law", "toy-broken")
    assert run.outcome == "numerical"
    assert run.reason.startswith("the measurement y at stage 1: not finite, y[0] = nan")


@pytest.mark.parametrize("value", [float("nan"), np.ones(3)])
def test_a_detector_statistic_that_is_not_a_number_is_numerical(value):
    run = simulate(load_scenario("paper-lqr"), detectors=[Constant("c", lambda r: value)])
    assert run.outcome == "numerical" and run.stages == 0
    assert run.reason.startswith("detector 'c' (toy-constant) gave a statistic that is not")


def test_observers_see_the_end_when_the_world_is_not_finite():
    scenario = load_scenario("paper-lqr")
    from illusion import build_world

    world = build_world(scenario, build_receiver(scenario))
    world.position = np.array([np.nan, 0.0])
    seen = []
    run = simulate(scenario, world=world, observers=[seen.append])
    assert run.outcome == "numerical" and [r.outcome for r in seen] == ["numerical"]
    assert seen[0].istate.is_empty and np.isnan(seen[0].measurement).all()


def test_a_receiver_whose_gate_is_a_method_is_named():
    scenario = load_scenario("paper-mpc")
    duck = _Duck(scenario, None)
    duck.gate = lambda prev, u: None
    with pytest.raises(TypeError, match="a gate object"):
        simulate(scenario, receiver=duck)


# --- the run's record -------------------------------------------------------------------------


def test_a_run_pickles_whatever_its_solver():
    data = load_scenario("paper-mpc").applied_dict()
    data["producer"]["solver"] = "daqp"
    run = simulate(scenario_from_dict(data))
    again = pickle.loads(pickle.dumps(run))
    assert again.receiver is None and again.producer is None  # the record, not the parts
    np.testing.assert_array_equal(again.actions, run.actions)
    assert again.stages == run.stages == 84


def test_a_detector_that_never_alarms_writes_valid_json():
    never = Constant("never", lambda r: 0.5, threshold=float("inf"))
    run = simulate(load_scenario("paper-lqr"), detectors=[never])
    text = json.dumps(run.to_json(), allow_nan=False)  # no Infinity, no NaN
    back = json.loads(text)
    assert back["detectors"]["never"]["threshold"] is None
    assert back["detectors"]["never"]["alarms"] == 0
    from illusion import Run

    again = Run.from_json(back)
    np.testing.assert_array_equal(again.statistics["never"], np.full(run.stages + 1, 0.5))
    back["trajectory"]["detector"]["other"] = back["trajectory"]["detector"].pop("never")
    with pytest.raises(ScenarioError, match=r"trajectory\.detector"):
        Run.from_json(back)


def test_the_definitions_are_read_on_the_istate_the_receiver_had():
    """A set I-state that contains the true position is reality, not an illusion, though its
    estimate (the set's centre) is not the position."""
    scenario = load_scenario("paper-lqr")
    base = build_receiver(scenario)

    class Wide:
        sensor, gain, goal, gate, policy = base.sensor, base.gain, base.goal, base.gate, base.policy

        def itf(self, istate_prev, action_prev, y):
            x = self.sensor.trilaterate(y).point + 3.0  # the centre is 3 off the fix
            return Region(x + 1e3 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]))

    run = simulate(scenario, receiver=Wide())
    assert not run.illusion and not run.illusions.any() and run.all_plausible
    points = run.istates[0] - run.positions[0]
    np.testing.assert_allclose(points, [3.0, 3.0])  # the record keeps the estimate


def test_theta_given_positionally_and_no_other_gate():
    sensor = build_receiver(load_scenario("paper-mpc")).sensor
    theta = np.array([[-1.0, 1.0], [-2.0, 2.0]])
    rx = AdvancedReceiver(sensor, 0.3, np.array([40.0, 40.0]), theta)
    np.testing.assert_array_equal(rx.gate.disturbance, theta)
    from illusion import BoxGate

    with pytest.raises(InputError, match="gate is made from its disturbance"):
        AdvancedReceiver(sensor, 0.3, np.array([40.0, 40.0]), theta, gate=BoxGate(theta, 1.0))
