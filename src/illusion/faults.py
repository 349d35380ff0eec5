"""The tests a stage of the closed loop makes before it goes on (README.md, "Numerical
safeguards"): a state, a measurement, an I-state or an action that is not finite or leaves
the coordinate bound (:data:`illusion.world.sensing.MAX_COORDINATE`), a fix whose round-off
exceeds :data:`~illusion.world.sensing.PRECISION_FRACTION` of the run's lengths.

Each returns ``None`` when the stage may go on, else the reason the run ends ``numerical``.
One module for the two loops that make stages: :func:`illusion.loop.simulate` and the
calibration's honest runs (:mod:`illusion.detectors.calibration`, below the loop in the
layers), so that both end a run at the same stage for the same reason.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from illusion.errors import NumericalError
from illusion.istate import EMPTY, Empty, IState, as_istate
from illusion.receivers import BoxGate, Receiver
from illusion.world.sensing import MAX_COORDINATE, PRECISION_FRACTION, Fix

__all__ = [
    "DIVERGENCE_FACTOR",
    "NO_FIX",
    "action_fault",
    "istate_of",
    "measurement_fault",
    "not_finite",
    "position_fault",
    "precision_lost",
    "why_far",
]


def not_finite(what: str, values: np.ndarray, symbol: str) -> str | None:
    """``None`` if every value is finite, else a phrase naming the first bad component."""
    values = np.asarray(values, dtype=float)
    # A sum is finite only if every term is (an overflow of finite terms falls through).
    if math.isfinite(values.sum()):
        return None
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size == 0:
        return None
    i = int(bad[0])
    return f"{what}: not finite, {symbol}[{i}] = {float(values.flat[i])} (of {values.tolist()})"


def action_fault(what: str, u: np.ndarray, symbol: str, istate: np.ndarray) -> str | None:
    """``None`` for a finite ``(2,)`` action that keeps ``istate + u`` within the scene's
    coordinate bound (:data:`illusion.world.sensing.MAX_COORDINATE`), else what is wrong
    with it."""
    if u.shape != (2,):
        return f"{what} has shape {u.shape}, expected (2,)"
    bad = not_finite(what, u, symbol)
    if bad is not None:
        return bad
    target = max(abs(v) for v in (istate + u).tolist())
    if target > MAX_COORDINATE:
        return (
            f"{what} is too large for the scene: {symbol} = {u.tolist()} moves by "
            f"{max(abs(v) for v in u.tolist()):.3g}, to coordinates up to {target:.3g}, beyond "
            f"{MAX_COORDINATE:g} (where squared distances leave float64)"
        )
    return None


def position_fault(position: np.ndarray, k: int) -> str | None:
    """``None`` while the robot's true position ``omega^r_k`` is within the scene's coordinate
    bound (:data:`illusion.world.sensing.MAX_COORDINATE`); the robot can leave it by its own
    motion noise (eq. UTF with ``w``) however its receiver acts, and beyond it squared
    distances leave float64, so no reading is computed there."""
    far = max(abs(v) for v in np.asarray(position, dtype=float).tolist())
    if far <= MAX_COORDINATE:
        return None
    return (
        f"the receiver's true position omega^r at stage {k} is {np.asarray(position).tolist()}, "
        f"beyond the coordinate bound {MAX_COORDINATE:g} (where squared distances leave "
        "float64): its motion noise or the producer took it out of the scene"
    )


#: The placeholder fix of a receiver that models noise (no exact trilateration is made).
NO_FIX = Fix(None, float("inf"), 0.0, "not trilaterated: the receiver models noise")


def measurement_fault(y: Any, shape: tuple[int, ...], k: int) -> str | None:
    """What is wrong with the world's measurement ``y_k`` (a law that gave NaN, say)."""
    y = np.asarray(y, dtype=float)
    if y.shape != shape:
        return f"the measurement y at stage {k} has shape {y.shape}, expected {shape}"
    return not_finite(f"the measurement y at stage {k}", y, "y")


def istate_of(receiver: Any, istate_prev, u_r_prev, y, k: int) -> tuple[IState, str | None]:
    """A custom ITF's answer as an :class:`~illusion.istate.IState`, or what is wrong with it.

    ``None`` is the empty I-state (its reason from the receiver's ``why_empty`` when it has
    one); a ``(2,)`` point must be finite (otherwise the run ends ``numerical``, not
    ``implausible``: a NaN is not an illusion caught).
    """
    try:
        value = receiver.itf(istate_prev, u_r_prev, y)
    except (NumericalError, np.linalg.LinAlgError) as exc:
        return EMPTY, f"the receiver's estimate failed numerically at stage {k}: {exc}"
    if isinstance(value, IState):
        return value, None
    if value is None:
        why = ""
        if hasattr(receiver, "why_empty"):
            prev = None if istate_prev is None else istate_prev.estimate
            why = receiver.why_empty(prev, u_r_prev, y)
        return Empty(why), None
    x = np.asarray(value, dtype=float)
    if x.shape != (2,):
        return (
            EMPTY,
            f"the receiver's I-state iota^r at stage {k} has shape {x.shape}, expected (2,)",
        )
    bad = not_finite(f"the receiver's I-state iota^r at stage {k}", x, "iota^r")
    return (EMPTY, bad) if bad is not None else (as_istate(x), None)


