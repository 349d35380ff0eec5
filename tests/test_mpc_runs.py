"""MPC producers in the closed loop through the physics (sensor map, trilateration, gates)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from illusion import (
    BoxGate,
    IntersectionGate,
    Producer,
    Receiver,
    ScenarioError,
    StageConstraint,
    load_scenario,
    producer_model,
    scenario_from_dict,
    simulate,
)
from illusion.producers.model import stage_constraint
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
    """The gate iota_{k+1} in iota_k + u^r_k + Theta, with the receiver's move u^r_k read
    off the recorded positions (not re-typed from the receiver's policy)."""
    run = runs["paper-mpc-motion-aware"]
    assert run.terminated and run.all_plausible and run.illusion
    u_r = np.diff(run.positions, axis=0)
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


def bvls_box_run(gain=0.3, N=10, theta=1.0, r=1.0):
    """The paper's MPC example on the linear model, each C-OPT solved here from scratch:
    the box-gated QP as a bounded-variable least-squares problem (scipy's BVLS, an exact
    active-set method), the prediction built by simulating unit inputs; ``Q = I``,
    ``R = r I``."""
    A, B = producer_model(gain)
    T = N + 1

    def states(U, z0):
        Z = [z0]
        for u in U.reshape(T, 2):
            Z.append(A @ Z[-1] + B @ u)
        return np.array(Z[1:]).ravel()

    Gam = np.column_stack([states(np.eye(2 * T)[q], np.zeros(4)) for q in range(2 * T)])
    M = np.vstack([Gam, np.sqrt(r) * np.eye(2 * T)])  # ||M U + b||^2 = sum z'z + r u'u
    z, actions = np.array([20.0, 30.0, 20.0, 10.0]), []
    while np.linalg.norm(z[2:]) >= 0.005:
        b = np.concatenate([states(np.zeros(2 * T), z), np.zeros(2 * T)])
        res = scipy.optimize.lsq_linear(M, -b, bounds=(-theta, theta), method="bvls", tol=1e-15)
        actions.append(res.x[:2])
        z = A @ z + B @ actions[-1]
    return np.array(actions)


@pytest.fixture(scope="module")
def bvls_paper_mpc():
    return bvls_box_run()


@pytest.mark.parametrize("solver", ["auto", "cvxopt", "daqp", "osqp", "riccati"])
def test_every_solver_gives_the_independent_run(bvls_paper_mpc, solver):
    """paper-mpc through the physics with each solver: the 84 stages and the actions of
    the closed loop solved by BVLS in this file."""
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    scenario["producer"]["solver"] = solver
    run = simulate(scenario_from_dict(scenario))
    assert run.stages == bvls_paper_mpc.shape[0] == 84
    np.testing.assert_allclose(run.actions, bvls_paper_mpc, atol=1e-6)


@pytest.mark.parametrize("r", [1e-7, 1e-9, 1e-11])
@pytest.mark.parametrize("solver", ["auto", "riccati"])
def test_tiny_input_weight_gives_the_independent_run(r, solver):
    """paper-mpc with Q = I, R = r I (weights' condition 1/r, allowed up to 1e12): the
    closed loop solved by BVLS in this file, stage count and actions. Before: "numerical" at
    stage 64 (the plan agreed with BVLS to 2e-14 but the certificate's multiplier tolerance,
    CERT_DUAL_RTOL |R u| ~ 1e-15, was below the round-off of computing the ~0 multipliers
    of a (near) unconstrained plan from costates of size |Q||z|, ratios 1.5 .. 326). The
    actions agree to 1e-6 as in the other closed-loop tests: each plan to ~1e-14, the
    closed loop carries it over ~85 stages."""
    expected = bvls_box_run(r=r)
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    scenario["producer"].update(R=[r, r], solver=solver)
    run = simulate(scenario_from_dict(scenario))
    assert run.terminated and run.stages == expected.shape[0]
    np.testing.assert_allclose(run.actions, expected, atol=1e-6)


@pytest.mark.parametrize("c", [1e-10, 1e-9, 1e-3, 1e3, 1e9])
@pytest.mark.parametrize("solver", ["auto", "daqp"])
def test_actions_do_not_depend_on_the_weights_scale(bvls_paper_mpc, c, solver):
    """Q, R -> c Q, c R leaves the argmin alone: the same run as the unscaled BVLS one
    (before: c = 1e-9 moved the actions by 0.3, c = 1e-10 never terminated)."""
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    scenario["producer"].update(Q=[c] * 4, R=[c] * 2, solver=solver)
    run = simulate(scenario_from_dict(scenario))
    assert run.terminated and run.stages == bvls_paper_mpc.shape[0]
    np.testing.assert_allclose(run.actions, bvls_paper_mpc, atol=1e-6)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_actions_do_not_depend_on_a_translation_of_the_scene(name):
    """Towers, both goals and the start shifted together: the producer's state z =
    (omega - x_G^p, x_G^r - iota) is unchanged, so are the stages and actions (compared
    with the linear model solved by cvxopt)."""
    constraint = {
        "paper-mpc": StageConstraint(np.zeros((2, 4)), np.eye(2), -np.ones(2), np.ones(2)),
        "paper-mpc-motion-aware": StageConstraint(
            np.hstack([np.zeros((2, 2)), -0.3 * np.eye(2)]), np.eye(2), -np.ones(2), np.ones(2)
        ),
    }[name]
    expected = linear_mpc_run(constraint)
    shift = np.array([137.0, -59.0])
    data = load_scenario(SCENARIOS / f"{name}.toml").to_dict()
    data["towers"]["positions"] = (np.array(data["towers"]["positions"]) + shift).tolist()
    for section, key in (("receiver", "goal"), ("receiver", "start"), ("producer", "goal")):
        data[section][key] = (np.array(data[section][key]) + shift).tolist()
    run = simulate(scenario_from_dict(data))
    assert run.terminated and run.stages == expected.shape[0]
    np.testing.assert_allclose(run.actions, expected, atol=1e-6)


def gain_minus_two(solver):
    """The issue's closed loop: motion-aware receiver, K_r = -2, N = 12, Q = diag(1, 1, 100,
    100), otherwise paper-mpc-motion-aware, started where the illusion can be held
    (|e| < 1 / (|1 - K_r| - 1) = 0.5: beyond it no action keeps e from growing)."""
    data = load_scenario(SCENARIOS / "paper-mpc-motion-aware.toml").to_dict()
    data["receiver"].update(gain=-2.0, start=[39.7, 39.8])
    data["producer"].update(horizon=12, Q=[1, 1, 100, 100], solver=solver)
    return simulate(scenario_from_dict(data))


def test_gain_minus_two_closed_loop_terminates_with_every_solver():
    """Before: "auto" (the condensed step) ended "implausible" at stage 22 where DAQP
    terminates in 60 stages. Now auto, DAQP and cvxopt give the same run."""
    runs = {solver: gain_minus_two(solver) for solver in ("auto", "daqp", "cvxopt")}
    for solver, run in runs.items():
        assert run.terminated and run.all_plausible, (solver, run.reason)
    assert runs["auto"].stages == runs["daqp"].stages == runs["cvxopt"].stages == 60
    np.testing.assert_allclose(runs["auto"].actions, runs["daqp"].actions, atol=1e-6)
    np.testing.assert_allclose(runs["auto"].actions, runs["cvxopt"].actions, atol=1e-6)


@pytest.mark.parametrize("policy", ["lqr", "mpc"])
def test_round_off_asymmetric_weight_runs_end_to_end(policy):
    """Q asymmetric by 1e-13 passes the check and runs (one symmetry rule: symmetrised
    once); before, the LQR producer's DARE rejected it ("Matrix q should be symmetric")."""
    data = load_scenario(SCENARIOS / "paper-lqr.toml").to_dict()
    data["producer"].update(
        policy=policy, Q=[[1, 1e-13, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    )
    if policy == "lqr":  # MPC-only settings would draw an "ignored" warning
        data["producer"].pop("horizon", None)
        data["producer"].pop("solver", None)
    run = simulate(scenario_from_dict(data))
    assert run.terminated and run.stages == 31  # the paper's LQR count (N = 10: the same)


def test_clearly_asymmetric_weight_is_rejected():
    data = load_scenario(SCENARIOS / "paper-lqr.toml").to_dict()
    data["producer"]["Q"] = [[1, 1e-6, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    with pytest.raises(ScenarioError, match="symmetric") as info:
        scenario_from_dict(data)
    assert info.value.path.startswith("producer.Q")


def test_a_gate_no_action_can_meet_ends_the_run_cleanly():
    """u in Theta and u - K_r e in Theta cannot both hold when K_r e = (6, 3) and Theta =
    [-1, 1]^2: a receiver checking both gates (their intersection, one Gate object) makes
    C-OPT infeasible at the first stage; the run ends with the reason and no action is
    applied. The MPC's constraint is translated from the gate by hand here: both rows."""
    scenario = load_scenario(SCENARIOS / "paper-mpc.toml")
    theta = np.array([[-1.0, 1.0], [-1.0, 1.0]])
    both = IntersectionGate((BoxGate(theta, 0.0), BoxGate(theta, 1.0)))
    receiver = Receiver(_sensor(scenario), 0.3, np.array([40.0, 40.0]), gate=both)
    constraint = stage_constraint(receiver.gate.linear_form(), receiver.gain)
    F = np.vstack([np.zeros((2, 4)), np.hstack([np.zeros((2, 2)), -0.3 * np.eye(2)])])
    np.testing.assert_array_equal(constraint.F, F)
    np.testing.assert_array_equal(constraint.G, np.vstack([np.eye(2), np.eye(2)]))
    A, B = producer_model(0.3)
    policy = MPCPolicy(A, B, np.eye(4), np.eye(2), 10, constraint)
    run = simulate(scenario, receiver=receiver, producer=Producer(receiver, policy, np.zeros(2)))
    assert not run.terminated and run.stages == 0
    assert run.reason.startswith("the producer's problem is infeasible at stage 1")
    assert run.all_plausible  # nothing implausible was ever applied


def _sensor(scenario):
    from illusion import build_receiver

    return build_receiver(scenario).sensor


def test_theta_read_literally_is_a_single_point():
    """docs/paper-notes.md, item 1: Theta = [1 1] x [1 1] taken literally leaves the producer one
    action, u = (1, 1), at every stage; e = (20 - k, 10 - k) never reaches 0, and the run
    stops at its stage budget. (We read Theta as [-1, 1]^2.)"""
    data = load_scenario(SCENARIOS / "paper-mpc.toml").to_dict()
    data["receiver"]["disturbance"] = [[1.0, 1.0], [1.0, 1.0]]
    data["run"]["max_stages"] = 40
    run = simulate(scenario_from_dict(data))
    assert not run.terminated and run.stages == 40 and run.all_plausible
    np.testing.assert_allclose(run.actions, 1.0, atol=1e-9)
    np.testing.assert_allclose(run.istates[-1], [20.0 + 40, 30.0 + 40], atol=1e-6)
