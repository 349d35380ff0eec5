"""Transmitter limits (``[producer] limits``) and the MPC producer that keeps them.

Real transmitters have a power range and a slew rate. In units of the towers' TRUE
calibration ``s_c`` (``[world] calibration``) the limits are, per tower ``i`` and stage ``k``::

    min s_c^(i) <= s_k^(i) <= max s_c^(i),        |s_(k+1)^(i) - s_k^(i)| <= rate s_c^(i),

checked by one rule, :meth:`TransmitterLimits.violation`, wherever they are checked (the
producer before it transmits, :attr:`illusion.run.Run.limits_respected` after the run).

The intensity that makes the receiver, truly at ``omega``, hold the I-state ``iota`` is eq.
(Istate_to_intensity) under the world's law ``W`` and the receiver's model ``R`` (its law and
calibration): ``s^(i) = W.source_for_reading(R.reading^(i)(iota), ||omega - t^(i)||^2)``. In
the producer's state ``z = (omega^r - x_G^p, e = x_G^r - iota)`` of eq. (lin_model) the limits
are non-convex (annuli around the towers in I-state space). :class:`LimitedMPC` solves
C-OPT(k, N) under the receiver's gate and the limits by sequential convexification: ``s`` is
linearised about the predicted plan (:class:`IntensityModel`, analytic gradient), the limit
rows are added to the condensed QP, it is solved and linearised again; the intensity it would
actually send is then checked through the physics, and violated first-stage rows are backed
off until it is within the limits. No intensity outside the limits is ever returned: when none
is found the stage raises :class:`~illusion.errors.InfeasibleError` naming the tower and the
limit, and the run ends ``infeasible``.

Limits that leave the towers no range (``max - min`` or ``rate`` below
:data:`MIN_LIMIT_WIDTH`) are refused to the producer that plans within them
(:func:`check_freedom`): such towers cannot be steered, they send their calibration. A row of
a linearised QP whose two sides are closer than its back-end can tell apart is an equality
(:func:`solve_rows`), never handed to the back-end as two inequalities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.producers.model import StageConstraint
from illusion.producers.observation import Observation
from illusion.producers.producer import Estimate, Producer
from illusion.receivers import Receiver

__all__ = [
    "MIN_LIMIT_WIDTH",
    "IntensityModel",
    "LimitedMPC",
    "TransmitterLimits",
    "check_freedom",
    "check_limits",
    "check_receiver",
    "solve_rows",
]

#: The producer aims this far (relative to ``s_c``) inside every limit, so that round-off in
#: any reasonable re-check (``|s' - s| <= rate s_c`` against ``s' <= s + rate s_c``) agrees.
MARGIN_RTOL = 1e-9

#: The narrowest range a limit may leave, in units of ``s_c``: ``max - min`` and ``rate`` at
#: least this. The producer aims :data:`MARGIN_RTOL` inside every limit and the QP back-ends
#: certify a row to ``FEASIBILITY_RTOL = 1e-9`` of its terms (:mod:`illusion.solvers.qp`; the
#: intensities are of order ``s_c``): a range of 1e-6 ``s_c`` is a thousand times both. A
#: narrower one is no freedom the producer could use: with ``min = max`` (or a rate far
#: below round-off, ``1e-300``) the towers send exactly their calibration, as the honest
#: producer (``policy = "none"``) does.
MIN_LIMIT_WIDTH = 1e-6

#: A row ``lower <= c x <= upper`` of a linearised QP whose width ``upper - lower`` is at most
#: this fraction of its terms (``|c| |x| + |bound|``, at the linearisation point) is an
#: equality at its midpoint (:func:`solve_rows`): ten times the back-ends' certification
#: tolerance ``FEASIBILITY_RTOL = 1e-9``, below which they cannot tell its two sides apart,
#: and a set of such rows on fewer variables than rows (three towers' intensities at stage 1,
#: fixed by the two coordinates of ``u_k``) is degenerate to them (DAQP: exit flag -6).
NARROW_RTOL = 1e-8

#: Linearise-and-solve rounds per stage (sequential convexification), and first-stage
#: back-offs after them when the physics still finds a limit broken.
SCP_ROUNDS = 6
BACKOFF_ROUNDS = 8

#: The last resort's grid over the gate's box (per axis), and how many of its points the
#: physics is asked about.
RESTORE_GRID = 401
RESTORE_TRIES = 8

#: The plan has converged when its first action (the one applied) moves by at most this
#: between rounds, relative to the plan's largest action (the rounds converge linearly, by
#: a factor of about 0.1 to 0.3 on the paper's scenes).
CONVERGED_RTOL = 1e-7


def check_limits(low: Any, high: Any, rate: Any) -> None:
    """``0 <= min <= 1 <= max`` (the towers start at ``s_c``), ``rate > 0``, all finite, and at
    least one limit given. Any such limits can be checked (:meth:`TransmitterLimits.violation`);
    a producer that plans within them needs room too (:func:`check_freedom`).

    Raises
    ------
    InputError
        At ``min``, ``max`` or ``rate``.
    """
    for key, value in (("min", low), ("max", high), ("rate", rate)):
        if value is None:
            continue
        if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)
        ):
            raise InputError(key, f"must be a number, got {value!r}")
        if not np.isfinite(value):
            raise InputError(key, f"must be finite, got {float(value)}")
    low = 0.0 if low is None else float(low)
    if not 0.0 <= low <= 1.0:
        raise InputError("min", f"must be in [0, 1] (the towers start at s_c), got {low:g}")
    if high is not None and not float(high) >= 1.0:
        raise InputError("max", f"must be at least 1 (the towers start at s_c), got {high:g}")
    if rate is not None and not float(rate) > 0.0:
        raise InputError("rate", f"must be positive, got {rate:g}")
    if low == 0.0 and high is None and rate is None:
        raise InputError("", "give at least one of min > 0, max or rate")


def check_freedom(low: Any, high: Any, rate: Any) -> None:
    """Limits a producer can steer within: ``max - min`` and ``rate`` at least
    :data:`MIN_LIMIT_WIDTH` (in ``s_c``; the rounding of the numbers as written, a few ulps of
    ``max``, is forgiven: ``max = 1.000001`` over ``min = 1`` is 1e-6 wide).

    Raises
    ------
    InputError
        At ``max`` or ``rate``, with the bound and why.
    """
    room = (
        f"at least {MIN_LIMIT_WIDTH:g} x s_c: the producer keeps {MARGIN_RTOL:g} x s_c inside "
        f"every limit, and its QP resolves a row to 1e-9 of its terms"
    )
    low = 0.0 if low is None else float(low)
    if high is not None:
        width = float(high) - low
        if width < MIN_LIMIT_WIDTH - 4.0 * math.ulp(max(1.0, float(high))):
            raise InputError(
                "max",
                f"max - min = {width:g} leaves the towers no range to steer with ({room}); "
                "towers that always send their calibration are policy = 'none'",
            )
    if rate is not None and float(rate) < MIN_LIMIT_WIDTH * (1.0 - 4.0 * np.finfo(float).eps):
        raise InputError(
            "rate",
            f"{float(rate):g} x s_c per stage leaves the towers no change to steer with "
            f"({room}); towers that always send their calibration are policy = 'none'",
        )


def _limit_fields(table: Any, steer: bool = False) -> tuple[Any, Any, Any]:
    """``(min, max, rate)`` of ``producer.limits`` (a mapping or the validated table),
    checked (:func:`check_limits`; with ``steer``, :func:`check_freedom` too; an error at
    ``limits.max``)."""
    if isinstance(table, dict):
        get = table.get
    elif table is not None and all(hasattr(table, k) for k in ("min", "max", "rate")):
        get = lambda key: getattr(table, key)  # noqa: E731
    else:
        raise InputError("limits", f"expected a table {{min, max, rate}}, got {table!r}")
    low, high, rate = get("min"), get("max"), get("rate")
    try:
        check_limits(low, high, rate)
        if steer:
            check_freedom(low, high, rate)
    except InputError as exc:
        raise exc.within("limits") from None
    return low, high, rate


@dataclass(frozen=True)
class TransmitterLimits:
    """``[producer] limits`` in absolute units: ``min``, ``max`` and ``rate`` times ``s_c``.

    Attributes
    ----------
    min : float
        Lowest source, times ``s_c`` (0: none).
    max : float or None
        Highest source, times ``s_c`` (None: unbounded).
    rate : float or None
        Largest change per stage, times ``s_c`` (None: any).
    calibration : (n_towers,) array
        The towers' true calibration ``s_c``.
    """

    min: float
    max: float | None
    rate: float | None
    calibration: np.ndarray

    @classmethod
    def from_table(cls, table: Any, calibration: Any) -> TransmitterLimits:
        """From ``producer.limits`` (a mapping or the validated table) and ``s_c``.

        Raises
        ------
        InputError
            At ``limits.min``, ``limits.max`` or ``limits.rate`` (:func:`check_limits`).
        """
        low, high, rate = _limit_fields(table)
        c = np.array(calibration, dtype=float)
        c.setflags(write=False)
        return cls(
            0.0 if low is None else float(low),
            None if high is None else float(high),
            None if rate is None else float(rate),
            c,
        )

    def bounds(self, s_prev: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``, ``(n_towers,)`` arrays each: the intensities allowed after ``s_prev``
        (``None``: the first stage, no rate), ``lo = max(min s_c, s_prev - rate s_c)``,
        ``hi = min(max s_c, s_prev + rate s_c)``."""
        c = self.calibration
        lo = self.min * c
        hi = np.full_like(c, np.inf) if self.max is None else self.max * c
        if self.rate is not None and s_prev is not None:
            s_prev = np.asarray(s_prev, dtype=float)
            lo = np.maximum(lo, s_prev - self.rate * c)
            hi = np.minimum(hi, s_prev + self.rate * c)
        return lo, hi

    def violation(self, s_prev: np.ndarray | None, s_next: np.ndarray) -> float:
        """The exact check: the largest excess of ``s_next`` over :meth:`bounds` of ``s_prev``,
        relative to ``s_c`` (0.0 when every limit is kept; NaN counts as broken)."""
        lo, hi = self.bounds(s_prev)
        s = np.asarray(s_next, dtype=float)
        excess = np.maximum(lo - s, s - hi) / self.calibration
        if np.any(np.isnan(excess)):
            return float("inf")
        return float(max(np.max(excess, initial=0.0), 0.0))

    def respected(self, intensities: np.ndarray) -> bool:
        """Whether every row of ``intensities`` (``(stages, n_towers)``, a run's record)
        keeps the limits after the row before it (the first: ``min`` and ``max`` only)."""
        rows = np.asarray(intensities, dtype=float)
        prev = None
        for s in rows:
            if self.violation(prev, s) > 0.0:
                return False
            prev = s
        return True

    def why(self, s_prev: np.ndarray | None, s_next: np.ndarray) -> str:
        """The worst broken limit, naming the tower (1-based) and the limit, in ``s_c``; a
        value that is not finite is named as such (it breaks no limit by a number)."""
        s_next = np.asarray(s_next, dtype=float)
        bad = np.flatnonzero(~np.isfinite(s_next))
        if bad.size:
            i = int(bad[0])
            return f"tower {i + 1} would transmit {float(s_next[i])} (not a finite intensity)"
        c = self.calibration
        s = np.asarray(s_next, dtype=float) / c
        worst = ("", -np.inf)
        for i, v in enumerate(s.tolist()):
            candidates = [(f"min {self.min:g}", self.min - v)]
            if self.max is not None:
                candidates.append((f"max {self.max:g}", v - self.max))
            if self.rate is not None and s_prev is not None:
                step = v - float(s_prev[i]) / c[i]
                candidates.append(
                    (f"rate {self.rate:g} (a step of {step:+.6g})", abs(step) - self.rate)
                )
            for limit, excess in candidates:
                if excess > worst[1]:
                    worst = (
                        f"tower {i + 1} would transmit {v:.6g} s_c, beyond its {limit}",
                        excess,
                    )
        return worst[0]


