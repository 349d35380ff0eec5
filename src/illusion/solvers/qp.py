"""Dense QP back-ends for the producer's C-OPT(k, N), eq. (C-OPT), in condensed form.

Every back-end solves

    minimize    1/2 x' H x + f' x
    subject to  lo <= C x <= hi

with ``H`` and ``C`` fixed when the back-end is made and ``(f, lo, hi)`` given per call:
in receding-horizon control only the current state moves, and it moves only these vectors.
``lo`` and ``hi`` may hold ``-inf`` / ``+inf``; a row with ``lo == hi`` is an equality.

The protocol is :class:`QPSolver`: ``solver.solve(f, lo, hi) -> x``. It raises
:class:`~illusion.errors.InfeasibleError` when the feasible set is empty (a back-end's claim
is confirmed by an independent LP, HiGHS, first) and :class:`~illusion.errors.NumericalError`
on any other failure. A claim the LP refutes, or a back-end that fails or gives an answer the
certificate refuses, is answered by a primal active-set method from the LP's point
(``_DenseQP._answer_despite``): DAQP, a dual method, squares the active rows'
conditioning and calls some feasible QPs infeasible (the stealth producer's needle polygons
over a horizon where the receiver's error grows). Every ``x`` is certified here whatever the
back-end says: primal feasibility, stationarity with multipliers fitted by non-negative least
squares (dual feasibility, complementarity), and the duality gap those multipliers leave (so
a certified ``x`` is optimal to :data:`GAP_RTOL` of its cost's terms), all relative to the
problem's data. The cost's scale is divided out before a back-end sees it (their tolerances
are absolute).

Back-ends (``make_qp_solver(name, H, C)``):

* ``"daqp"`` (``"auto"``): DAQP, a dual active-set solver for small dense QPs. One
  ``daqp.Model`` per problem keeps ``H``'s factorisation and the last working set, so each
  stage is warm-started from the previous stage's active set.
* ``"osqp"``: OSQP (ADMM) with ``update(q, l, u)``, warm starting, tolerances ``1e-10`` and
  solution polishing, so that it agrees with the active-set answer to ``1e-6``.
* ``"cvxopt"``: ``cvxopt.solvers.qp`` (interior point), the tool the paper used.

OSQP and CVXOPT are optional extras (``pip install illusion[osqp]``, ``illusion[cvxopt]``)
and are imported only when asked for.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import sys
import warnings
from collections.abc import Iterator
from types import ModuleType
from typing import Any, ClassVar, Protocol

import numpy as np
import scipy.linalg

from illusion.errors import InfeasibleError, InputError, NumericalError

#: Certificate of every back-end's answer (``_DenseQP._certify``), all relative to the
#: problem's data: a row's primal violation against ``FEASIBILITY_RTOL (|C||x| + |bound|)``
#: (violations below it are round-off; simple-bound rows are clipped into their box); rows
#: within ``ACTIVE_RTOL`` of that size of a bound count as active; the stationarity residual
#: ``H x + f + C' nu`` (``nu`` fitted here by non-negative least squares on the active rows,
#: so dual feasibility and complementarity hold by construction) against
#: ``STATIONARITY_RTOL (|H||x| + |f| + |C'||nu|)``.
FEASIBILITY_RTOL = 1e-9
ACTIVE_RTOL = 1e-6
#: The stationarity residual's tolerance, relative to ``|H||x| + |f| + |C'||nu|`` (above).
STATIONARITY_RTOL = 1e-7
#: The certificate's duality gap (``_DenseQP._gap_test``): for any multipliers ``nu >= 0``
#: of rows ``a_i'x <= b_i``, weak duality gives exactly ``J(x) - J* <= nu'(b - A x) + 1/2
#: r'H^-1 r`` with ``r = H x + f + A' nu``; a certified ``x`` has that bound within
#: ``GAP_RTOL (1/2 |x|'|H||x| + |f|'|x|)`` (the cost's terms at ``x``) plus what float64
#: resolves of ``r``'s term (``1/2 e'H^-1 e``, ``e = n eps (|H||x| + |f| + |A'| nu)``, the
#: rounding of its length-``n`` dot products). It closes what the rows' tolerances leave
#: open: where ``|C||H^-1 f|`` dwarfs the rows (2.7e9 times in testing) every row counts as
#: active, and multipliers on rows away from their bounds fitted stationarity at a point
#: whose cost was 3.5x CVXOPT's optimum (its gap was 2.7 times the cost's terms). The gaps of
#: the shipped scenarios' and the test suite's accepted answers were below 3e-10 of that
#: scale: 1e-6 leaves them 3000x room.
GAP_RTOL = 1e-6
#: Kept for the phase-1 test of CVXOPT: violations this large (relative) are infeasibility.
FEASIBILITY_TOL = 1e-6
#: The primal active-set method (``_DenseQP._active_set``) that answers when a back-end
#: claims a feasible QP infeasible keeps a working row whose multiplier is negative by less
#: than this fraction of the stationarity terms ``|H||x| + |f|`` (over the row's norm): 1000x
#: below :data:`STATIONARITY_RTOL`, so the certificate is unaffected, and above the round-off
#: of multipliers from working rows of condition 1e6 (``1e6 eps``), which would otherwise
#: drop and re-add a row for ever.
ACTIVE_SET_DROP_RTOL = 1e-10
#: Its working rows are linearly dependent when one lies within this fraction of its norm of
#: the others' span (``64 eps``: round-off of the QR that tests it).
ACTIVE_SET_DEPENDENT_RTOL = 64 * np.finfo(float).eps
#: Its second pass: a row within this fraction of its norm of the working rows' span does
#: not block a step (taken as implied by them to :data:`FEASIBILITY_RTOL`). The first pass
#: lets every row block (none is stepped through), but holding a row that close to the
#: others' span makes the working rows that ill-conditioned, their multipliers round-off
#: (``eps / 1e-9 = 2e-7``): a needle polygon's rows, added and dropped in turn, cycled there
#: at every threshold below 1e-9; the certificate judges the second pass's answer.
ACTIVE_SET_SPAN_RTOL = FEASIBILITY_RTOL
#: The QR of its working rows is updated row by row (``O(n^2)``, not ``O(n^3)``) and formed
#: afresh after this many updates, so that the updates' round-off cannot accumulate.
ACTIVE_SET_REFACTOR = 64
#: Its iterations: at most this many per variable and equality row. Each adds a row or drops
#: one; the optimum has at most ``n`` active rows, and stealth stage QPs took under 5 per
#: variable (horizons 20 to 200, the fallback forced on the stage QPs of
#: ``tests/test_stealth_qp.py``'s generator): about 2 s for ``n = 402`` on one core.
ACTIVE_SET_ITERATIONS_PER_ROW = 25

#: How to install each back-end's package: DAQP is a dependency, the others are extras.
_INSTALL = {
    "daqp": "pip install daqp",
    "osqp": "pip install illusion[osqp]",
    "cvxopt": "pip install illusion[cvxopt]",
}


class QPSolver(Protocol):
    """A QP back-end for fixed ``H (n, n)`` and ``C (m, n)``, called once per stage."""

    name: str
    H: np.ndarray
    C: np.ndarray

    def solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Minimiser ``x : (n,) array`` of ``1/2 x'Hx + f'x`` s.t. ``lo <= C x <= hi``."""
        ...


