"""The project's own C-OPT solver against the general-purpose QP back-ends and the KKT system."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from illusion import InputError, StageConstraint, producer_model
from illusion.producers.mpc import MPCPolicy, make_mpc_policy
from illusion.solvers.fastmpc import RiccatiMPC, _certify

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


def test_warm_started_plans_are_the_bvls_minimisers():
    """Along the closed loop (warm starts), every plan is the box QP's minimiser by scipy's
    BVLS on a prediction built here by simulating unit inputs."""
    T = 11

    def states(U, z0):
        Zs = [z0]
        for u in U.reshape(T, 2):
            Zs.append(A @ Zs[-1] + B @ u)
        return np.array(Zs[1:]).ravel()

    Gam = np.column_stack([states(np.eye(2 * T)[q], np.zeros(4)) for q in range(2 * T)])
    M = np.vstack([Gam, np.eye(2 * T)])
    warm = RiccatiMPC(A, B, Q, R, 10, BOX)
    for z in closed_loop_states(warm):
        b = np.concatenate([states(np.zeros(2 * T), z), np.zeros(2 * T)])
        ref = scipy.optimize.lsq_linear(M, -b, bounds=(-1.0, 1.0), method="bvls", tol=1e-15)
        np.testing.assert_allclose(warm.solve(z).ravel(), ref.x, atol=1e-8)


def test_step_chosen_by_conditioning_and_wrong_answers_fall_back():
    """K_r = -1.5, motion-aware gate, N = 17: the condensed Hessian's condition number is
    beyond DENSE_COND_MAX (powers of Abar grow like 2.5^N), so auto takes the Riccati
    step; forced to the condensed step, its answer fails the certificate and the Riccati
    step answers instead (before: auto returned the condensed plan, cost 9.4e9 vs 119.33)."""
    Am, Bm = producer_model(-1.5)
    gate = StageConstraint(
        np.hstack([np.zeros((2, 2)), 1.5 * np.eye(2)]), np.eye(2), np.full(2, -0.5), np.full(2, 2.0)
    )
    z = np.array([-3.3, -3.4, 0.8, -0.2])
    assert RiccatiMPC(Am, Bm, Q, R, 17, gate).method == "riccati"
    assert RiccatiMPC(A, B, Q, R, 10, MOTION).method == "condensed"  # the paper's: well posed
    forced = RiccatiMPC(Am, Bm, Q, R, 17, gate, method="condensed")
    U = forced.solve(z)
    assert forced.answered_by == "riccati"
    reference = MPCPolicy(Am, Bm, Q, R, 17, gate, solver="cvxopt").solve(z)
    np.testing.assert_allclose(U, reference, atol=1e-6)


def test_auto_picks_ours_where_it_applies():
    assert isinstance(make_mpc_policy(A, B, Q, R, 10, BOX, "auto"), RiccatiMPC)
    two_rows = StageConstraint(np.zeros((1, 4)), np.array([[1.0, 1.0]]), -np.ones(1), np.ones(1))
    assert isinstance(make_mpc_policy(A, B, Q, R, 10, two_rows, "auto"), MPCPolicy)
    with pytest.raises(InputError, match="needs one stage-constraint row per action") as info:
        make_mpc_policy(A, B, Q, R, 10, two_rows, "riccati")
    assert info.value.path == "solver"


@pytest.mark.parametrize("r", [1e-7, 1e-9, 1e-11])
def test_tiny_input_weight_interior_plan_is_certified_and_wrong_ones_are_not(r):
    """paper-mpc's stage 64 with Q = I, R = r I: the plan is unconstrained (|u| < 1), its
    multipliers ~0. Before: every step and back-end failed the certificate (ratios 1.5 to
    326 at r = 1e-7, growing like 1/r) although the plan agreed with BVLS to 2e-14. After:
    the Riccati step's own plan is certified and is BVLS's; the same plan moved by 1e-9 in
    one interior action fails (ratio ~800: the floor admits ~1e-12)."""
    T = 11
    Rw = r * np.eye(2)
    z = np.array([-3.2206, -2.9696e-4, 2.7929, 2.5461e-4])

    def states(U, z0):
        Zs = [z0]
        for u in U.reshape(T, 2):
            Zs.append(A @ Zs[-1] + B @ u)
        return np.array(Zs[1:]).ravel()

    Gam = np.column_stack([states(np.eye(2 * T)[q], np.zeros(4)) for q in range(2 * T)])
    M = np.vstack([Gam, np.sqrt(r) * np.eye(2 * T)])
    b = np.concatenate([states(np.zeros(2 * T), z), np.zeros(2 * T)])
    ref = scipy.optimize.lsq_linear(M, -b, bounds=(-1.0, 1.0), method="bvls", tol=1e-15).x
    assert np.abs(ref).max() < 0.9  # interior: no bound active
    for method in ("riccati", "condensed"):
        policy = RiccatiMPC(A, B, Q, Rw, 10, BOX, method=method)
        U = policy.solve(z)
        assert policy.answered_by == method
        np.testing.assert_allclose(U.ravel(), ref, atol=1e-12)
        wrong = U.copy()
        wrong[3, 0] += 1e-9
        assert _certify(*policy._problem, z, wrong, *policy._cert_work) > 1.0
