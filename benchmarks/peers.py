"""The solvers the benchmark times, each behind ``solve(z) -> U : (N + 1, m) array``.

Every solver is made once per problem (set-up outside the timer) and then called once per
stage with the current producer state ``z``. The timer covers the whole call, from ``z`` to
the optimal sequence ``U``: for the peers that is forming ``f = F z`` and the bounds
``lower - E z``, ``upper - E z``, handing them to the solver (an ``update`` where the solver
has one), solving, checking the status and reshaping the answer. Nothing is precomputed per
state.

* ``ours``: this project's producer, :class:`illusion.solvers.fastmpc.RiccatiMPC` (the
  package's ``producer.solver = "riccati"``), timed as ``policy.solve(z)``.
* ``cvxopt``: the paper's tool, called the obvious way: per stage, dense
  ``cvxopt.solvers.qp(P, q, G, h)`` with ``G = [C; -C]``, ``h = [hi; -lo]``, the cvxopt
  matrices built from numpy inside the timer, default tolerances.
* ``cvxopt-tight``: the same with ``abstol = reltol = feastol = 1e-10``.
* ``osqp``: OSQP >= 1.0, ``setup`` once with sparse ``P = triu(H)`` and ``A = C``; per stage
  ``update(q, l, u)`` and a warm-started ``solve``; ``eps_abs = eps_rel = 1e-9``, polishing.
* ``daqp``: one ``daqp.Model``, ``setup`` once, per stage ``update(f, bupper, blower)`` and
  ``solve`` (the model keeps the last working set: a warm start). Box constraints are given
  as DAQP's simple bounds.
* ``proxqp``: ProxSuite's dense ProxQP, ``init`` once, per stage ``update(g, l, u)`` and
  ``solve`` warm-started from the previous result; ``eps_abs = 1e-9``. Box constraints as
  its native box.
* ``piqp``: PIQP's dense solver (proximal interior point), ``setup`` once, per stage
  ``update(c, h_l, h_u)`` (or ``x_l, x_u`` for a box) and ``solve``; ``eps = 1e-9``.
* ``clarabel``: Clarabel (interior point), built once with ``[C; -C] U + s = [hi; -lo]``,
  ``s >= 0``; per stage ``update(q, b)`` and ``solve``; tolerances ``1e-9``.
* ``qpalm``: QPALM (proximal augmented Lagrangian), set up once, per stage ``update_q``,
  ``update_bounds`` and a warm-started ``solve``; ``eps_abs = eps_rel = 1e-9``.
* ``quadprog``: quadprog (Goldfarb-Idnani, dense) through the ``qpsolvers`` front-end, the
  way its users call it: ``qpsolvers.solve_qp(H, f, G, h, solver="quadprog")`` per stage.

cvxopt, OSQP and DAQP are timed as their users call them, not through the package's
back-ends (:mod:`illusion.solvers.qp`): those add the cost's scaling and a KKT certificate
of every answer (in Python, with a non-negative least-squares fit), which made DAQP's solve
13 times slower on ``paper-mpc`` (21 against 283 microseconds); timing them would flatter
ours. The package's back-ends are timed whole in the closed-loop benchmark, as
``producer.solver`` picks them.
"""

from __future__ import annotations

import importlib
import importlib.metadata
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from benchmarks.problem import CondensedQP, Problem

#: Solver names in the order they are listed (``ours`` first, the cvxopt reference next).
ORDER = (
    "ours",
    "cvxopt",
    "cvxopt-tight",
    "osqp",
    "daqp",
    "proxqp",
    "piqp",
    "clarabel",
    "qpalm",
    "quadprog",
)

#: Stopping tolerance of every iterative peer (OSQP, ProxQP, PIQP, Clarabel, QPALM).
PEER_TOL = 1e-9

