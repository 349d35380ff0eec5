"""C-OPT(k, N) as a dense QP in ``U``, and the reference closed loop it is timed on.

The peers get the problem the way a user of a general-purpose QP solver would write it:
eliminate the dynamics (:func:`~illusion.producers.mpc.condense`), then

    minimise    1/2 U' H U + (F z)' U
    subject to  lower - E z <= C U <= upper - E z,

with ``H``, ``F``, ``C`` and ``E`` built once from ``(A, B, Q, R, N)`` and the receiver's
stage constraint, and only ``z`` changing from stage to stage. It is built here from the
equations of :mod:`illusion.producers.mpc`, not taken from the producer's objects, so a
mistake in the producer's condensing would show up as an action difference.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from illusion.config.scenario import Scenario, load_scenario, scenario_from_dict
from illusion.loop import build_producer, build_receiver, simulate
from illusion.producers.model import StageConstraint, producer_model, weight_matrix
from illusion.producers.mpc import condense

#: Rows of ``C`` with a norm below this do not depend on ``U`` (left out, as the producer does).
_ZERO_ROW_TOL = 1e-12

#: The closed loops the per-solve benchmark replays.
PAPER_SCENARIOS = ("paper-mpc", "paper-mpc-motion-aware")


def scenario_path(name: str) -> Path:
    """The shipped scenario file ``scenarios/NAME.toml``."""
    return Path(str(resources.files("illusion") / "scenarios" / f"{name}.toml"))


def load_named(name: str) -> Scenario:
    """Load a shipped scenario by name (``"paper-mpc"``)."""
    return load_scenario(scenario_path(name))


def with_producer(scenario: Scenario, **fields: Any) -> Scenario:
    """A copy of ``scenario`` with ``producer.FIELD = value`` for each keyword (validated)."""
    data = scenario.to_dict()
    data["producer"].update(fields)
    return scenario_from_dict(data)


@dataclass(frozen=True)
class MPCData:
    """What C-OPT(k, N) is made of: the producer's model, weights, horizon and constraint."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    horizon: int
    constraint: StageConstraint | None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> MPCData:
        """The MPC producer's problem data for ``scenario`` (its receiver sets the constraint)."""
        receiver = build_receiver(scenario)
        A, B = producer_model(receiver.gain)
        px = scenario.producer
        return cls(
            A=A,
            B=B,
            Q=weight_matrix(px.Q, A.shape[0], "producer.Q"),
            R=weight_matrix(px.R, B.shape[1], "producer.R"),
            horizon=px.horizon,
            constraint=receiver.stage_constraint(),
        )


