"""Fuzz tests of every C-OPT back-end against a QP built here from scratch.

The reference is built in this file from ``A, B, Q, R`` and the gate alone, by simulating
``z_{i+1} = A z_i + B u_i`` on unit inputs (no condensing code of the package): the dense
cost ``1/2 U'HU + f'U`` and the stage values ``v = J U + c``. An answer is judged by

* its KKT conditions in that dense form: multipliers fitted here by non-negative least
  squares on the active rows, the stationarity residual, primal feasibility (relative to
  the size of the terms, never an absolute floor);
* its cost against an independent solve of the same QP: bounded-variable least squares
  (scipy's BVLS, an exact active-set method) where the gate is a box on ``u`` (advanced
  receiver), CVXOPT at tight tolerances on the dense QP otherwise;
* for scaled weights ``c Q, c R``: its actions against the unscaled reference.

Every back-end must answer right or raise :class:`NumericalError` (never a wrong plan).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from illusion import NumericalError, StageConstraint, producer_model
from illusion.producers.mpc import make_mpc_policy
from illusion.solvers.fastmpc import RiccatiMPC

PROBLEMS = 600
BACKENDS = ["auto", "riccati", "condensed", "daqp", "osqp", "cvxopt"]


def dense_model(A, B, Q, R, F, G, N):
    """``(H, Fz, J, Cz)`` of C-OPT(k, N) by simulating unit inputs and unit initial states.

    Cost ``sum_{i=0}^{N} z_{i+1}'Q z_{i+1} + u_i'R u_i`` (halved) is ``1/2 U'HU + (Fz z)'U
    + const``, the stage values ``(F z_i + G u_i)_{i=0..N}`` are ``J U + Cz z``.
    """
    n, m = B.shape
    T = N + 1

    def states(U, z0):
        Z = [z0]
        for u in U.reshape(T, m):
            Z.append(A @ Z[-1] + B @ u)
        return np.array(Z)

    by_input = [states(np.eye(T * m)[q], np.zeros(n)) for q in range(T * m)]
    by_state = [states(np.zeros(T * m), np.eye(n)[r]) for r in range(n)]
    Gam = np.stack([Z[1:].ravel() for Z in by_input], axis=1)  # z_1 .. z_T
    Phi = np.stack([Z[1:].ravel() for Z in by_state], axis=1)
    Qbar = np.kron(np.eye(T), Q)
    H = Gam.T @ Qbar @ Gam + np.kron(np.eye(T), R)
    J = np.stack([(Z[:-1] @ F.T).ravel() for Z in by_input], axis=1) + np.kron(np.eye(T), G)
    Cz = np.stack([(Z[:-1] @ F.T).ravel() for Z in by_state], axis=1)
    return 0.5 * (H + H.T), Gam.T @ Qbar @ Phi, J, Cz


def dense_qp(A, B, Q, R, F, G, z, N):
    """``(H, f, J, c)`` of C-OPT(k, N) from ``z`` (see :func:`dense_model`)."""
    H, Fz, J, Cz = dense_model(A, B, Q, R, F, G, N)
    return H, Fz @ z, J, Cz @ z


def cost(H, f, U):
    return 0.5 * U @ H @ U + f @ U


def cost_size(H, f, U):
    """The size of the terms of :func:`cost` (round-off scale of a cost difference)."""
    return 0.5 * np.abs(U) @ np.abs(H) @ np.abs(U) + np.abs(f) @ np.abs(U)


def kkt_residual(H, f, J, c, lo, hi, U):
    """Largest KKT residual of ``U`` over its tolerance (``<= 1`` passes), dense and fitted here.

    Primal feasibility relative to ``|J||U| + |c| + |bound|`` (1e-9); rows within 1e-6 of
    that size of a bound are active; their multipliers by NNLS (signs right by
    construction, inactive rows carry none: complementarity); stationarity relative to
    ``|H||U| + |f| + |J'| nu`` (1e-6).
    """
    v = J @ U + c
    size = np.abs(J) @ np.abs(U) + np.abs(c)
    lo_f = np.where(np.isfinite(lo), np.abs(lo), 0.0)
    hi_f = np.where(np.isfinite(hi), np.abs(hi), 0.0)
    primal = max(np.max((lo - v) / (size + lo_f)), np.max((v - hi) / (size + hi_f)), 0.0)
    at_lo = v - lo <= 1e-6 * (size + lo_f)
    at_hi = hi - v <= 1e-6 * (size + hi_f)
    grad = H @ U + f
    rows = np.vstack([J[at_hi], -J[at_lo]])
    if rows.shape[0]:
        nu, _ = scipy.optimize.nnls(rows.T, -grad, maxiter=50 * rows.shape[0])
        residual = grad + rows.T @ nu
        terms = np.abs(H) @ np.abs(U) + np.abs(f) + np.abs(rows.T) @ nu
    else:
        residual, terms = grad, np.abs(H) @ np.abs(U) + np.abs(f)
    stationarity = np.max(np.abs(residual)) / np.max(terms) if np.max(terms) > 0 else 0.0
    return max(primal / 1e-9, stationarity / 1e-6)


def reference_solve(H, f, J, c, lo, hi, box: bool):
    """The minimiser by BVLS (box on U) or CVXOPT at tight tolerances; None if it fails."""
    if box:
        L = np.linalg.cholesky(H)
        target = -scipy.linalg.solve_triangular(L, f, lower=True)
        res = scipy.optimize.lsq_linear(
            L.T, target, bounds=(lo - c, hi - c), method="bvls", tol=1e-15, max_iter=10_000
        )
        return res.x if res.success else None
    import cvxopt
    import cvxopt.solvers

    fin_u, fin_l = np.isfinite(hi), np.isfinite(lo)
    Gm = np.vstack([J[fin_u], -J[fin_l]])
    h = np.concatenate([(hi - c)[fin_u], -(lo - c)[fin_l]])
    sol = cvxopt.solvers.qp(
        cvxopt.matrix(H),
        cvxopt.matrix(f),
        cvxopt.matrix(Gm),
        cvxopt.matrix(h),
        options=dict(show_progress=False, abstol=1e-14, reltol=1e-14, feastol=1e-12),
    )
    return None if sol["x"] is None else np.array(sol["x"]).ravel()


def random_spd(rng, n, coupled):
    if not coupled:
        return np.diag(10.0 ** rng.uniform(-1, 1, n))
    M = rng.normal(size=(n, n))
    return M @ M.T / n + 0.1 * np.eye(n)


def gate(gain, motion, lo, hi):
    F = np.hstack([np.zeros((2, 2)), -gain * np.eye(2)]) if motion else np.zeros((2, 4))
    return StageConstraint(F, np.eye(2), np.asarray(lo, float), np.asarray(hi, float))


def make(backend, A, B, Q, R, N, constraint):
    if backend == "condensed":
        return RiccatiMPC(A, B, Q, R, N, constraint, method="condensed")
    return make_mpc_policy(A, B, Q, R, N, constraint, backend)


def judge(backend, A, B, Q, R, N, constraint, z, scale, reference):
    """The back-end's plan for ``(scale Q, scale R)``: KKT-certified and of the reference's
    cost (the argmin does not depend on the scale), or a NumericalError. Returns the plan
    or None."""
    H, f, J, c, lo, hi = reference["qp"]
    try:
        U = make(backend, A, B, scale * Q, scale * R, N, constraint).solve(z).ravel()
    except NumericalError:
        return None
    ratio = kkt_residual(H, f, J, c, lo, hi, U)
    assert ratio <= 1.0, f"{backend}: KKT residual {ratio:.3g} x tolerance"
    U_ref = reference["U"]
    if U_ref is not None and kkt_residual(H, f, J, c, lo, hi, U_ref) <= 1.0:
        J_ours, J_ref = cost(H, f, U), cost(H, f, U_ref)
        size = cost_size(H, f, U_ref)
        assert abs(J_ours - J_ref) <= 1e-7 * size, f"{backend}: cost {J_ours} vs {J_ref}"
    return U


def build_reference(A, B, Q, R, N, constraint, z, box):
    H, f, J, c = dense_qp(A, B, Q, R, constraint.F, constraint.G, z, N)
    lo = np.tile(constraint.lower, N + 1)
    hi = np.tile(constraint.upper, N + 1)
    return {"qp": (H, f, J, c, lo, hi), "U": reference_solve(H, f, J, c, lo, hi, box)}


gains = st.one_of(
    st.floats(-3.0, -0.5),  # |1 - K_r| > 1
    st.floats(2.2, 3.0),  # |1 - K_r| > 1 on the other side
    st.floats(0.05, 1.9),
    st.floats(1e-3, 0.05),  # near zero (nearly uncontrollable)
    st.floats(-0.05, -1e-3),
)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gain=gains,
    motion=st.booleans(),
    coupled=st.booleans(),
    N=st.integers(1, 40),
    log_scale=st.floats(-9.0, 9.0),
    thin=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_every_backend_against_an_independent_qp(gain, motion, coupled, N, log_scale, thin, seed):
    # Under the motion-aware gate e_{i+1} = (1 - K_r) e_i - theta_i: with |1 - K_r| > 1 the
    # feasible plans and the multipliers grow like |1 - K_r|^N, and so does the round-off of
    # any computed plan: beyond 1e5 it is fixed to fewer than the ~10 digits a check at 1e-6
    # can judge (the dense check here included), so N is capped there.
    growth = abs(1.0 - gain)
    if motion and growth > 1.0:
        N = min(N, int(np.log(1e5) / np.log(growth)))
    rng = np.random.default_rng(seed)
    A, B = producer_model(gain)
    Q, R = random_spd(rng, 4, coupled), random_spd(rng, 2, coupled)
    if thin:  # width 1e-6 relative to the centre
        centre = rng.uniform(-1.0, 1.0, 2)
        lo, hi = centre - 1e-6 * np.abs(centre), centre + 1e-6 * np.abs(centre)
    else:
        lo, hi = -rng.uniform(0.2, 2.0, 2), rng.uniform(0.2, 2.0, 2)
    constraint = gate(gain, motion, lo, hi)
    # With |1 - K_r| > 1 under the motion-aware gate e grows unless small: both kinds.
    z = rng.normal(size=4) * 10.0 ** rng.uniform(-2, 1)
    reference = build_reference(A, B, Q, R, N, constraint, z, box=not motion)
    scale = 10.0**log_scale
    answered = {}
    for backend in BACKENDS:
        U = judge(backend, A, B, Q, R, N, constraint, z, scale, reference)
        if U is not None:
            answered[backend] = U
    # Our own solver falls back instead of failing where a general back-end answers.
    if any(b in answered for b in ("daqp", "osqp", "cvxopt")):
        assert "auto" in answered


@settings(max_examples=380, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gain=gains,
    motion=st.booleans(),
    coupled=st.booleans(),
    N=st.integers(1, 40),
    log_scale=st.floats(-9.0, 9.0),
    thin=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_our_solver_against_an_independent_qp(gain, motion, coupled, N, log_scale, thin, seed):
    """``auto`` alone over more examples (the cheap part of the test above): KKT-certified
    by the dense check here, and of BVLS's cost on the box gate; always answered within
    the representable range."""
    growth = abs(1.0 - gain)
    if motion and growth > 1.0:
        N = min(N, int(np.log(1e5) / np.log(growth)))
    rng = np.random.default_rng(seed)
    A, B = producer_model(gain)
    Q, R = random_spd(rng, 4, coupled), random_spd(rng, 2, coupled)
    if thin:
        centre = rng.uniform(-1.0, 1.0, 2)
        lo, hi = centre - 1e-6 * np.abs(centre), centre + 1e-6 * np.abs(centre)
    else:
        lo, hi = -rng.uniform(0.2, 2.0, 2), rng.uniform(0.2, 2.0, 2)
    constraint = gate(gain, motion, lo, hi)
    z = rng.normal(size=4) * 10.0 ** rng.uniform(-2, 1)
    H, f, J, c = dense_qp(A, B, Q, R, constraint.F, constraint.G, z, N)
    lo_all, hi_all = np.tile(lo, N + 1), np.tile(hi, N + 1)
    scale = 10.0**log_scale
    U = make_mpc_policy(A, B, scale * Q, scale * R, N, constraint, "auto").solve(z).ravel()
    ratio = kkt_residual(H, f, J, c, lo_all, hi_all, U)
    assert ratio <= 1.0, ratio
    if not motion:
        U_ref = reference_solve(H, f, J, c, lo_all, hi_all, box=True)
        assert abs(cost(H, f, U) - cost(H, f, U_ref)) <= 1e-7 * cost_size(H, f, U_ref)


def test_thousands_of_random_instances_of_our_solver():
    """A seeded loop over 600 random problems (N <= 12) x 5 closed-loop stages = 3000
    instances of ``auto`` (our solver with its fallbacks), each certified by the dense KKT
    conditions built here; BVLS gives the cost on the box-gate ones. Every instance is
    answered (these are all within double precision's range)."""
    rng = np.random.default_rng(20261213)
    failures, instances = [], 0
    for case in range(PROBLEMS):
        gain = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-2.5, 0.5)
        motion = bool(rng.random() < 0.5)
        N = int(rng.integers(1, 13))
        A, B = producer_model(gain)
        Q, R = random_spd(rng, 4, rng.random() < 0.5), random_spd(rng, 2, rng.random() < 0.5)
        lo, hi = -rng.uniform(0.2, 2.0, 2), rng.uniform(0.2, 2.0, 2)
        constraint = gate(gain, motion, lo, hi)
        scale = 10.0 ** rng.uniform(-9, 9)
        H, Fz, J, Cz = dense_model(A, B, Q, R, constraint.F, constraint.G, N)
        lo_all, hi_all = np.tile(lo, N + 1), np.tile(hi, N + 1)
        policy = make_mpc_policy(A, B, scale * Q, scale * R, N, constraint, "auto")
        z = rng.normal(size=4) * 10.0 ** rng.uniform(-1, 1.3)
        for _ in range(5):
            instances += 1
            f, c = Fz @ z, Cz @ z
            try:
                U = policy.solve(z).ravel()
            except NumericalError as exc:
                failures.append((case, str(exc)))
                break
            ratio = kkt_residual(H, f, J, c, lo_all, hi_all, U)
            assert ratio <= 1.0, (case, gain, motion, N, ratio)
            if not motion:
                U_ref = reference_solve(H, f, J, c, lo_all, hi_all, box=True)
                assert abs(cost(H, f, U) - cost(H, f, U_ref)) <= 1e-8 * cost_size(H, f, U_ref)
            z = A @ z + B @ U[:2]
    assert instances == 5 * PROBLEMS
    assert not failures, failures[:5]


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_issue_instance(backend):
    """K_r = -1.5, N = 17, Q = I, R = I, -0.5 <= u - K_r e <= 2: every back-end gives
    the independent QP's cost, 119.33 in the issue's (unhalved) convention."""
    A, B = producer_model(-1.5)
    constraint = gate(-1.5, True, [-0.5, -0.5], [2.0, 2.0])
    z = np.array([-3.3, -3.4, 0.8, -0.2])
    reference = build_reference(A, B, np.eye(4), np.eye(2), 17, constraint, z, box=False)
    U = judge(backend, A, B, np.eye(4), np.eye(2), 17, constraint, z, 1.0, reference)
    assert U is not None
    # cost including the constant z-terms, times 2: the issue's 119.33
    Z, total = z.copy(), 0.0
    for u in U.reshape(18, 2):
        Z = A @ Z + B @ u
        total += Z @ Z + u @ u
    assert total == pytest.approx(119.33, abs=0.01)


