"""C-OPT(k, N) as the peers see it, and the reference closed loop every solver is timed on.

The peers get the problem the way a user of a general-purpose QP solver would write it: the
dynamics eliminated, then

    minimise    1/2 U' H U + (F z)' U
    subject to  lower - E z <= C U <= upper - E z,

with ``H``, ``F``, ``C`` and ``E`` built once and only ``z`` changing from stage to stage.
The matrices are the package's own condensing (:class:`illusion.producers.mpc.MPCPolicy`),
taken from the very policy that ran the reference loop. Our solver
(:class:`illusion.solvers.fastmpc.RiccatiMPC`) does not use that condensing (it works on the
dynamics per axis), so a mistake in it would still show up as a difference between ours and
the reference answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from illusion.config.scenario import Scenario, scenario_from_dict
from illusion.loop import build_producer, build_receiver, simulate
from illusion.producers.mpc import MPCPolicy, make_mpc_policy

#: The closed loops the per-solve benchmark replays.
PAPER_SCENARIOS = ("paper-mpc", "paper-mpc-motion-aware")


def with_producer(scenario: Scenario, **fields: Any) -> Scenario:
    """A copy of ``scenario`` with ``producer.FIELD = value`` for each keyword (validated)."""
    data = scenario.to_dict()
    data["producer"].update(fields)
    return scenario_from_dict(data)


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
    def of_policy(cls, policy: MPCPolicy) -> CondensedQP:
        """The condensed QP the package's :class:`MPCPolicy` solves (its own matrices).

        Raises
        ------
        ValueError
            The policy has stage-constraint rows that no action moves (a condition on the
            state alone, which it tests itself): a general-purpose QP cannot be given those.
        """
        if policy.fixed_rows is not None:
            raise ValueError("C-OPT has rows that no action moves; the peers cannot take them")
        H, C = policy.H, np.ascontiguousarray(policy.C)
        return cls(
            H=H,
            F=policy.f_of_z,
            C=C,
            E=np.ascontiguousarray(policy.E),
            lower=policy.bounds[0],
            upper=policy.bounds[1],
            steps=policy.horizon + 1,
            m=policy.n_action,
            box=C.shape == H.shape and bool(np.array_equal(C, np.eye(H.shape[0]))),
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
        """``(lower - E z, upper - E z)``, the bounds on ``C U`` at state ``z : (n,)``."""
        offset = self.E @ z
        return self.lower - offset, self.upper - offset


@dataclass(frozen=True)
class Problem:
    """One scenario's C-OPT(k, N): the package's condensed policy and the peers' QP of it."""

    policy: MPCPolicy
    qp: CondensedQP

    @classmethod
    def of_policy(cls, policy: MPCPolicy) -> Problem:
        return cls(policy=policy, qp=CondensedQP.of_policy(policy))

    @property
    def horizon(self) -> int:
        return self.policy.horizon

    def ours(self) -> Any:
        """Our solver for the same C-OPT(k, N): the package's ``riccati`` policy."""
        p = self.policy
        return make_mpc_policy(p.A, p.B, p.Q, p.R, p.horizon, p.constraint, "riccati")


class _Recorder:
    """A policy wrapper that records every ``z_k`` and the optimal sequence ``U`` there."""

    def __init__(self, policy: MPCPolicy) -> None:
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
    """The exact optimum near ``x : (nU,)`` certified by the KKT conditions, or None.

    An interior-point answer is accurate only to about the square root of its gap along
    constraints that are weakly active (zero multiplier): ``1e-4`` to ``1e-3`` in ``U`` on
    the paper's box. Taking the constraints that ``x`` (nearly) touches as equalities and
    solving that KKT system exactly gives the optimum itself, provided the result is
    feasible and its multipliers have the right signs -- which is checked, so a wrongly
    guessed active set is never accepted. (Kept apart from the package's own certificate,
    :mod:`illusion.solvers.qp`: the reference must not share what it judges.)
    """
    f = qp.F @ z
    lo, hi = qp.bounds(z)
    v = qp.C @ x
    bounds = np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)], [0.0]])
    scale = 1.0 + float(np.max(np.abs(bounds)))
    for tol in _ACTIVE_TOLS:
        at_hi = hi - v <= tol * scale
        at_lo = (v - lo <= tol * scale) & ~at_hi
        xp = _certified_equality_optimum(qp, f, lo, hi, at_lo, at_hi, scale)
        if xp is not None:
            return xp
    return None


def _certified_equality_optimum(
    qp: CondensedQP,
    f: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    at_lo: np.ndarray,
    at_hi: np.ndarray,
    scale: float,
) -> np.ndarray | None:
    """The optimum ``(nU,)`` with rows ``at_lo | at_hi`` (``(p,)`` bool) held at their bounds
    ``lo``/``hi`` (``(p,)``), if it passes the KKT test; ``f = F z`` is ``(nU,)``."""
    n = qp.n_variables
    rows = np.flatnonzero(at_hi | at_lo)
    A = qp.C[rows]
    b = np.where(at_hi[rows], hi[rows], lo[rows])
    K = np.block([[qp.H, A.T], [A, np.zeros((rows.size, rows.size))]])
    try:
        sol = np.linalg.solve(K, np.concatenate([-f, b]))
    except np.linalg.LinAlgError:
        return None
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
    """The reference answers at ``states : (K, n)``: cvxopt (tight), then :func:`kkt_polish`.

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
    problem : Problem
        C-OPT(k, N) of the loop: the policy that ran it and its condensed QP.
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
    problem: Problem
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

    The loop runs with the project's cvxopt back-end (the paper's tool) by default; its
    policy's condensed QP is the peers' problem, and the reference answers at the recorded
    states are :func:`reference_sequences`'s.
    """
    scenario = with_producer(scenario, solver=solver)
    receiver = build_receiver(scenario)
    producer = build_producer(scenario, receiver)
    problem = Problem.of_policy(producer.policy)
    recorder = _Recorder(producer.policy)
    producer.policy = recorder
    run = simulate(scenario, receiver=receiver, producer=producer)
    states = np.array(recorder.states).reshape(-1, problem.policy.n_state)
    sequences, certified, raw = reference_sequences(problem.qp, states)
    return Reference(
        scenario=scenario,
        solver=solver,
        problem=problem,
        states=states,
        sequences=sequences,
        certified=certified,
        raw_max_abs_diff=float(np.max(np.abs(raw - sequences), initial=0.0)),
        stages=run.stages,
        terminated=run.terminated,
        reason=run.reason,
    )