def precision_lost(
    receiver: Receiver,
    istate_prev: np.ndarray | None,
    u_r_prev: np.ndarray | None,
    fix: Fix,
    tolerance: float,
    k: int,
    start: np.ndarray,
    position: np.ndarray,
) -> str | None:
    """Why the receiver's fix is too imprecise for the run's tests, or ``None``.

    Readings whose preimage is more than one point
    (:attr:`~illusion.world.sensing.Fix.undetermined`: a log-distance reading within ``d0``
    whose disc leaves two points or an arc) give the point receiver no I-state to act on. A fix
    float64 does not resolve (:attr:`~illusion.world.sensing.Fix.lost`: a reading
    that underflowed, a distance that overflows, a law that loses every digit) has lost it.
    Otherwise the round-off bound of the trilateration is compared with
    :data:`~illusion.world.sensing.PRECISION_FRACTION` of the termination tolerance and of the
    gate's largest width (when the receiver has a gate). The reason names the law when it amplifies
    round-off (:meth:`~illusion.world.laws.SignalLaw.conditioning`) and says where the I-state and
    the robot (``omega^r``, ``position``) are now against where the run started (``start``): a
    scene placed far from its towers, or a closed loop that carried them away
    (:func:`why_far`).
    """
    undetermined = getattr(fix, "undetermined", None)
    if undetermined is not None:  # plausible, but no point for the receiver's policy
        return f"no point I-state at stage {k}: {undetermined}"
    lost = getattr(fix, "lost", None)
    if lost is not None:
        return f"precision lost at stage {k}: {lost}"
    if fix.point is None:
        return None
    lengths = [("the termination tolerance", float(tolerance))]
    if istate_prev is not None:
        box = receiver.gate.box(istate_prev, u_r_prev)
        if box is not None:
            width = max(h - lo for lo, h in zip(box[0].tolist(), box[1].tolist(), strict=True))
            if width > 0:
                lengths.append(("the gate's width", width))
    for what, length in lengths:
        if not fix.error_bound <= PRECISION_FRACTION * length:  # NaN: lost too
            sensor = receiver.sensor
            law = sensor.law.conditioning()
            return (
                f"precision lost at stage {k}: the trilateration's round-off bound "
                f"{fix.error_bound:.3g} exceeds {PRECISION_FRACTION:g} x {what} {length:g} "
                f"(the towers' layout amplifies round-off {sensor.conditioning:.3g}-fold"
                + (f"; {law}" if law else "")
                + "); "
                + why_far(receiver, fix.point, start, position)
            )
    return None


#: A fix this many times farther from the towers than the start was is a run that carried
#: the scene away (a diverging closed loop), not a scene placed far.
DIVERGENCE_FACTOR = 10.0


def why_far(receiver: Receiver, point: np.ndarray, start: np.ndarray, position: np.ndarray) -> str:
    """Why the fix is far from the towers: the scene was placed far, or the run diverged.

    Distances are to the farthest tower. When the I-state is more than
    :data:`DIVERGENCE_FACTOR` times farther than the start, the run diverged; for a receiver
    whose gate is centred on its own motion (``iota_{k-1} + u^r_{k-1}``) with
    ``|1 - K_r| > 1``, the gate forces ``e_{k+1} = (1 - K_r) e_k + theta``: the receiver's
    own closed loop is unstable and no producer can hold the illusion.
    """
    towers = receiver.sensor.towers
    now = float(np.max(np.linalg.norm(towers - point, axis=1)))
    robot = float(np.max(np.linalg.norm(towers - position, axis=1)))
    first = float(np.max(np.linalg.norm(towers - start, axis=1)))
    where = (
        f"the I-state is {now:.6g} and the robot {robot:.6g} from the farthest tower, "
        f"{first:.6g} at the start"
    )
    if max(now, robot) <= DIVERGENCE_FACTOR * first:
        return f"{where}; bring the scene closer to its towers"
    loop = abs(1.0 - float(receiver.gain))
    gate = getattr(receiver, "gate", None)
    if isinstance(gate, BoxGate) and gate.motion and loop > 1.0:
        return (
            f"{where}: the run diverged. The receiver's own closed loop is unstable: its gate "
            f"is centred on its own motion, which forces e_(k+1) = (1 - K_r) e_k + theta, "
            f"|1 - K_r| = {loop:.3g} > 1 with gain K_r = {float(receiver.gain):g}, so e grows "
            f"{loop:.3g}-fold per stage and the producer cannot hold the illusion; use a gain "
            "in (0, 2)"
        )
    return f"{where}: the run diverged (the closed loop carried the scene away from its towers)"
