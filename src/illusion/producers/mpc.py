"""The receding-horizon producer: C-OPT(k, N), eq. (C-OPT), and Algorithm 1 (Producer policy).

The policy solves C-OPT(k, N) at every stage and applies its first action. Its back-end is a
solver of :mod:`illusion.solvers`: the project's own Riccati/condensed solver
(:class:`~illusion.solvers.fastmpc.RiccatiMPC`) when the receiver's gate is a box in
``v = F z + G u`` with ``G`` invertible (both gates of the paper), else the condensed QP
(:class:`~illusion.solvers.condensed.MPCPolicy`) handed to DAQP, OSQP or cvxopt.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from illusion.errors import InputError
from illusion.producers.model import MPC_SOLVERS, StageConstraint
from illusion.solvers.condensed import MPCPolicy, condense

#: Set-ups of the ``riccati`` solver kept for reuse (a sweep or a study builds the same
#: C-OPT(k, N) for every case): at most this many, the least recently used dropped first.
RICCATI_MEMO_SIZE = 32
_RICCATI_MEMO: OrderedDict[bytes, Any] = OrderedDict()
_RICCATI_LOCK = threading.Lock()


def _riccati(A, B, Q, R, horizon: int, constraint: StageConstraint | None):
    """A cold :class:`~illusion.solvers.fastmpc.RiccatiMPC` of this problem. Its set-up (the
    condensed blocks, the choice of step, the certificate's data: milliseconds) depends only
    on the problem's numbers, so it is made once per problem and each caller gets
    :meth:`~illusion.solvers.fastmpc.RiccatiMPC.fresh` copy with its own warm start."""
    from illusion.solvers.fastmpc import RiccatiMPC

    parts = [np.asarray(A, dtype=float), np.asarray(B, dtype=float)]
    parts += [np.asarray(Q, dtype=float), np.asarray(R, dtype=float)]
    if constraint is not None:
        parts += [
            np.asarray(getattr(constraint, f), dtype=float) for f in ("F", "G", "lower", "upper")
        ]
    key = repr((int(horizon), constraint is None, [(p.shape, p.tobytes()) for p in parts]))
    key = key.encode()
    with _RICCATI_LOCK:
        proto = _RICCATI_MEMO.get(key)
        if proto is not None:
            _RICCATI_MEMO.move_to_end(key)
    if proto is None:
        proto = RiccatiMPC(A, B, Q, R, horizon, constraint)
        with _RICCATI_LOCK:
            _RICCATI_MEMO[key] = proto
            while len(_RICCATI_MEMO) > RICCATI_MEMO_SIZE:
                _RICCATI_MEMO.popitem(last=False)
    return proto.fresh()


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
        return _riccati(A, B, Q, R, horizon, constraint)
    return MPCPolicy(A, B, Q, R, horizon, constraint, solver="daqp" if solver == "auto" else solver)
