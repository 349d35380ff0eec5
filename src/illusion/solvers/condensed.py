"""The condensed C-OPT(k, N) back-end: eq. (C-OPT) as one dense QP per stage (Algorithm 1).

At stage ``k`` the producer solves, over ``U = (u_k, ..., u_{k+N})`` (``N + 1`` actions,
docs/paper-notes.md, item 4)::

    min_U  1/2 sum_{i=k}^{k+N} z_{i+1}' Q z_{i+1} + u_i' R u_i          (C-OPT)
    s.t.   z_{i+1} = A z_i + B u_i,  starting from z_k,
           lower <= F z_i + G u_i <= upper,   i = k, ..., k+N,

reading the paper's ``(u^p_k)' R u^p_k`` inside the sum as ``u_i' R u_i`` (item 3), and
applies ``u_k`` (Algorithm 1). The paper's ``theta_min <= u_i <= theta_max`` is the stage
constraint ``F = 0, G = I`` (see :class:`~illusion.producers.model.StageConstraint`).

Condensing: the dynamics are eliminated, ``Z = (z_{k+1}, ..., z_{k+N+1}) = Phi z_k + Gamma U``,
so the cost is ``1/2 U' H U + (Gamma' Qbar Phi z_k)' U + const`` with
``H = Gamma' Qbar Gamma + Rbar`` and the constraints are ``lo(z_k) <= C U <= hi(z_k)``.
``H`` and ``C`` do not depend on ``z_k``: they are built once and handed to one QP back-end
(:mod:`illusion.solvers.qp`), which then sees only a new linear term and new bounds.
"""

from __future__ import annotations

import numpy as np

from illusion.errors import InfeasibleError, InputError
from illusion.producers.model import StageConstraint, check_horizon, weight_pair
from illusion.solvers.qp import QPSolver, make_qp_solver

#: Rows of the condensed constraint matrix with a norm below this, relative to the largest
#: row's, do not depend on ``U``.
_ZERO_ROW_RTOL = 1e-12
#: Relative slack allowed on those rows, which the state alone decides (round-off in
#: ``F A^j z_k``, relative to ``|F A^j| |z_k|`` and the bound).
_FIXED_ROW_TOL = 1e-9


def _matrix(value: object, shape: tuple[int, int], path: str) -> np.ndarray:
    """``value`` as a finite float array of ``shape``, or an InputError naming ``path``."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise InputError(path, f"expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(path, "entries must be finite")
    return arr


def condense(A: np.ndarray, B: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction matrices of ``z_{i+1} = A z_i + B u_i`` over ``N + 1`` steps.

    Parameters
    ----------
    A : (n, n) array
        State matrix.
    B : (n, m) array
        Input matrix.
    horizon : int
        ``N``; the prediction covers ``u_k .. u_{k+N}``.

    Returns
    -------
    Phi : ((N + 2) n, n) array
        Block ``j`` is ``A^j``, so block ``j`` of ``Phi z_k + Gamma U`` is ``z_{k+j}``,
        ``j = 0, ..., N + 1``.
    Gamma : ((N + 2) n, (N + 1) m) array
        Block ``(j, l)`` is ``A^{j-1-l} B`` for ``l < j`` and zero otherwise.
    """
    n, m = B.shape
    steps = horizon + 1
    powers = [np.eye(n)]
    for _ in range(steps):
        powers.append(A @ powers[-1])
    Phi = np.vstack(powers)
    impulse = [P @ B for P in powers[:-1]]  # A^d B: the effect of u_l on z_{l+1+d}
    Gamma = np.zeros(((steps + 1) * n, steps * m))
    for j in range(1, steps + 1):
        for col in range(j):
            Gamma[j * n : (j + 1) * n, col * m : (col + 1) * m] = impulse[j - 1 - col]
    return Phi, Gamma