# --- when a back-end fails: the LP's point and the primal active-set method ----------------


def _claim(message):
    """A DAQP ``_solve`` that fails as ``message`` says, whatever the QP."""
    from illusion.errors import InfeasibleError

    def fail(self, f, lo, hi):
        if message == "infeasible":
            raise InfeasibleError("daqp: the QP is infeasible (exit flag -1)")
        raise NumericalError("daqp: solver failed with exit flag -4")

    return fail


@pytest.mark.parametrize("failure", ["infeasible", "iteration limit"])
def test_a_failing_back_end_is_answered_by_the_primal_method(failure, monkeypatch):
    """DAQP made to fail on every QP (a false claim of infeasibility, an exit flag): each
    C-OPT of 60 random problems is still answered, from an LP's point by the primal
    active-set method, KKT-certified by the dense check here and of the reference's cost
    (BVLS on the box gate, CVXOPT otherwise)."""
    from illusion.solvers.qp import DaqpQP

    monkeypatch.setattr(DaqpQP, "_solve", _claim(failure))
    rng = np.random.default_rng(20260120)
    compared = 0
    for _ in range(60):
        gain = float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-2.0, 0.3))
        motion = bool(rng.random() < 0.5)
        N = int(rng.integers(1, 16))
        if motion and abs(1.0 - gain) > 1.0:
            N = min(N, int(np.log(1e4) / np.log(abs(1.0 - gain))))
        A, B = producer_model(gain)
        Q, R = random_spd(rng, 4, rng.random() < 0.5), random_spd(rng, 2, rng.random() < 0.5)
        constraint = gate(gain, motion, -rng.uniform(0.2, 2.0, 2), rng.uniform(0.2, 2.0, 2))
        z = rng.normal(size=4) * 10.0 ** rng.uniform(-1.0, 1.3)
        reference = build_reference(A, B, Q, R, N, constraint, z, box=not motion)
        U = make_mpc_policy(A, B, Q, R, N, constraint, "daqp").solve(z).ravel()
        H, f, J, c, lo, hi = reference["qp"]
        assert kkt_residual(H, f, J, c, lo, hi, U) <= 1.0
        U_ref = reference["U"]
        if U_ref is not None and kkt_residual(H, f, J, c, lo, hi, U_ref) <= 1.0:
            assert abs(cost(H, f, U) - cost(H, f, U_ref)) <= 1e-7 * cost_size(H, f, U_ref)
            compared += 1
    assert compared >= 50


