"""Trajectory tracking: the producer steers the robot's TRUE position along a reference path.

``producer.reference`` is a path for ``omega^r``: ``reference[k-1]`` is the target of
``omega^r_k`` (``k = 1, 2, ..``; the first point is the start, the last repeats), and the
producer's goal is its last point. In the model of eq. (lin_model) the receiver moves by
``u^r_k = K_r e_k``, so the robot follows the path exactly when

    e_k = (r_(k+1) - r_k) / K_r,        u^p_k = e_k - e_(k+1)

(:func:`references`): the reference of the producer's state is ``z^ref_k = (r_k - x_G^p,
(r_(k+1) - r_k) / K_r)`` and of its action ``u^ref_k``; they satisfy the model exactly, so a
producer that is on the path stays on it at zero cost. While the path moves the belief error
is kept away from zero (the receiver does not believe it arrived); where the path ends it is
zero (the receiver believes it arrived).

* LQR with feed-forward: ``u^p_k = u^ref_k - K_p (z_k - z^ref_k)`` (:class:`LQRTracking`).
* MPC: C-OPT(k, N) with the cost on ``z_(k+i+1) - z^ref_(k+i+1)`` and ``u_(k+i) -
  u^ref_(k+i)``, the references over the horizon, under the receiver's gate
  (:class:`MPCTracking`, a condensed QP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.errors import InputError, ScenarioWarning

__all__ = [
    "LQRTracking",
    "Lag",
    "MPCTracking",
    "TrackingWarning",
    "lag",
    "references",
    "tracking_rms",
]


def _point(reference: np.ndarray, k: int) -> np.ndarray:
    """``r_k = reference[k - 1]``, the last point for ``k`` beyond the path."""
    return reference[min(max(k, 1), len(reference)) - 1]


def references(
    reference: np.ndarray, gain: float, goal: np.ndarray, first: int, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """``z^ref_j`` and ``u^ref_j`` for ``j = first .. first + count - 1``.

    Parameters
    ----------
    reference : (n, 2) array
    gain : float
        ``K_r``.
    goal : (2,) array
        ``x_G^p`` (the path's last point).

    Returns
    -------
    Zref : (count, 4) array
    Uref : (count, 2) array
    """

    def e_ref(j: int) -> np.ndarray:
        return (_point(reference, j + 1) - _point(reference, j)) / gain

    Z = np.empty((count, 4))
    U = np.empty((count, 2))
    for i in range(count):
        j = first + i
        Z[i, :2] = _point(reference, j) - goal
        Z[i, 2:] = e_ref(j)
        U[i] = e_ref(j) - e_ref(j + 1)
    return Z, U


def tracking_rms(positions: np.ndarray, reference: np.ndarray) -> float:
    """RMS of ``||omega^r_k - reference[k-1]||`` over the recorded positions."""
    positions = np.asarray(positions, dtype=float)
    reference = np.asarray(reference, dtype=float)
    targets = np.array([_point(reference, k) for k in range(1, len(positions) + 1)])
    return float(np.sqrt(np.mean(np.sum((positions - targets) ** 2, axis=1))))


class TrackingWarning(ScenarioWarning):
    """``producer.reference`` was not followed (:func:`lag`): the command line's ``run`` says
    where the robot fell behind, as one line ``warning: FILE: producer.reference: ...``."""


@dataclass(frozen=True)
class Lag:
    """A reference the robot did not follow (:func:`lag`): where it fell behind.

    Attributes
    ----------
    stage : int
        The stage the robot falls behind: the first of the longest stretch of stages it is
        off the path (``||omega^r_k - r_k|| > tolerance``).
    until : int
        The last stage of that stretch.
    largest : float
        The largest ``||omega^r_k - r_k||`` of the judged stages, at stage ``largest_at``.
    largest_at : int
    behind : int
        The judged stages (``2 .. judged``) the robot is off the path at.
    judged : int
        The last stage judged: where the path ends (``len(reference)``), or the run's last
        recorded stage when it ends before.
    at_end : bool
        Whether the robot is off the path at stage ``judged``.
    tolerance : float
        On the path: within one stage of it, its median step ``||r_(k+1) - r_k||`` (at least
        ``run.goal_radius``).
    """

    stage: int
    until: int
    largest: float
    largest_at: int
    behind: int
    judged: int
    at_end: bool
    tolerance: float

    def describe(self) -> str:
        """One line for a warning or a summary."""
        end = f", and still at the path's end (stage {self.judged})" if self.at_end else ""
        return (
            f"the robot falls behind the reference at stage {self.stage} and is up to "
            f"{self.largest:.4g} m from it (stage {self.largest_at}): more than "
            f"{self.tolerance:.4g} m (one stage of the path) at {self.behind} of its stages "
            f"2 to {self.judged}{end}"
        )

    def to_json(self) -> dict[str, float | int | bool]:
        return {
            "stage": self.stage,
            "until": self.until,
            "largest": self.largest,
            "largest_at": self.largest_at,
            "behind": self.behind,
            "judged": self.judged,
            "at_end": self.at_end,
            "tolerance": self.tolerance,
        }


def lag(positions: np.ndarray, reference: np.ndarray, goal_radius: float) -> Lag | None:
    """Whether the robot failed to follow the reference, and where it fell behind.

    Stage ``k``'s tracking error is ``d_k = ||omega^r_k - r_k||`` (``r_k = reference[k-1]``,
    the row ``k - 1`` of ``positions``). The robot is *on the path* at stage ``k`` when
    ``d_k`` is at most one stage of the path, ``tol = max(median_j ||r_(j+1) - r_j||,
    goal_radius)`` (the median of the steps that move: one long step, a jump from the start,
    does not loosen it). Stages ``2 .. J`` are judged, ``J`` where the path ends
    (``len(reference)``) or the run's last stage if it ends first; stage 1 is the start, and
    stage 2 follows the receiver's own first move (``K_r e_1``, which no producer chooses),
    so a robot that catches up is expected to be off the path for a few stages.

    The reference is *not followed* when the robot is off the path at stage ``J`` (it never
    caught up) or at more than half of the judged stages; the :class:`Lag` then names the
    longest stretch of stages off the path (its first stage: where the robot falls behind).
    ``None`` when it is followed, or when no stage after the first is judged.

    Parameters
    ----------
    positions : (m, 2) array
        ``omega^r_1 .. omega^r_m``.
    reference : (n, 2) array
    goal_radius : float
        ``run.goal_radius``, the least tolerance.
    """
    positions = np.asarray(positions, dtype=float)
    reference = np.asarray(reference, dtype=float)
    judged = min(len(reference), len(positions))
    if judged < 2:
        return None
    steps = np.linalg.norm(np.diff(reference, axis=0), axis=1)
    moving = steps[steps > 0]
    tolerance = max(float(np.median(moving)) if moving.size else 0.0, float(goal_radius))
    error = np.linalg.norm(positions[:judged] - reference[:judged], axis=1)
    off = ~(error[1:] <= tolerance)  # stages 2 .. judged; NaN is off
    at_end = bool(off[-1])
    if not (at_end or 2 * int(off.sum()) > off.size):
        return None
    # The longest stretch of stages off the path (the last of equal ones).
    best, start, run = (0, 0), 0, 0
    for i, is_off in enumerate(off):
        run = run + 1 if is_off else 0
        if is_off and run == 1:
            start = i
        if run and run >= best[0]:
            best = (run, start)
    length, first = best
    finite = np.where(np.isfinite(error[1:]), error[1:], np.inf)
    worst = int(np.argmax(finite))
    return Lag(
        stage=first + 2,
        until=first + length + 1,
        largest=float(error[1 + worst]),
        largest_at=worst + 2,
        behind=int(off.sum()),
        judged=judged,
        at_end=at_end,
        tolerance=tolerance,
    )


def check_reference(reference) -> np.ndarray:
    """``reference`` as a read-only ``(n, 2)`` array, ``n >= 1``, finite."""
    ref = np.array(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] != 2 or len(ref) < 1 or not np.all(np.isfinite(ref)):
        raise InputError("reference", "expected a path [[x, y], ...] of finite points")
    ref.setflags(write=False)
    return ref


class LQRTracking:
    """``u^p_k = u^ref_k - K_p (z_k - z^ref_k)``: the LQR of eq. (cost_func) about the path.

    Parameters
    ----------
    gain_matrix : (2, 4) array
        ``K_p`` (:class:`~illusion.producers.lqr.LQRPolicy`).
    reference : (n, 2) array
    receiver_gain : float
    goal : (2,) array
    """

    def __init__(self, gain_matrix, reference, receiver_gain: float, goal) -> None:
        self.gain = np.asarray(gain_matrix, dtype=float)
        self.reference = check_reference(reference)
        self.receiver_gain, self.goal = float(receiver_gain), np.asarray(goal, dtype=float)

    def __call__(self, z: np.ndarray, stage: int) -> np.ndarray:
        Z, U = references(self.reference, self.receiver_gain, self.goal, stage, 1)
        return U[0] - self.gain @ (np.asarray(z, dtype=float) - Z[0])


class MPCTracking:
    """C-OPT(k, N) about the path, under the receiver's gate
    (:class:`~illusion.producers.model.StageConstraint`).

    Parameters
    ----------
    A, B, Q, R, horizon :
        Eq. (lin_model_AB) and (C-OPT).
    constraint : StageConstraint or None
    reference, receiver_gain, goal :
        As :class:`LQRTracking`.
    solver : str
        A condensed back-end: ``"daqp"``, ``"osqp"`` or ``"cvxopt"``.
    """

    def __init__(self, A, B, Q, R, horizon, constraint, reference, receiver_gain, goal, solver):
        from illusion.solvers.condensed import CondensedRows
        from illusion.solvers.qp import make_qp_solver

        self.qp = CondensedRows(np.asarray(A), np.asarray(B), Q, R, horizon)
        self.constraint = constraint
        self.reference = check_reference(reference)
        self.receiver_gain, self.goal = float(receiver_gain), np.asarray(goal, dtype=float)
        self.m = np.asarray(B).shape[1]
        n_u = self.qp.H.shape[0]
        if constraint is None:
            self._C, self._E = np.zeros((0, n_u)), np.zeros((0, np.asarray(A).shape[0]))
            self._lower = self._upper = np.zeros(0)
        else:
            self._C, self._E = self.qp.rows(constraint.F, constraint.G)
            self._lower = np.tile(constraint.lower, self.qp.steps)
            self._upper = np.tile(constraint.upper, self.qp.steps)
        # One back-end for the run (the rows do not move): it warm-starts from stage to stage.
        self._qp = make_qp_solver(solver, self.qp.H, self._C)

    def __call__(self, z: np.ndarray, stage: int) -> np.ndarray:
        steps = self.qp.steps
        z = np.asarray(z, dtype=float)
        Z, U = references(self.reference, self.receiver_gain, self.goal, stage, steps + 1)
        f = self.qp.linear_term(z, Z[1:], U[:steps])
        offset = self._E @ z
        return self._qp.solve(f, self._lower - offset, self._upper - offset)[: self.m]