class MPCPolicy:
    """Producer policy of Algorithm 1: solve C-OPT(k, N), eq. (C-OPT), apply ``u_k``.

    Parameters
    ----------
    A : (n, n) array_like
        State matrix of eq. (lin_model_AB), ``n = 4`` for the producer.
    B : (n, m) array_like
        Input matrix of eq. (lin_model_AB), ``m = 2``.
    Q : (n, n) array_like
        Symmetric positive-definite state weight of eq. (C-OPT), on ``z_{i+1}``.
    R : (m, m) array_like
        Symmetric positive-definite action weight of eq. (C-OPT), on ``u_i``.
    horizon : int
        ``N >= 0`` of C-OPT(k, N): the decision is ``u_k .. u_{k+N}``, ``N + 1`` actions.
    constraint : StageConstraint or None
        ``lower <= F z_i + G u_i <= upper`` at every ``i = k .. k+N``; ``None`` for none.
    solver : str
        QP back-end name for :func:`~illusion.solvers.qp.make_qp_solver`.

    Attributes
    ----------
    H : ((N + 1) m, (N + 1) m) array
        Hessian ``Gamma' Qbar Gamma + Rbar`` of the condensed cost ``1/2 U'HU + f(z)'U``.
    C : (p, (N + 1) m) array
        Condensed stage-constraint matrix, ``lo(z) <= C U <= hi(z)``; rows that cannot
        depend on ``U`` are checked directly against the state and left out.
    last_solution : (N + 1, m) array or None
        The sequence of the last successful :meth:`solve`. The back-end itself warm-starts
        from its previous solve (DAQP's working set, OSQP's iterate).
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        horizon: int,
        constraint: StageConstraint | None = None,
        solver: str = "auto",
    ) -> None:
        B = np.asarray(B, dtype=float)
        if B.ndim != 2:
            raise InputError("B", f"expected a 2-D array, got shape {B.shape}")
        n, m = B.shape
        self.A = _matrix(A, (n, n), "A")
        self.B = _matrix(B, (n, m), "B")
        self.Q, self.R = weight_pair(Q, R, n, m)
        self.horizon = check_horizon(horizon)
        self.n_state, self.n_action = n, m
        steps = self.horizon + 1

        Phi, Gamma = condense(self.A, self.B, self.horizon)
        # The cost weighs z_{k+1} .. z_{k+N+1} (blocks 1 .. N+1); the constraints weigh
        # z_k .. z_{k+N} (blocks 0 .. N), each with the same-index action.
        Qbar = np.kron(np.eye(steps), self.Q)
        Rbar = np.kron(np.eye(steps), self.R)
        Gamma_cost = Gamma[n:]
        self._f_of_z = Gamma_cost.T @ Qbar @ Phi[n:]  # f = Gamma' Qbar Phi z
        H = Gamma_cost.T @ Qbar @ Gamma_cost + Rbar
        self.H = 0.5 * (H + H.T)

        self.constraint = self._check_constraint(constraint)
        if self.constraint is None:
            self.C = np.zeros((0, steps * m))
            self._E = np.zeros((0, n))
            self._lower = self._upper = np.zeros(0)
            self._fixed = None
        else:
            F, G = self.constraint.F, self.constraint.G
            Fbar = np.kron(np.eye(steps), F)
            C = Fbar @ Gamma[: steps * n] + np.kron(np.eye(steps), G)
            E = Fbar @ Phi[: steps * n]  # F z_i's part that comes from z_k
            lower = np.tile(self.constraint.lower, steps)
            upper = np.tile(self.constraint.upper, steps)
            # Rows that no action can move (F-only rows at i = k, say) are a condition on
            # z_k alone: test them here instead of handing solvers an empty row.
            norms = np.linalg.norm(C, axis=1)
            free = norms > _ZERO_ROW_RTOL * np.max(norms, initial=0.0)
            self._fixed = (E[~free], lower[~free], upper[~free]) if not free.all() else None
            self.C, self._E = C[free], E[free]
            self._lower, self._upper = lower[free], upper[free]

        self.solver_name = solver
        self._qp: QPSolver = make_qp_solver(solver, self.H, self.C)
        self.last_solution: np.ndarray | None = None

    @property
    def f_of_z(self) -> np.ndarray:
        """``((N + 1) m, n)`` array: the condensed cost's linear term is ``f = f_of_z @ z_k``."""
        return self._f_of_z

    @property
    def E(self) -> np.ndarray:
        """``(p, n)`` array: the constraints' state part, ``lo - E z_k <= C U <= hi - E z_k``."""
        return self._E

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``, ``(p,)`` arrays each, of the rows of :attr:`C`."""
        return self._lower, self._upper

    @property
    def fixed_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(E, lower, upper)`` of the rows no action moves (tested on ``z_k`` alone), or
        ``None``."""
        return self._fixed

    def _check_constraint(self, constraint: StageConstraint | None) -> StageConstraint | None:
        """``constraint`` shape-checked against ``(n, m)``; errors on ``constraint``."""
        if constraint is None:
            return None
        n, m = self.n_state, self.n_action
        lower = np.asarray(constraint.lower, dtype=float).ravel()
        rows = lower.shape[0]
        F = _matrix(constraint.F, (rows, n), "constraint.F")
        G = _matrix(constraint.G, (rows, m), "constraint.G")
        upper = np.asarray(constraint.upper, dtype=float).ravel()
        if upper.shape != (rows,):
            raise InputError("constraint.upper", f"expected shape ({rows},), got {upper.shape}")
        if np.any(np.isnan(lower)) or np.any(np.isnan(upper)):
            raise InputError("constraint", "bounds must not be NaN")
        if np.any(lower > upper):
            raise InputError("constraint", "lower must be <= upper")
        return StageConstraint(F=F, G=G, lower=lower, upper=upper)

    def solve(self, z: np.ndarray) -> np.ndarray:
        """Solve C-OPT(k, N), eq. (C-OPT), from the current state ``z_k``.

        Parameters
        ----------
        z : (n,) array_like
            Current producer state ``z_k = (omega^r_k - x_G^p, e_k)``.

        Returns
        -------
        U : (N + 1, m) array
            The optimal sequence ``u_k, ..., u_{k+N}``, one action per row.

        Raises
        ------
        InfeasibleError
            C-OPT(k, N) has no feasible point from ``z``.
        NumericalError
            The QP back-end failed.
        """
        z = np.asarray(z, dtype=float)
        if z.shape != (self.n_state,) or not np.all(np.isfinite(z)):
            raise ValueError(f"z must be a finite ({self.n_state},) array, got {z!r}")
        if self._fixed is not None:
            E, lower, upper = self._fixed
            v = E @ z
            bound = np.where(np.isfinite(lower), np.abs(lower), 0.0)
            bound = np.maximum(bound, np.where(np.isfinite(upper), np.abs(upper), 0.0))
            slack = _FIXED_ROW_TOL * (np.abs(E) @ np.abs(z) + bound)  # round-off in A^j z
            if np.any(v < lower - slack) or np.any(v > upper + slack):
                raise InfeasibleError(
                    "a stage constraint that no action can change is violated by the state"
                )
        offset = self._E @ z  # F A^j z_k, the state's share of F z_{k+j}
        U = self._qp.solve(self._f_of_z @ z, self._lower - offset, self._upper - offset)
        self.last_solution = U.reshape(self.horizon + 1, self.n_action)
        return self.last_solution.copy()

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """The producer action ``u_k``: Algorithm 1's "apply u_k" after solving C-OPT(k, N).

        Parameters
        ----------
        z : (n,) array_like
            Current producer state ``z_k``.

        Returns
        -------
        u : (m,) array
            First action of the optimal sequence of :meth:`solve`.
        """
        return self.solve(z)[0]