def test_an_empty_set_stays_infeasible_when_the_back_end_fails(monkeypatch):
    """Both gates at once with ``K_r e`` outside the box (empty at stage k): DAQP made to fail
    numerically, HiGHS finds the set empty too: InfeasibleError, saying so."""
    from illusion.errors import InfeasibleError
    from illusion.solvers.qp import DaqpQP

    monkeypatch.setattr(DaqpQP, "_solve", _claim("iteration limit"))
    gain = 0.5
    A, B = producer_model(gain)
    both = StageConstraint(
        F=np.vstack([np.zeros((2, 4)), np.hstack([np.zeros((2, 2)), -gain * np.eye(2)])]),
        G=np.vstack([np.eye(2), np.eye(2)]),
        lower=-np.ones(4),
        upper=np.ones(4),
    )
    z = np.array([0.0, 0.0, 12.0, 6.0])  # K_r e = (6, 3): u <= 1 and u >= 5
    with pytest.raises(InfeasibleError, match="an LP \\(HiGHS\\) finds the constraints empty"):
        make_mpc_policy(A, B, np.eye(4), np.eye(2), 5, both, "daqp").solve(z)


def test_tiny_bounds_do_not_make_the_confirming_lp_call_a_set_empty(monkeypatch):
    """Chains of thin 16-gons (the stealth QP's shape: unit normals, rows coupled from step to
    step) with every bound 1e-9 to 1e-7, so ``x = 0`` is inside: HiGHS, at its absolute
    tolerances, called some of these empty (its presolve); posed with the bounds scaled to
    about 1, the LP finds a point, and the primal method answers a forced claim of
    infeasibility with CVXOPT's cost."""
    import scipy.optimize

    from illusion.solvers.qp import DaqpQP, make_qp_solver

    monkeypatch.setattr(DaqpQP, "_solve", _claim("infeasible"))
    angles = 2 * np.pi * (np.arange(16) + 0.5) / 16
    normals = np.column_stack([np.cos(angles), np.sin(angles)])
    unscaled_empty = 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        steps = 10
        T = np.eye(2 * steps) + np.kron(
            np.tril(np.ones((steps, steps)), -1), rng.uniform(-0.5, 0.5) * np.eye(2)
        )
        C = np.kron(np.eye(steps), normals) @ T
        hi = np.full(16 * steps, 10.0 ** rng.uniform(-9.0, -7.0))
        lp = scipy.optimize.linprog(
            np.zeros(2 * steps), A_ub=C, b_ub=hi, bounds=(None, None), method="highs"
        )
        if lp.status != 2:
            continue
        unscaled_empty += 1
        H = random_spd(rng, 2 * steps, True)
        f = rng.normal(size=2 * steps)
        x = make_qp_solver("daqp", H, C).solve(f, np.full(hi.shape, -np.inf), hi)
        lo, zero = np.full(hi.shape, -np.inf), np.zeros(hi.shape)
        assert kkt_residual(H, f, C, zero, lo, hi, x) <= 1.0
        x_ref = reference_solve(H, f, C, zero, lo, hi, box=False)
        assert abs(cost(H, f, x) - cost(H, f, x_ref)) <= 1e-6 * cost_size(H, f, x_ref)
    assert unscaled_empty >= 2  # HiGHS unscaled said "infeasible" on these (3 of 40)


