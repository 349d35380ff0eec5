"""Plausibility gates: the set a receiver's next I-state must lie in, from ONE definition.

A gated receiver (eq. ITF_advanced) keeps the preimage of what it measures only where its
motion model says it can be. Every gate here is an affine box in the receiver's own terms:

    lower <= (iota_k - iota_{k-1}) - m u^r_{k-1} <= upper                  (G)

with ``m = 0`` for the paper's advanced receiver (the box ``iota_{k-1} + Theta``) and ``m = 1``
for the motion-aware one (``iota_{k-1} + u^r_{k-1} + Theta``). From (G) alone a gate answers
the three questions asked of it:

* :meth:`Gate.box`: the box ``(low, high)`` of the plane where ``iota_k`` may lie (the ITF's
  membership test and the figures);
* :meth:`Gate.contains`: membership of an I-state of the family (:mod:`illusion.istate`);
* :meth:`Gate.linear_form`: (G) itself as data, ``(step, action, lower, upper)``, which a
  producer turns into a constraint in its own coordinates (``illusion.producers.model``).

Receivers never import producers: the gate speaks only of I-states and the receiver's own
actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.errors import InputError
from illusion.istate import IState
from illusion.world.sensing import EPS, ROUNDOFF_STEPS

__all__ = ["GATE_RTOL", "BoxGate", "Gate", "GateForm", "IntersectionGate", "NoGate", "gate_slack"]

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
class GateForm:
    """(G) as data: ``lower <= step_map (iota_k - iota_{k-1}) + action_map u^r_{k-1} <= upper``.

    Attributes
    ----------
    step_map : (m, 2) array
    action_map : (m, 2) array
    lower, upper : (m,) arrays
    """

    step_map: np.ndarray
    action_map: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


class Gate:
    """A plausibility gate. Subclasses define (G); :class:`NoGate` is the simple receiver's."""

    #: How the figures and reasons name it.
    label: str = "no gate"

    def box(
        self, istate_prev: np.ndarray | None, action_prev: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``(low, high)``, ``(2,)`` arrays each: where ``iota_k`` may lie; ``None``: anywhere."""
        return None

    def linear_form(self) -> GateForm | None:
        """(G) as :class:`GateForm`, or ``None`` for no constraint."""
        return None

    def contains(
        self,
        istate: IState,
        istate_prev: np.ndarray | None,
        action_prev: np.ndarray | None,
        error_bound: float = 0.0,
    ) -> bool:
        """``iota_k`` lies in the gate (to :func:`gate_slack`). An empty I-state never does;
        a set or a Gaussian belief does when its point estimate does (the box is convex and
        the estimate is the point the receiver acts on)."""
        if istate.is_empty:
            return False
        bounds = None if istate_prev is None else self.box(istate_prev, action_prev)
        if bounds is None:
            return True
        low, high = bounds
        slack = gate_slack(low, high, error_bound)
        for xi, lo, hi in zip(istate.estimate.tolist(), low.tolist(), high.tolist(), strict=True):
            if xi < lo - slack or xi > hi + slack:
                return False
        return True


class NoGate(Gate):
    """The simple receiver's: every preimage is accepted (eq. ITF_simple_rec)."""


def _theta(disturbance: object) -> np.ndarray:
    """``Theta`` as a read-only ``(2, 2)`` array ``[[min_1, max_1], [min_2, max_2]]``."""
    theta = None if disturbance is None else np.array(disturbance, dtype=float)
    if theta is None:
        raise InputError("disturbance", "a gated receiver needs Theta, [[min, max], [min, max]]")
    if theta.shape != (2, 2) or not np.all(np.isfinite(theta)):
        raise InputError("disturbance", "expected [[min, max], [min, max]] of finite numbers")
    if np.any(theta[:, 0] > theta[:, 1]):
        raise InputError("disturbance", "Theta needs min <= max on each axis")
    theta.setflags(write=False)
    return theta


@dataclass(frozen=True)
class BoxGate(Gate):
    """(G) with ``[lower, upper] = Theta`` and motion weight ``m``.

    Parameters
    ----------
    disturbance : (2, 2) array
        ``Theta = [[min_1, max_1], [min_2, max_2]]``.
    motion : float
        ``m``: 0 centres the box on ``iota_{k-1}`` (eq. ITF_advanced as written), 1 on
        ``iota_{k-1} + u^r_{k-1}`` (the motion-aware reading, ``docs/paper-notes.md`` item 2).
    """

    disturbance: np.ndarray
    motion: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "disturbance", _theta(self.disturbance))
        if self.motion not in (0.0, 1.0):
            raise InputError("motion", f"expected 0 or 1, got {self.motion!r}")

    @property
    def label(self) -> str:  # type: ignore[override]
        return "iota_(k-1) + u^r_(k-1) + Theta" if self.motion else "iota_(k-1) + Theta"

    @property
    def theta_min(self) -> np.ndarray:
        return self.disturbance[:, 0]

    @property
    def theta_max(self) -> np.ndarray:
        return self.disturbance[:, 1]

    def centre(self, istate_prev: np.ndarray, action_prev: np.ndarray | None) -> np.ndarray:
        """``iota_{k-1} + m u^r_{k-1}``: where the receiver's motion model puts it."""
        if self.motion and action_prev is not None:
            return istate_prev + action_prev
        return istate_prev

    def box(self, istate_prev, action_prev):
        """``centre + Theta`` as ``(low, high)``: (G) solved for ``iota_k``."""
        if istate_prev is None:
            return None
        centre = self.centre(istate_prev, action_prev)
        return centre + self.theta_min, centre + self.theta_max

    def linear_form(self) -> GateForm:
        """(G): ``step_map = I``, ``action_map = -m I``, ``[lower, upper] = Theta``."""
        action_map = np.zeros((2, 2))
        if self.motion:
            action_map -= self.motion * np.eye(2)
        return GateForm(
            step_map=np.eye(2),
            action_map=action_map,
            lower=self.theta_min.copy(),
            upper=self.theta_max.copy(),
        )


@dataclass(frozen=True)
class IntersectionGate(Gate):
    """Several gates at once: the intersection of their boxes, their forms stacked.

    Parameters
    ----------
    gates : tuple of Gate
    """

    gates: tuple[Gate, ...]

    @property
    def label(self) -> str:  # type: ignore[override]
        return " cap ".join(g.label for g in self.gates)

    def box(self, istate_prev, action_prev):
        boxes = [b for g in self.gates if (b := g.box(istate_prev, action_prev)) is not None]
        if not boxes:
            return None
        low = np.max([b[0] for b in boxes], axis=0)
        high = np.min([b[1] for b in boxes], axis=0)
        return low, high

    def linear_form(self) -> GateForm | None:
        forms = [f for g in self.gates if (f := g.linear_form()) is not None]
        if not forms:
            return None
        return GateForm(
            step_map=np.vstack([f.step_map for f in forms]),
            action_map=np.vstack([f.action_map for f in forms]),
            lower=np.concatenate([f.lower for f in forms]),
            upper=np.concatenate([f.upper for f in forms]),
        )