@dataclass(frozen=True)
class IntensityModel:
    """Eq. (Istate_to_intensity) as a function of the producer state, and its gradient.

    ``s^(i)(z) = W.source_for_reading(R.reading^(i)(iota), ||omega - t^(i)||^2)`` with
    ``omega = z[:2] + x_G^p`` and ``iota = x_G^r - z[2:]``; every law is linear in the source,
    ``source_for_reading(r, d2) = r / W(1, d2)``, so with ``a = W(1, d_t^2)``, ``r =
    R(s_c^r, d_b^2)``:

        ds/d omega = -r W'(1, d_t^2) / a^2 * 2 (omega - t),
        ds/d iota  =  R'(s_c^r, d_b^2) / a * 2 (iota - t)      (``'`` = ``slope``, d/d(d^2)).

    Attributes
    ----------
    towers : (n_towers, 2) array
    calibration : (n_towers,) array
        The receiver's calibration ``s_c^r`` (its model of the readings).
    receiver_law, world_law : SignalLaw
    producer_goal, receiver_goal : (2,) arrays
    """

    towers: np.ndarray
    calibration: np.ndarray
    receiver_law: Any
    world_law: Any
    producer_goal: np.ndarray
    receiver_goal: np.ndarray

    def intensity(self, Z: np.ndarray) -> np.ndarray:
        """``s(z)`` for each row of ``Z`` (``(M, 4)``) -> ``(M, n_towers)``."""
        return self.gradient(Z)[0]

    def gradient(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``s(z)`` and ``ds/dz`` for each row of ``Z`` (``(M, 4)``): ``(M, n_towers)`` and
        ``(M, n_towers, 4)`` arrays."""
        Z = np.asarray(Z, dtype=float)
        omega = Z[:, None, :2] + self.producer_goal  # (M, 1, 2)
        iota = self.receiver_goal - Z[:, None, 2:]
        dt = omega - self.towers  # (M, n, 2)
        db = iota - self.towers
        d2t = np.sum(dt * dt, axis=2)
        d2b = np.sum(db * db, axis=2)
        ones = np.ones_like(d2t)
        a = self.world_law.intensity(ones, d2t)
        r = self.receiver_law.intensity(self.calibration, d2b)
        s = self.world_law.source_for_reading(r, d2t)
        ds_dd2t = -r * self.world_law.slope(ones, d2t) / (a * a)
        ds_dd2b = self.receiver_law.slope(self.calibration, d2b) / a
        J = np.concatenate([2.0 * ds_dd2t[..., None] * dt, -2.0 * ds_dd2b[..., None] * db], axis=2)
        return s, J


class LimitedMPC(Producer):
    """C-OPT(k, N) under the receiver's gate and the transmitter limits (module docstring).

    Parameters
    ----------
    receiver : Receiver
        One of the paper's receivers (point I-states, eq. Istate_to_intensity).
    plain : callable
        The plain MPC policy (without the limits): ``solve(z) -> (N + 1, 2)`` for the
        regulator (Algorithm 1), or ``None`` with a ``reference`` (then the plain plan is this
        class's own QP without the limit rows).
    A, B, Q, R, horizon :
        Eq. (lin_model_AB) and (C-OPT).
    constraint : StageConstraint or None
        The receiver's gate in the producer's coordinates.
    limits : LimitsTable or mapping
        ``producer.limits``; scaled by the towers' true calibration, read off the universe at
        stage 1 (the towers transmit ``s_c`` then) or set by :meth:`know_calibration`.
    goal : (2,) array
        ``x_G^p`` (with a reference, its last point).
    solver : str
        A condensed QP back-end: ``"daqp"``, ``"osqp"`` or ``"cvxopt"``.
    reference : (n, 2) array or None
        ``producer.reference``: a path for the true position (:mod:`illusion.producers.tracking`).
    """

    def __init__(
        self,
        receiver: Receiver,
        plain: Any,
        A: np.ndarray,
        B: np.ndarray,
        Q: np.ndarray,
        R: np.ndarray,
        horizon: int,
        constraint: StageConstraint | None,
        limits: Any,
        goal: np.ndarray,
        solver: str,
        reference: np.ndarray | None = None,
    ) -> None:
        from illusion.solvers.condensed import CondensedRows, condense

        super().__init__(receiver, plain, goal)
        _limit_fields(limits, steer=True)  # refused now, not at stage 1
        self.table = limits
        self.limits: TransmitterLimits | None = None  # known once s_c is (stage 1)
        self.qp = CondensedRows(np.asarray(A), np.asarray(B), Q, R, horizon)
        Phi, Gamma = condense(np.asarray(A, dtype=float), np.asarray(B, dtype=float), horizon)
        steps, n = self.qp.steps, np.asarray(A).shape[0]
        self._Phi = Phi.reshape(steps + 1, n, n)  # z_j = Phi_j z_k + Gamma_j U, j = 0 .. N+1
        self._Gamma = Gamma.reshape(steps + 1, n, -1)
        self.solver = solver
        self.reference = reference
        self.receiver_gain = float(receiver.gain)
        self.constraint = constraint
        if constraint is None:
            self._Cg, self._Eg = np.zeros((0, 2 * steps)), np.zeros((0, n))
            self._lower = self._upper = np.zeros(0)
        else:
            self._Cg, self._Eg = self.qp.rows(constraint.F, constraint.G)
            self._lower = np.tile(constraint.lower, steps)
            self._upper = np.tile(constraint.upper, steps)
        finite = np.abs(np.concatenate([self._lower, self._upper]))
        finite = finite[np.isfinite(finite) & (finite > 0)]
        #: The gate's length (its largest finite bound), the scale of the limit rows.
        self._length = float(finite.max()) if finite.size else 1.0
        self._gate_qp = None  # the plain tracking QP (rows fixed), made on first use
        self._previous: np.ndarray | None = None  # the last stage's plan, (N + 1, 2)
        self._now: tuple[Estimate, np.ndarray] | None = None
        self._last_sent: np.ndarray | None = None
        #: Stages at which the limits changed the plain plan (for the record and tests).
        self.limited_stages: list[int] = []

    def know_calibration(self, calibration: np.ndarray) -> None:
        """Scale the limits by the towers' true calibration ``s_c``, ``(n_towers,)``."""
        self.limits = TransmitterLimits.from_table(self.table, calibration)

    def model(self) -> IntensityModel:
        """Eq. (Istate_to_intensity) in the producer's state, by the laws the producer knows."""
        sensor = self.receiver.sensor
        return IntensityModel(
            sensor.towers,
            sensor.calibration,
            sensor.law,
            self.world_law or sensor.law,
            self.goal,
            self.receiver.goal,
        )

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`~illusion.producers.producer.Producer.act` with the plan kept within the limits;
        the intensities it returns are checked once more by :meth:`TransmitterLimits.violation`."""
        if stage == 1:  # a new run: the towers transmit their true calibration s_c now
            self._previous, self.limited_stages = None, []
            seen = observation.intensity
            self.know_calibration(self.receiver.sensor.calibration if seen is None else seen)
        elif self.limits is None:  # not started by the loop: the calibration it knows
            self.know_calibration(self.receiver.sensor.calibration)
        if observation.intensity is not None:
            s_now = np.asarray(observation.intensity, dtype=float)
        elif self._last_sent is not None:  # it knows what it sent
            s_now = self._last_sent
        else:
            s_now = self.limits.calibration
        self._now = (self.estimate(observation), s_now)
        u_p, s_next = super().act(observation, stage)
        if not np.all(np.isfinite(s_next)):  # no limit is kept or broken by such a number
            raise NumericalError(
                f"the planned intensities are not finite: {np.asarray(s_next).tolist()}"
            )
        if not self.limits.violation(s_now, s_next) == 0.0:  # never sent: a bug if reached
            raise InfeasibleError(self.limits.why(s_now, s_next))
        self._last_sent = np.asarray(s_next, dtype=float)
        return u_p, s_next

    def decide(self, z: np.ndarray, stage: int) -> np.ndarray:
        """``u^p_k``: the first action of the plan within the limits (:meth:`plan`)."""
        est, s_now = self._now
        return self.plan(z, stage, est, s_now)[0]

    # --- the stage's problem ----------------------------------------------------------------

    def _linear_term(self, z: np.ndarray, stage: int) -> np.ndarray:
        if self.reference is None:
            return self.qp.linear_term(z)
        from illusion.producers.tracking import references

        steps = self.qp.steps
        Z, U = references(self.reference, self.receiver_gain, self.goal, stage, steps + 1)
        return self.qp.linear_term(z, Z[1:], U[:steps])

    def _plain(self, z: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The plan of C-OPT(k, N) under the gate alone, ``(N + 1, 2)``."""
        if self.reference is None:
            return np.asarray(self.policy.solve(z), dtype=float).reshape(-1, 2)
        if self._gate_qp is None:
            from illusion.solvers.qp import make_qp_solver

            self._gate_qp = make_qp_solver(self.solver, self.qp.H, self._Cg)
        offset = self._Eg @ z
        return self._gate_qp.solve(f, self._lower - offset, self._upper - offset).reshape(-1, 2)

    def _states(self, z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``z_(k+j)``, ``j = 0 .. N + 1``, of the plan ``U``: ``(N + 2, 4)``."""
        return self._Phi @ z + self._Gamma @ U.ravel()

    def _within(self, z: np.ndarray, U: np.ndarray, s_now: np.ndarray) -> bool:
        """Whether the whole plan's predicted intensities keep the limits (exact check)."""
        S = self.model().intensity(self._states(z, U)[1:])
        prev = s_now
        for s in S:
            if self.limits.violation(prev, s) > 0.0:
                return False
            prev = s
        return True

    def plan(self, z: np.ndarray, stage: int, est: Estimate, s_now: np.ndarray) -> np.ndarray:
        """The plan ``(u_k .. u_(k+N))``, ``(N + 1, 2)``, whose first action makes the towers
        send intensities within the limits (checked through the physics).

        The plain plan when its predicted intensities keep the limits over the horizon (then
        the run is the plain MPC's); otherwise sequential convexification about the last
        stage's plan shifted, then about the plain plan, with the limits over the horizon,
        else on the first stage only; as a last resort a grid over the gate's box
        (``_restored``).

        Raises
        ------
        InfeasibleError
            No action within the gate keeps the limits, naming the tower and the limit.
        """
        z = np.asarray(z, dtype=float)
        f = self._linear_term(z, stage)
        plain = self._plain(z, f)
        if self._within(z, plain, s_now) and self._sent_within(plain[0], est, s_now):
            self._previous = plain
            return plain
        self.limited_stages.append(stage)
        starts = [plain]
        if self._previous is not None:
            starts.insert(0, np.vstack([self._previous[1:], np.zeros((1, 2))]))
        failed: list[str] = []  # back-ends that failed numerically on a linearised QP
        for horizon_rows in (True, False):
            for start in starts:
                try:
                    U = self._convexified(z, f, start, est, s_now, horizon_rows)
                except InfeasibleError:
                    continue
                except NumericalError as exc:  # a borderline linearisation: try the next
                    failed.append(str(exc))
                    continue
                self._previous = U
                return U
        U = self._restored(z, est, s_now, plain)
        if U is not None:
            self._previous = U
            return U
        if failed:
            raise NumericalError(
                "transmitter limits: no plan found, and a linearised QP failed ("
                + "; ".join(failed)
                + ")"
            )
        raise InfeasibleError(self._why_infeasible(z, f, est, s_now))

    def _restored(self, z, est, s_now, plain) -> np.ndarray | None:
        """The last resort when every linearisation failed: the first actions of a
        :data:`RESTORE_GRID` grid over the gate's box at stage ``k`` (``v = F z_k + G u_k``,
        ``G`` invertible), judged by the model and then by the physics; the one nearest the
        plain plan's first action, the plain plan's tail after it. ``None`` when none keeps
        the limits (or the gate is not such a box)."""
        constraint = self.constraint
        if constraint is None or constraint.G.shape != (2, 2):
            return None
        G = constraint.G
        if not np.linalg.cond(G) < 1e12 or not np.all(np.isfinite(constraint.lower)):
            return None
        if not np.all(np.isfinite(constraint.upper)):
            return None
        width = constraint.upper - constraint.lower
        t = np.linspace(0.0, 1.0, RESTORE_GRID)
        inset = 1e-9 * width  # inside the box by more than the round-off of G^-1
        a = constraint.lower[0] + inset[0] + t * (width[0] - 2 * inset[0])
        b = constraint.lower[1] + inset[1] + t * (width[1] - 2 * inset[1])
        V = np.stack(np.meshgrid(a, b, indexing="ij"), axis=-1).reshape(-1, 2)
        u = np.linalg.solve(G, (V - constraint.F @ z).T).T
        Z1 = self._Phi[1] @ z + u @ self._Gamma[1][:, :2].T
        S = self.model().intensity(Z1)
        lo, hi = self.limits.bounds(s_now)
        margin = MARGIN_RTOL * self.limits.calibration
        ok = np.all((S >= lo + margin) & (S <= hi - margin), axis=1)
        order = np.argsort(np.sum((u - plain[0]) ** 2, axis=1))
        for i in order[ok[order]][:RESTORE_TRIES]:
            if self._sent_within(u[i], est, s_now):
                return np.vstack([u[i], plain[1:]])
        return None

    def _sent(self, u: np.ndarray, est: Estimate) -> np.ndarray:
        """What the towers would send for ``u^p_k = u``: the very map :meth:`act` uses."""
        return self.intensities(est.istate + u, est)

    def _sent_within(self, u: np.ndarray, est: Estimate, s_now: np.ndarray) -> bool:
        return self.limits.violation(s_now, self._sent(u, est)) == 0.0

    def _convexified(self, z, f, start, est, s_now, horizon_rows: bool) -> np.ndarray:
        """Sequential convexification from the plan ``start``; the last plan whose first
        action the physics finds within the limits. InfeasibleError when the linearised
        problem is, or when the back-offs find no such action."""
        c = self.limits.calibration
        backoff = np.zeros((2, c.shape[0]))  # extra tightening of stage 1's (lo, hi), in s
        plan, found = start, None
        for _ in range(SCP_ROUNDS + BACKOFF_ROUNDS):
            U = self._solve_linearised(z, f, plan, s_now, backoff, horizon_rows)
            s1 = self._sent(U[0], est)
            lo, hi = self.limits.bounds(s_now)
            moved = float(np.max(np.abs(U[0] - plan[0])))
            size = float(np.max(np.abs(U)))
            if self.limits.violation(s_now, s1) == 0.0:
                found = U
                if moved <= CONVERGED_RTOL * size:
                    break
            else:  # the linearisation was off at stage 1: back off by what the physics says
                margin = MARGIN_RTOL * c
                backoff[0] += np.where(s1 < lo + margin, lo + 2 * margin - s1, 0.0)
                backoff[1] += np.where(s1 > hi - margin, s1 - hi + 2 * margin, 0.0)
            plan = U
        if found is None:
            raise InfeasibleError(self.limits.why(s_now, s1))
        return found

    def _solve_linearised(self, z, f, plan, s_now, backoff, horizon_rows: bool) -> np.ndarray:
        """C-OPT(k, N) with the gate and the limits linearised about ``plan``
        (:meth:`linearised_rows`), solved by :func:`solve_rows` (rows too narrow for the
        back-end are equalities): the plan ``(N + 1, 2)``."""
        C, lower, upper = self.linearised_rows(z, plan, s_now, backoff, horizon_rows)
        return solve_rows(self.solver, self.qp.H, f, C, lower, upper, plan.ravel()).reshape(-1, 2)

    def linearised_rows(
        self,
        z: np.ndarray,
        plan: np.ndarray,
        s_now: np.ndarray,
        backoff: np.ndarray | None = None,
        horizon_rows: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows ``lower <= C U <= upper`` of C-OPT(k, N) at ``z`` with the gate and the
        limits linearised about ``plan`` (``(N + 1, 2)``): ``lo <= s_j + L_j (U - plan) <= hi``
        (``L_j = ds/dz Gamma_j``) for stage 1 (level and rate against the current intensity
        ``s_now``, tightened by ``backoff`` ``(2, n_towers)``) and, with ``horizon_rows``, for
        the stages 2 .. N + 1 (levels, and rates between successive stages). Each limit row
        aims :data:`MARGIN_RTOL` inside its limit, or at its midpoint when it is narrower.
        Rows that no action moves are dropped (InfeasibleError if one is broken).

        Returns
        -------
        C : (m, 2 (N + 1)) array
        lower, upper : (m,) arrays
        """
        if self.limits is None:
            self.know_calibration(self.receiver.sensor.calibration)
        lim, c = self.limits, self.limits.calibration
        margin = MARGIN_RTOL * c
        S, J = self.model().gradient(self._states(z, plan)[1:])  # (N+1, n), (N+1, n, 4)
        L = np.einsum("jtn,jnc->jtc", J, self._Gamma[1:])  # (N+1, n, nU)
        const = S - L @ plan.ravel()  # s_j(U) ~ const_j + L_j U
        if backoff is None:
            backoff = np.zeros((2, c.shape[0]))
        lo1, hi1 = lim.bounds(s_now)
        half = 0.5 * (hi1 - lo1)
        rows = [L[0] / c[:, None]]
        lows = [(lo1 + np.minimum(margin, half) + backoff[0] - const[0]) / c]
        highs = [(hi1 - np.minimum(margin, half) - backoff[1] - const[0]) / c]
        if horizon_rows:  # each aims inside by the margin, or at its midpoint if narrower
            level_lo, level_hi = lim.bounds(None)
            inset = np.minimum(margin, 0.5 * (level_hi - level_lo))
            level_lo, level_hi = level_lo + inset, level_hi - inset
            for j in range(1, L.shape[0]):
                rows.append(L[j] / c[:, None])
                lows.append((level_lo - const[j]) / c)
                highs.append((level_hi - const[j]) / c)
                if lim.rate is not None:
                    rows.append((L[j] - L[j - 1]) / c[:, None])
                    step = const[j] - const[j - 1]
                    reach = lim.rate * c - np.minimum(margin, lim.rate * c)
                    lows.append((-reach - step) / c)
                    highs.append((reach - step) / c)
        # The limit rows are in units of s_c (dimensionless); times the gate's own length
        # they weigh like the gate's rows in the back-end's tolerances (relative to the
        # largest bound), whatever the scene's scale.
        ell = self._length
        C = np.vstack([self._Cg, *(ell * r for r in rows)])
        offset = self._Eg @ z
        lower = np.concatenate([self._lower - offset, *(ell * b for b in lows)])
        upper = np.concatenate([self._upper - offset, *(ell * b for b in highs)])
        keep = np.isfinite(lower) | np.isfinite(upper)
        norms = np.linalg.norm(C, axis=1)
        moves = norms > 1e-12 * np.max(norms, initial=0.0)
        if np.any(~moves & keep & ((lower > 0) | (upper < 0))):
            raise InfeasibleError("a linearised limit that no action moves is broken")
        keep &= moves
        return C[keep], lower[keep], upper[keep]

    def _why_infeasible(self, z, f, est, s_now) -> str:
        """Name the tower and the limit: the first tower whose stage-1 limit alone (linearised
        about the plain plan), with the gate, leaves no action; else the physics' verdict on
        the plain plan's first action."""
        from illusion.solvers.qp import make_qp_solver

        lim, c = self.limits, self.limits.calibration
        plain = self._plain(z, f)
        S, J = self.model().gradient(self._states(z, plain)[1:2])
        L = J[0] @ self._Gamma[1]
        const = S[0] - L @ plain.ravel()
        lo1, hi1 = lim.bounds(s_now)
        offset = self._Eg @ z
        for i in range(c.shape[0]):
            for side, bound in (("at least", lo1[i]), ("at most", hi1[i])):
                if not np.isfinite(bound) or (side == "at least" and bound <= 0.0):
                    continue
                row = self._length * (bound - const[i]) / c[i]
                C = np.vstack([self._Cg, self._length * L[i : i + 1] / c[i]])
                lower = np.concatenate(
                    [self._lower - offset, [row if side == "at least" else -np.inf]]
                )
                upper = np.concatenate(
                    [self._upper - offset, [row if side == "at most" else np.inf]]
                )
                try:
                    make_qp_solver(self.solver, self.qp.H, C).solve(f, lower, upper)
                except InfeasibleError:
                    limit = "min" if side == "at least" else "max"
                    if lim.rate is not None and bound != (
                        lim.min * c[i] if limit == "min" else (lim.max or np.inf) * c[i]
                    ):
                        limit = "rate"
                    return (
                        f"transmitter limits: no action within the receiver's gate keeps tower "
                        f"{i + 1} {side} {bound / c[i]:.6g} s_c (its {limit} limit; it sends "
                        f"{s_now[i] / c[i]:.6g} s_c now)"
                    )
        verdict = (
            lim.why(s_now, self._sent(plain[0], est))
            if not self._sent_within(plain[0], est, s_now)
            else "it keeps them, but no plan found from it does"
        )
        return (
            "transmitter limits: no action within the receiver's gate keeps every tower within "
            f"its limits together (each alone could be); the plain plan's first action: {verdict}"
        )


def solve_rows(
    solver: str,
    H: np.ndarray,
    f: np.ndarray,
    C: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x_ref: np.ndarray,
) -> np.ndarray:
    """Minimiser ``x (n,)`` of ``1/2 x'Hx + f'x`` s.t. ``lower <= C x <= upper`` (``C (m,
    n)``), its (near-)equality rows recognised before the back-end ``solver`` sees them.

    A row whose width ``upper - lower`` is at most :data:`NARROW_RTOL` of its terms
    ``|C_i| |x_ref| + max(|lower_i|, |upper_i|)`` (``x_ref``: the linearisation point) is the
    equality ``C_i x = (lower_i + upper_i) / 2``; a row crossed by more is infeasible. The
    equalities ``C_E x = b_E`` are solved first (SVD; rank to ``1e3 eps`` of the largest
    singular value): if they are inconsistent beyond :data:`NARROW_RTOL` of their terms (at
    ``x_ref`` or at their least-squares point ``x_p``) the problem is infeasible; else
    ``x = x_p + N w`` over their null space ``N`` and the QP in ``w`` (``N'HN``, the other
    rows) goes to the back-end; with no null space left, ``x_p`` itself, if it keeps the
    other rows (to :data:`NARROW_RTOL` of their terms).

    Raises
    ------
    InfeasibleError
        The rows have no common point (crossed, inconsistent equalities, or the back-end's
        verdict on the rest).
    NumericalError
        From the back-end.
    """
    from illusion.solvers.qp import make_qp_solver

    H, f, C = np.asarray(H, float), np.asarray(f, float), np.asarray(C, float)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    n = H.shape[0]
    bound = np.maximum(
        np.where(np.isfinite(lower), np.abs(lower), 0.0),
        np.where(np.isfinite(upper), np.abs(upper), 0.0),
    )
    terms = np.abs(C) @ np.abs(np.asarray(x_ref, float).reshape(n)) + bound
    tol = NARROW_RTOL * terms
    width = upper - lower
    crossed = np.flatnonzero(width < -tol)
    if crossed.size:
        raise InfeasibleError(f"linearised rows {crossed.tolist()} cross (lower > upper)")
    narrow = width <= tol
    if not narrow.any():
        return make_qp_solver(solver, H, C).solve(f, lower, upper)
    CE, bE = C[narrow], 0.5 * (lower[narrow] + upper[narrow])
    U, sv, Vt = np.linalg.svd(CE)
    rank = int(np.sum(sv > 1e3 * np.finfo(float).eps * sv.max(initial=0.0)))
    x_p = Vt[:rank].T @ ((U[:, :rank].T @ bE) / sv[:rank])
    tol = np.maximum(tol, NARROW_RTOL * (np.abs(C) @ np.abs(x_p) + bound))  # terms there too
    off = np.abs(CE @ x_p - bE) - tol[narrow]
    if np.any(off > 0.0):
        rows = np.flatnonzero(narrow)[off > 0.0].tolist()
        raise InfeasibleError(
            f"linearised rows {rows} leave no room (width <= {NARROW_RTOL:g} of their terms) "
            "and contradict each other"
        )
    rest = ~narrow
    CI, lo, hi = C[rest], lower[rest], upper[rest]
    N = Vt[rank:].T  # (n, n - rank), orthonormal
    if N.shape[1] == 0:
        at = CI @ x_p
        if np.any(at < lo - tol[rest]) or np.any(at > hi + tol[rest]):
            raise InfeasibleError("the rows that leave no room fix x, and it breaks another")
        return x_p
    CIN, lo, hi = CI @ N, lo - CI @ x_p, hi - CI @ x_p
    # A row the null space cannot move is kept or broken at x_p already.
    norms = np.linalg.norm(CIN, axis=1)
    still = norms <= 1e-12 * np.max(np.linalg.norm(CI, axis=1), initial=0.0)
    if np.any(still & ((lo > tol[rest]) | (hi < -tol[rest]))):
        raise InfeasibleError("the rows that leave no room fix a direction another row breaks")
    qp = make_qp_solver(solver, N.T @ H @ N, CIN[~still])
    w = qp.solve(N.T @ (H @ x_p + f), lo[~still], hi[~still])
    return x_p + N @ w


def check_receiver(receiver: Any) -> None:
    """Limits are planned through eq. (Istate_to_intensity): a receiver with its own
    intensity map (a filter) is refused at ``limits``."""
    own = getattr(type(receiver), "intensity_for", Receiver.intensity_for)
    if own is not Receiver.intensity_for:
        raise InputError(
            "limits",
            f"transmitter limits are planned for the paper's receivers (point I-states); "
            f"the {getattr(receiver, 'model', type(receiver).__name__)!r} receiver has its own "
            "intensity map",
        )