def _polygon_qp(radius: float, far: float):
    """``1/2 x'Hx + f'x`` over a 16-gon of inradius ``radius`` about 0 whose unconstrained
    minimiser is ``far`` away (the stealth polygon against a distant goal): ``(H, f, C, hi,
    vertices)``."""
    angles = 2 * np.pi * (np.arange(16) + 0.5) / 16
    C = np.column_stack([np.cos(angles), np.sin(angles)])
    H = np.diag([1.0, 3.0])
    f = -H @ (far * np.array([0.8, 0.6]))
    hi = np.full(16, radius)
    vertices = np.array([np.linalg.solve(C[[j, (j + 1) % 16]], hi[:2]) for j in range(16)])
    return H, f, C, hi, vertices


def _polygon_optimum(H, f, C, hi, vertices) -> np.ndarray:
    """The minimiser on the polygon's boundary by hand (its unconstrained one is outside): the
    cost's minimiser along each edge, clipped to the edge's ends."""
    best, best_cost = None, np.inf
    for j in range(16):
        a, b = vertices[j - 1], vertices[j]  # edge j runs between these two vertices
        d = b - a
        t = np.clip(-(d @ (H @ a + f)) / (d @ H @ d), 0.0, 1.0)
        x = a + t * d
        if cost(H, f, x) < best_cost:
            best, best_cost = x, cost(H, f, x)
    return best


