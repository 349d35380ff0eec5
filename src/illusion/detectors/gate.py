"""The paper's box test as a detector: ``gate`` (deterministic).

The plausibility gate (G) of :mod:`illusion.receivers.gates`,
``iota_k in iota_(k-1) + m u^r_(k-1) + Theta``, read as a test on any receiver with point
estimates: the statistic is how far the stage's point lies outside the box, in units of the
box's largest half-width ``rho = max_i (theta_max,i - theta_min,i) / 2`` (``rho = 1`` for a
box of zero width),

    T_k = (max_i max(low_i - x_i, x_i - high_i) - slack) / rho,

``<= 0`` inside the box and ``> 0`` exactly when the gated receivers' own test
(:meth:`~illusion.receivers.gates.Gate.contains`, with the same
:func:`~illusion.receivers.gates.gate_slack`) says outside. The threshold is 0 and there is no
false-alarm rate: the test is a set membership, not a probability (``false_alarm`` is refused).

The point ``x`` is the I-state's estimate; when the I-state is empty (the advanced receiver
refused the fix, eq. ITF_advanced), it is the stage's trilateration, the preimage the receiver
refused. ``u^r_(k-1)`` is the receiver's policy at the previous estimate (eq.
receiver_policy: what it did). Stage 1 has no previous I-state: nothing to test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from illusion.detectors.base import DETERMINISTIC, OwnFields
from illusion.errors import InputError
from illusion.receivers.gates import BoxGate, gate_slack
from illusion.receivers.paper import previous_point
from illusion.registry import register
from illusion.world.sensing import MAX_COORDINATE

__all__ = ["GateDetector", "GateFields"]


@dataclass(frozen=True)
class GateDetector:
    """The box test ``iota_k in iota_(k-1) + m u^r_(k-1) + Theta`` as a statistic.

    Parameters
    ----------
    name : str
    gate : BoxGate
        ``Theta`` and ``m``.
    receiver : Receiver
        Its ``policy`` (``u^r_(k-1)``) and ``sensor`` (the fix of a refused reading).
    """

    name: str
    gate: BoxGate
    receiver: Any
    kind: ClassVar[str] = "gate"
    threshold: ClassVar[float] = 0.0
    false_alarm: ClassVar[float | None] = None
    calibration: ClassVar[str] = DETERMINISTIC

    @property
    def scale(self) -> float:
        """``rho``, the box's largest half-width (1 for a box of zero width)."""
        rho = 0.5 * float(np.max(self.gate.theta_max - self.gate.theta_min))
        return rho if rho > 0 else 1.0

    def point(self, record: Any) -> tuple[np.ndarray, float] | None:
        """The stage's point and its round-off bound, ``None`` when there is none."""
        istate = record.istate
        if not istate.is_empty:
            bound = getattr(istate, "error_bound", 0.0)
            return np.asarray(istate.estimate, dtype=float), bound if math.isfinite(bound) else 0.0
        fix = self.receiver.sensor.trilaterate(np.asarray(record.measurement, dtype=float))
        if fix.point is None:
            return None
        return fix.point, fix.error_bound

    def statistic(self, record: Any) -> float | None:
        """``T_k`` of the module docstring (``None`` at stage 1 or without a point)."""
        prev = previous_point(record.istate_prev)
        found = None if prev is None else self.point(record)
        if found is None:
            return None
        x, bound = found
        action = self.receiver.policy(prev) if self.gate.motion else None
        low, high = self.gate.box(prev, action)
        excess = max(
            max(lo - xi, xi - hi)
            for xi, lo, hi in zip(x.tolist(), low.tolist(), high.tolist(), strict=True)
        )
        return (excess - gate_slack(low, high, bound)) / self.scale


class GateFields(OwnFields):
    """The ``gate`` detector's own fields (default: the receiver's own gate)."""

    disturbance: list[list[float]] | None = Field(
        default=None, description="Theta, [[min, max], [min, max]]; default: the receiver's"
    )
    motion: Literal[0, 1] | None = Field(
        default=None, description="m: 1 centres the box on iota + u^r; default: the receiver's"
    )

    @field_validator("disturbance")
    @classmethod
    def _box(cls, theta: list[list[float]] | None) -> list[list[float]] | None:
        """The rule of ``receiver.disturbance``: two ``[min, max]`` pairs, every bound within
        the coordinate bound :data:`~illusion.world.sensing.MAX_COORDINATE` (a box of
        ``1e300`` made the stealth producer's QP tolerances meaningless)."""
        if theta is None:
            return theta
        if len(theta) != 2 or any(len(row) != 2 for row in theta):
            raise ValueError("expected [[min, max], [min, max]]")
        for axis, row in enumerate(theta):
            for value in row:
                if not abs(value) <= MAX_COORDINATE:
                    raise ValueError(
                        f"axis {axis}: must be within [-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] "
                        "so that 1 + d^2 and s_c (1 + d^2) stay finite in float64, got "
                        f"{value:g}"
                    )
        return theta  # min <= max: the box's own check (BoxGate), the same line in check and run


def build_gate(section: Any, receiver: Any) -> GateDetector:
    """The box of the section's ``disturbance``/``motion``, else of the receiver's gate."""
    if section.false_alarm is not None:
        raise InputError(
            "false_alarm",
            "the gate is a deterministic test (a box, no probability): it has no false-alarm "
            "rate (leave false_alarm out)",
        )
    options = section.options
    own = receiver.gate if isinstance(getattr(receiver, "gate", None), BoxGate) else None
    theta = options["disturbance"]
    if theta is None:
        theta = own.disturbance if own is not None else getattr(receiver, "disturbance", None)
    if theta is None:
        raise InputError(
            "disturbance",
            f"the {getattr(receiver, 'model', 'receiver')!r} receiver has no gate: give the gate "
            "detector its Theta, disturbance = [[min, max], [min, max]]",
        )
    motion = options["motion"]
    if motion is None:
        motion = own.motion if own is not None else 0
    gate = BoxGate(np.array(theta, dtype=float), float(motion))
    return GateDetector(section.name, gate, receiver)


register(
    "detector",
    "gate",
    build_gate,
    schema=GateFields,
    summary="the paper's box test iota_k in iota_(k-1) + m u^r + Theta (deterministic)",
)
