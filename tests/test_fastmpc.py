"""The project's own C-OPT solver against the general-purpose QP back-ends and the KKT system."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import ScenarioError, StageConstraint, producer_model
from illusion.producers.fastmpc import RiccatiMPC
from illusion.producers.mpc import MPCPolicy, make_mpc_policy

A, B = producer_model(0.3)
Q, R = np.eye(4), np.eye(2)
Z1 = np.array([20.0, 30.0, 20.0, 10.0])
BOX = StageConstraint(np.zeros((2, 4)), np.eye(2), -np.ones(2), np.ones(2))
MOTION = StageConstraint(
    np.hstack([np.zeros((2, 2)), -0.3 * np.eye(2)]), np.eye(2), -np.ones(2), np.ones(2)
)
ASYM = StageConstraint(np.zeros((2, 4)), np.eye(2), np.array([-0.5, -2.0]), np.array([1.5, 0.25]))
Q_FULL = np.array([[2, 0.5, 0, 0], [0.5, 1, 0, 0.1], [0, 0, 1, 0.2], [0, 0.1, 0.2, 3]])
R_FULL = np.array([[1.0, 0.3], [0.3, 2.0]])


def closed_loop_states(policy, z=Z1, tol=0.005, max_stages=200):
    """States z_k of the linear closed loop under ``policy`` (the reference's)."""
    zs = []
    while np.linalg.norm(z[2:]) >= tol and len(zs) < max_stages:
        zs.append(z)
        z = A @ z + B @ policy(z)
    return zs


@pytest.mark.parametrize(
    ("constraint", "Qw", "Rw", "horizon"),
    [
        (BOX, Q, R, 10),
        (MOTION, Q, R, 10),
        (ASYM, Q, R, 10),
        (BOX, Q_FULL, R_FULL, 10),  # coupled axes: one block
        (MOTION, Q_FULL, R_FULL, 6),
        (None, Q, R, 10),
        (BOX, Q, R, 0),
        (BOX, Q, R, 40),
    ],
    ids=["box", "motion", "asymmetric", "box-full", "motion-full", "none", "N0", "N40"],
)
@pytest.mark.parametrize("method", ["condensed", "riccati"])
def test_agrees_with_cvxopt_and_daqp_over_the_closed_loop(constraint, Qw, Rw, horizon, method):
    """The applied action u_k equals cvxopt's (the paper's tool) to 1e-6 at every stage, and
    the whole plan equals DAQP's active-set answer to 1e-8. (cvxopt's interior point leaves
    up to ~1e-3 in the far end of the plan, where the cost is flat, so it is not the judge
    of the whole plan: its cost there is higher than ours and DAQP's.)"""
    cvx = MPCPolicy(A, B, Qw, Rw, horizon, constraint, solver="cvxopt")
    daqp = MPCPolicy(A, B, Qw, Rw, horizon, constraint, solver="daqp")
    ours = RiccatiMPC(A, B, Qw, Rw, horizon, constraint, method=method)
    for z in closed_loop_states(daqp):
        U = ours.solve(z)
        np.testing.assert_allclose(U[0], cvx(z), atol=1e-6)
        np.testing.assert_allclose(U, daqp.solve(z), atol=1e-8)


def test_blocks_follow_the_sparsity():
    assert RiccatiMPC(A, B, Q, R, 10, BOX).blocks == 2
    assert RiccatiMPC(A, B, Q_FULL, R_FULL, 10, BOX).blocks == 1


@pytest.mark.parametrize("constraint", [BOX, MOTION], ids=["box", "motion"])
def test_kkt_of_the_condensed_qp(constraint):
    """Stationarity H U + f + C' (mu_hi - mu_lo) = 0 with multipliers of the right sign on
    the active rows, from the dense condensed problem built by MPCPolicy (not our solver)."""
    dense = MPCPolicy(A, B, Q, R, 10, constraint, solver="daqp")
    ours = RiccatiMPC(A, B, Q, R, 10, constraint)
    H, C = dense.H, dense.C
    for z in closed_loop_states(ours)[:30]:
        U = ours.solve(z).ravel()
        f = dense._f_of_z @ z
        offset = dense._E @ z
        lo, hi = dense._lower - offset, dense._upper - offset
        v = C @ U
        assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
        at_lo, at_hi = np.abs(v - lo) < 1e-8, np.abs(v - hi) < 1e-8
        grad = H @ U + f
        active = at_lo | at_hi
        # grad = C_A' lambda: solve for lambda on the active rows, check the residual and signs.
        lam = np.linalg.lstsq(C[active].T, -grad, rcond=None)[0] if active.any() else np.zeros(0)
        residual = grad + C[active].T @ lam
        assert np.max(np.abs(residual)) < 1e-7 * (1 + np.max(np.abs(grad)))
        signs = np.where(at_hi[active], 1.0, -1.0)  # upper-bound rows push down, lower up
        assert np.all(signs * lam >= -1e-7)


def test_unconstrained_long_horizon_is_lqr():
    import scipy.linalg

    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A)
    ours = RiccatiMPC(A, B, Q, R, 200, None)
    assert ours.method == "riccati"
    for z in (Z1, np.array([-3.0, 4.0, 1.0, -2.0])):
        np.testing.assert_allclose(ours(z), -K @ z, atol=1e-8)


def test_warm_start_does_not_change_the_answer():
    warm = RiccatiMPC(A, B, Q, R, 10, BOX)
    for z in closed_loop_states(warm):
        cold = RiccatiMPC(A, B, Q, R, 10, BOX)
        np.testing.assert_allclose(warm.solve(z), cold.solve(z), atol=1e-12)


def test_auto_picks_ours_where_it_applies():
    assert isinstance(make_mpc_policy(A, B, Q, R, 10, BOX, "auto"), RiccatiMPC)
    two_rows = StageConstraint(np.zeros((1, 4)), np.array([[1.0, 1.0]]), -np.ones(1), np.ones(1))
    assert isinstance(make_mpc_policy(A, B, Q, R, 10, two_rows, "auto"), MPCPolicy)
    with pytest.raises(ScenarioError, match="needs one stage-constraint row per action") as info:
        make_mpc_policy(A, B, Q, R, 10, two_rows, "riccati")
    assert info.value.path == "producer.solver"
