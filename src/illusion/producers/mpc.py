"""The receding-horizon producer: C-OPT(k, N), eq. (C-OPT), and Algorithm 1 (Producer policy).

The policy solves C-OPT(k, N) at every stage and applies its first action. Its back-end is a
solver of :mod:`illusion.solvers`: the project's own Riccati/condensed solver
(:class:`~illusion.solvers.fastmpc.RiccatiMPC`) when the receiver's gate is a box in
``v = F z + G u`` with ``G`` invertible (both gates of the paper), else the condensed QP
(:class:`~illusion.solvers.condensed.MPCPolicy`) handed to DAQP, OSQP or cvxopt.
"""

from __future__ import annotations

import numpy as np

from illusion.errors import InputError
from illusion.producers.model import MPC_SOLVERS, StageConstraint
from illusion.solvers.condensed import MPCPolicy, condense

__all__ = ["MPC_SOLVERS", "MPCPolicy", "condense", "make_mpc_policy", "riccati_applies"]


def riccati_applies(constraint: StageConstraint | None, n_action: int) -> bool:
    """Whether the structured solver handles this constraint: none, or ``G`` square invertible."""
    if constraint is None:
        return True
    G = np.asarray(constraint.G, dtype=float)
    return G.shape == (n_action, n_action) and np.linalg.cond(G) < 1e12


def make_mpc_policy(A, B, Q, R, horizon: int, constraint: StageConstraint | None, solver: str):
    """The C-OPT(k, N) policy of Algorithm 1 with the chosen solver.

    ``"auto"`` is the project's own ``riccati`` solver where it applies (both receiver gates
    of the paper), DAQP otherwise. ``"daqp"``, ``"osqp"`` and ``"cvxopt"`` solve the
    condensed QP with that library (cvxopt is the paper's tool, kept as the reference).
    """
    if solver not in MPC_SOLVERS:
        raise InputError(
            "solver",
            f"unknown solver {solver!r}; expected one of {', '.join(map(repr, MPC_SOLVERS))}",
        )
    n_action = np.asarray(B).shape[1]
    if solver == "riccati" and not riccati_applies(constraint, n_action):
        raise InputError(
            "solver",
            "'riccati' needs one stage-constraint row per action with G invertible",
        )
    if solver == "riccati" or (solver == "auto" and riccati_applies(constraint, n_action)):
        from illusion.solvers.fastmpc import RiccatiMPC

        return RiccatiMPC(A, B, Q, R, horizon, constraint)
    return MPCPolicy(A, B, Q, R, horizon, constraint, solver="daqp" if solver == "auto" else solver)
