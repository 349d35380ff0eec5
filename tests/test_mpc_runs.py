"""MPC producers in the closed loop through the physics (sensor map, trilateration, gates)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from illusion import (
    AdvancedReceiver,
    Producer,
    StageConstraint,
    load_scenario,
    producer_model,
    scenario_from_dict,
    simulate,
)
from illusion.producers.mpc import MPCPolicy

from .conftest import SCENARIOS

THETA_TOL = 1e-7


def linear_mpc_run(constraint, solver="cvxopt"):
    """The paper's MPC example on the linear model alone (eq. lin_model_AB), with cvxopt."""
    A, B = producer_model(0.3)
    policy = MPCPolicy(A, B, np.eye(4), np.eye(2), 10, constraint, solver=solver)
    z, actions = np.array([20.0, 30.0, 20.0, 10.0]), []
    while np.linalg.norm(z[2:]) >= 0.005:
        actions.append(policy(z))
        z = A @ z + B @ actions[-1]
    return np.array(actions)


@pytest.fixture(scope="module")
def runs():
    return {
        name: simulate(load_scenario(SCENARIOS / f"{name}.toml"))
        for name in ("paper-mpc", "paper-mpc-motion-aware")
    }


def test_advanced_receiver_actions_stay_in_theta(runs):
    run = runs["paper-mpc"]
    assert run.terminated and run.all_plausible and run.illusion
    assert np.all(run.max_abs_action <= 1.0 + THETA_TOL)
    # The gate itself, recomputed from the recorded I-states: iota_{k+1} - iota_k in Theta.
    steps = np.diff(run.istates, axis=0)
    assert np.all(np.abs(steps) <= 1.0 + THETA_TOL)


def test_motion_aware_gate_recomputed_from_the_trajectory(runs):
    run = runs["paper-mpc-motion-aware"]
    assert run.terminated and run.all_plausible and run.illusion
    goal = np.array([40.0, 40.0])
    u_r = 0.3 * (goal - run.istates[:-1])  # the receiver's own actions, eq. receiver_policy
    # The receiver moved by exactly its own actions...
    np.testing.assert_allclose(np.diff(run.positions, axis=0), u_r, atol=1e-9)
    # ...and each I-state lies in iota_k + u^r_k + Theta.
    offset = run.istates[1:] - run.istates[:-1] - u_r
    assert np.all(np.abs(offset) <= 1.0 + THETA_TOL)
    # max_abs_action is not bounded by Theta here: u^p = u^r + theta.
    assert np.max(run.max_abs_action) > 1.0


@pytest.mark.parametrize(
    ("name", "constraint"),
    [
        ("paper-mpc", StageConstraint(np.zeros((2, 4)), np.eye(2), -np.ones(2), np.ones(2))),
        (
            "paper-mpc-motion-aware",
            StageConstraint(
                np.hstack([np.zeros((2, 2)), -0.3 * np.eye(2)]), np.eye(2), -np.ones(2), np.ones(2)
            ),
        ),
    ],
)
def test_physics_matches_the_linear_model_solved_by_cvxopt(runs, name, constraint):
    """Our producer through the physics applies the actions that cvxopt (the paper's tool)
    computes on the linear model alone: the same stage count, actions equal to 1e-6."""
    expected = linear_mpc_run(constraint)
    run = runs[name]
    assert run.stages == expected.shape[0]
    np.testing.assert_allclose(run.actions, expected, atol=1e-6)


@pytest.mark.parametrize("solver", ["cvxopt", "daqp", "osqp", "riccati"])
def test_every_solver_gives_the_same_run(runs, solver):
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    scenario["producer"]["solver"] = solver
    run = simulate(scenario_from_dict(scenario))
    assert run.stages == runs["paper-mpc"].stages
    np.testing.assert_allclose(run.actions, runs["paper-mpc"].actions, atol=1e-6)


@dataclass(frozen=True)
class BothGatesReceiver(AdvancedReceiver):
    """A receiver checking both its last I-state box and its motion model (both gates)."""

    model = "both-gates"

    def gate(self, istate_prev, action_prev):
        low = np.maximum(istate_prev, istate_prev + action_prev) + self.theta_min
        high = np.minimum(istate_prev, istate_prev + action_prev) + self.theta_max
        return low, high

    def stage_constraint(self):
        F = np.vstack([np.zeros((2, 4)), np.hstack([np.zeros((2, 2)), -self.gain * np.eye(2)])])
        return StageConstraint(
            F=F,
            G=np.vstack([np.eye(2), np.eye(2)]),
            lower=np.tile(self.theta_min, 2),
            upper=np.tile(self.theta_max, 2),
        )


def test_a_gate_no_action_can_meet_ends_the_run_cleanly():
    """u in Theta and u - K_r e in Theta cannot both hold when K_r e = (6, 3) and Theta =
    [-1, 1]^2: C-OPT is infeasible at the first stage; the run ends with the reason and no
    action is applied."""
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml")
    base = AdvancedReceiver(
        sensor=_sensor(scenario),
        gain=0.3,
        goal=np.array([40.0, 40.0]),
        disturbance=np.array([[-1.0, 1.0], [-1.0, 1.0]]),
    )
    receiver = BothGatesReceiver(base.sensor, base.gain, base.goal, disturbance=base.disturbance)
    A, B = producer_model(0.3)
    policy = MPCPolicy(A, B, np.eye(4), np.eye(2), 10, receiver.stage_constraint())
    run = simulate(scenario, receiver=receiver, producer=Producer(receiver, policy, np.zeros(2)))
    assert not run.terminated and run.stages == 0
    assert run.reason.startswith("the producer's problem is infeasible at stage 1")
    assert run.all_plausible  # nothing implausible was ever applied


def _sensor(scenario):
    from illusion import build_receiver

    return build_receiver(scenario).sensor


def test_theta_read_literally_is_a_single_point():
    """PAPER-NOTES item 1: Theta = [1 1] x [1 1] taken literally leaves the producer one
    action, u = (1, 1), at every stage; e = (20 - k, 10 - k) never reaches 0, and the run
    stops at its stage budget. (We read Theta as [-1, 1]^2.)"""
    data = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    data["receiver"]["disturbance"] = [[1.0, 1.0], [1.0, 1.0]]
    data["run"]["max_stages"] = 40
    run = simulate(scenario_from_dict(data))
    assert not run.terminated and run.stages == 40 and run.all_plausible
    np.testing.assert_allclose(run.actions, 1.0, atol=1e-9)
    np.testing.assert_allclose(run.istates[-1], [20.0 + 40, 30.0 + 40], atol=1e-6)