def _import_backend(module: str) -> ModuleType:
    """Import a back-end's package, or say how to install it (lazily: extras are optional)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise InputError(
            "solver",
            f"solver '{module}' needs the package '{module}': {_INSTALL[module]} ({exc})",
        ) from None


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Send file descriptor 1 to the null device for the duration of the block.

    OSQP 1.1's C polishing routine prints "Polishing not needed ..." straight to the
    process's stdout whenever no constraint is active, whatever ``verbose`` says.
    """
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (AttributeError, OSError, ValueError):  # no real stdout: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


class _DenseQP:
    """Checks shared by every back-end; subclasses implement :meth:`_solve`.

    Parameters
    ----------
    H : (n, n) array_like
        Symmetric positive-definite Hessian.
    C : (m, n) array_like
        Constraint matrix; ``m = 0`` is allowed (an unconstrained QP).
    """

    name = "base"

    def __init__(self, H: np.ndarray, C: np.ndarray) -> None:
        H = np.array(H, dtype=float)
        C = np.array(C, dtype=float)
        n = H.shape[0] if H.ndim == 2 else -1
        if H.shape != (n, n) or n < 1:
            raise ValueError(f"H must be a square (n, n) array, got shape {H.shape}")
        if C.ndim != 2 or C.shape[1] != n:
            raise ValueError(f"C must be an (m, {n}) array, got shape {C.shape}")
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(C))):
            raise ValueError("H and C must be finite")
        self.H = 0.5 * (H + H.T)  # solvers read one triangle; make both agree
        self.C = C
        self.n, self.m = n, C.shape[0]
        # The argmin does not depend on the cost's scale: back-ends see H / s and f / s with
        # s a power of two near max diag H (exact), so their absolute tolerances see ~1.
        diag = float(np.max(np.abs(np.diag(self.H))))
        if not diag > 0.0:
            raise NumericalError("H is not positive definite")
        self._scale = float(np.ldexp(1.0, int(np.frexp(diag)[1]) - 1))
        self._Hs = self.H / self._scale
        self._absC = np.abs(C)
        self._absHs = np.abs(self._Hs)  # |H / s| = |H| / s exactly (s a power of two)
        self._working_rows = np.zeros((0, n))  # the primal method's last (for its messages)
        self._free_of: tuple[np.ndarray, np.ndarray] | None = None  # (f, -H^-1 f), _free
        simple = self.m >= n and np.array_equal(C[:n], np.eye(n))
        self._simple = n if simple else 0  # leading rows that are bounds on x itself
        try:  # H x = -f is the whole problem when no constraint is active
            self._chol = scipy.linalg.cho_factor(self._Hs)
        except np.linalg.LinAlgError:
            raise NumericalError("H is not positive definite") from None

    def solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Minimiser of ``1/2 x'Hx + f'x`` subject to ``lo <= C x <= hi``.

        Parameters
        ----------
        f : (n,) array_like
            Linear term.
        lo, hi : (m,) array_like
            Bounds on ``C x``; entries may be infinite.

        Returns
        -------
        x : (n,) array
            The minimiser, checked to satisfy the constraints.

        Raises
        ------
        InfeasibleError
            The constraints have no common point.
        NumericalError
            The solver failed for another reason or returned an unusable point.
        """
        f, lo, hi = self._checked(f, lo, hi)
        if self.m == 0:
            return self._unconstrained(f / self._scale)
        fs = f / self._scale
        try:
            x = np.asarray(self._solve(fs, lo, hi), dtype=float).reshape(self.n)
            return self._certify(x, fs, lo, hi)
        except (InfeasibleError, NumericalError) as exc:  # InfeasibleError is a NumericalError
            failure = exc
        # The back-end claims infeasibility, or gave no certified answer: an LP decides
        # feasibility and a primal method answers from its point (:meth:`_answer_despite`).
        return self._answer_despite(failure, fs, lo, hi, self._feasible_point(lo, hi, failure))

    def solve_from(
        self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`solve` by the primal active-set method (:meth:`_active_set`) instead of the
        back-end, from the feasible ``x0 (n,)`` (``None``: an LP's point), certified.

        For a caller who needs the rows to their own precision: a back-end's answer is
        certified to ``1e-9`` of the rows' terms, which include ``|C||H^-1 f|`` (DAQP computes
        ``x`` from the unconstrained minimiser, whose round-off that is); the primal method's
        vertex is computed from its rows' bounds alone.

        Raises
        ------
        InfeasibleError, NumericalError
            As :meth:`solve`.
        """
        f, lo, hi = self._checked(f, lo, hi)
        fs = f / self._scale
        if self.m == 0:
            return self._unconstrained(fs)
        if x0 is None:
            x0 = self._feasible_point(lo, hi, None)
        return self._answer_despite(None, fs, lo, hi, np.asarray(x0, dtype=float))

    def _checked(
        self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f (n,), lo (m,), hi (m,))`` as float arrays, checked before any solver sees them.

        Raises
        ------
        InfeasibleError
            Bounds cross (DAQP's update with ``lo > hi`` returned a wrong "optimal" point in
            testing).
        NumericalError
            Non-finite ``f``, or NaN bounds.
        """
        f = np.asarray(f, dtype=float).reshape(self.n)
        lo = np.asarray(lo, dtype=float).reshape(self.m)
        hi = np.asarray(hi, dtype=float).reshape(self.m)
        if self.m == 0:
            return f, lo, hi
        crossed = np.flatnonzero(lo > hi)
        if crossed.size:
            raise InfeasibleError(f"{self.name}: bounds cross on rows {crossed.tolist()}")
        if not (np.all(np.isfinite(f)) and not np.any(np.isnan(lo)) and not np.any(np.isnan(hi))):
            raise NumericalError(f"{self.name}: non-finite problem data")
        return f, lo, hi

    def _unconstrained(self, f: np.ndarray) -> np.ndarray:
        """The unconstrained minimiser ``-H^{-1} f`` (``f`` already scaled by ``1 / s``)."""
        return scipy.linalg.cho_solve(self._chol, -f)

    def _free(self, f: np.ndarray) -> np.ndarray:
        """:meth:`_unconstrained` of the scaled ``f``, solved once per solve: DAQP's bound
        scale (:meth:`DaqpQP._bound_scale`), OSQP's unpolished answer and every certificate
        of that solve (:meth:`_certify`) read it; ``f`` is the one array a solve passes
        down."""
        cached = self._free_of
        if cached is not None and cached[0] is f:
            return cached[1]
        x = self._unconstrained(f)
        self._free_of = (f, x)
        return x

    def _solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The back-end's minimiser of ``1/2 x'(H/s)x + f'x`` s.t. ``lo <= C x <= hi``."""
        raise NotImplementedError

    def _polish(
        self,
        x: np.ndarray,
        f: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        lower: np.ndarray,
        active: np.ndarray,
    ) -> np.ndarray | None:
        """The minimiser with the ``active`` rows held at their bounds (``lo`` where
        ``lower``, else ``hi``): one KKT solve ``[H C_A'; C_A 0] (x, nu) = (-f, b_A)``.
        None if that system is singular."""
        C_A = self.C[active]
        b_A = np.where(lower, lo, hi)[active]
        k = C_A.shape[0]
        K = np.block([[self._Hs, C_A.T], [C_A, np.zeros((k, k))]])
        try:
            with warnings.catch_warnings():  # ill-conditioned: the certificate judges it
                warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
                sol = scipy.linalg.solve(K, np.concatenate([-f, b_A]))
        except (np.linalg.LinAlgError, ValueError):
            return None
        x_new = sol[: self.n]
        return x_new if np.all(np.isfinite(x_new)) else None

    def _certify(
        self,
        x: np.ndarray,
        f: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        polished: bool = False,
        who: str | None = None,
    ) -> np.ndarray:
        """``x`` if it satisfies the KKT conditions to relative round-off, else NumericalError.

        An ``x`` outside the constraints by more than round-off is first polished
        (:meth:`_polish`) on the rows within :data:`ACTIVE_RTOL` of a bound; the polished
        point is kept if it passes. Primal feasibility per row against
        :data:`FEASIBILITY_RTOL` (simple-bound rows are clipped into their box first when
        the violation is within :data:`ACTIVE_RTOL`); the multipliers of
        the rows within :data:`ACTIVE_RTOL` of a bound fitted by non-negative least squares
        (dual feasibility, and complementarity: inactive rows carry none); the stationarity
        residual against :data:`STATIONARITY_RTOL`; the duality gap those multipliers leave
        (:meth:`_gap_test`, else that of the rows at their bounds to their own scale) against
        :data:`GAP_RTOL`, so the cost is optimal to that tolerance. ``f`` is the scaled linear
        term.
        """
        who = self.name if who is None else who
        if not np.all(np.isfinite(x)):
            raise NumericalError(f"{who}: solver returned a non-finite point")
        k = self._simple
        lo_f = np.where(np.isfinite(lo), lo, 0.0)
        hi_f = np.where(np.isfinite(hi), hi, 0.0)
        # The rows' round-off is that of the numbers x is computed from: x itself, and the
        # unconstrained minimiser -H^-1 f the active set moves it from (x = 0 on an equality
        # row at 0 is exact only to eps |H^-1 f|).
        reach = self._absC @ np.abs(self._free(f))
        size = self._absC @ np.abs(x) + reach
        if k:  # a back-end's tolerance outside a simple bound: onto the bound (then certified)
            tol = ACTIVE_RTOL * (size[:k] + np.maximum(np.abs(lo_f[:k]), np.abs(hi_f[:k])))
            out = ((lo[:k] - x > 0) & (lo[:k] - x <= tol)) | (
                (x - hi[:k] > 0) & (x - hi[:k] <= tol)
            )
            if out.any():
                x = x.copy()
                x[out] = np.clip(x[out], lo[:k][out], hi[:k][out])
                size = self._absC @ np.abs(x) + reach
        v = self.C @ x
        gap_lo, gap_hi = v - lo, hi - v
        scale_lo = size + np.abs(lo_f)
        scale_hi = size + np.abs(hi_f)
        rel_lo, rel_hi = _relative(gap_lo, scale_lo), _relative(gap_hi, scale_hi)
        violation = np.max(np.maximum(-rel_lo, -rel_hi), initial=0.0)
        active = np.minimum(rel_lo, rel_hi) <= ACTIVE_RTOL
        if not polished and active.any() and not violation <= FEASIBILITY_RTOL:
            # Back-ends stop at their own (often absolute) tolerances: polish on the active
            # set they found, one KKT solve, and keep the polished point if it certifies.
            x_polished = self._polish(x, f, lo, hi, gap_lo <= gap_hi, active)
            if x_polished is not None:
                try:
                    return self._certify(x_polished, f, lo, hi, polished=True, who=who)
                except NumericalError:
                    pass
        if not violation <= FEASIBILITY_RTOL:
            raise NumericalError(
                f"{who}: solver reported success but violates a constraint by "
                f"{violation:.3g} relative (tolerance {FEASIBILITY_RTOL:.3g})"
            )
        at_lo = gap_lo <= ACTIVE_RTOL * scale_lo
        at_hi = gap_hi <= ACTIVE_RTOL * scale_hi
        grad = self._Hs @ x + f
        rows = np.vstack([self.C[at_hi], -self.C[at_lo]])
        if rows.shape[0]:
            import scipy.optimize  # on first use: a fifth of a second to import

            nu, _ = scipy.optimize.nnls(rows.T, -grad)
            residual = grad + rows.T @ nu
            size_nu = np.abs(rows.T) @ nu
        else:
            residual, size_nu = grad, 0.0
        terms = self._absHs @ np.abs(x) + np.abs(f) + size_nu
        stat = float(np.max(np.abs(residual)))
        tol = STATIONARITY_RTOL * float(np.max(terms))
        if not stat <= tol:
            raise NumericalError(
                f"{who}: the answer fails stationarity (residual {stat:.3g}, "
                f"tolerance {tol:.3g}): not a minimiser"
            )
        slack = np.concatenate([gap_hi[at_hi], gap_lo[at_lo]])
        comp, rterm, allowed = self._gap_test(x, f, rows, slack, nu if rows.shape[0] else None)
        if not comp + rterm <= allowed:
            # The multipliers above may sit on rows that are active only to the scale
            # |C||H^-1 f|; those of the rows at their bounds to their own scale bound it anew.
            own = self._absC @ np.abs(x)
            tight_lo = gap_lo <= FEASIBILITY_RTOL * (own + np.abs(lo_f))
            tight_hi = gap_hi <= FEASIBILITY_RTOL * (own + np.abs(hi_f))
            rows = np.vstack([self.C[tight_hi], -self.C[tight_lo]])
            slack = np.concatenate([gap_hi[tight_hi], gap_lo[tight_lo]])
            tight = self._gap_test(x, f, rows, slack, None)
            if tight[0] + tight[1] <= tight[2]:
                return x
            comp, rterm, allowed = min((comp, rterm, allowed), tight, key=lambda t: t[0] + t[1])
            raise NumericalError(
                f"{who}: the answer is not certified optimal: weak duality bounds its cost "
                f"above the optimum by {comp + rterm:.3g} (multipliers on rows off their bounds "
                f"{comp:.3g}, the stationarity residual through H^-1 {rterm:.3g}), beyond "
                f"{GAP_RTOL:g} of its cost's terms and float64's resolution ({allowed:.3g})"
            )
        return x

    def _gap_test(
        self,
        x: np.ndarray,
        f: np.ndarray,
        rows: np.ndarray,
        slack: np.ndarray,
        nu: np.ndarray | None,
    ) -> tuple[float, float, float]:
        """``(comp, rterm, allowed)``: weak duality's bound ``comp + rterm = nu'(b - A x) +
        1/2 r'H^-1 r >= J(x) - J*`` (``r = H x + f + A' nu``, ``J* = min J``) for the
        one-sided ``rows A (k, n)`` with ``slack = b - A x (k,)`` and their multipliers ``nu
        (k,) >= 0`` (``None``: fitted here by non-negative least squares), and what it may be:
        :data:`GAP_RTOL` of the cost's terms ``1/2 |x|'|H||x| + |f|'|x|`` plus float64's
        resolution of the ``r`` term, ``1/2 e'H^-1 e`` with ``e = n eps (|H||x| + |f| + |A'|
        nu)``. All in the scaled problem (``H / s`` and ``f`` scaled).

        The identity: ``min_y L(y, nu) = J(x) - nu'(b - A x) - 1/2 r'H^-1 r`` for the
        Lagrangian ``L(y, nu) = J(y) + nu'(A y - b)``, a lower bound on ``J*`` for every ``nu
        >= 0``; written so, its terms are each computed directly (no difference of the
        cost's large values).
        """
        grad = self._Hs @ x + f
        if rows.shape[0] == 0:
            nu, residual, size_nu = np.zeros(0), grad, 0.0
        else:
            if nu is None:
                from scipy.optimize import nnls

                nu, _ = nnls(rows.T, -grad)
            residual = grad + rows.T @ nu
            size_nu = np.abs(rows.T) @ nu
        e = (self.n * np.finfo(float).eps) * (self._absHs @ np.abs(x) + np.abs(f) + size_nu)
        comp = float(nu @ slack)
        rterm = 0.5 * float(residual @ scipy.linalg.cho_solve(self._chol, residual))
        floor = 0.5 * float(e @ scipy.linalg.cho_solve(self._chol, e))
        absx = np.abs(x)
        cost_terms = 0.5 * float(absx @ (self._absHs @ absx)) + float(np.abs(f) @ absx)
        return comp, rterm, GAP_RTOL * cost_terms + floor

    def _feasible_point(
        self, lo: np.ndarray, hi: np.ndarray, exc: NumericalError | None
    ) -> np.ndarray:
        """A point of ``lo <= C x <= hi``, ``(n,)``, found by an independent LP (HiGHS) when
        the back-end failed with ``exc`` (a claim of infeasibility, or no certified answer;
        ``None``: the back-end was not asked, :meth:`solve_from`).

        HiGHS's tolerances are absolute (``1e-7``): the LP is posed in ``x / t``, ``t`` a
        power of two near the largest finite bound, so that the bounds it sees are about 1
        (with bounds of 2.5e-8 its presolve called a set holding ``x = 0`` empty), and a
        verdict of "infeasible" is taken only when it stands without presolve too.

        Raises
        ------
        InfeasibleError
            HiGHS finds the set empty: ``exc`` itself when it was a claim of infeasibility.
        NumericalError
            HiGHS decides neither way.
        """
        up, down = np.isfinite(hi), np.isfinite(lo)
        import scipy.optimize

        b = np.concatenate([hi[up], -lo[down]])
        big = float(np.max(np.abs(b), initial=0.0))
        t = float(np.ldexp(1.0, int(np.frexp(big)[1]))) if big > 0.0 else 1.0
        for presolve in (True, False):
            lp = scipy.optimize.linprog(
                np.zeros(self.n),
                A_ub=np.vstack([self.C[up], -self.C[down]]),
                b_ub=b / t,
                bounds=(None, None),
                method="highs",
                options={"presolve": presolve},
            )
            if lp.status != 2:
                break
        if lp.status == 2:
            if isinstance(exc, InfeasibleError):
                raise exc
            raise InfeasibleError(
                f"{_failed(self.name, exc)}, and an LP (HiGHS) finds the constraints empty"
            ) from None
        if lp.status != 0 or lp.x is None or not np.all(np.isfinite(lp.x)):
            raise NumericalError(
                f"{_failed(self.name, exc)}, and an LP (HiGHS) decides neither way ({lp.message})"
            ) from None
        return t * np.asarray(lp.x, dtype=float)

    def _answer_despite(
        self,
        exc: NumericalError | None,
        f: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        x0: np.ndarray,
    ) -> np.ndarray:
        """The certified minimiser of a QP the back-end gave no answer to (``exc``: a claim of
        infeasibility, a failure, an answer the certificate refused; ``None``: not asked) and
        an LP found the point ``x0`` of: the primal active-set method from ``x0``
        (:meth:`_active_set`), then :meth:`_certify`.

        A dual method such as DAQP works with ``C_A H^-1 C_A'``, whose condition number is
        that of the active rows squared (times ``H``'s): the polygon of a needle-thin ellipse
        (its vertices' two rows nearly parallel), or a horizon over which the receiver's error
        grows, makes it singular to the solver, and an added row looks dependent:
        "infeasible". The primal method solves with the rows themselves (a QR of ``C_W'``).

        Raises
        ------
        NumericalError
            Neither answers; the message names the condition number of the primal method's
            last working rows.
        """
        self._working_rows = np.zeros((0, self.n))
        why: NumericalError | None = None
        # Rows nearly in the working rows' span block first (exact: no row is stepped
        # through), then, if that cycles or fails the certificate, they do not.
        for span_rtol in (ACTIVE_SET_DEPENDENT_RTOL, ACTIVE_SET_SPAN_RTOL):
            try:
                x = self._active_set(x0, f, lo, hi, span_rtol)
                return self._certify(x, f, lo, hi, who="the primal active-set method")
            except NumericalError as exc_pas:
                why = exc_pas
        before = "from a feasible point"
        if exc is not None:
            before = f"{_failed(self.name, exc)}, but an LP finds a feasible point; from it"
        rows = self._working_rows
        raise NumericalError(
            f"{before} the primal active-set method gave no certified answer ({why}): the QP "
            f"is too ill-conditioned for float64 here (its last {rows.shape[0]} working rows "
            f"have condition number {_condition(rows):.3g})"
        )

    def _active_set(
        self, x0: np.ndarray, f: np.ndarray, lo: np.ndarray, hi: np.ndarray, span_rtol: float
    ) -> np.ndarray:
        """The minimiser of ``1/2 x'(H/s)x + f'x`` s.t. ``lo <= C x <= hi`` by the primal
        active-set method (Nocedal and Wright, *Numerical Optimization*, Algorithm 16.3) from
        the feasible ``x0 (n,)``; ``f`` already scaled.

        Each iteration solves the equality-constrained QP on the working rows ``W`` (the
        equalities and the one-sided rows held at their bound) by the null space of a QR of
        ``C_W'`` (:func:`_on_rows`), steps towards its minimiser until a row blocks (added),
        and at that minimiser drops the row of the most negative multiplier; it ends when
        none is negative (to :data:`ACTIVE_SET_DROP_RTOL`). The minimiser is recomputed on
        ``W`` each time, so ``x`` does not drift off its rows; a row within ``span_rtol`` of
        its norm of their span does not block (``64 eps`` or :data:`ACTIVE_SET_SPAN_RTOL`,
        :meth:`_answer_despite`).

        Raises
        ------
        NumericalError
            The working rows became linearly dependent (to
            :data:`ACTIVE_SET_DEPENDENT_RTOL`), a working set came back (round-off cycling),
            or no answer within :data:`ACTIVE_SET_ITERATIONS_PER_ROW` iterations per variable
            and equality row.
        """
        eq = lo == hi
        up = np.isfinite(hi) & ~eq
        down = np.isfinite(lo) & ~eq
        # one-sided rows a'x <= b: upper bounds as they are, lower ones negated
        A = np.vstack([self.C[up], -self.C[down]])
        b = np.concatenate([hi[up], -lo[down]])
        norms = np.linalg.norm(A, axis=1)
        C_eq, b_eq = self.C[eq], lo[eq]
        working = np.zeros(b.shape[0], dtype=bool)
        order: list[int] = []  # the held one-sided rows, in the QR's order after C_eq
        seen: set[bytes] = set()  # the working sets whose minimiser had a row dropped
        x = np.array(x0, dtype=float)
        n_eq = C_eq.shape[0]
        Q, R = _qr_of(C_eq, self.n)  # of the working rows' transpose, updated row by row
        updates = 0
        limit = ACTIVE_SET_ITERATIONS_PER_ROW * (self.n + n_eq)
        for _ in range(limit):
            rows = np.vstack([C_eq, A[order]])
            self._working_rows = rows  # for the message of a failure
            if updates >= ACTIVE_SET_REFACTOR:  # the updates' round-off, reset
                Q, R, updates = *_qr_of(rows, self.n), 0
            x_W, nu, Y = _on_rows(self._Hs, f, rows, np.concatenate([b_eq, b[order]]), Q, R)
            p = x_W - x
            rate = np.where(working, 0.0, A @ p)
            rising = np.flatnonzero(rate > 0.0)
            ratio = np.maximum(b[rising] - A[rising] @ x, 0.0) / rate[rising]
            blocked = False
            for j in rising[np.argsort(ratio, kind="stable")][: np.count_nonzero(ratio < 1.0)]:
                # A row within span_rtol of the working rows' span is taken as implied by
                # them: it does not block (adding it would make them as ill-conditioned as
                # its distance, their multipliers round-off).
                if np.linalg.norm(A[j] - Y @ (Y.T @ A[j])) <= span_rtol * norms[j]:
                    continue
                x = x + (max(b[j] - A[j] @ x, 0.0) / rate[j]) * p
                Q, R = scipy.linalg.qr_insert(Q, R, A[j], rows.shape[0], which="col")
                order.append(int(j))
                working[j] = blocked = True
                updates += 1
                break
            if blocked:
                continue
            x = x_W
            nu = nu[n_eq:] * norms[order]
            terms = float(np.max(self._absHs @ np.abs(x) + np.abs(f)))
            if nu.size == 0 or not nu.min() < -ACTIVE_SET_DROP_RTOL * terms:
                return x
            key = np.flatnonzero(working).tobytes()
            if key in seen:  # only round-off revisits a working set: the cost never rose
                raise NumericalError(
                    "the primal active-set method cycled (a working set came back)"
                )
            seen.add(key)
            i = int(np.argmin(nu))
            Q, R = scipy.linalg.qr_delete(Q, R, n_eq + i, 1, which="col")
            working[order.pop(i)] = False
            updates += 1
        raise NumericalError(
            f"the primal active-set method found no minimiser in {limit} iterations "
            f"({ACTIVE_SET_ITERATIONS_PER_ROW} per variable and equality row)"
        )


