"""Tests of the MPC producer, eq. (C-OPT) and Algorithm 1, and of its QP back-ends.

Reference values are computed here another way: the LQR gain from scipy's DARE, the
finite-horizon gain from a backward Riccati recursion, the cost gradient from a costate
(adjoint) recursion and the constraint map by simulating the dynamics, never from the
condensed matrices under test.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.producers.model import StageConstraint, producer_model
from illusion.producers.mpc import MPCPolicy
from illusion.solvers.qp import make_qp_solver

BACKENDS = ["daqp", "osqp", "cvxopt"]
K_R = 0.3
A, B = producer_model(K_R)
Q, R = np.eye(4), np.eye(2)
Z1 = np.array([20.0, 30.0, 20.0, 10.0])  # omega_1 - x_G^p = (20, 30), e_1 = (20, 10)
BOX = StageConstraint(F=np.zeros((2, 4)), G=np.eye(2), lower=-np.ones(2), upper=np.ones(2))
MOTION_AWARE = StageConstraint(
    F=np.hstack([np.zeros((2, 2)), -K_R * np.eye(2)]),
    G=np.eye(2),
    lower=-np.ones(2),
    upper=np.ones(2),
)
# A floor omega^r_i >= (10, 10) on the state alone (G = 0): the rows at i = k, k+1 cannot
# depend on U (omega_{k+1} = omega_k + K_r e_k) and the unconstrained run crosses it at k+6.
FLOOR = StageConstraint(
    F=np.hstack([np.eye(2), np.zeros((2, 2))]),
    G=np.zeros((2, 2)),
    lower=np.full(2, 10.0),
    upper=np.full(2, np.inf),
)
STATES = [Z1, np.array([-3.0, 1.0, 0.5, -2.0]), np.array([0.1, 0.0, 0.0, 0.2])]


def lqr_gain(Am: np.ndarray, Bm: np.ndarray, Qm: np.ndarray, Rm: np.ndarray) -> np.ndarray:
    """``K = (R + B'PB)^{-1} B'PA`` with ``P`` from scipy's DARE."""
    P = scipy.linalg.solve_discrete_are(Am, Bm, Qm, Rm)
    return np.linalg.solve(Rm + Bm.T @ P @ Bm, Bm.T @ P @ Am)


def simulate(z: np.ndarray, U: np.ndarray) -> np.ndarray:
    """States ``z_k .. z_{k+N+1}`` of ``z_{i+1} = A z_i + B u_i``, one per row."""
    Z = [z]
    for u in U:
        Z.append(A @ Z[-1] + B @ u)
    return np.array(Z)


def cost_gradient(z: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Gradient of C-OPT's cost in ``U`` by the costate recursion (no condensing)."""
    Z = simulate(z, U)
    lam = Q @ Z[-1]  # d cost / d z_{k+N+1}
    grad = np.zeros_like(U)
    for i in range(len(U) - 1, -1, -1):
        grad[i] = R @ U[i] + B.T @ lam
        lam = Q @ Z[i] + A.T @ lam  # z_k itself carries no cost, but lam is unused then
    return grad.ravel()


def stage_map(z: np.ndarray, constraint: StageConstraint, N: int) -> tuple[np.ndarray, np.ndarray]:
    """``(J, c)`` with ``(F z_i + G u_i)_{i=k..k+N} = J U + c``, by simulating unit inputs."""

    def values(U: np.ndarray) -> np.ndarray:
        Z = simulate(z, U)
        return np.concatenate([constraint.F @ Z[i] + constraint.G @ U[i] for i in range(N + 1)])

    n_u = 2 * (N + 1)
    c = values(np.zeros((N + 1, 2)))
    J = np.column_stack([values(np.eye(n_u)[q].reshape(N + 1, 2)) - c for q in range(n_u)])
    return J, c


def closed_loop(policy: MPCPolicy, z: np.ndarray, max_stages: int = 500) -> np.ndarray:
    """Actions of Algorithm 1 on the linear model until ``||e_k|| < 0.005``."""
    actions = []
    while np.linalg.norm(z[2:]) >= 0.005:
        assert len(actions) < max_stages, "closed loop did not terminate"
        u = policy(z)
        actions.append(u)
        z = A @ z + B @ u
    return np.array(actions)


# --- unconstrained: LQR and Riccati ---------------------------------------------------


def test_paper_cost_has_the_standard_lqr_gain():
    """C-OPT weighs z_{i+1} with u_i. Over i = k.. inf that is the standard cost minus the
    constant z_k'Qz_k, so the gain is the DARE's with Q on z_k; written as a stage cost
    in z_k it has Q_s = A'QA, R_s = B'QB + R and cross term S = A'QB. Both must agree."""
    K = lqr_gain(A, B, Q, R)
    Qs, Rs, S = A.T @ Q @ A, B.T @ Q @ B + R, A.T @ Q @ B
    Ps = scipy.linalg.solve_discrete_are(A, B, Qs, Rs, s=S)
    Ks = np.linalg.solve(Rs + B.T @ Ps @ B, B.T @ Ps @ A + S.T)
    np.testing.assert_allclose(Ks, K, atol=1e-10)
    # and they are the paper's K_p (reported to 2 decimals), pi^p = -K_p w'
    np.testing.assert_allclose(np.round(K, 2), [[-0.54, 0, -0.87, 0], [0, -0.54, 0, -0.87]])


@pytest.mark.parametrize("z", STATES)
def test_unconstrained_long_horizon_is_lqr(z):
    """N = 200 without constraints gives the infinite-horizon action -K z.

    The truncation error decays like rho(A - BK)^(2N) = 0.73^400, so what is left is
    round-off in the condensed solve (cond(H) ~ 1e7): tolerance 1e-8 (absolute, |u| <= 40).
    """
    K = lqr_gain(A, B, Q, R)
    policy = MPCPolicy(A, B, Q, R, horizon=200, constraint=None)
    np.testing.assert_allclose(policy(z), -K @ z, rtol=0, atol=1e-8)


@pytest.mark.parametrize("solver", ["daqp", "cvxopt", "osqp"])
def test_inactive_box_long_horizon_is_lqr(solver):
    """A box too wide to bind (|u| <= 1000) changes nothing: still -K z at N = 200."""
    wide = StageConstraint(BOX.F, BOX.G, -1e3 * np.ones(2), 1e3 * np.ones(2))
    K = lqr_gain(A, B, Q, R)
    policy = MPCPolicy(A, B, Q, R, horizon=200, constraint=wide, solver=solver)
    np.testing.assert_allclose(policy(Z1), -K @ Z1, rtol=0, atol=1e-7)


@pytest.mark.parametrize("N", [0, 1, 5, 12])
def test_unconstrained_sequence_is_finite_horizon_riccati(N):
    """The whole sequence equals u_i = -K_i z_i of the backward recursion for the cost
    sum_{i=k}^{k+N} z_{i+1}'Q z_{i+1} + u_i'R u_i (value V_{k+N+1} = 0)."""
    P = np.zeros((4, 4))  # V_{i+1}(z) = z'Pz
    gains = []
    for _ in range(N + 1):
        W = Q + P  # z_{i+1} is paid Q now and P later
        Ki = np.linalg.solve(R + B.T @ W @ B, B.T @ W @ A)
        P = A.T @ W @ (A - B @ Ki)
        gains.append(Ki)
    gains.reverse()
    U = MPCPolicy(A, B, Q, R, horizon=N).solve(Z1)
    assert U.shape == (N + 1, 2)
    Z = simulate(Z1, U)
    expected = np.array([-Ki @ Z[i] for i, Ki in enumerate(gains)])
    np.testing.assert_allclose(U, expected, rtol=0, atol=1e-9)


# --- constrained: KKT conditions ------------------------------------------------------


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize(
    "constraint, z",
    [(BOX, Z1), (MOTION_AWARE, Z1), (BOX, np.array([-5.0, 2.0, -4.0, 3.0])), (FLOOR, Z1)],
    ids=["box-z1", "motion-aware-z1", "box-other", "floor-z1"],
)
def test_kkt_conditions_hold(solver, constraint, z):
    """Stationarity, primal feasibility, dual sign and complementary slackness at the
    returned sequence, with multipliers fitted here by least squares on the active set."""
    N = 10
    U = MPCPolicy(A, B, Q, R, N, constraint, solver=solver).solve(z)
    grad = cost_gradient(z, U)
    J, c = stage_map(z, constraint, N)
    v = J @ U.ravel() + c
    lower = np.tile(constraint.lower, N + 1)
    upper = np.tile(constraint.upper, N + 1)

    # primal feasibility
    assert np.all(v >= lower - 1e-8) and np.all(v <= upper + 1e-8)

    # active set (as g(U) <= 0 rows: +J for the upper bound, -J for the lower)
    at_upper = upper - v < 1e-7
    at_lower = v - lower < 1e-7
    assert at_upper.any() or at_lower.any(), "the case must have active constraints"
    rows = np.vstack([J[at_upper], -J[at_lower]])
    nu = np.linalg.lstsq(rows.T, -grad, rcond=None)[0]

    # stationarity: grad + rows' nu = 0, relative to |grad| (O(100) here; cvxopt's
    # interior point leaves ~1e-8 relative, an active-set solver ~1e-14)
    assert np.linalg.norm(grad + rows.T @ nu) < 1e-7 * (1.0 + np.linalg.norm(grad))
    # dual sign
    assert np.all(nu >= -1e-6)
    # complementary slackness over all rows (nu = 0 off the active set)
    slack = np.concatenate([(upper - v)[at_upper], (v - lower)[at_lower]])
    assert np.all(np.abs(nu * slack) < 1e-7)
    # and the active set really carries weight: not an unconstrained point in disguise
    assert np.max(nu) > 1e-3


# --- back-ends agree --------------------------------------------------------------------


@pytest.mark.parametrize("constraint", [BOX, MOTION_AWARE], ids=["box", "motion-aware"])
def test_backends_agree_over_closed_loop(constraint):
    """daqp, osqp and cvxopt give the same actions (1e-6) at every stage of the paper's run."""
    runs = {
        name: closed_loop(MPCPolicy(A, B, Q, R, 10, constraint, solver=name), Z1)
        for name in BACKENDS
    }
    reference = runs["daqp"]
    assert len(reference) > 30  # the constraint slows the run down (LQR needs 31)
    for name, actions in runs.items():
        assert actions.shape == reference.shape, name
        np.testing.assert_allclose(actions, reference, rtol=0, atol=1e-6, err_msg=name)


@pytest.mark.parametrize("solver", ["auto", *BACKENDS])
def test_box_plan_is_the_bvls_minimiser(solver):
    """The box-gated C-OPT as bounded-variable least squares, built here by simulating
    unit inputs and solved by scipy's BVLS (an exact active-set method): every back-end
    ("auto" included) gives its plan."""
    N = 10
    T = N + 1
    Gam = np.column_stack(
        [simulate(np.zeros(4), np.eye(2 * T)[q].reshape(T, 2))[1:].ravel() for q in range(2 * T)]
    )
    M = np.vstack([Gam, np.eye(2 * T)])
    b = np.concatenate([simulate(Z1, np.zeros((T, 2)))[1:].ravel(), np.zeros(2 * T)])
    ref = scipy.optimize.lsq_linear(M, -b, bounds=(-1.0, 1.0), method="bvls", tol=1e-15).x
    U = MPCPolicy(A, B, Q, R, N, BOX, solver=solver).solve(Z1)
    np.testing.assert_allclose(U.ravel(), ref, atol=1e-6)


def test_daqp_plan_is_inside_theta_to_round_off():
    """DAQP's own primal tolerance is absolute (1e-6): its plans broke Theta by up to
    1e-7 relative before. Now every row holds to relative round-off (1e-9 of its terms)."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        gain = rng.choice([0.3, -1.5, 1.7, 0.05])
        Am, Bm = producer_model(gain)
        F = np.hstack([np.zeros((2, 2)), -gain * np.eye(2)])
        lo, hi = -rng.uniform(0.1, 2.0, 2), rng.uniform(0.1, 2.0, 2)
        gate = StageConstraint(F, np.eye(2), lo, hi)
        N = int(rng.integers(1, 12))
        scale = 10.0 ** rng.uniform(-9, 9)
        z = rng.normal(size=4) * 3.0
        try:
            U = MPCPolicy(Am, Bm, scale * Q, scale * R, N, gate, solver="daqp").solve(z)
        except NumericalError:
            continue  # explicit: allowed, never a wrong plan
        Z, Za = z, np.abs(z)
        for u in U:
            v = F @ Z + u
            size = np.abs(F) @ Za + np.abs(u) + np.maximum(np.abs(lo), np.abs(hi))
            assert np.all(v >= lo - 1e-9 * size) and np.all(v <= hi + 1e-9 * size)
            Z, Za = Am @ Z + Bm @ u, np.abs(Am) @ Za + np.abs(Bm) @ np.abs(u)


def test_a_false_infeasible_claim_is_answered(monkeypatch):
    """A back-end claiming infeasibility for a gate that is always feasible (G = I: any
    v in the box is reached by u = v - F z) is checked by an LP, which finds a point; the
    primal active-set method answers from it (README, Numerical safeguards): the plan
    CVXOPT gives the unpatched problem, not an InfeasibleError or a NumericalError."""
    from illusion.solvers.qp import DaqpQP

    reference = MPCPolicy(A, B, Q, R, 10, MOTION_AWARE, solver="cvxopt")(Z1)

    def claim(self, f, lo, hi):
        raise InfeasibleError("daqp: the QP is infeasible (exit flag -1)")

    monkeypatch.setattr(DaqpQP, "_solve", claim)
    u = MPCPolicy(A, B, Q, R, 10, MOTION_AWARE, solver="daqp")(Z1)
    np.testing.assert_allclose(u, reference, atol=1e-6 * (1 + np.abs(reference).max()))


# --- infeasibility ------------------------------------------------------------------------

# Both gates at once: u in [-1, 1]^2 and u - K_r e in [-1, 1]^2. At z1, K_r e_1 = (6, 3),
# so u_k1 <= 1 and u_k1 >= 5: empty already at stage k, on rows that depend on u.
BOTH_GATES = StageConstraint(
    F=np.vstack([np.zeros((2, 4)), MOTION_AWARE.F]),
    G=np.vstack([np.eye(2), np.eye(2)]),
    lower=-np.ones(4),
    upper=np.ones(4),
)
# |u| <= 1 and omega_1 <= 31.5: omega_{k+2} = 20 + 2 * 6 - 0.3 u_k1 >= 31.7. Empty only
# through the dynamics, two stages ahead (the stage-k and k+1 rows on omega are met).
FENCE = StageConstraint(
    F=np.vstack([np.zeros((2, 4)), [[1.0, 0.0, 0.0, 0.0]]]),
    G=np.vstack([np.eye(2), np.zeros((1, 2))]),
    lower=np.array([-1.0, -1.0, -np.inf]),
    upper=np.array([1.0, 1.0, 31.5]),
)


@pytest.mark.parametrize("constraint", [BOTH_GATES, FENCE], ids=["both-gates", "fence"])
def test_cases_are_infeasible_by_lp(constraint):
    """The infeasible cases really are: HiGHS reports the feasibility LP infeasible."""
    N = 10
    J, c = stage_map(Z1, constraint, N)
    lower = np.tile(constraint.lower, N + 1) - c
    upper = np.tile(constraint.upper, N + 1) - c
    fin_u, fin_l = np.isfinite(upper), np.isfinite(lower)
    lp = scipy.optimize.linprog(
        np.zeros(J.shape[1]),
        A_ub=np.vstack([J[fin_u], -J[fin_l]]),
        b_ub=np.concatenate([upper[fin_u], -lower[fin_l]]),
        bounds=(None, None),
        method="highs",
    )
    assert lp.status == 2  # infeasible


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize("constraint", [BOTH_GATES, FENCE], ids=["both-gates", "fence"])
def test_infeasible_raises(solver, constraint):
    policy = MPCPolicy(A, B, Q, R, 10, constraint, solver=solver)
    with pytest.raises(InfeasibleError):
        policy(Z1)
    assert policy.last_solution is None


@pytest.mark.parametrize("solver", BACKENDS)
def test_infeasible_then_feasible_again(solver):
    """A failed stage does not poison the back-end's warm start."""
    policy = MPCPolicy(A, B, Q, R, 10, FENCE, solver=solver)
    with pytest.raises(InfeasibleError):
        policy(Z1)
    z = np.array([0.0, 0.0, 1.0, 1.0])  # far from the fence
    reference = MPCPolicy(A, B, Q, R, 10, FENCE, solver="daqp").solve(z)
    np.testing.assert_allclose(policy.solve(z), reference, atol=1e-6)


def test_state_only_row_violated_raises():
    """A row no action can move (e_k <= 15 at stage k, e_k = (20, 10)) is checked directly."""
    cap = StageConstraint(
        F=np.hstack([np.zeros((2, 2)), np.eye(2)]),
        G=np.zeros((2, 2)),
        lower=-np.full(2, np.inf),
        upper=np.full(2, 15.0),
    )
    policy = MPCPolicy(A, B, Q, R, 3, cap)
    with pytest.raises(InfeasibleError, match="no action can change"):
        policy(Z1)
    assert policy(np.array([0.0, 0.0, 10.0, 10.0])).shape == (2,)


@pytest.mark.parametrize("solver", BACKENDS)
def test_qp_crossed_bounds_are_infeasible(solver):
    qp = make_qp_solver(solver, np.eye(2), np.eye(2))
    with pytest.raises(InfeasibleError):
        qp.solve(np.zeros(2), np.array([2.0, -1.0]), np.array([1.0, 1.0]))


@pytest.mark.parametrize("solver", BACKENDS)
def test_qp_equality_rows(solver):
    """lo == hi rows are equalities (the paper's literal Theta = [1 1] x [1 1])."""
    qp = make_qp_solver(solver, np.eye(2), np.array([[1.0, 1.0], [1.0, -1.0]]))
    x = qp.solve(np.array([1.0, 2.0]), np.array([1.0, -np.inf]), np.array([1.0, 0.0]))
    # On x1 + x2 = 1 the minimiser is (1, 0), which breaks x1 - x2 <= 0; so that row binds
    # too and x = (0.5, 0.5).
    np.testing.assert_allclose(x, [0.5, 0.5], atol=1e-7)


# --- interface --------------------------------------------------------------------------


def test_call_returns_first_action_and_keeps_solution():
    policy = MPCPolicy(A, B, Q, R, 10, BOX)
    assert policy.last_solution is None
    U = policy.solve(Z1)
    u = policy(Z1)
    assert U.shape == (11, 2) and u.shape == (2,)
    np.testing.assert_array_equal(u, policy.last_solution[0])  # the same solve's first row
    np.testing.assert_allclose(policy.last_solution, U, atol=1e-12)  # warm start: same point
    U[:] = 0.0  # solve() hands out a copy, not the kept array
    assert np.all(policy.last_solution != 0.0)
    assert policy.H.shape == (22, 22)
    np.testing.assert_allclose(policy.H, policy.H.T)


def test_horizon_zero_is_one_step():
    U = MPCPolicy(A, B, Q, R, 0, BOX).solve(Z1)
    assert U.shape == (1, 2)


def test_unknown_solver_names_the_field():
    with pytest.raises(InputError, match="unknown solver 'gurobi'; expected one of") as info:
        MPCPolicy(A, B, Q, R, 10, BOX, solver="gurobi")
    assert info.value.path == "solver"
    assert "'auto'" in info.value.message and "'cvxopt'" in info.value.message


@pytest.mark.parametrize("name", ["osqp", "cvxopt"])
def test_missing_optional_package_names_the_extra(monkeypatch, name):
    monkeypatch.setitem(sys.modules, name, None)  # makes `import name` raise ImportError
    with pytest.raises(InputError, match=rf"pip install illusion\[{name}\]") as info:
        MPCPolicy(A, B, Q, R, 10, BOX, solver=name)
    assert info.value.path == "solver"


@pytest.mark.parametrize(
    "kwargs, path, message",
    [
        (dict(Q=np.eye(3)), "Q", r"or a 4x4 matrix, got shape \(3, 3\)"),
        (dict(Q=np.triu(np.ones((4, 4)))), "Q", "symmetric"),
        (dict(Q=np.diag([1.0, 1.0, 1.0, 0.0])), "Q", "positive definite"),
        (dict(R=np.eye(4)), "R", r"or a 2x2 matrix, got shape \(4, 4\)"),
        (dict(R=-np.eye(2)), "R", "positive definite"),
        (dict(R=np.full((2, 2), np.nan)), "R", "finite"),
        (dict(horizon=-1), "horizon", ">= 0"),
        (dict(horizon=2.5), "horizon", "integer"),
        (dict(horizon=True), "horizon", "integer"),
        (
            dict(constraint=StageConstraint(np.zeros((2, 3)), np.eye(2), -np.ones(2), np.ones(2))),
            "constraint.F",
            r"expected shape \(2, 4\)",
        ),
        (
            dict(constraint=StageConstraint(BOX.F, BOX.G, np.ones(2), -np.ones(2))),
            "constraint",
            "lower must be <= upper",
        ),
    ],
)
def test_bad_input_names_the_field(kwargs, path, message):
    args = dict(A=A, B=B, Q=Q, R=R, horizon=10, constraint=BOX) | kwargs
    with pytest.raises(InputError, match=message) as info:
        MPCPolicy(**args)
    assert info.value.path == path


def test_errors_are_one_family():
    assert issubclass(InfeasibleError, NumericalError)
