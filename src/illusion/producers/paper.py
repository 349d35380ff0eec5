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


class TrackingProducer(Producer):
    """A producer whose policy depends on the stage: ``u^p_k = policy(z_k, k)`` (a reference
    to track, :mod:`illusion.producers.tracking`)."""

    def decide(self, z: np.ndarray, stage: int) -> np.ndarray:
        return np.asarray(self.policy(z, stage), dtype=float)


def build_lqr(section: Any, receiver: Any) -> Producer:
    """``pi^p(z) = -K_p z`` from the DARE of ``(A, B, Q, R)`` (eq. cost_func); with a
    ``reference``, the LQR about the path with feed-forward."""
    from illusion.producers.lqr import LQRPolicy  # SciPy loads on first use, not at check

    A, B = producer_model(receiver.gain)
    lqr = LQRPolicy(A, B, section.Q, section.R)
    if getattr(section, "reference", None) is None:
        return Producer(receiver, lqr, np.array(section.goal))
    from illusion.producers.tracking import LQRTracking

    goal = np.array(section.reference[-1], dtype=float)
    policy = LQRTracking(lqr.gain, section.reference, receiver.gain, goal)
    return TrackingProducer(receiver, policy, goal)


def build_mpc(section: Any, receiver: Any) -> Producer:
    """C-OPT(k, N) under the receiver's gate, receding horizon (Algorithm 1); with a
    ``reference``, about the path over the horizon (a condensed QP)."""
    from illusion.producers.mpc import make_mpc_policy  # the solvers load on first use too

    A, B = producer_model(receiver.gain)
    constraint = stage_constraint(receiver.gate.linear_form(), receiver.gain)
    if getattr(section, "limits", None) is not None:
        return _mpc_limited(section, receiver, A, B, constraint)
    if getattr(section, "reference", None) is not None:
        return _mpc_tracking(section, receiver, A, B, constraint)
    policy = make_mpc_policy(
        A, B, section.Q, section.R, section.horizon, constraint, section.solver
    )
    return Producer(receiver, policy, np.array(section.goal))


def _mpc_tracking(section: Any, receiver: Any, A, B, constraint) -> Producer:
    from illusion.errors import InputError
    from illusion.producers.model import weight_pair
    from illusion.producers.tracking import MPCTracking

    if section.solver == "riccati":
        raise InputError(
            "solver", "tracking a reference uses a condensed QP: 'auto', 'daqp', 'osqp', 'cvxopt'"
        )
    Q, R = weight_pair(section.Q, section.R)
    goal = np.array(section.reference[-1], dtype=float)
    solver = "daqp" if section.solver == "auto" else section.solver
    policy = MPCTracking(
        A, B, Q, R, section.horizon, constraint, section.reference, receiver.gain, goal, solver
    )
    return TrackingProducer(receiver, policy, goal)


def _mpc_limited(section: Any, receiver: Any, A, B, constraint) -> Producer:
    """C-OPT(k, N) under the gate and the transmitter limits, sequentially convexified
    (:class:`~illusion.producers.limits.LimitedMPC`); with or without a ``reference``."""
    from illusion.errors import InputError
    from illusion.producers.limits import LimitedMPC, check_receiver
    from illusion.producers.model import weight_pair
    from illusion.producers.mpc import make_mpc_policy
    from illusion.producers.tracking import check_reference

    if section.solver == "riccati":
        raise InputError(
            "solver",
            "transmitter limits add rows to a condensed QP: 'auto', 'daqp', 'osqp', 'cvxopt'",
        )
    check_receiver(receiver)
    Q, R = weight_pair(section.Q, section.R)
    solver = "daqp" if section.solver == "auto" else section.solver
    reference = getattr(section, "reference", None)
    if reference is None:
        goal = np.array(section.goal, dtype=float)
        plain = make_mpc_policy(
            A, B, section.Q, section.R, section.horizon, constraint, section.solver
        )
    else:
        reference = check_reference(reference)
        goal = np.array(reference[-1], dtype=float)
        plain = None
    return LimitedMPC(
        receiver,
        plain,
        A,
        B,
        Q,
        R,
        section.horizon,
        constraint,
        section.limits,
        goal,
        solver,
        reference,
    )


register(
    "producer",
    "lqr",
    build_lqr,
    uses=("reference",),
    summary="LQR: pi^p = -K_p z (the DARE)",
)
register(
    "producer",
    "mpc",
    build_mpc,
    uses=("horizon", "solver", "reference"),
    summary="MPC: C-OPT(k, N) under the receiver's gate, receding horizon",
)
