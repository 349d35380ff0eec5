"""Receiver ITFs and gates (eq. ITF_simple_rec, ITF_advanced, the motion-aware reading)."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import (
    AdvancedReceiver,
    CalibratedSensor,
    MotionAwareReceiver,
    Receiver,
    load_scenario,
    simulate,
)

from .conftest import PAPER_TOWERS, SCENARIOS

SENSOR = CalibratedSensor(np.array(PAPER_TOWERS), np.ones(3))
THETA = np.array([[-1.0, 1.0], [-1.0, 1.0]])
GOAL = np.array([40.0, 40.0])
PREV = np.array([20.0, 30.0])


def observe(x):
    """The observation a calibrated universe gives at x: what a receiver believing x sees."""
    return SENSOR.h(np.array(x, dtype=float))


def receivers():
    return {
        "simple": Receiver(SENSOR, 0.3, GOAL),
        "advanced": AdvancedReceiver(SENSOR, 0.3, GOAL, disturbance=THETA),
        "motion-aware": MotionAwareReceiver(SENSOR, 0.3, GOAL, disturbance=THETA),
    }


# The receiver's own last action from PREV: u^r = 0.3 (40 - 20, 40 - 30) = (6, 3).
U_R = np.array([6.0, 3.0])


@pytest.mark.parametrize(
    ("point", "simple", "advanced", "motion_aware"),
    [
        ((20.5, 30.9), True, True, False),  # inside PREV + Theta only
        ((21.0, 31.0), True, True, False),  # the corner of PREV + Theta: inside
        ((21.5, 30.0), True, False, False),  # 0.5 outside PREV + Theta on axis 1
        ((26.9, 32.2), True, False, True),  # inside PREV + u^r + Theta only
        ((25.0, 32.0), True, False, True),  # the corner of PREV + u^r + Theta
        ((24.9, 33.0), True, False, False),  # just outside both
    ],
)
def test_gates_on_hand_made_observations(point, simple, advanced, motion_aware):
    got = {name: rx.itf(PREV, U_R, observe(point)) for name, rx in receivers().items()}
    for name, expected in (
        ("simple", simple),
        ("advanced", advanced),
        ("motion-aware", motion_aware),
    ):
        assert (got[name] is not None) is expected, name
        if expected:
            np.testing.assert_allclose(got[name], point, atol=1e-9)


def test_first_stage_has_no_gate():
    for rx in receivers().values():
        np.testing.assert_allclose(rx.itf(None, None, observe((60.0, -20.0))), (60.0, -20.0))


def test_policy_by_hand():
    np.testing.assert_allclose(receivers()["simple"].policy(PREV), U_R)


def test_why_empty_names_the_gate():
    why = receivers()["advanced"].why_empty(PREV, U_R, observe((21.5, 30.0)))
    assert why == "the preimage [21.5, 30.0] lies outside the gate [19, 21] x [29, 31]"
    y = observe((20.0, 30.0))
    y[0] = 2.0
    assert "exceeds its calibration" in receivers()["simple"].why_empty(None, None, y)


@pytest.mark.parametrize("name", ["advanced", "motion-aware"])
def test_stage_constraint_is_the_gate(name):
    """The producer-side constraint lower <= F z + G u <= upper holds iff the receiver's ITF
    accepts iota + u^p: checked on random states and actions."""
    rng = np.random.default_rng(1)
    rx = receivers()[name]
    c = rx.stage_constraint()
    for _ in range(300):
        omega = rng.uniform(-10, 60, 2)
        iota = rng.uniform(-10, 60, 2)
        u_p = rng.uniform(-3, 3, 2) + (rx.policy(iota) if name == "motion-aware" else 0)
        z = np.concatenate([omega, GOAL - iota])
        ok_constraint = c.residual(z, u_p) == 0.0
        ok_itf = rx.itf(iota, rx.policy(iota), observe(iota + u_p)) is not None
        margin = np.min(
            np.abs(np.concatenate([c.F @ z + c.G @ u_p - c.lower, c.upper - c.F @ z - c.G @ u_p]))
        )
        if margin > 1e-6:  # away from the boundary, where the slack GATE_ATOL decides
            assert ok_constraint == ok_itf


def test_lqr_is_caught_by_the_advanced_receiver():
    run = simulate(load_scenario(SCENARIOS / "paper-lqr-vs-advanced.toml"))
    assert run.stages == 1 and not run.terminated
    assert not run.all_plausible and run.final_istate is None
    assert run.reason.startswith("the receiver's I-state became empty (implausible) at stage 2")
    assert "outside the gate [19, 21] x [29, 31]" in run.reason
