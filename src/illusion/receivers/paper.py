"""Receiver agents: intrinsic models, ITFs, policies and the plausibility gates.

A receiver is the agent ``A^r = (M, I^r, U^r, Y^r, phi^r, pi^r)`` of eq. (receiver_model).
Its I-state is a point of the plane (the singleton ``{x}`` written as ``x``) or the empty set,
written ``None``. Every receiver here shares the sensor model ``h^r`` of eq.
(intensity_calibrated) and the policy of eq. (receiver_policy); they differ in the ITF.

To add a receiver, subclass :class:`Receiver` and override :meth:`Receiver.gate` (the set
the preimage is intersected with) and :meth:`Receiver.stage_constraint` (the same gate as a
linear constraint on the producer's action, which an omniscient producer asks for).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.errors import ScenarioError
from illusion.producers.model import StageConstraint
from illusion.world.sensing import EPS, ROUNDOFF_STEPS, CalibratedSensor, Fix

#: Relative slack of the gate test ``iota in box``, as a fraction of the box's largest width:
#: an action the producer's solver put on the gate's boundary (to its own relative accuracy)
#: must not read as outside it. At the paper's Theta = [-1, 1]^2 it is 1e-8.
GATE_RTOL = 5e-9


def gate_slack(low: np.ndarray, high: np.ndarray, error_bound: float) -> float:
    """How far outside the box ``[low, high]`` a fix may lie and still be inside it.

    ``GATE_RTOL * max(high - low)`` for the producer's solver, plus the fix's round-off bound
    (:attr:`illusion.world.sensing.Fix.error_bound`), plus the rounding of the box's corners
    themselves (``ROUNDOFF_STEPS * eps * max |corner|``). Relative to the data throughout: a
    translation or a change of unit of the whole scene changes no decision.
    """
    lo, hi = low.tolist(), high.tolist()  # a few numbers: Python floats, no array temporaries
    corners = max(abs(v) for v in lo + hi)
    width = max(h - v for v, h in zip(lo, hi, strict=True))
    return GATE_RTOL * width + error_bound + ROUNDOFF_STEPS * EPS * corners


@dataclass(frozen=True)
class Receiver:
    """The simple receiver of Sec. (problem_desc): ITF eq. (ITF_simple_rec).

    Parameters
    ----------
    sensor : CalibratedSensor
        The receiver's own sensor model ``h^r``.
    gain : float
        ``K_r`` of eq. (receiver_policy), non-zero.
    goal : (2,) array
        ``x_G^r``.
    """

    sensor: CalibratedSensor
    gain: float
    goal: np.ndarray

    model = "simple"

    def __post_init__(self) -> None:
        goal = np.array(self.goal, dtype=float)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise ScenarioError("receiver.goal", "expected 2 finite numbers")
        if not np.isfinite(self.gain):
            raise ScenarioError("receiver.gain", "must be a finite number")
        goal.setflags(write=False)
        object.__setattr__(self, "goal", goal)

    def policy(self, istate: np.ndarray) -> np.ndarray:
        """Eq. (receiver_policy): ``u^r = K_r (x_G^r - iota^r)``, ``(2,)`` array."""
        return self.gain * (self.goal - istate)

    def motion(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The intrinsic XTF ``f^r(x, u) = x + u`` (the centre of the advanced XTF's box)."""
        return x + u

    def gate(
        self, istate_prev: np.ndarray | None, action_prev: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Box ``(low, high)`` the next I-state must lie in, or ``None`` for no gate."""
        return None

    def itf(
        self,
        istate_prev: np.ndarray | None,
        action_prev: np.ndarray | None,
        y: np.ndarray,
    ) -> np.ndarray | None:
        """``iota_k = phi^r(iota_{k-1}, y_k)``: the preimage ``(h^r)^{-1}(y_k)`` cut by the gate.

        For the simple receiver eq. (ITF_simple_rec): the preimage alone. ``action_prev`` is
        the receiver's own last action ``u^r_{k-1}`` (it knows what it did). At the first
        stage ``istate_prev`` is ``None`` and no gate applies.

        Returns
        -------
        iota : (2,) array, or None for the empty (implausible) I-state.
        """
        return self.itf_fix(istate_prev, action_prev, self.sensor.trilaterate(y))

    def itf_fix(
        self, istate_prev: np.ndarray | None, action_prev: np.ndarray | None, fix: Fix
    ) -> np.ndarray | None:
        """:meth:`itf` from a trilateration already made (its point and round-off bound).

        The gate test allows :func:`gate_slack`: a point outside the box by more than that is
        outside it for real, not by round-off.
        """
        x = fix.point
        if x is None or istate_prev is None:
            return x
        box = self.gate(istate_prev, action_prev)
        if box is not None:
            low, high = box
            slack = gate_slack(low, high, fix.error_bound)
            for xi, lo, hi in zip(x.tolist(), low.tolist(), high.tolist(), strict=True):
                if xi < lo - slack or xi > hi + slack:
                    return None
        return x

    def stage_constraint(self) -> StageConstraint | None:
        """The gate as ``lower <= F z_i + G u^p_i <= upper`` on the producer (none here)."""
        return None

    def why_empty(
        self,
        istate_prev: np.ndarray | None,
        action_prev: np.ndarray | None,
        y: np.ndarray,
    ) -> str:
        """Which condition of Prop. (circles) or of the gate made :meth:`itf` return empty."""
        fix = self.sensor.trilaterate(y)
        if fix.point is None:
            return fix.why
        low, high = self.gate(istate_prev, action_prev)
        x = fix.point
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


def _theta(disturbance: np.ndarray | None, model: str) -> np.ndarray:
    theta = None if disturbance is None else np.array(disturbance, dtype=float)
    if theta is None:
        raise ScenarioError(
            "receiver.disturbance",
            f"the {model!r} receiver model needs Theta, [[min, max], [min, max]]",
        )
    if theta.shape != (2, 2) or not np.all(np.isfinite(theta)):
        raise ScenarioError(
            "receiver.disturbance", "expected [[min, max], [min, max]] of finite numbers"
        )
    if np.any(theta[:, 0] > theta[:, 1]):
        raise ScenarioError("receiver.disturbance", "Theta needs min <= max on each axis")
    theta.setflags(write=False)
    return theta


@dataclass(frozen=True)
class AdvancedReceiver(Receiver):
    """The advanced receiver of eq. (ITF_advanced), read literally (PAPER-NOTES item 2).

    ``iota_k = (h^r)^{-1}(y_k) cap {iota_{k-1} + theta | theta in Theta}``: the XTF of eq.
    (XTF_advanced) drops the receiver's own action, so the gate is centred on the last I-state.

    Parameters
    ----------
    disturbance : (2, 2) array
        ``Theta = [theta_min, theta_max]`` as ``[[min_1, max_1], [min_2, max_2]]``.
    """

    disturbance: np.ndarray | None = None
    model = "advanced"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "disturbance", _theta(self.disturbance, self.model))

    @property
    def theta_min(self) -> np.ndarray:
        return self.disturbance[:, 0]

    @property
    def theta_max(self) -> np.ndarray:
        return self.disturbance[:, 1]

    def gate_centre(self, istate_prev: np.ndarray, action_prev: np.ndarray | None) -> np.ndarray:
        """Where the receiver's motion model puts it: ``iota_{k-1}`` for eq. (XTF_advanced)."""
        return istate_prev

    def gate(self, istate_prev, action_prev):
        """``iota_{k-1} + Theta`` (eq. ITF_advanced), as ``(low, high)``."""
        centre = self.gate_centre(istate_prev, action_prev)
        return centre + self.theta_min, centre + self.theta_max

    def stage_constraint(self) -> StageConstraint:
        """``theta_min <= u^p_i <= theta_max``: ``iota_{i+1} - iota_i = u^p_i`` must be in Theta."""
        return StageConstraint(
            F=np.zeros((2, 4)),
            G=np.eye(2),
            lower=self.theta_min.copy(),
            upper=self.theta_max.copy(),
        )


@dataclass(frozen=True)
class MotionAwareReceiver(AdvancedReceiver):
    """An advanced receiver that centres the gate on its own motion (PAPER-NOTES item 2).

    ``iota_k = (h^r)^{-1}(y_k) cap {iota_{k-1} + u^r_{k-1} + theta | theta in Theta}``, the
    XTF ``f^r(x, u) = {x + u + theta}`` that eq. (XTF_advanced) would be with ``u`` kept.
    """

    model = "motion-aware"

    def gate_centre(self, istate_prev, action_prev):
        """``f^r(iota_{k-1}, u^r_{k-1}) = iota_{k-1} + u^r_{k-1}``."""
        return self.motion(istate_prev, action_prev)

    def stage_constraint(self) -> StageConstraint:
        """``theta_min <= u^p_i - K_r e_i <= theta_max`` since ``u^r_i = K_r e_i``."""
        F = np.hstack([np.zeros((2, 2)), -self.gain * np.eye(2)])
        return StageConstraint(
            F=F, G=np.eye(2), lower=self.theta_min.copy(), upper=self.theta_max.copy()
        )


RECEIVER_MODELS: dict[str, type[Receiver]] = {
    "simple": Receiver,
    "advanced": AdvancedReceiver,
    "motion-aware": MotionAwareReceiver,
}