@dataclass(frozen=True)
class CondensedQP:
    """C-OPT(k, N) condensed: ``min 1/2 U'HU + (F z)'U`` s.t. ``lower - E z <= C U <= upper - E z``.

    Attributes
    ----------
    H : (nU, nU) array
        ``Gamma' Qbar Gamma + Rbar``, symmetric positive definite, ``nU = (N + 1) m``.
    F : (nU, n) array
        ``Gamma' Qbar Phi``: the linear term is ``f = F z``.
    C : (p, nU) array
        Stage constraints ``F_c z_i + G_c u_i`` of ``i = k .. k+N``, as rows on ``U``.
    E : (p, n) array
        The state's share ``F_c A^i z`` of those rows.
    lower, upper : (p,) arrays
        The stage bounds, tiled over the horizon.
    steps, m : int
        ``N + 1`` and the action size; a solution reshapes to ``(steps, m)``.
    box : bool
        ``C`` is the identity: the constraints are bounds on ``U`` itself (the advanced
        receiver), which several solvers take natively.
    """

    H: np.ndarray
    F: np.ndarray
    C: np.ndarray
    E: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    steps: int
    m: int
    box: bool

    @classmethod
    def build(cls, data: MPCData) -> CondensedQP:
        """Condense ``data`` the textbook way (eliminate ``z_{i+1} = A z_i + B u_i``)."""
        A, B, Q, R = data.A, data.B, data.Q, data.R
        n, m = B.shape
        steps = data.horizon + 1
        Phi, Gamma = condense(A, B, data.horizon)
        Qbar = np.kron(np.eye(steps), Q)
        Rbar = np.kron(np.eye(steps), R)
        # The cost weighs z_{k+1} .. z_{k+N+1}; the constraints z_k .. z_{k+N}.
        G_cost, Phi_cost = Gamma[n:], Phi[n:]
        H = G_cost.T @ Qbar @ G_cost + Rbar
        H = 0.5 * (H + H.T)
        F = G_cost.T @ Qbar @ Phi_cost
        if data.constraint is None:
            C, E = np.zeros((0, steps * m)), np.zeros((0, n))
            lower = upper = np.zeros(0)
        else:
            c = data.constraint
            Fbar = np.kron(np.eye(steps), c.F)
            C = Fbar @ Gamma[: steps * n] + np.kron(np.eye(steps), c.G)
            E = Fbar @ Phi[: steps * n]
            lower, upper = np.tile(c.lower, steps), np.tile(c.upper, steps)
            keep = np.linalg.norm(C, axis=1) > _ZERO_ROW_TOL
            C, E, lower, upper = C[keep], E[keep], lower[keep], upper[keep]
        box = C.shape == H.shape and bool(np.array_equal(C, np.eye(H.shape[0])))
        return cls(
            H=H,
            F=F,
            C=np.ascontiguousarray(C),
            E=np.ascontiguousarray(E),
            lower=lower,
            upper=upper,
            steps=steps,
            m=m,
            box=box,
        )

    @property
    def n_variables(self) -> int:
        """``(N + 1) m`` decision variables."""
        return self.H.shape[0]

    @property
    def n_constraints(self) -> int:
        """Rows of ``C`` (two-sided)."""
        return self.C.shape[0]

    def bounds(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lower - E z, upper - E z)``, the bounds on ``C U`` at state ``z``."""
        offset = self.E @ z
        return self.lower - offset, self.upper - offset


class _Recorder:
    """A policy wrapper that records every ``z_k`` and the optimal sequence ``U`` there."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.states: list[np.ndarray] = []
        self.sequences: list[np.ndarray] = []

    def __call__(self, z: np.ndarray) -> np.ndarray:
        U = self.policy.solve(z)
        self.states.append(np.array(z, dtype=float))
        self.sequences.append(np.array(U, dtype=float))
        return U[0]


#: cvxopt's options for the reference answers, tighter than any peer's (its relative gap
#: test alone would stop at a cost gap of ``1e-10 * |cost|``, about ``1e-6`` here).
REFERENCE_OPTIONS = {
    "show_progress": False,
    "abstol": 1e-12,
    "reltol": 1e-15,
    "feastol": 1e-12,
    "maxiters": 300,
}

#: Thresholds (relative to ``1 + max|bound|``) tried in turn to read the active set off
#: cvxopt's point; the first whose equality-constrained optimum passes the KKT test wins.
_ACTIVE_TOLS = (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4)
#: Relative tolerance of that KKT test (feasibility and multiplier signs).
KKT_TOL = 1e-9


def kkt_polish(qp: CondensedQP, z: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    """The exact optimum near ``x`` certified by the KKT conditions, or None.

    An interior-point answer is accurate only to about the square root of its gap along
    constraints that are weakly active (zero multiplier): ``1e-4`` to ``1e-3`` in ``U`` on
    the paper's box. Taking the constraints that ``x`` (nearly) touches as equalities and
    solving that KKT system exactly gives the optimum itself, provided the result is
    feasible and its multipliers have the right signs -- which is checked, so a wrongly
    guessed active set is never accepted.
    """
    f = qp.F @ z
    lo, hi = qp.bounds(z)
    v = qp.C @ x
    bounds = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)], [0.0]])
    scale = 1.0 + float(np.max(np.abs(bounds)))
    n = qp.n_variables
    for tol in _ACTIVE_TOLS:
        at_hi = hi - v <= tol * scale
        at_lo = (v - lo <= tol * scale) & ~at_hi
        rows = np.flatnonzero(at_hi | at_lo)
        A = qp.C[rows]
        b = np.where(at_hi[rows], hi[rows], lo[rows])
        K = np.block([[qp.H, A.T], [A, np.zeros((rows.size, rows.size))]])
        try:
            sol = np.linalg.solve(K, np.concatenate([-f, b]))
        except np.linalg.LinAlgError:
            continue
        xp, nu = sol[:n], sol[n:]
        vp = qp.C @ xp
        feasible = max(np.max(lo - vp, initial=0.0), np.max(vp - hi, initial=0.0))
        # Hx + f + A'nu = 0: nu >= 0 on upper-bound rows, nu <= 0 on lower-bound rows.
        mult_scale = 1.0 + float(np.max(np.abs(f)))
        wrong = np.where(at_hi[rows], -nu, nu)
        if feasible <= KKT_TOL * scale and np.max(wrong, initial=0.0) <= KKT_TOL * mult_scale:
            return xp
    return None