def _relative(gap: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``gap / scale`` per row, where a row of scale 0 (``x``, the linear term and the bound
    all 0: nothing to round) is exact: 0 for a gap of 0, ``+-inf`` for any other (never
    ``0 / 0``, which read a trivially feasible QP as violated)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        exact = np.where(gap > 0, np.inf, np.where(gap < 0, -np.inf, 0.0))
        return np.where(scale > 0, gap / scale, exact)


def _qr_of(rows: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Q (n, n), R (n, k))``, the complete QR of ``rows' `` (``rows (k, n)``)."""
    if rows.shape[0] == 0:
        return np.eye(n), np.zeros((n, 0))
    return np.linalg.qr(rows.T, mode="complete")


def _on_rows(
    H: np.ndarray, f: np.ndarray, A: np.ndarray, b: np.ndarray, Q: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x, nu, Y)``: the minimiser of ``1/2 x'Hx + f'x`` s.t. ``A x = b`` (``A (k, n)`` of
    rank ``k``), its multipliers (``H x + f + A' nu = 0``) and an orthonormal basis ``Y (n,
    k)`` of the rows' span, by the null-space method: with ``A' = [Y Z] [R; 0] = Q R``
    (given, :func:`_qr_of` or its updates), ``x = Y R^-T b + Z y`` and ``(Z'HZ) y = -Z'(H Y
    R^-T b + f)``; ``R nu = -Y'(H x + f)``. Its accuracy follows ``cond(A)``, not
    ``cond(A)^2``.

    Raises
    ------
    NumericalError
        The rows are linearly dependent (:data:`ACTIVE_SET_DEPENDENT_RTOL`), or ``Z'HZ`` is
        not positive definite to round-off.
    """
    n, k = H.shape[0], A.shape[0]
    if k == 0:
        x = scipy.linalg.cho_solve(scipy.linalg.cho_factor(H), -f)
        return x, np.zeros(0), np.zeros((n, 0))
    if k > n:
        raise NumericalError("the primal active-set method's working rows became dependent")
    R = R[:k]
    if not np.all(np.abs(np.diag(R)) > ACTIVE_SET_DEPENDENT_RTOL * np.linalg.norm(A, axis=1)):
        raise NumericalError("the primal active-set method's working rows became dependent")
    Y, Z = Q[:, :k], Q[:, k:]
    x = Y @ scipy.linalg.solve_triangular(R, b, trans="T")
    if k < n:
        try:
            reduced = scipy.linalg.cho_factor(Z.T @ H @ Z)
        except np.linalg.LinAlgError:
            raise NumericalError("the reduced Hessian Z'HZ is not positive definite") from None
        y = scipy.linalg.cho_solve(reduced, -(Z.T @ (H @ x + f)))
        x = x + Z @ y
    nu = scipy.linalg.solve_triangular(R, -(Y.T @ (H @ x + f)))
    return x, nu, Y


def _condition(rows: np.ndarray) -> float:
    """The condition number of ``rows (k, n)`` scaled to unit norm, as rows that fix a point:
    ``sigma_1 / sigma_min(k, n)`` (``inf`` when they do not span ``min(k, n)`` directions,
    ``1`` when there are none)."""
    if rows.shape[0] == 0:
        return 1.0
    unit = rows / np.linalg.norm(rows, axis=1)[:, None]
    sv = np.linalg.svd(unit, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf


def _failed(name: str, exc: NumericalError | None) -> str:
    """How the back-end ``name`` failed, for messages (``None``: it was not asked)."""
    if exc is None:
        return f"the primal active-set method was asked instead of {name}"
    if isinstance(exc, InfeasibleError):
        return f"{name} reported the QP infeasible ({exc})"
    return f"{name} gave no certified answer ({exc})"


class DaqpQP(_DenseQP):
    """DAQP back-end: one ``daqp.Model``, updated with ``(f, lo, hi)`` per call.

    Leading rows of ``C`` equal to the identity are passed as DAQP's *simple bounds*
    (bounds on ``x`` itself), which it handles without a constraint row; the box of the
    advanced receiver is exactly that.

    DAQP exit flags: ``1`` optimal, ``2`` optimal with soft constraints relaxed (not used
    here), ``-1`` infeasible, ``-2`` cycling, ``-3`` unbounded, ``-4`` iteration limit,
    ``-5`` non-convex, ``-6`` overdetermined initial active set. Only ``1`` is accepted.
    """

    name = "daqp"
    #: DAQP's primal tolerance relative to the largest finite bound of the solve.
    PRIMAL_RTOL = 1e-12

    def __init__(self, H: np.ndarray, C: np.ndarray) -> None:
        super().__init__(H, C)
        self._daqp = _import_backend("daqp")
        n = self.n
        self._A = np.ascontiguousarray(self.C[n:] if self._simple else self.C)
        self._model = None  # set up on the first call, when the first bounds are known

    def _solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        # DAQP's primal tolerance is absolute (1e-6 by default: the plans broke Theta by
        # 1e-8): make it relative round-off of this solve's bounds.
        size = self._bound_scale(f, lo, hi)
        primal_tol = self.PRIMAL_RTOL * size if size > 0.0 else None
        if not hasattr(self._daqp, "Model"):  # daqp < 0.6: no workspace, no warm start
            extra = {} if primal_tol is None else {"primal_tol": primal_tol}
            x, _, exitflag, _ = self._daqp.solve(self._Hs, f, self._A, hi, lo, **extra)
            return self._check_exitflag(x, exitflag)
        try:
            return self._solve_model(f, lo, hi, primal_tol)
        except InfeasibleError:  # a warm start gone wrong? once more from scratch
            self._model = None
            return self._solve_model(f, lo, hi, primal_tol)

    def _bound_scale(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """The scale of the bounds in play: each finite bound, capped at the largest row value
        ``|C| |x_free|`` at the unconstrained minimiser when that is positive (a bound of
        ``1e300`` on one row must not loosen the tolerance of the others: it set DAQP's
        absolute tolerance to ``1e288``)."""
        finite = np.abs(np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]]))
        cap = float(np.max(self._absC @ np.abs(self._free(f)), initial=0.0))
        if cap > 0.0 and math.isfinite(cap):
            finite = np.minimum(finite, cap)
        return float(np.max(finite, initial=0.0))

    def _solve_model(self, f, lo, hi, primal_tol: float | None) -> np.ndarray:
        if self._model is None:
            self._model = self._daqp.Model()
            self._default_primal_tol = self._model.settings["primal_tol"]
            flag, _ = self._model.setup(self._Hs, f, self._A, hi, lo)
        else:
            flag = self._model.update(f=f, bupper=hi, blower=lo)
        if flag < 0:
            self._model = None  # a failed setup leaves no usable workspace
            raise NumericalError(f"daqp: setup/update failed with exit flag {flag}")
        tol = self._default_primal_tol if primal_tol is None else primal_tol
        if self._model.settings["primal_tol"] != tol:
            self._model.settings = dict(self._model.settings, primal_tol=tol)
        x, _, exitflag, _ = self._model.solve()
        if exitflag == -1:
            self._model = None
        return self._check_exitflag(x, exitflag)

    @staticmethod
    def _check_exitflag(x: np.ndarray, exitflag: int) -> np.ndarray:
        if exitflag == -1:
            raise InfeasibleError("daqp: the QP is infeasible (exit flag -1)")
        if exitflag != 1:
            raise NumericalError(f"daqp: solver failed with exit flag {exitflag}")
        return x


class OsqpQP(_DenseQP):
    """OSQP back-end: set up once, then ``update(q, l, u)`` and a warm-started solve.

    Tight tolerances (``eps_abs = eps_rel = 1e-10``) and polishing make the answer agree
    with an active-set solver to about ``1e-6``. Status ``solved`` is the only success;
    ``primal infeasible`` (accurate or not) is :class:`~illusion.errors.InfeasibleError`, the rest
    (``solved inaccurate``, iteration limit, ...) :class:`~illusion.errors.NumericalError`.

    When no constraint is active OSQP skips polishing (``status_polish == 2``) and its
    iterate is only as good as the residual test, which scales with ``||f||``: about
    ``1e-4`` off at ``N = 200`` (``cond(H) ~ 1e7``). An unpolished answer is therefore
    replaced by the exact unconstrained minimiser ``-H^{-1} f`` whenever that is feasible
    (then it is the optimum).
    """

    name = "osqp"
    SETTINGS: ClassVar[dict[str, Any]] = dict(
        eps_abs=1e-10,
        eps_rel=1e-10,
        eps_prim_inf=1e-9,
        eps_dual_inf=1e-9,
        polishing=True,
        polish_refine_iter=10,
        warm_starting=True,
        max_iter=200_000,
        verbose=False,
    )

    def __init__(self, H: np.ndarray, C: np.ndarray) -> None:
        super().__init__(H, C)
        self._osqp = _import_backend("osqp")
        if not hasattr(self._osqp, "SolverStatus"):  # the 0.6 API names settings otherwise
            raise InputError(
                "solver",
                f"solver 'osqp' needs osqp >= 1.0, found {self._osqp.__version__}: "
                "pip install -U illusion[osqp]",
            )
        import scipy.sparse as sp

        self._P = sp.csc_matrix(np.triu(self._Hs))  # OSQP reads the upper triangle
        self._Acsc = sp.csc_matrix(self.C)
        self._solver = None

    def _solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        osqp = self._osqp
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(self._P, f, self._Acsc, lo, hi, **self.SETTINGS)
        else:
            self._solver.update(q=f, l=lo, u=hi)
        with quiet_c_stdout():
            result = self._solver.solve(raise_error=False)
        status = osqp.SolverStatus(result.info.status_val)
        if status in (
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
            osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
        ):
            raise InfeasibleError(f"osqp: the QP is infeasible ({result.info.status})")
        if status != osqp.SolverStatus.OSQP_SOLVED:
            raise NumericalError(f"osqp: solver failed ({result.info.status})")
        if result.info.status_polish != 1:
            x = self._free(f)
            v = self.C @ x
            if np.all(v >= lo) and np.all(v <= hi):
                return x
        return result.x


class CvxoptQP(_DenseQP):
    """``cvxopt.solvers.qp`` back-end, as in the paper, with tolerances ``1e-13`` (at 1e-10
    its plans are off by up to 1e-3 at the flat far end of the horizon).

    ``lo <= C x <= hi`` becomes ``G x <= h`` with ``G = [C; -C]`` over the finite bounds,
    and rows with ``lo == hi`` become ``A x = b`` (an interior-point method needs an
    interior). CVXOPT's QP solver reports only ``optimal`` or ``unknown`` and detects no
    infeasibility, so on failure a phase-1 LP ``min t s.t. G x - t <= h, A x = b`` decides:
    ``t* > 0`` (or an infeasible LP) is :class:`~illusion.errors.InfeasibleError`, anything else
    :class:`~illusion.errors.NumericalError`.
    """

    name = "cvxopt"
    OPTIONS: ClassVar[dict[str, Any]] = dict(
        show_progress=False, abstol=1e-13, reltol=1e-13, feastol=1e-13, maxiters=200
    )
    #: A second try when the tight tolerances fail (CVXOPT's interior point steps out of its
    #: cone, ``ValueError('domain error')``, on some well-posed stage QPs at 1e-13): its
    #: point is then polished and certified like any other (``_DenseQP._certify``).
    RETRY_OPTIONS: ClassVar[dict[str, Any]] = dict(
        show_progress=False, abstol=1e-10, reltol=1e-10, feastol=1e-10, maxiters=200
    )
    #: Phase 1 only decides feasibility: ordinary tolerances suffice (and converge).
    LP_OPTIONS: ClassVar[dict[str, Any]] = dict(
        show_progress=False, abstol=1e-10, reltol=1e-10, feastol=1e-10, maxiters=200
    )

    def __init__(self, H: np.ndarray, C: np.ndarray) -> None:
        super().__init__(H, C)
        self._cvxopt = _import_backend("cvxopt")
        self._solvers = importlib.import_module("cvxopt.solvers")

    def _split(
        self, lo: np.ndarray, hi: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(G, h, A, b)`` of CVXOPT's form for the current bounds."""
        eq = lo == hi
        up = np.isfinite(hi) & ~eq
        down = np.isfinite(lo) & ~eq
        G = np.vstack([self.C[up], -self.C[down]])
        h = np.concatenate([hi[up], -lo[down]])
        return G, h, self.C[eq], lo[eq]

    def _solve(self, f: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        G, h, A, b = self._split(lo, hi)
        matrix = self._cvxopt.matrix
        args = [matrix(self._Hs), matrix(f)]
        args += [matrix(G), matrix(h)] if G.shape[0] else [None, None]
        args += [matrix(A), matrix(b)] if A.shape[0] else [None, None]
        why = ""
        for options in (self.OPTIONS, self.RETRY_OPTIONS):
            try:
                sol = self._solvers.qp(*args, options=options)
            except (ValueError, ArithmeticError) as exc:  # rank-deficient / singular KKT
                why = f"raised {exc!r}"
                continue
            x = None if sol["x"] is None else np.array(sol["x"]).ravel()
            if sol["status"] == "optimal" and options is self.OPTIONS:
                return x
            # Tolerances are not always reached; a point that passes the KKT certificate is
            # an answer whatever the status says.
            if x is not None and np.all(np.isfinite(x)):
                try:
                    return self._certify(x, f, lo, hi)
                except NumericalError:
                    pass
            why = f"status '{sol['status']}'"
        self._raise_failure(G, h, A, b, why)

    def _raise_failure(
        self, G: np.ndarray, h: np.ndarray, A: np.ndarray, b: np.ndarray, why: str
    ) -> None:
        """Raise :class:`~illusion.errors.InfeasibleError` if phase 1 proves infeasibility, else
        NumericalError."""
        matrix = self._cvxopt.matrix
        n = self.n
        # min t  s.t.  G x - t <= h,  -t <= 1 (keeps the LP bounded),  A x = b
        c = np.zeros(n + 1)
        c[-1] = 1.0
        G1 = np.vstack([np.hstack([G, -np.ones((G.shape[0], 1))]), np.eye(1, n + 1, n) * -1])
        h1 = np.concatenate([h, [1.0]])
        eq = {}
        if A.shape[0]:
            eq = dict(A=matrix(np.hstack([A, np.zeros((A.shape[0], 1))])), b=matrix(b))
        try:
            lp = self._solvers.lp(matrix(c), matrix(G1), matrix(h1), **eq, options=self.LP_OPTIONS)
        except (ValueError, ArithmeticError):
            lp = {"status": "failed"}
        if lp["status"] == "primal infeasible":
            raise InfeasibleError(f"cvxopt: the equality constraints are inconsistent ({why})")
        if lp["status"] == "optimal":
            t = float(np.array(lp["x"])[-1, 0])
            scale = float(np.max(np.abs(h), initial=0.0))  # certified again by HiGHS
            if t > FEASIBILITY_TOL * scale:
                raise InfeasibleError(
                    f"cvxopt: the QP is infeasible (phase 1: max violation {t:.3g}; qp {why})"
                )
        raise NumericalError(f"cvxopt: solver failed ({why})")


#: Registered back-ends; ``"auto"`` is DAQP.
SOLVERS: dict[str, type[_DenseQP]] = {"daqp": DaqpQP, "osqp": OsqpQP, "cvxopt": CvxoptQP}


def make_qp_solver(name: str, H: np.ndarray, C: np.ndarray) -> QPSolver:
    """Make the back-end ``name`` for the QP ``min 1/2 x'Hx + f'x s.t. lo <= C x <= hi``.

    Parameters
    ----------
    name : str
        ``"auto"`` (DAQP), ``"daqp"``, ``"osqp"`` or ``"cvxopt"``.
    H : (n, n) array_like
        Symmetric positive-definite Hessian, fixed for the back-end's life.
    C : (m, n) array_like
        Constraint matrix, fixed for the back-end's life.

    Returns
    -------
    solver : QPSolver
        Call ``solver.solve(f, lo, hi)`` once per stage.

    Raises
    ------
    InputError
        On ``producer.solver``: an unknown name, or an optional package not installed.
    """
    key = "daqp" if name == "auto" else name
    if key not in SOLVERS:
        expected = ", ".join(repr(s) for s in ["auto", *SOLVERS])
        raise InputError("solver", f"unknown solver {name!r}; expected one of {expected}")
    return SOLVERS[key](H, C)