def test_the_certificate_refuses_a_vertex_that_is_not_the_minimiser():
    """The certificate's hole (the QP engineer's pickled instance, where ``|C||H^-1 f|`` was
    2.7e9 times the rows): every row counts as active to the scale ``|C||H^-1 f|`` and
    multipliers on rows away from their bounds fit stationarity anywhere on the polygon; it
    accepted the vertex of largest cost, +2.0e6 against the optimum's -2.0e6. Now every vertex
    more than 1e-6 of the cost's terms above the optimum (found by hand, edge by edge) is
    refused by the duality gap, the optimum is accepted, and ``solve`` returns it."""
    from illusion.solvers.qp import make_qp_solver

    H, f, C, hi, vertices = _polygon_qp(1e-3, 1e9)
    lo = np.full(16, -np.inf)
    best = _polygon_optimum(H, f, C, hi, vertices)
    solver = make_qp_solver("daqp", H, C)
    fs = f / solver._scale
    solver._certify(best, fs, lo, hi)  # accepted
    refused = 0
    for v in vertices:
        if cost(H, f, v) - cost(H, f, best) > 1e-6 * cost_size(H, f, best):
            with pytest.raises(NumericalError, match="not certified optimal"):
                solver._certify(v, fs, lo, hi)
            refused += 1
    assert refused >= 14
    x = solver.solve(f, lo, hi)
    assert cost(H, f, x) - cost(H, f, best) <= 1e-9 * cost_size(H, f, best)