#: What the peers' timers include (the same for every peer).
PEER_TIMER = (
    "from z to U: f = F z and the bounds lower - E z, upper - E z, the solver's update (or "
    "building its inputs, where it has no update), solve, status check, reshape"
)


class PeerUnavailable(RuntimeError):
    """The solver's package is missing or too old; the message says which and why."""


class PeerFailure(RuntimeError):
    """The solver ran but did not report an optimal solution."""


def _import(module: str, package: str | None = None) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise PeerUnavailable(
            f"cannot import {module!r} (pip install {package or module}): {exc}"
        ) from None


def package_version(package: str) -> str | None:
    """The installed distribution's version, or None."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


@dataclass
class Peer:
    """A solver set up for one problem; ``solve(z)`` is what the timer measures."""

    name: ClassVar[str] = "base"
    package: ClassVar[str | None] = None
    description: ClassVar[str] = ""
    timer: ClassVar[str] = PEER_TIMER

    qp: CondensedQP
    settings: dict[str, Any] = field(default_factory=dict)

    def solve(self, z: np.ndarray) -> np.ndarray:
        """The optimal ``U : (N + 1, m)`` at state ``z : (n,)``."""
        raise NotImplementedError

    def _shape(self, x: Any) -> np.ndarray:
        # A copy: some solvers (ProxQP, PIQP, QPALM) hand out views of their own buffers,
        # which the next solve overwrites.
        return np.array(x, dtype=float).reshape(self.qp.steps, self.qp.m)


# -- ours ------------------------------------------------------------------------------------

#: bench.json's ``ours``: the class timed and the ``producer.solver`` of its closed loops
#: (``stand_in`` and ``note`` kept for the format: our solver is always there now).
OURS = {
    "implementation": "illusion.solvers.fastmpc.RiccatiMPC",
    "closed_loop_solver": "riccati",
    "stand_in": False,
    "note": None,
}


class OursPeer(Peer):
    """This project's producer, timed as ``policy.solve(z)`` (everything included)."""

    name = "ours"
    package = "illusion"
    description = "this project's C-OPT solver"
    timer = "policy.solve(z), everything from z to U included"

    def __init__(self, problem: Problem) -> None:
        super().__init__(problem.qp, {"implementation": OURS["implementation"]})
        self.policy = problem.ours()

    def solve(self, z: np.ndarray) -> np.ndarray:
        return self.policy.solve(z)


# -- cvxopt ----------------------------------------------------------------------------------


class CvxoptPeer(Peer):
    """``cvxopt.solvers.qp(P, q, G, h)``, built per stage from numpy, default tolerances."""

    name = "cvxopt"
    package = "cvxopt"
    description = "interior point (the paper's tool), dense qp(P, q, G, h) per stage"
    timer = (
        "from z to U: f = F z, the bounds, G = [C; -C], h = [hi; -lo], the cvxopt matrices "
        "P, q, G, h built from numpy, qp(), status check, reshape"
    )
    OPTIONS: ClassVar[dict[str, Any]] = {"show_progress": False}

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        super().__init__(qp, dict(self.OPTIONS))
        cvxopt = _import("cvxopt")
        self._matrix = cvxopt.matrix
        self._qp = importlib.import_module("cvxopt.solvers").qp
        self._options = dict(self.OPTIONS)

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp, matrix = self.qp, self._matrix
        f = qp.F @ z
        lo, hi = qp.bounds(z)
        G = np.vstack([qp.C, -qp.C])
        h = np.concatenate([hi, -lo])
        sol = self._qp(matrix(qp.H), matrix(f), matrix(G), matrix(h), options=self._options)
        if sol["status"] != "optimal":
            raise PeerFailure(f"cvxopt: status {sol['status']!r}")
        return self._shape(np.array(sol["x"]))


class CvxoptTightPeer(CvxoptPeer):
    """The same call with ``abstol = reltol = feastol = 1e-10``."""

    name = "cvxopt-tight"
    description = "cvxopt as above, tolerances 1e-10"
    OPTIONS: ClassVar[dict[str, Any]] = {
        "show_progress": False,
        "abstol": 1e-10,
        "reltol": 1e-10,
        "feastol": 1e-10,
        "maxiters": 200,
    }


