"""The paper's receivers: simple, advanced (eq. ITF_advanced as written) and motion-aware.

A receiver is the agent ``A^r = (M, I^r, U^r, Y^r, phi^r, pi^r)`` of eq. (receiver_model):
its own sensor model ``h^r`` (:class:`~illusion.world.sensing.CalibratedSensor`, which may
differ from the world's), an ITF ``phi^r`` whose I-state is a value of the family of
:mod:`illusion.istate`, the policy of eq. (receiver_policy) and a plausibility gate
(:mod:`illusion.receivers.gates`). The paper's three differ only in the gate.

To add a receiver: subclass :class:`Receiver` (override :meth:`Receiver.itf_fix` or
:meth:`Receiver.itf`, or give it another :class:`~illusion.receivers.gates.Gate`) and
declare it with :func:`illusion.registry.register` (see the README, "How to add a receiver").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from illusion.errors import InputError, NumericalError
from illusion.istate import Empty, IState, Point
from illusion.receivers.gates import GATE_RTOL, BoxGate, Gate, NoGate, gate_slack
from illusion.registry import register
from illusion.world.sensing import CalibratedSensor, Fix

__all__ = [
    "GATE_RTOL",
    "AdvancedReceiver",
    "MotionAwareReceiver",
    "Receiver",
    "gate_slack",
    "outside_gate",
    "previous_point",
]


def previous_point(istate_prev: IState | np.ndarray | None) -> np.ndarray | None:
    """The point of the previous I-state the gate is centred on (``None`` at the first stage)."""
    if istate_prev is None:
        return None
    if isinstance(istate_prev, IState):
        return istate_prev.estimate
    return np.asarray(istate_prev, dtype=float)


def outside_gate(x: np.ndarray, low: np.ndarray, high: np.ndarray) -> str:
    """Why ``x`` is not in the box ``[low, high]``, with the digits the box's width calls for."""
    excess = float(np.max(np.concatenate([low - x, x - high])))
    width = float(np.max(high - low))
    unit = min(v for v in (width, excess, float("inf")) if v > 0)
    decimals = 6 if not np.isfinite(unit) else int(np.clip(6 - np.floor(np.log10(unit)), 6, 20))

    def num(v: float) -> str:
        text = f"{v:.{decimals}f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text

    point = ", ".join(repr(round(float(v), decimals) + 0.0) for v in x)
    return (
        f"the preimage [{point}] lies outside the gate "
        f"[{num(low[0])}, {num(high[0])}] x [{num(low[1])}, {num(high[1])}]"
    )