def reference_sequences(
    qp: CondensedQP, states: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference answers at ``states``: cvxopt (tight), then :func:`kkt_polish`.

    Returns
    -------
    sequences : (K, N + 1, m) array
        The polished optimum where certified, cvxopt's own point elsewhere.
    certified : (K,) bool array
        The KKT test passed.
    raw : (K, N + 1, m) array
        cvxopt's point before polishing.
    """
    from cvxopt import matrix
    from cvxopt.solvers import qp as cvxopt_qp

    G = matrix(np.vstack([qp.C, -qp.C]))
    P = matrix(qp.H)
    raw, polished, certified = [], [], []
    for z in states:
        lo, hi = qp.bounds(z)
        sol = cvxopt_qp(
            P, matrix(qp.F @ z), G, matrix(np.concatenate([hi, -lo])), options=REFERENCE_OPTIONS
        )
        x = np.array(sol["x"]).ravel()
        xp = kkt_polish(qp, z, x)
        raw.append(x)
        certified.append(xp is not None)
        polished.append(x if xp is None else xp)
    shape = (-1, qp.steps, qp.m)
    return (
        np.array(polished).reshape(shape),
        np.array(certified, dtype=bool),
        np.array(raw).reshape(shape),
    )


@dataclass(frozen=True)
class Reference:
    """The reference closed loop of one scenario, and the reference answers on its states.

    Attributes
    ----------
    scenario : Scenario
        As run (``producer.solver`` the loop's solver, the project's cvxopt back-end).
    states : (K, n) array
        ``z_k`` at every stage where the producer solved C-OPT.
    sequences : (K, N + 1, m) array
        The reference optimum ``U`` at each ``z_k`` (:func:`reference_sequences`).
    certified : (K,) bool array
        Whether each reference answer passed the KKT test.
    raw_max_abs_diff : float
        How far cvxopt's own points were from the polished ones.
    stages, terminated, reason
        Of the reference run, as in run.json.
    """

    scenario: Scenario
    solver: str
    states: np.ndarray
    sequences: np.ndarray
    certified: np.ndarray
    raw_max_abs_diff: float
    stages: int
    terminated: bool
    reason: str | None

    def to_json(self) -> dict[str, Any]:
        """bench.json's description of the reference."""
        return {
            "closed_loop_solver": self.solver,
            "stages": self.stages,
            "terminated": self.terminated,
            "reason": self.reason,
            "answers": "cvxopt.solvers.qp (abstol 1e-12, reltol 1e-15, feastol 1e-12) at each "
            "recorded z_k, then KKT-polished: the constraints it touches made equalities, "
            "that KKT system solved exactly and kept only if feasible with multipliers of "
            f"the right sign (tolerance {KKT_TOL:g})",
            "certified_stages": int(np.count_nonzero(self.certified)),
            "raw_cvxopt_max_abs_diff": self.raw_max_abs_diff,
        }


def record_reference(scenario: Scenario, solver: str = "cvxopt") -> Reference:
    """Run ``scenario``'s closed loop with ``producer.solver = solver``, record the ``z_k``.

    The loop runs with the project's cvxopt back-end (the paper's tool) by default; the
    reference answers at the recorded states are :func:`reference_sequences`'s.
    """
    scenario = with_producer(scenario, solver=solver)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    recorder = _Recorder(producer.policy)
    producer.policy = recorder
    run = simulate(scenario, receiver=receiver, producer=producer)
    data = MPCData.from_scenario(scenario)
    states = np.array(recorder.states).reshape(-1, data.A.shape[0])
    qp = CondensedQP.build(data)
    sequences, certified, raw = reference_sequences(qp, states)
    return Reference(
        scenario=scenario,
        solver=solver,
        states=states,
        sequences=sequences,
        certified=certified,
        raw_max_abs_diff=float(np.max(np.abs(raw - sequences), initial=0.0)),
        stages=run.stages,
        terminated=run.terminated,
        reason=run.reason,
    )
