"""The paper's producers, registered: ``lqr`` (Sec. LQR) and ``mpc`` (Algorithm 1).

Both are the omniscient :class:`~illusion.producers.producer.Producer` with another policy on
the state ``z`` of eq. (lin_model). The MPC policy's constraints come from the receiver's gate
(:func:`~illusion.producers.model.stage_constraint`: one definition, the receiver's); its
back-end (``solver``) is picked by :func:`~illusion.producers.mpc.make_mpc_policy`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from illusion.producers.model import producer_model, stage_constraint
from illusion.producers.producer import Producer
from illusion.registry import register

__all__ = ["build_lqr", "build_mpc"]


def build_lqr(section: Any, receiver: Any) -> Producer:
    """``pi^p(z) = -K_p z`` from the DARE of ``(A, B, Q, R)`` (eq. cost_func)."""
    from illusion.producers.lqr import LQRPolicy  # SciPy loads on first use, not at check

    A, B = producer_model(receiver.gain)
    return Producer(receiver, LQRPolicy(A, B, section.Q, section.R), np.array(section.goal))


def build_mpc(section: Any, receiver: Any) -> Producer:
    """C-OPT(k, N) under the receiver's gate, receding horizon (Algorithm 1)."""
    from illusion.producers.mpc import make_mpc_policy  # the solvers load on first use too

    A, B = producer_model(receiver.gain)
    constraint = stage_constraint(receiver.gate.linear_form(), receiver.gain)
    policy = make_mpc_policy(
        A, B, section.Q, section.R, section.horizon, constraint, section.solver
    )
    return Producer(receiver, policy, np.array(section.goal))


register("producer", "lqr", build_lqr, summary="LQR: pi^p = -K_p z (the DARE)")
register(
    "producer",
    "mpc",
    build_mpc,
    uses=("horizon", "solver"),
    summary="MPC: C-OPT(k, N) under the receiver's gate, receding horizon",
)