@dataclass(frozen=True)
class Receiver:
    """The simple receiver of Sec. (problem_desc): ITF eq. (ITF_simple_rec), no gate.

    Parameters
    ----------
    sensor : CalibratedSensor
        The receiver's own sensor model ``h^r``.
    gain : float
        ``K_r`` of eq. (receiver_policy), finite.
    goal : (2,) array
        ``x_G^r``.
    gate : Gate, optional, keyword only
        The plausibility gate; :class:`~illusion.receivers.gates.NoGate` by default.

    Raises
    ------
    InputError
        At ``goal`` or ``gain`` (the argument's name; a scenario reports ``receiver.goal``).
    """

    sensor: CalibratedSensor
    gain: float
    goal: np.ndarray
    gate: Gate = field(default_factory=NoGate, kw_only=True)

    #: The registered name of the model (``[receiver] model``).
    model: ClassVar[str] = "simple"

    def __post_init__(self) -> None:
        goal = np.array(self.goal, dtype=float)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise InputError("goal", "expected 2 finite numbers")
        if not np.isfinite(self.gain):
            raise InputError("gain", "must be a finite number")
        goal.setflags(write=False)
        object.__setattr__(self, "goal", goal)

    def policy(self, istate: np.ndarray) -> np.ndarray:
        """Eq. (receiver_policy): ``u^r = K_r (x_G^r - iota^r)``, ``(2,)`` array.

        ``istate`` is the point the receiver acts on (:attr:`illusion.istate.IState.estimate`).
        """
        return self.gain * (self.goal - istate)

    def motion(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The intrinsic XTF ``f^r(x, u) = x + u`` (the centre of the motion-aware gate)."""
        return x + u

    def reading_for(self, target: np.ndarray, istate: IState, action: np.ndarray) -> np.ndarray:
        """The reading that gives this receiver the I-state ``target``: ``h^r(target)`` by its
        own sensor model for the paper's receivers (their I-state is the reading's preimage).
        ``(n_towers,) array``."""
        return self.sensor.h(target)

    def intensity_for(
        self, target: np.ndarray, position: np.ndarray, istate: IState, action: np.ndarray
    ) -> np.ndarray:
        """The source intensities that make this receiver, at its true next ``position``
        (having acted ``action`` from ``istate``), hold the I-state ``target``: eq.
        (Istate_to_intensity) for the paper's receivers (the reading of ``target`` by its own
        sensor model). A receiver with memory (a filter) overrides this.

        ``target, position, action : (2,) arrays`` -> ``(n_towers,) array``.
        """
        return self.sensor.intensity_for_istate(target, position)

    def itf(
        self,
        istate_prev: IState | np.ndarray | None,
        action_prev: np.ndarray | None,
        y: np.ndarray,
    ) -> IState:
        """``iota_k = phi^r(iota_{k-1}, y_k)``: the preimage ``(h^r)^{-1}(y_k)`` cut by the gate.

        For the simple receiver eq. (ITF_simple_rec): the preimage alone. ``action_prev`` is
        the receiver's own last action ``u^r_{k-1}`` (it knows what it did). At the first
        stage ``istate_prev`` is ``None`` and no gate applies.

        Parameters
        ----------
        istate_prev : IState, (2,) array or None
        action_prev : (2,) array or None
        y : (n_towers,) array
            The measured intensities.

        Returns
        -------
        IState
            A :class:`~illusion.istate.Point`, or :class:`~illusion.istate.Empty` with the
            reason (the circles do not meet, or the preimage is outside the gate).
        """
        return self.itf_fix(istate_prev, action_prev, self.sensor.trilaterate(y))

    def itf_fix(
        self, istate_prev: IState | np.ndarray | None, action_prev: np.ndarray | None, fix: Fix
    ) -> IState:
        """:meth:`itf` from a trilateration already made (its point and round-off bound).

        The gate test allows :func:`~illusion.receivers.gates.gate_slack`: a point outside the
        box by more than that is outside it for real, not by round-off.

        Raises
        ------
        NumericalError
            The fix says float64 does not resolve the readings, or they do not determine one
            point (:attr:`~illusion.world.sensing.Fix.lost`): that is no empty preimage, so
            it is no illusion caught.
        """
        if fix.lost is not None:
            raise NumericalError(fix.lost)
        if fix.point is None:
            return Empty(fix.why)
        istate = Point(fix.point, fix.error_bound)
        prev = previous_point(istate_prev)
        if prev is None or self.gate.contains(istate, prev, action_prev, fix.error_bound):
            return istate
        low, high = self.gate.box(prev, action_prev)
        return Empty(outside_gate(fix.point, low, high))


@dataclass(frozen=True)
class AdvancedReceiver(Receiver):
    """The advanced receiver of eq. (ITF_advanced), read literally (docs/paper-notes.md item 2).

    ``iota_k = (h^r)^{-1}(y_k) cap {iota_{k-1} + theta | theta in Theta}``: the XTF of eq.
    (XTF_advanced) drops the receiver's own action, so the gate is centred on the last I-state.

    Parameters
    ----------
    disturbance : (2, 2) array
        ``Theta = [theta_min, theta_max]`` as ``[[min_1, max_1], [min_2, max_2]]``.
    """

    disturbance: np.ndarray | None = None
    model: ClassVar[str] = "advanced"
    #: ``m`` of the gate (G): 0 centres it on ``iota_{k-1}``.
    motion_weight: ClassVar[float] = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.gate, NoGate):
            raise InputError(
                "gate",
                f"the {self.model!r} receiver's gate is made from its disturbance Theta; for "
                "another gate use Receiver(sensor, gain, goal, gate=...)",
            )
        gate = BoxGate(self.disturbance, self.motion_weight)
        object.__setattr__(self, "disturbance", gate.disturbance)
        object.__setattr__(self, "gate", gate)

    @property
    def theta_min(self) -> np.ndarray:
        """``theta_min``, ``(2,)`` array (the gate's)."""
        return self.gate.theta_min

    @property
    def theta_max(self) -> np.ndarray:
        """``theta_max``, ``(2,)`` array (the gate's)."""
        return self.gate.theta_max


@dataclass(frozen=True)
class MotionAwareReceiver(AdvancedReceiver):
    """An advanced receiver that centres the gate on its own motion (docs/paper-notes.md item 2).

    ``iota_k = (h^r)^{-1}(y_k) cap {iota_{k-1} + u^r_{k-1} + theta | theta in Theta}``, the
    XTF ``f^r(x, u) = {x + u + theta}`` that eq. (XTF_advanced) would be with ``u`` kept.
    """

    model: ClassVar[str] = "motion-aware"
    motion_weight: ClassVar[float] = 1.0


def _build(cls: type[Receiver]):
    """The registry's builder of a paper receiver from its validated ``[receiver]`` section."""

    def build(section: Any, sensor: CalibratedSensor) -> Receiver:
        kwargs = {} if cls is Receiver else {"disturbance": np.array(section.disturbance)}
        return cls(sensor=sensor, gain=section.gain, goal=np.array(section.goal), **kwargs)

    return build


_THETA = {"disturbance": "Theta, [[min, max], [min, max]]"}
register("receiver", "simple", _build(Receiver), summary="the preimage (eq. ITF_simple_rec)")
register(
    "receiver",
    "advanced",
    _build(AdvancedReceiver),
    uses=("disturbance",),
    requires=_THETA,
    summary="the preimage cut by iota_(k-1) + Theta (eq. ITF_advanced as written)",
)
register(
    "receiver",
    "motion-aware",
    _build(MotionAwareReceiver),
    uses=("disturbance",),
    requires=_THETA,
    summary="the preimage cut by iota_(k-1) + u^r_(k-1) + Theta",
)