#: C-OPT solvers: the project's own (``riccati``, see :mod:`illusion.solvers.fastmpc`) and
#: the general-purpose QP back-ends of :mod:`illusion.solvers.qp`.


class CondensedRows:
    """The condensed cost of C-OPT(k, N) (as :class:`MPCPolicy` builds it), with stage rows
    formed per call and a reference to track: for producers whose constraints or targets
    move from stage to stage (the stealth producer's ellipse, a tracking reference).

    The cost ``sum_i (z_(k+i+1) - r_(i+1))' Q (..) + (u_(k+i) - v_i)' R (..)`` over ``i = 0 ..
    N`` condenses, with ``Z = Phi z_k + Gamma U``, to ``1/2 U' H U + f' U`` with ``H = 2
    (Gamma' Qbar Gamma + Rbar)`` up to the factor 2 (dropped, as in :class:`MPCPolicy`) and
    ``f = Gamma' Qbar (Phi z_k - Zref) - Rbar Vref`` (:meth:`linear_term`).

    Parameters
    ----------
    A, B, Q, R, horizon :
        As :class:`MPCPolicy` (checked there; here trusted).
    """

    def __init__(self, A, B, Q, R, horizon: int) -> None:
        n, m = B.shape
        self.steps = steps = horizon + 1
        Phi, Gamma = condense(A, B, horizon)
        Qbar = np.kron(np.eye(steps), Q)
        self._Rbar = np.kron(np.eye(steps), R)
        Gamma_cost = Gamma[n:]
        self._GQ = Gamma_cost.T @ Qbar
        self.f_of_z = self._GQ @ Phi[n:]
        H = Gamma_cost.T @ Qbar @ Gamma_cost + self._Rbar
        self.H = 0.5 * (H + H.T)
        self._Phi = Phi[: steps * n].reshape(steps, n, n)  # z_j = Phi_j z_k + Gamma_j U
        self._Gamma = Gamma[: steps * n].reshape(steps, n, steps * m)
        self._m = m

    def linear_term(self, z: np.ndarray, Zref: np.ndarray | None = None, Vref=None) -> np.ndarray:
        """``f`` for the state ``z_k``, the state references ``Zref`` (``(N + 1, n)``, the
        targets of ``z_(k+1) .. z_(k+N+1)``) and the action references ``Vref`` (``(N + 1,
        m)``); ``None`` for zero (the paper's regulator)."""
        f = self.f_of_z @ z
        if Zref is not None:
            f = f - self._GQ @ np.asarray(Zref, dtype=float).ravel()
        if Vref is not None:
            f = f - self._Rbar @ np.asarray(Vref, dtype=float).ravel()
        return f

    def rows(self, F: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``C, E`` with ``F z_j + G u_j = (C U + E z_k)`` stacked over ``j = 0 .. N``."""
        steps, m = self.steps, self._m
        C = np.einsum("rn,jnc->jrc", F, self._Gamma)
        for j in range(steps):
            C[j, :, j * m : (j + 1) * m] += G
        E = np.einsum("rn,jnk->jrk", F, self._Phi)
        return C.reshape(-1, steps * m), E.reshape(-1, F.shape[1])