# -- OSQP ------------------------------------------------------------------------------------


class OsqpPeer(Peer):
    """OSQP: ``setup`` once, ``update(q, l, u)`` + warm-started ``solve`` per stage."""

    name = "osqp"
    package = "osqp"
    description = "ADMM, setup once, update(q, l, u) + warm-started solve, polishing"
    SETTINGS: ClassVar[dict[str, Any]] = {
        "eps_abs": PEER_TOL,
        "eps_rel": PEER_TOL,
        "polishing": True,
        "warm_starting": True,
        "max_iter": 200_000,
        "verbose": False,
    }

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        super().__init__(qp, dict(self.SETTINGS))
        osqp = _import("osqp")
        if not hasattr(osqp, "SolverStatus"):
            raise PeerUnavailable(f"osqp >= 1.0 needed, found {osqp.__version__}")
        import scipy.sparse as sp

        self._solved = osqp.SolverStatus.OSQP_SOLVED
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix(np.triu(qp.H)),
            np.zeros(qp.n_variables),
            sp.csc_matrix(qp.C),
            qp.lower,
            qp.upper,
            **self.SETTINGS,
        )

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        self._solver.update(q=qp.F @ z, l=lo, u=hi)
        result = self._solver.solve(raise_error=False)
        if result.info.status_val != self._solved:
            raise PeerFailure(f"osqp: status {result.info.status!r}")
        return self._shape(result.x)


# -- DAQP ------------------------------------------------------------------------------------


class DaqpPeer(Peer):
    """DAQP: one ``daqp.Model``, ``update(f, bupper, blower)`` + ``solve`` per stage."""

    name = "daqp"
    package = "daqp"
    description = "dual active set, one Model, update(f, bupper, blower) + solve (warm)"

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        daqp = _import("daqp")
        if not hasattr(daqp, "Model"):
            raise PeerUnavailable("daqp >= 0.6 needed (daqp.Model)")
        super().__init__(qp, {"simple_bounds": qp.box, "tolerances": "defaults"})
        n = qp.n_variables
        A = np.zeros((0, n)) if qp.box else qp.C
        self._model = daqp.Model()
        flag, _ = self._model.setup(
            np.ascontiguousarray(qp.H), np.zeros(n), np.ascontiguousarray(A), qp.upper, qp.lower
        )
        if flag < 0:
            raise PeerFailure(f"daqp: setup failed with exit flag {flag}")

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        flag = self._model.update(f=qp.F @ z, bupper=hi, blower=lo)
        if flag < 0:
            raise PeerFailure(f"daqp: update failed with exit flag {flag}")
        x, _, exitflag, _ = self._model.solve()
        if exitflag != 1:
            raise PeerFailure(f"daqp: exit flag {exitflag}")
        return self._shape(x)


# -- ProxQP ----------------------------------------------------------------------------------


