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
from illusion.producers.model import stage_constraint
from illusion.receivers import gate_slack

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
        assert (not got[name].is_empty) is expected, name
        if expected:
            np.testing.assert_allclose(got[name].estimate, point, atol=1e-9)


def test_first_stage_has_no_gate():
    for rx in receivers().values():
        got = rx.itf(None, None, observe((60.0, -20.0))).estimate
        np.testing.assert_allclose(got, (60.0, -20.0))


def test_policy_by_hand():
    np.testing.assert_allclose(receivers()["simple"].policy(PREV), U_R)


def test_the_empty_istate_names_why():
    why = receivers()["advanced"].itf(PREV, U_R, observe((21.5, 30.0))).why
    assert why == "the preimage [21.5, 30.0] lies outside the gate [19, 21] x [29, 31]"
    y = observe((20.0, 30.0))
    y[0] = 2.0
    assert "exceeds its calibration" in receivers()["simple"].itf(None, None, y).why


@pytest.mark.parametrize("name", ["advanced", "motion-aware"])
def test_stage_constraint_is_the_gate(name):
    """The producer-side constraint lower <= F z + G u <= upper, translated from the gate's
    one definition, holds iff the receiver's ITF accepts iota + u^p: checked on random states
    and actions; and by hand, F and G of the paper's two gates."""
    rng = np.random.default_rng(1)
    rx = receivers()[name]
    c = stage_constraint(rx.gate.linear_form(), rx.gain)
    K = -0.3 if name == "motion-aware" else 0.0  # u^p - K_r e in Theta, or u^p in Theta
    np.testing.assert_array_equal(c.F, np.hstack([np.zeros((2, 2)), K * np.eye(2)]))
    np.testing.assert_array_equal(c.G, np.eye(2))
    np.testing.assert_array_equal(c.lower, THETA[:, 0])
    np.testing.assert_array_equal(c.upper, THETA[:, 1])
    for _ in range(300):
        omega = rng.uniform(-10, 60, 2)
        iota = rng.uniform(-10, 60, 2)
        u_p = rng.uniform(-3, 3, 2) + (rx.policy(iota) if name == "motion-aware" else 0)
        z = np.concatenate([omega, GOAL - iota])
        ok_constraint = c.residual(z, u_p) == 0.0
        ok_itf = not rx.itf(iota, rx.policy(iota), observe(iota + u_p)).is_empty
        margin = np.min(
            np.abs(np.concatenate([c.F @ z + c.G @ u_p - c.lower, c.upper - c.F @ z - c.G @ u_p]))
        )
        if margin > 1e-6:  # away from the boundary, where the slack (gate_slack) decides
            assert ok_constraint == ok_itf


def test_lqr_is_caught_by_the_advanced_receiver():
    run = simulate(load_scenario(SCENARIOS / "paper-lqr-vs-advanced.toml"))
    assert run.stages == 1 and not run.terminated
    assert not run.all_plausible and run.final_istate is None
    assert run.reason.startswith("the receiver's I-state became empty (implausible) at stage 2")
    assert "outside the gate [19, 21] x [29, 31]" in run.reason


# --- issue 9: the gate's slack is relative, round-off never reads as "caught" ---------------


@pytest.mark.parametrize("off", [0.0, 1e3, 1e5, 3e5])
def test_the_gate_corner_far_from_the_towers_is_inside(off):
    """Before: from 1e5 away the corner of iota_{k-1} + Theta read as outside the gate (the
    trilateration's round-off, ~5e-8 there, beat the absolute slack 1e-8): an "illusion
    caught" that was round-off. The slack now includes the fix's round-off bound."""
    rx = receivers()["advanced"]
    prev = np.array([off + 1.0, off + 1.0])
    corner = prev + 1.0
    fix = SENSOR.trilaterate(observe(corner))
    assert np.linalg.norm(fix.point - corner) <= fix.error_bound
    got = rx.itf(prev, None, observe(corner)).estimate
    np.testing.assert_allclose(got, corner, rtol=0, atol=1e-6)


@pytest.mark.parametrize(("lam", "shift"), [(1.0, 0.0), (1e-3, 0.0), (1e3, 1e5), (1.0, -1e5)])
def test_gate_decisions_do_not_depend_on_the_frame(lam, shift):
    """Points at fractions of the gate's width outside or inside it: the same decision in
    every frame ``x -> lam x + shift`` (towers, I-states and Theta mapped alike)."""
    sensor = CalibratedSensor(lam * np.array(PAPER_TOWERS) + shift, np.ones(3))
    rx = AdvancedReceiver(sensor, 0.3, lam * GOAL + shift, disturbance=lam * THETA)
    prev = lam * PREV + shift
    for along, inside in (
        (0.999, True),
        (1.0, True),
        (1.001, False),
        (1.5, False),
        (-1.001, False),
    ):
        point = prev + lam * np.array([along, 0.0])
        got = rx.itf(prev, None, sensor.h(point))
        assert (not got.is_empty) is inside, (along, lam, shift)


def test_gate_slack_by_hand():
    """``GATE_RTOL * width + error_bound + ROUNDOFF_STEPS * eps * max |corner|``."""
    low, high = np.array([19.0, 29.0]), np.array([21.0, 31.0])
    eps = np.finfo(float).eps
    assert gate_slack(low, high, 0.0) == pytest.approx(5e-9 * 2.0 + 16 * eps * 31.0, rel=1e-12)
    assert gate_slack(low, high, 1e-7) == pytest.approx(1e-7 + 1e-8 + 16 * eps * 31, rel=1e-12)