@pytest.mark.parametrize("far", [1.0, 1e4, 1e9])
def test_the_certificate_accepts_the_minimiser_of_every_polygon(far):
    """The duality gap does not refuse right answers: the minimiser by hand on polygons whose
    unconstrained minimiser is 1 to 1e9 away (radius 1e-3), and a back-end's answer there."""
    from illusion.solvers.qp import make_qp_solver

    H, f, C, hi, vertices = _polygon_qp(1e-3, far)
    lo = np.full(16, -np.inf)
    best = _polygon_optimum(H, f, C, hi, vertices)
    for backend in ("daqp", "cvxopt"):
        solver = make_qp_solver(backend, H, C)
        solver._certify(best, f / solver._scale, lo, hi)
        x = solver.solve(f, lo, hi)
        assert cost(H, f, x) - cost(H, f, best) <= 1e-9 * cost_size(H, f, best)


@settings(max_examples=60, deadline=None)
@given(
    rows=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
    upper=st.sampled_from([0.0, 1.0, np.inf]),
)
def test_a_qp_whose_minimiser_is_zero_on_a_bound_is_solved(rows, seed, upper):
    """``min 1/2 x'Hx`` (no linear term) with ``0 <= C x <= upper``: the unconstrained
    minimiser 0 is feasible, so it is the answer, on a bound at 0 of every row. The certificate
    once divided 0 by 0 there (x, f and the bound all 0) and called it a violation of NaN
    (the gym's gate projection found it: one row ``0.54 x + 0.84 y = 0``, action 0)."""
    from illusion.solvers.qp import make_qp_solver

    rng = np.random.default_rng(seed)
    M = rng.normal(size=(2, 2))
    H = M @ M.T + 0.1 * np.eye(2)
    C = rng.normal(size=(rows, 2))
    lo, hi = np.zeros(rows), np.full(rows, upper)
    dependent = upper == 0.0 and rows > 2  # more equality rows than unknowns
    for backend in ("daqp", "osqp", "cvxopt"):
        solver = make_qp_solver(backend, H, C)
        if dependent:  # right, or an explicit numerical outcome (cvxopt: Rank(A) < p)
            try:
                x = solver.solve(np.zeros(2), lo, hi)
            except NumericalError:
                continue
        else:
            x = solver.solve(np.zeros(2), lo, hi)
        assert np.all(np.abs(x) <= 1e-12), (backend, x)