class ProxqpPeer(Peer):
    """ProxSuite's dense ProxQP: ``init`` once, ``update`` + warm-started ``solve`` per stage."""

    name = "proxqp"
    package = "proxsuite"
    description = "proximal augmented Lagrangian (dense), update + solve warm from previous"

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        proxsuite = _import("proxsuite")
        proxqp = proxsuite.proxqp
        super().__init__(
            qp,
            {
                "eps_abs": PEER_TOL,
                "eps_rel": 0.0,
                "initial_guess": "WARM_START_WITH_PREVIOUS_RESULT",
                "box_constraints": qp.box,
            },
        )
        n = qp.n_variables
        n_in = 0 if qp.box else qp.n_constraints
        solver = proxqp.dense.QP(n, 0, n_in, qp.box)
        solver.settings.eps_abs = PEER_TOL
        solver.settings.eps_rel = 0.0
        solver.settings.verbose = False
        solver.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        if qp.box:
            solver.init(qp.H, np.zeros(n), None, None, None, None, None, qp.lower, qp.upper)
        else:
            solver.init(qp.H, np.zeros(n), None, None, qp.C, qp.lower, qp.upper)
        # ProxSuite 0.8 segfaults on a WARM_START_WITH_PREVIOUS_RESULT solve that has no
        # previous result: solve once here, outside any timer, so there is one.
        solver.solve()
        self._solver = solver
        self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        if qp.box:
            self._solver.update(g=qp.F @ z, l_box=lo, u_box=hi)
        else:
            self._solver.update(g=qp.F @ z, l=lo, u=hi)
        self._solver.solve()
        results = self._solver.results
        if results.info.status != self._solved:
            raise PeerFailure(f"proxqp: status {results.info.status}")
        return self._shape(results.x)


# -- PIQP ------------------------------------------------------------------------------------


class PiqpPeer(Peer):
    """PIQP's dense solver: ``setup`` once, ``update`` + ``solve`` per stage."""

    name = "piqp"
    package = "piqp"
    description = "proximal interior point (dense), setup once, update + solve"

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        piqp = _import("piqp")
        super().__init__(qp, {"eps_abs": PEER_TOL, "eps_rel": PEER_TOL, "bounds_as_x": qp.box})
        solver = piqp.DenseSolver()
        solver.settings.eps_abs = PEER_TOL
        solver.settings.eps_rel = PEER_TOL
        solver.settings.verbose = False
        n = qp.n_variables
        H = np.asfortranarray(qp.H)
        if qp.box:
            solver.setup(H, np.zeros(n), x_l=qp.lower, x_u=qp.upper)
        else:
            solver.setup(H, np.zeros(n), G=np.asfortranarray(qp.C), h_l=qp.lower, h_u=qp.upper)
        self._solver = solver
        self._solved = piqp.PIQP_SOLVED

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        if qp.box:
            self._solver.update(c=qp.F @ z, x_l=lo, x_u=hi)
        else:
            self._solver.update(c=qp.F @ z, h_l=lo, h_u=hi)
        status = self._solver.solve()
        if status != self._solved:
            raise PeerFailure(f"piqp: status {status}")
        return self._shape(self._solver.result.x)


# -- Clarabel --------------------------------------------------------------------------------


class ClarabelPeer(Peer):
    """Clarabel: built once, ``update(q, b)`` + ``solve`` per stage."""

    name = "clarabel"
    package = "clarabel"
    description = "interior point (conic), built once, update(q, b) + solve"
    TOL = PEER_TOL

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        clarabel = _import("clarabel")
        import scipy.sparse as sp

        super().__init__(
            qp,
            {
                "tol_gap_abs": self.TOL,
                "tol_gap_rel": self.TOL,
                "tol_feas": self.TOL,
                "presolve_enable": False,
            },
        )
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = self.TOL
        settings.presolve_enable = False  # keeps every row, so update(b=...) stays allowed
        p = qp.n_constraints
        A = sp.csc_matrix(np.vstack([qp.C, -qp.C]))
        b = np.concatenate([qp.upper, -qp.lower])
        self._solver = clarabel.DefaultSolver(
            sp.csc_matrix(np.triu(qp.H)),
            np.zeros(qp.n_variables),
            A,
            b,
            [clarabel.NonnegativeConeT(2 * p)],
            settings,
        )
        self._solved = clarabel.SolverStatus.Solved

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        self._solver.update(q=qp.F @ z, b=np.concatenate([hi, -lo]))
        sol = self._solver.solve()
        if sol.status != self._solved:
            raise PeerFailure(f"clarabel: status {sol.status}")
        return self._shape(sol.x)


# -- QPALM -----------------------------------------------------------------------------------


class QpalmPeer(Peer):
    """QPALM: set up once, ``update_q`` + ``update_bounds`` + warm-started ``solve``."""

    name = "qpalm"
    package = "qpalm"
    description = "proximal augmented Lagrangian, update_q/update_bounds + solve (warm)"

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        qpalm = _import("qpalm")
        import scipy.sparse as sp

        super().__init__(qp, {"eps_abs": PEER_TOL, "eps_rel": PEER_TOL, "warm_start": True})
        settings = qpalm.Settings()
        settings.eps_abs = settings.eps_rel = PEER_TOL
        settings.warm_start = True
        settings.verbose = 0
        problem = qpalm.Data(qp.n_variables, qp.n_constraints)
        problem.Q = sp.csc_matrix(np.triu(qp.H))
        problem.A = sp.csc_matrix(qp.C)
        problem.q = np.zeros(qp.n_variables)
        problem.bmin = qp.lower
        problem.bmax = qp.upper
        self._solver = qpalm.Solver(problem, settings)

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        self._solver.update_q(qp.F @ z)
        self._solver.update_bounds(bmin=lo, bmax=hi)
        self._solver.solve()
        status = self._solver.info.status
        if status != "solved":
            raise PeerFailure(f"qpalm: status {status!r}")
        return self._shape(self._solver.solution.x)


# -- quadprog through qpsolvers --------------------------------------------------------------


class QuadprogPeer(Peer):
    """``qpsolvers.solve_qp(H, f, G, h, solver="quadprog")`` per stage."""

    name = "quadprog"
    package = "quadprog"
    description = "Goldfarb-Idnani dual active set (dense), via qpsolvers.solve_qp per stage"
    timer = (
        "from z to U: f = F z, the bounds, G = [C; -C], h = [hi; -lo], "
        "qpsolvers.solve_qp(..., solver='quadprog'), reshape"
    )

    def __init__(self, problem: Problem) -> None:
        qp = problem.qp
        qpsolvers = _import("qpsolvers")
        _import("quadprog")
        super().__init__(qp, {"front_end": f"qpsolvers {qpsolvers.__version__}"})
        self._solve_qp = qpsolvers.solve_qp

    def solve(self, z: np.ndarray) -> np.ndarray:
        qp = self.qp
        lo, hi = qp.bounds(z)
        G = np.vstack([qp.C, -qp.C])
        h = np.concatenate([hi, -lo])
        x = self._solve_qp(qp.H, qp.F @ z, G, h, solver="quadprog")
        if x is None:
            raise PeerFailure("quadprog: no solution")
        return self._shape(x)


#: The registry, by name (``ORDER`` lists them).
PEERS: dict[str, type[Peer]] = {
    cls.name: cls
    for cls in (
        OursPeer,
        CvxoptPeer,
        CvxoptTightPeer,
        OsqpPeer,
        DaqpPeer,
        ProxqpPeer,
        PiqpPeer,
        ClarabelPeer,
        QpalmPeer,
        QuadprogPeer,
    )
}

#: Extra distributions whose versions bench.json records for a solver.
_FRONT_ENDS = {"quadprog": ("qpsolvers",)}


def make_peer(name: str, problem: Problem) -> Peer:
    """Set up solver ``name`` for the problem (outside any timer).

    Raises
    ------
    PeerUnavailable
        Its package is missing or too old.
    KeyError
        Unknown name.
    """
    return PEERS[name](problem)


def describe(name: str) -> dict[str, Any]:
    """bench.json's entry for a solver: package, version, what it is, what its timer covers."""
    cls = PEERS[name]
    packages = (cls.package, *_FRONT_ENDS.get(name, ())) if cls.package else ()
    entry: dict[str, Any] = {
        "package": cls.package,
        "versions": {p: package_version(p) for p in packages},
        "description": cls.description,
        "timer_includes": cls.timer,
    }
    if cls is OursPeer:
        entry.update(OURS)
    return entry
