"""Producers beyond the paper: ``none`` (honest towers) and ``stealth``.

``none`` (:class:`HonestProducer`) leaves the towers alone: they transmit their true
calibration every stage, so the receiver sees only the world's own noise. It is what the
detectors' false-alarm rates are measured and calibrated against (``illusion roc``).

``stealth`` (:class:`StealthProducer`) is the receding-horizon producer of Algorithm 1 against
a Kalman receiver (:mod:`illusion.receivers.kalman`) with detectors: it steers the robot to
the producer's goal while every detector's per-stage probability of an alarm stays at most
``alarm_budget`` times its false-alarm rate. Bounding the expected statistic would bound
nothing; the constraint is on the distribution. The producer sends the least-NIS reading that
moves the posterior mean by ``delta = u^p_k - u^r_k`` from the filter's prediction
(:meth:`~illusion.receivers.kalman.KalmanReceiver.reading_from`), realised at the robot's next
position; the robot then moves by its own motion noise ``w`` first, so the receiver's innovation is
``nu = N delta + b + zeta`` with ``zeta ~ N(0, T)``, ``T = R + J W J^T + C_2``
(:class:`PlannedInnovation`: the readings' noise, the motion noise read through the law at the
robot's TRUE position, the law's curvature over it), not ``N(N delta, S)``: the filter expects its
belief's geometry ``H``, and where the readings are precise the difference ``J - H`` of a robot away
from its belief is what it sees. ``nu^T S^-1 nu <= rho |T^-1/2 nu|^2`` with ``rho = lambda_max(S^-1
T)`` (:func:`innovation_inflation`), so ``P(NIS > h) <= P(rho chi2_n(lambda) > h)`` with
``lambda = (N delta + b)^T T^-1 (N delta + b)``; it grows with ``lambda``, so "at most ``b
alpha``" is ``lambda <= lambda_max`` (:func:`noncentrality_budget`): an ellipse in ``delta``,
convex. It is imposed through an inscribed polygon (:data:`POLYGON_SIDES` sides), so the QP's
answer is inside the ellipse; see :func:`stealth_budgets` for each detector kind. Where no
shift fits (``lambda_max`` below what no shift removes, or a gate's box narrower than the
noise's scatter) the honest reading is judged by the same model: sent if it keeps the budget
(the plan is formed again next stage), else the stage is
:class:`~illusion.errors.InfeasibleError` with the numbers, the honest reading's among them
(:meth:`StealthProducer.act`). The model is a bound (``rho`` inflates every direction by the
worst one), so "infeasible" says that no shift the producer can bound keeps the budget, not
that none would.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.producers.model import StageConstraint, producer_model, stage_constraint
from illusion.producers.observation import Observation
from illusion.producers.producer import Producer
from illusion.registry import register

__all__ = [
    "BUDGET_GRID_RTOL",
    "POLYGON_SIDES",
    "HonestProducer",
    "PlannedInnovation",
    "StageBudget",
    "StealthProducer",
    "innovation_inflation",
    "noncentrality_budget",
    "stealth_budgets",
]

#: Sides of the regular polygon inscribed in the circle ``|L^T delta| <= sqrt(lambda_max)``
#: (``M = L L^T``) that stands for the ellipse in the QP: its edges are at
#: ``cos(pi / 16) = 0.981`` of the radius, so the producer forgoes under 4 % of its budget.
POLYGON_SIDES = 16

#: The shift a plan applies may exceed the budget ``lambda_max`` by this fraction of the room
#: ``lambda_max - floor`` (``StealthProducer._check_shift``): the polygon's vertices lie
#: on the ellipse, so a plan at a vertex is there to round-off either side; 1e-6 of the room
#: moves the alarm probability by about as little, relative.
SHIFT_RTOL = 1e-6

#: A plan whose shift leaves the ellipse by at most this fraction of the room (a vertex of
#: the polygon lies on the ellipse; the QP puts it there to the round-off of its working
#: rows, about ``kappa eps`` for an ellipse of aspect ratio ``kappa``: 3.5e-4 at 4.5e12 in
#: testing) has it scaled towards the centre onto the ellipse
#: (``StealthProducer._onto_budget``), which moves it by under 0.05 %; beyond, the stage
#: is a NumericalError.
SHIFT_CLIP_RTOL = 1e-3

#: A ``gate`` detector's box is tightened by this many standard deviations of the honest
#: scatter of the posterior mean (per row: about 0.27 % of stages cross one edge by noise).
GATE_MARGIN_SIGMAS = 3.0


class HonestProducer(Producer):
    """No producer: the towers keep transmitting what they transmit at stage 1 (their true
    calibration, :func:`illusion.config.build.build_world`).

    Its recorded action ``u^p_k`` is the receiver's own motion ``u^r_k`` (an honest world
    moves the belief as the robot moves, up to noise); it has no policy on ``z``.
    """

    def __init__(self, receiver: Any, goal: np.ndarray) -> None:
        super().__init__(receiver, _no_policy, goal)

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """``(u^r_k, omega^t_k)``: nothing is changed."""
        action = observation.action
        if action is None:
            action = np.zeros(2)
        return np.asarray(action, dtype=float), np.array(observation.intensity, dtype=float)


def _no_policy(z: np.ndarray) -> np.ndarray:
    """The honest producer decides nothing (its :meth:`HonestProducer.act` never calls this)."""
    return np.zeros(2)


def build_none(section: Any, receiver: Any) -> HonestProducer:
    """``policy = "none"``: the honest towers."""
    return HonestProducer(receiver, np.array(section.goal))


register("producer", "none", build_none, summary="honest towers: their true calibration")


def noncentrality_budget(
    dof: int, false_alarm: float, alarm_budget: float, inflation: float = 1.0
) -> float:
    """The largest ``lambda`` with ``P(inflation chi2_dof(lambda) > h) <= alarm_budget *
    false_alarm``, ``h = chi2.ppf(1 - false_alarm, dof)`` (the chi-square test's threshold);
    ``inf`` when the budget allows any alarm rate (``alarm_budget * false_alarm >= 1``), ``0``
    when not even ``lambda = 0`` keeps it.

    About 0.327 for 3 degrees of freedom at ``false_alarm = 1e-3``, ``alarm_budget = 2``.
    ``inflation`` bounds a statistic that is not chi-square (:func:`innovation_inflation`).
    It enters only through the threshold ``h / inflation``, which is rounded down to a grid
    :data:`BUDGET_GRID_RTOL` apart before the budget is computed (``_budget_at``, memoised
    on the grid point): a smaller threshold has a larger tail, so the budget returned is the
    exact one of a slightly stricter test (at most 1e-9 lower in ``h``), never above the
    exact one.
    """
    target = alarm_budget * false_alarm
    if target >= 1.0:
        return math.inf
    h = _threshold(false_alarm, dof)  # the detector's own threshold
    if not math.isfinite(h):
        raise InputError("false_alarm", f"{false_alarm!r} is too small for a chi-square tail")
    t = h / float(inflation)
    step = math.log1p(BUDGET_GRID_RTOL)
    k = math.floor(math.log(t) / step)
    if math.exp(k * step) > t:  # the logarithm's rounding: one grid point lower
        k -= 1
    return _budget_at(int(dof), float(target), k)


#: The grid the threshold ``h / inflation`` of :func:`noncentrality_budget` is rounded down to
#: (relative spacing), so that each budget is computed once (``_budget_at``). The
#: stealth producer's ``rho`` moves by more than 1e-6 between stages (74 distinct grid
#: points of 1e-6 in an 81-stage run), so a coarser grid saves no computation, while it
#: loses more budget: 1e-6 of ``h`` cost 1.1e-5 (3 degrees of freedom) to 5.4e-5 (300) of
#: ``lambda``; at 1e-9 the loss, with the inversion's own margin, was at most 1.2e-7 over
#: 300 random cases (1 to 300 degrees of freedom, false-alarm rates 1e-9 to 0.1).
BUDGET_GRID_RTOL = 1e-9


#: From this target on ``_budget_at`` reads the tail as ``1 - cdf``: its absolute
#: round-off (a few ``eps``) is then at most 1e-11 of the target, below the 1e-10 margin the
#: inversion keeps (``1 - cdf`` and ``ncx2.sf`` agreed to 6e-14 at 2e-3); below it, the
#: survival function itself.
TAIL_BY_CDF = 1e-5


@functools.lru_cache(maxsize=256)
def _threshold(false_alarm: float, dof: int) -> float:
    """:func:`~illusion.detectors.base.chi2_threshold`, memoised (its detectors' few values)."""
    from illusion.detectors.base import chi2_threshold

    return chi2_threshold(false_alarm, dof)


@functools.lru_cache(maxsize=4096)
def _budget_at(dof: int, target: float, k: int) -> float:
    """The largest ``lambda`` with ``P(chi2_dof(lambda) > t) <= target`` at the grid point
    ``t = (1 + BUDGET_GRID_RTOL)^k`` (:func:`noncentrality_budget`); ``0`` when ``lambda = 0``
    does not keep it.

    One inversion of the non-central chi-square's distribution function in ``lambda``
    (``scipy.special.chndtrinc``, 3 us; a bisection on ``ncx2.sf`` took 10 to 20 of its 36 us
    calls), checked against the tail (``1 - cdf`` from :data:`TAIL_BY_CDF` on, else
    ``ncx2.sf``, computed apart from ``1 - cdf``) and, where the inversion is off by more
    than 1e-9 of the target (``1 - target`` keeps only ``eps / target`` of it), found by
    bisection (Brent) on that tail instead; either way stepped down until the tail keeps the
    target.
    """
    from scipy.special import chdtrc, chndtr, chndtrinc
    from scipy.stats import ncx2

    t = math.exp(k * math.log1p(BUDGET_GRID_RTOL))
    if float(chdtrc(dof, t)) >= target * (1.0 - 1e-15):  # no room beyond lambda = 0
        return 0.0

    def excess(lam: float) -> float:
        if target >= TAIL_BY_CDF:  # 1 - cdf: 1 us, against ncx2.sf's 36
            return (1.0 - float(chndtr(t, dof, lam))) - target
        return float(ncx2.sf(t, dof, lam)) - target

    # Inverted at a target 1e-10 lower, so that its last digits fall on the kept side.
    lam = float(chndtrinc(t, dof, 1.0 - target * (1.0 - 1e-10)))
    over = excess(lam) if math.isfinite(lam) and lam > 0.0 else math.inf
    if not abs(over) <= 1e-9 * target:
        from scipy.optimize import brentq

        hi = 1.0
        while excess(hi) < 0:  # the tail tends to 1 as lambda grows: this ends
            hi *= 2.0
            if hi > 1e12:
                raise InputError("false_alarm", "no non-centrality reaches the alarm budget")
        lam = float(brentq(excess, 0.0, hi, xtol=1e-14, rtol=1e-12))
        over = excess(lam)
    while over > 0.0 and lam > 0.0:  # the root's last digits: onto the kept side
        lam = max(lam * (1.0 - 1e-9) - 1e-300, 0.0)
        over = excess(lam)
    return lam


@dataclass(frozen=True)
class StageBudget:
    """What the stealth producer may do to one stage's innovation for one detector.

    Attributes
    ----------
    detector : str
        The detector's name.
    noncentrality : float or None
        The largest ``lambda = delta^T M delta`` per stage (``None``: no bound needed).
    why : str
        How it was derived (for the run's record and the README).
    """

    detector: str
    noncentrality: float | None
    why: str


def innovation_inflation(S: Any, T: Any) -> tuple[float, float]:
    """``(rho, tr(S^-1 T))`` for an innovation ``nu ~ N(nu*, T)`` tested as if ``N(0, S)``.

    With ``nu = T^(1/2) (a + zeta)``, ``zeta ~ N(0, I)``, ``a = T^(-1/2) nu*``: ``nu^T S^-1 nu
    <= rho |a + zeta|^2`` with ``rho = lambda_max(S^-1 T)``, and ``|a + zeta|^2`` is
    chi-square with non-centrality ``nu*^T T^-1 nu*``; so ``P(NIS > h) <= P(rho
    chi2_n(nu*^T T^-1 nu*) > h)`` (:func:`noncentrality_budget` with ``inflation = rho``).

    ``S`` and ``T`` are ``(n, n)`` arrays, or two
    :class:`~illusion.receivers.kalman.DiagPlusLowRank` with the same diagonal ``R`` (the
    filter's ``S = R + H P H^T`` and the producer's ``T = R + F F^T``): then, with ``Z`` the
    whitening of ``S`` (``Z^T Z = S^-1``, ``S = R^1/2 (I + U s^2 U^T) R^1/2``), ``Z T Z^T =
    U diag(1 / (1 + s^2)) U^T + (I - U U^T) + G G^T`` with ``G = Z F``. On the orthonormal
    basis ``[U, V]`` (``V`` spanning ``G``'s part off ``U``) that is ``diag(1 / (1 + s^2),
    1, .., 1) + C C^T`` with ``C = [U, V]^T G``, a sum of positive terms (no ``1 - s^2 /
    (1 + s^2)`` left to cancel); off that span it is the identity: ``O(n r^2)``, never ``(n,
    n)``.
    """
    from illusion.receivers.kalman import DiagPlusLowRank

    if (
        isinstance(S, DiagPlusLowRank)
        and isinstance(T, DiagPlusLowRank)
        and np.array_equal(S.var, T.var)
    ):
        n = S.var.shape[0]
        G = S.whiten(T.F)
        A = S.U.T @ G
        off = G - S.U @ A
        off -= S.U @ (S.U.T @ off)  # projected out twice: off U to round-off of itself
        V, sv, _ = np.linalg.svd(off, full_matrices=False)
        keep = sv > 64 * np.finfo(float).eps * max(float(np.linalg.norm(G, 2)), 1e-300)
        V = V[:, keep]
        C = np.vstack([A, V.T @ off])
        damp = 1.0 / (1.0 + S.s * S.s)
        X = np.diag(np.concatenate([damp, np.ones(V.shape[1])])) + C @ C.T
        rho = float(np.linalg.eigvalsh(0.5 * (X + X.T))[-1])
        if n > len(damp) + V.shape[1]:
            rho = max(rho, 1.0)  # the identity off span(U, V)
        return rho, float(np.sum(damp) + (n - len(damp)) + np.sum(G * G))
    from scipy.linalg import eigh

    S, T = np.asarray(S, dtype=float), np.asarray(T, dtype=float)
    rho = float(eigh(T, S, eigvals_only=True)[-1])
    return rho, float(np.trace(np.linalg.solve(S, T)))


@dataclass(frozen=True)
class PlannedInnovation:
    """The receiver's next innovation as the producer predicts it, for a shift ``delta`` of
    the posterior mean from the filter's prediction: ``nu = N delta + b + zeta``, ``zeta ~
    N(0, T)`` (``N delta`` the least-NIS innovation,
    :meth:`~illusion.receivers.kalman.Prediction.shift_map`; ``b`` the readings' mean change
    over the robot's displacement; ``T`` the spread of everything the producer does not
    control), and its non-centrality ``lambda(delta) = (N delta + b)^T
    T^-1 (N delta + b) = |R (delta - centre)|^2 + floor`` (``T^-1/2 N = Q R``, a thin QR).

    Attributes
    ----------
    T : DiagPlusLowRank
        ``(n, n)``, ``R + F F^T``.
    bias : (n,) array
    factor : (2, 2) array
        ``R`` (upper triangular).
    centre : (2,) array
        The shift of least non-centrality.
    floor : float
        ``lambda(centre)``: what no shift removes (the part of ``b`` outside the range of
        ``N``).
    """

    T: Any
    bias: np.ndarray
    factor: np.ndarray
    centre: np.ndarray
    floor: float

    @classmethod
    def of(cls, pred: Any, T: Any, bias: np.ndarray) -> PlannedInnovation:
        """From the filter's prediction, ``T`` and ``b`` (raises as
        :meth:`~illusion.receivers.kalman.Prediction.shift_map`)."""
        A = T.whiten(pred.shift_map())  # T^-1/2 N, (n, 2)
        c = T.whiten(bias)
        Q, factor = np.linalg.qr(A)
        qc = Q.T @ c
        rest = c - Q @ qc
        centre = -np.linalg.solve(factor, qc)
        if not (np.all(np.isfinite(factor)) and np.all(np.isfinite(centre))):
            raise NumericalError("the innovation's non-centrality is not finite (overflow)")
        return cls(T, np.asarray(bias, dtype=float), factor, centre, float(rest @ rest))

    def noncentrality(self, delta: np.ndarray) -> float:
        """``lambda(delta)``."""
        e = self.factor @ (np.asarray(delta, dtype=float) - self.centre)
        return float(e @ e) + self.floor


def stealth_budgets(
    detectors: Sequence[Any],
    n_towers: int,
    alarm_budget: float,
    inflation: tuple[float, float] | None = None,
) -> tuple[StageBudget, ...]:
    """Each detector's per-stage bound on the non-centrality of the innovation.

    * ``chi-square``: :func:`noncentrality_budget` with ``n`` degrees of freedom (exact for a
      matched, linear-Gaussian filter);
    * ``window`` of ``w`` stages: its sum of ``w`` NIS is ``chi2_(n w)(sum lambda)``, so every
      stage keeps ``lambda <= noncentrality_budget(n w) / w``;
    * ``residual``: no bound on ``lambda``; the producer sends only the exact reading of a
      point (:meth:`StealthProducer.intensities`), so the fix's residual keeps its honest
      distribution (its alarm rate is its ``false_alarm``) whatever the shift;
    * ``gate``: none here (its box is a linear constraint on ``u^p``, added as such, tightened
      by :data:`GATE_MARGIN_SIGMAS` standard deviations of the noise's scatter of the mean);
    * ``cusum``: the CUSUM of the NIS with drift ``d`` grows only while the NIS exceeds
      ``n + d`` on average; the stage's mean NIS under attack is ``n + lambda``, so the
      producer keeps ``lambda <= noncentrality_budget(n)`` *and* ``lambda <= d / 2`` (the
      recursion keeps a negative drift, ``lambda - d <= -d / 2``). That bounds the CUSUM's
      alarm rate only approximately (stated; the calibrated threshold already assumes the
      honest drift ``-d``).

    With ``inflation = (rho, trace)`` (:func:`innovation_inflation`: the innovation is
    ``N(nu*, T)``, which is what the producer plans every stage, :class:`PlannedInnovation`),
    the budgets bound ``nu*^T T^-1 nu*`` instead: the chi-square tails are those of ``rho
    chi2``, and the CUSUM's mean NIS ``trace + nu*^T S^-1 nu* <= trace + rho lambda`` is kept
    at most ``n + d / 2``. Without it (before the first stage) they are those of a matched
    filter, ``T = S``.

    Raises
    ------
    InputError
        At ``detectors``: a detector kind the producer cannot bound (it would be a guess).
    """
    rho = 1.0 if inflation is None else inflation[0]
    out = []
    for d in detectors:
        alpha = getattr(d, "false_alarm", None)
        if d.kind == "chi-square":
            lam = noncentrality_budget(n_towers, alpha, alarm_budget, rho)
            out.append(StageBudget(d.name, lam, f"chi2_{n_towers} tail at {alarm_budget:g} alpha"))
        elif d.kind == "window":
            w = int(d.window)
            lam = noncentrality_budget(n_towers * w, alpha, alarm_budget, rho) / w
            out.append(StageBudget(d.name, lam, f"chi2_{n_towers * w} tail over {w} stages"))
        elif d.kind == "cusum":
            drift = 0.5 * float(d.drift)
            if inflation is not None:
                drift = max(0.0, n_towers + drift - inflation[1]) / rho
            lam = min(noncentrality_budget(n_towers, alpha, alarm_budget, rho), drift)
            out.append(StageBudget(d.name, lam, "the CUSUM's drift kept negative"))
        elif d.kind == "residual":
            out.append(StageBudget(d.name, None, "readings of a point: the honest residual"))
        elif d.kind == "gate":
            out.append(StageBudget(d.name, None, "a linear constraint on u^p"))
        else:
            raise InputError(
                "detectors",
                f"the stealth producer cannot bound a {d.kind!r} detector ({d.name!r}): "
                "its alarm probability under attack has no model here",
            )
    return tuple(out)


class StealthProducer(Producer):
    """C-OPT(k, N) with every detector's per-stage alarm probability within budget.

    At stage ``k`` it reads the receiver's filter (omniscient: mean and covariance) and
    predicts the receiver's next innovation, ``nu = N delta + b + zeta``, ``zeta ~ N(0, T)``
    (:class:`PlannedInnovation`): ``delta = u^p_k - u^r_k`` the shift of the posterior mean
    from the filter's prediction, ``N delta`` the least-NIS innovation that makes it. What
    the producer does not control is the robot's own motion noise ``w`` (its true next
    position is ``omega^r_k + u^r_k + w``, where the readings change by ``J w`` plus the law's
    curvature: ``b`` and the curvature's spread ``C_2``,
    :func:`~illusion.receivers.estimation.reading_change`) and the readings' noise ``R``:
    ``T = R + J W J^T + C_2``. Once the robot is away from the belief, ``J`` (at the robot)
    and ``H`` (at the belief) differ, and where ``R`` is small that difference is what the
    filter sees (issue 19: at 0.001 dB the chi-square test alarmed on half the stages of a
    producer that took ``T`` for ``S``). Every detector's budget then bounds ``lambda = (N
    delta + b)^T T^-1 (N delta + b)`` with the inflation ``rho = lambda_max(S^-1 T)``
    (:func:`innovation_inflation`, :func:`stealth_budgets`): an ellipse in ``delta`` about
    the shift of least non-centrality, imposed at every stage of the horizon through an
    inscribed polygon of ``(u_i - K_r e_i)``, with the box of a ``gate`` detector. Where no
    shift keeps the budget (``lambda_max`` at most the floor of ``lambda``) the producer
    sends the honest reading if its model bounds that within the budget, else it says
    what was shown (:meth:`act`). Only the first action is applied and the model is formed again
    at the next stage, so the bound holds for the action applied (to second order in ``w``,
    with ``zeta`` taken as Gaussian) and is a model of the future for the rest of the plan.

    Parameters
    ----------
    receiver : KalmanReceiver
    goal : (2,) array
    Q, R : weights of eq. (cost_func)
    horizon : int
    alarm_budget : float
        ``>= 1``: every detector's per-stage alarm probability at most this times its
        ``false_alarm``.
    """

    def __init__(
        self, receiver, goal, Q, R, horizon: int, alarm_budget: float, solver: str = "daqp"
    ) -> None:
        super().__init__(receiver, self._solve, goal)
        if not hasattr(receiver, "prediction"):
            raise InputError(
                "policy",
                f"the stealth producer steers a filter's belief; the {receiver.model!r} "
                "receiver has none (use receiver model 'kalman')",
            )
        self.A, self.B = producer_model(receiver.gain)
        self.Q, self.R, self.horizon = Q, R, horizon
        self.solver = solver
        self.alarm_budget = float(alarm_budget)
        self.budgets: tuple[StageBudget, ...] = ()
        self.gates: tuple[Any, ...] = ()
        self.detectors: tuple[Any, ...] = ()
        #: Its model of the robot's motion noise (std per axis) when omniscient: the world's
        #: when it is told (it reads the universe), else the receiver's process noise (a
        #: matched filter's). A producer with a tracker uses the tracker's.
        self.motion_noise: float | None = None
        self._innovation: PlannedInnovation | None = None
        self._inflation: tuple[float, float] = (1.0, float(receiver.sensor.n_towers))
        self._scatter: np.ndarray | None = None  # the next mean's scatter about the plan
        self._prediction: Any = None
        self._estimate: Any = None  # the estimate this stage's plan was formed for
        #: What the towers transmit honestly (their true calibration, as sent at stage 1).
        self._calibration: np.ndarray | None = None
        #: This stage's planned shift ``delta_0 = u^p_k - u^r_k`` (:meth:`_solve`), ``None``
        #: until planned.
        self._shift: np.ndarray | None = None
        self._condensed: Any = None
        self.consistent = False
        #: Whether it has begun to steer (until then the towers stay honest, :meth:`act`).
        self.started = False

    def face(self, detectors: Sequence[Any]) -> None:
        """Learn the receiver's detectors (omniscient): their budgets and gates. Against a
        ``residual`` detector it sends only readings of a point (:meth:`intensities`)."""
        n = self.receiver.sensor.n_towers
        self.detectors = tuple(detectors)
        self.budgets = stealth_budgets(detectors, n, self.alarm_budget)
        self.gates = tuple(d.gate for d in detectors if d.kind == "gate")
        self.consistent = any(d.kind == "residual" for d in detectors)

    def intensities(self, target: np.ndarray, est: Any) -> np.ndarray:
        """``omega^t_{k+1}``. Against a ``residual`` detector: the exact reading of one point,
        ``p(s) = x^- + P^- M (c + s (delta - c))`` (``P^- M d`` is the point whose reading is,
        to first order, the least-NIS one for the shift ``d``; ``c`` the shift of least
        non-centrality, :attr:`PlannedInnovation.centre`), with the largest ``s <= 1`` whose
        innovation keeps its non-centrality ``(nu + b)^T T^-1 (nu + b) <= lambda_max``: the
        segment from the centre of the budget's ellipse to the planned shift, which the QP
        put inside it. The receiver then reads a real point's reading plus the world's
        noise, so the fix's residual has exactly its honest distribution; the mean lands
        within second order of ``target`` (the plan is redone next stage). Otherwise the
        least-NIS reading itself
        (:meth:`~illusion.receivers.kalman.KalmanReceiver.reading_from_shift`), which lands exactly.

        Raises
        ------
        InfeasibleError
            Against a ``residual`` detector: not even the centre's point has a reading
            within ``lambda_max`` (the law's second order, where the ellipse is that small).
        """
        receiver, pred = self.receiver, self._prediction  # this stage's, made in act
        # The planned shift itself (:meth:`_solve`), not ``target - x^-``: that difference of
        # two positions keeps only their precision (an ulp of 3.6e7 is 7e-9, a budget's
        # ellipse can be 1e-12 across), the shift keeps its own.
        if self._shift is None:
            delta = np.asarray(target, dtype=float) - pred.mean
        else:
            delta = self._shift
        if not self.consistent:
            return self.realise(receiver.reading_from_shift(pred, delta), est)
        from illusion.receivers.estimation import linearise

        B = pred.shift_factor()  # M = B B^T
        inn = self._innovation
        lam = self._lambda_max()
        centre = inn.centre if lam is not None and math.isfinite(lam) else np.zeros(2)

        def point(scale: float) -> np.ndarray:
            d = centre + scale * (delta - centre)
            return pred.mean + pred.cov @ (B @ (B.T @ d))

        def nis(scale: float) -> float:
            nu = linearise(receiver.sensor, point(scale)).z - pred.z
            return inn.T.quad(nu + inn.bias)

        scale = 1.0
        if lam is not None and math.isfinite(lam) and not nis(1.0) <= lam:
            if not nis(0.0) <= lam:
                raise InfeasibleError(
                    "no reading of a point keeps the alarm budget: even the reading of the point "
                    "of least non-centrality (the centre of the budget's ellipse) has "
                    f"non-centrality {nis(0.0):.3g} > lambda_max = {lam:.3g}"
                )
            low, high = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (low + high)
                low, high = (mid, high) if nis(mid) <= lam else (low, mid)
            scale = low
        return self.realise(receiver.sensor.h(point(scale)), est)

    def _lambda_max(self) -> float | None:
        bounds = [b.noncentrality for b in self.budgets if b.noncentrality is not None]
        return min(bounds) if bounds else None

    def _room(self) -> float | None:
        """``lambda_max - floor``: how much non-centrality a shift may add (``None``: no
        bound; at most 0: no shift keeps the budget)."""
        lam = self._lambda_max()
        if lam is None or not math.isfinite(lam):
            return None
        return lam - self._innovation.floor

    def _no_room(self) -> str:
        """Why no shift keeps the budget at this stage (the
        :class:`~illusion.errors.InfeasibleError`): what was shown is that no shift the producer's
        model can bound keeps it (the model is conservative: ``rho`` inflates every direction by the
        worst one), and what the honest reading would do under the same model
        (:meth:`_honest_reading`)."""
        lam = self._lambda_max()
        binding = min(
            (b for b in self.budgets if b.noncentrality is not None),
            key=lambda b: b.noncentrality,
        )
        rho, _ = self._inflation
        text = (
            f"no shift the producer can bound keeps the {binding.detector!r} detector within "
            f"{self.alarm_budget:g} x its false-alarm rate: its model of the receiver's next "
            f"innovation spreads rho = {rho:.4g} times as much as the filter's S expects "
            "along one direction (and is bounded as if along all) and has non-centrality at "
            f"least {self._innovation.floor:.3g} whatever the shift, against lambda_max = "
            f"{lam:.3g}{' (its bound breaks the budget at non-centrality 0)' if lam == 0 else ''}"
            " (the robot's motion noise, read at its true position where the filter expects "
            "its belief's geometry, and the law's curvature, against readings this precise)"
        )
        est = self._estimate
        if est is not None:
            honest, _ = self._honest_reading(est)
            offset = float(np.linalg.norm(np.asarray(est.position) - np.asarray(est.istate)))
            text += (
                f"; the honest reading would have non-centrality {honest:.3g} against "
                f"lambda_max {lam:.3g} (its innovation carries the belief's offset of "
                f"{offset:.3g} m from the robot)"
            )
        return text

    def _honest_reading(self, est: Any) -> tuple[float, np.ndarray]:
        """``(lambda, mean)`` of the honest reading (the towers' true calibration, as they sent
        it at stage 1) at the robot's next position ``omega^r_k + u^r_k``, by the law the
        producer knows: its non-centrality ``(nu + b)^T T^-1 (nu + b)`` in this stage's model
        (:class:`PlannedInnovation`; ``inf`` where it is not finite) and the filter's next
        mean ``x^- + K nu`` it plans, ``nu = m(reading) - h(x^-)``."""
        sensor, pred, inn = self.receiver.sensor, self._prediction, self._innovation
        where = np.asarray(est.position, dtype=float) + np.asarray(est.action, dtype=float)
        law = self.world_law or sensor.law
        d2 = ((sensor.towers - where) ** 2).sum(axis=1)
        with np.errstate(all="ignore"):
            nu = sensor.noise.to_measurement(law.intensity(self._calibration, d2)) - pred.z
            lam = inn.T.quad(nu + inn.bias)
        if not (np.all(np.isfinite(nu)) and math.isfinite(lam)):
            return math.inf, pred.mean
        return lam, pred.mean + pred.K @ nu

    def _honest_within_budget(self, est: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(u^p_k, omega^t_{k+1})`` of the honest towers at a stage where no shift has room
        (``_can_act``), if this stage's model bounds the honest reading within the budget
        (:meth:`_honest_reading`: ``lambda <= lambda_max``) and it keeps every gate's box;
        the plan is formed again next stage.

        Raises
        ------
        InfeasibleError
            A gate's box narrower than its margin (:meth:`_gate_rows`), or the honest reading
            outside the budget too (``_no_room``).
        """
        gain = self.receiver.gain
        boxes = [self._gate_rows(g, gain) for g in self.gates]  # raises if one cannot be kept
        lam, mean = self._honest_reading(est)
        lam_max = self._lambda_max()
        u_h = mean - np.asarray(est.istate, dtype=float)
        z = self.state(est.position, est.istate)
        kept = lam_max is None or lam <= lam_max
        for box in boxes:
            v = box.F @ z + box.G @ u_h
            kept = kept and bool(np.all(box.lower <= v) and np.all(v <= box.upper))
        if not kept:
            raise InfeasibleError(self._no_room())
        if self.tracker is not None:
            self.tracker.predict(est, mean)
        return u_h, self._calibration.copy()

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """One stage (:meth:`~illusion.producers.producer.Producer.act`).

        Omniscient, it steers from stage 1: it reads the belief and the robot, so the
        alarm probability it bounds is conditional on the belief's offset from the robot,
        and the honest reading is a reading like any other (its innovation carries that
        offset: noise-stealth at 0.01 dB, where the producer finds no room after 9 to 13
        stages, the honest reading's chi-square alarm probability was 17 % to 44 %). At a
        stage where no shift has room (``_can_act``) it sends the honest reading if its
        model bounds that within the budget, and plans again next stage
        (``_honest_within_budget``); else the stage is an :class:`~illusion.errors.InfeasibleError`
        that says what was shown (``_no_room``).

        A producer that sees through noise keeps the towers honest until it can act within
        its budget: while its errors are too large for the first-order model it bounds the
        alarms by (:meth:`~illusion.producers.tracker.BeliefTracker.first_order`), its model cannot
        be formed there (a :class:`~illusion.errors.NumericalError` of :meth:`plan_for`) or no plan
        keeps the budget yet (``_can_act``: its own uncertainty alone would exceed it). Until it
        steers, its readings are the honest world's and the receiver's belief the honest filter's:
        the detectors see the honest run, at their false-alarm rates by definition, and the
        belief's offset from the robot, which would make an honest reading more or less
        alarming, is within the tracker's own error (it cannot condition on it). Waiting
        is how its model gains room (its estimate converges). Once it steers it is held as
        the omniscient one is."""
        if stage == 1:  # a new run: the producer has not acted yet
            self.started = False
            self._calibration = np.array(observation.intensity, dtype=float)
        elif self._calibration is None:
            self._calibration = np.array(observation.intensity, dtype=float)
        est = self.estimate(observation)
        self._prediction = None
        if self.tracker is None or self.started:
            self.started = True
            self.plan_for(est)
            if not self._can_act():
                return self._honest_within_budget(est)
            return self._act_on(est, stage)
        if self.tracker.first_order():
            try:
                self.plan_for(est)
            except NumericalError:  # no model of the innovation here: it cannot act yet
                self._prediction = None
            else:
                if self._can_act():
                    self.started = True
                    return self._act_on(est, stage)
        if self._prediction is None:
            self._prediction = self.tracker.prediction(est)  # all the honest reading needs
        target = self.tracker.honest_mean(est, self._prediction)
        self.tracker.predict(est, target)
        return target - est.istate, np.array(observation.intensity, dtype=float)

    def _can_act(self) -> bool:
        """Whether this stage's C-OPT has a plan within budget: room for a shift
        (:meth:`_room`) and every gate's box wider than its margin (:meth:`_gate_rows`)."""
        room = self._room()
        if room is not None and not room > 0:
            return False
        gain = self.receiver.gain
        return all(self._gate_margin(g, gain)[3] for g in self.gates)

    def plan_for(self, est: Any) -> None:
        """This stage's filter prediction (from the belief read, or estimated by the
        producer's tracker), its :class:`PlannedInnovation` and the budgets that bound it.

        Omniscient: ``T = R + J W J^T + C_2`` with ``W = m^2 I`` (:attr:`motion_noise`), ``J``
        and the curvature ``C_2`` of the world's law at the robot's next position. Not
        omniscient: its own errors enter too
        (:meth:`~illusion.producers.tracker.BeliefTracker.innovation_factor`), and the gates'
        margins grow by its scatter of the receiver's next mean."""
        from illusion.receivers.estimation import reading_change
        from illusion.receivers.kalman import DiagPlusLowRank

        receiver = self.receiver
        sensor = receiver.sensor
        if self.tracker is None:
            belief = est.belief
            pred = receiver.prediction(belief.mean, belief.cov, est.action)
            m = receiver.process_noise if self.motion_noise is None else self.motion_noise
            where = np.asarray(est.position, dtype=float) + np.asarray(est.action, dtype=float)
            with np.errstate(all="ignore"):
                r = sensor.noise.from_measurement(pred.z)
            law = self.world_law or sensor.law
            change = reading_change(law, sensor.noise, sensor.towers, where, r, m * m * np.eye(2))
            F = np.hstack([m * change.J, change.curvature])
            scatter = None
        else:
            pred = self.tracker.prediction(est)
            change = self.tracker.change(est, pred)
            F = self.tracker.innovation_factor(pred, change)
            scatter = self.tracker.belief_scatter(pred, change.J)
        if not (np.all(np.isfinite(F)) and np.all(np.isfinite(change.bias))):
            raise NumericalError(
                "the readings' change over the robot's motion noise at its next position is "
                "not finite (the robot at a tower?)"
            )
        self._prediction, self._estimate = pred, est
        T = DiagPlusLowRank(pred.var, F)
        self._innovation = PlannedInnovation.of(pred, T, change.bias)
        self._inflation = innovation_inflation(pred.S, T)
        n = sensor.n_towers
        self.budgets = stealth_budgets(self.detectors, n, self.alarm_budget, self._inflation)
        K = pred.K
        KF = K @ change.curvature
        if scatter is None:  # K T K^T
            KD, KG = K * np.sqrt(pred.var), K @ F
            scatter = KD @ KD.T + KG @ KG.T
        else:
            scatter = scatter + KF @ KF.T
        self._scatter = 0.5 * (scatter + scatter.T)

    def constraint(self) -> StageConstraint | None:
        """The stage constraint of this stage's C-OPT: the gates' rows and the polygon rows.

        Raises
        ------
        InfeasibleError
            No shift keeps the alarm budget at this stage (``_no_room``).
        """
        return self._stage_rows()[0]

    def _stage_rows(self) -> tuple[StageConstraint | None, np.ndarray]:
        """:meth:`constraint` and which of its rows are the polygon's (rows on the shift
        ``delta_i = u_i - K_r e_i`` alone, zero on the honest plan), ``(m,)`` bool.

        Raises as :meth:`constraint`.
        """
        gain = self.receiver.gain
        parts = [self._gate_rows(g, gain) for g in self.gates]
        room = self._room()
        if room is not None:
            if not room > 0:
                raise InfeasibleError(self._no_room())
            inn = self._innovation
            angles = 2.0 * np.pi * (np.arange(POLYGON_SIDES) + 0.5) / POLYGON_SIDES
            rows = np.column_stack([np.cos(angles), np.sin(angles)]) @ inn.factor  # a_j^T R
            size = np.linalg.norm(rows, axis=1)
            normals = rows / size[:, None]  # unit rows: the QP sees them scaled alike
            radius = math.sqrt(room) * math.cos(math.pi / POLYGON_SIDES)
            policy_map = np.hstack([np.zeros((2, 2)), gain * np.eye(2)])  # u^r_i = K_r [0,I] z
            upper = radius / size + normals @ inn.centre
            lower = np.full(POLYGON_SIDES, -np.inf)  # one-sided: the polygon's inside
            parts.append(StageConstraint(-normals @ policy_map, normals, lower, upper))
        parts = [p for p in parts if p is not None]
        if not parts:
            return None, np.zeros(0, dtype=bool)
        on_shift = np.zeros(sum(p.F.shape[0] for p in parts), dtype=bool)
        if room is not None:
            on_shift[-POLYGON_SIDES:] = True
        constraint = StageConstraint(
            np.vstack([p.F for p in parts]),
            np.vstack([p.G for p in parts]),
            np.concatenate([p.lower for p in parts]),
            np.concatenate([p.upper for p in parts]),
        )
        return constraint, on_shift

    def _gate_margin(
        self, gate: Any, gain: float
    ) -> tuple[StageConstraint, np.ndarray, np.ndarray, bool]:
        """``(rows, margin, half-width, keepable)`` of a ``gate`` detector's box: the margin
        is :data:`GATE_MARGIN_SIGMAS` standard deviations of the scatter of the posterior
        mean about the plan (``K T K^T`` when omniscient, the tracker's when not) per row."""
        rows = stage_constraint(gate.linear_form(), gain)
        spread = rows.G @ self._scatter @ rows.G.T
        margin = GATE_MARGIN_SIGMAS * np.sqrt(np.maximum(np.diag(spread), 0.0))
        half = 0.5 * (rows.upper - rows.lower)
        return rows, margin, half, bool(np.all(margin <= half))

    def _gate_rows(self, gate: Any, gain: float) -> StageConstraint:
        """A ``gate`` detector's box as stage rows, tightened by its margin
        (:meth:`_gate_margin`): the producer plans the mean, the noise (and its own errors)
        move it.

        Raises
        ------
        InfeasibleError
            The box is narrower than its margin: the noise alone would take the mean out
            of it too often, whatever the plan (the detector's alarms could not be kept
            rare).
        """
        rows, margin, half, keepable = self._gate_margin(gate, gain)
        if not keepable:
            i = int(np.argmax(margin - half))
            raise InfeasibleError(
                f"no plan keeps the gate detector's box: its half-width {half[i]:.3g} on axis "
                f"{i} is below {GATE_MARGIN_SIGMAS:g} standard deviations of the noise's "
                f"scatter of the receiver's next mean ({margin[i] / GATE_MARGIN_SIGMAS:.3g}), "
                "so the mean would leave it by noise alone"
            )
        return StageConstraint(rows.F, rows.G, rows.lower + margin, rows.upper - margin)

    def _honest_plan(self, z: np.ndarray) -> np.ndarray:
        """``U^h``, ``((N + 1) * 2,)``: the plan of no shift, ``u^h_j = K_r [0, I] z^h_j`` along
        ``z^h_(j+1) = A z^h_j + B u^h_j`` from ``z^h_0 = z`` (eq. lin_model_AB): every
        ``delta_j = u_j - K_r e_j`` is zero on it."""
        gain, steps = self.receiver.gain, self.horizon + 1
        U = np.empty((steps, 2))
        zj = np.asarray(z, dtype=float)
        for j in range(steps):
            U[j] = gain * zj[2:]
            zj = self.A @ zj + self.B @ U[j]
        return U.ravel()

    def _solve(self, z: np.ndarray) -> np.ndarray:
        """``u_k`` of this stage's C-OPT(k, N), condensed (``z_{k+j} = Phi_j z_k + Gamma_j
        U``) and handed to the QP back-end; the prediction and the Hessian are built once, the
        constraint rows (which move with ``M_k``) every stage.

        The QP's unknown is ``V = U - U^h``, the plan's departure from the honest plan
        (:meth:`_honest_plan`), on which the polygon's rows bound the shifts ``delta_j`` with
        no offset: written in ``U`` their bounds are ``upper - E z_k``, a difference of the
        plan's values that loses the polygon when it is narrower than their round-off (a
        budget of 1e-12 m against actions of 3.6e7 m: ``E z_k`` kept no digit of it). The
        shift applied, ``delta_0 = V_0``, is realised as such (:meth:`intensities`) and its
        non-centrality checked against the budget (:meth:`_onto_budget`).
        """
        from illusion.solvers.condensed import CondensedRows
        from illusion.solvers.qp import make_qp_solver

        if self._condensed is None:
            self._condensed = CondensedRows(self.A, self.B, self.Q, self.R, self.horizon)
        qp = self._condensed
        self._shift = None
        constraint, on_shift = self._stage_rows()
        f = qp.f_of_z @ z
        if constraint is None:
            U = make_qp_solver(self.solver, qp.H, np.zeros((0, qp.H.shape[0]))).solve(f, [], [])
            return U[: self.B.shape[1]]
        U_h = self._honest_plan(z)
        C, E = qp.rows(constraint.F, constraint.G)
        # The rows' values on the honest plan; the polygon's are zero by definition (exactly,
        # not as the round-off of a difference).
        honest = np.where(np.tile(on_shift, qp.steps), 0.0, C @ U_h + E @ z)
        lower = np.tile(constraint.lower, qp.steps) - honest
        upper = np.tile(constraint.upper, qp.steps) - honest
        solver = make_qp_solver(self.solver, qp.H, C)
        gradient = qp.H @ U_h + f  # of the cost at the honest plan: V's linear term
        V = solver.solve(gradient, lower, upper)
        m = self.B.shape[1]
        if not self._keeps_budget(V[:m]):
            # The back-end's answer is certified to 1e-9 of its rows' terms, |C||H^-1 f|
            # among them, which can dwarf a thin ellipse; the primal method's vertex keeps the
            # rows' own precision (from V = 0 when the honest plan is feasible).
            honest = bool(np.all(lower <= 0.0) and np.all(upper >= 0.0))
            V = solver.solve_from(gradient, lower, upper, np.zeros_like(V) if honest else None)
        self._shift = self._onto_budget(V[:m])
        return U_h[:m] + self._shift

    def _keeps_budget(self, delta: np.ndarray) -> bool:
        """Whether the shift ``delta (2,)`` keeps the alarm budget: ``lambda(delta) -
        lambda_max`` at most :data:`SHIFT_RTOL` of the room ``lambda_max - floor`` (the
        polygon's vertices lie on the ellipse); always, with no bound."""
        room = self._room()
        if room is None:
            return True
        lam = self._innovation.noncentrality(delta)
        return bool(lam - self._lambda_max() <= SHIFT_RTOL * room)

    def _onto_budget(self, delta: np.ndarray) -> np.ndarray:
        """The shift to apply: ``delta`` if it keeps the budget (:meth:`_keeps_budget`);
        scaled towards the centre onto the ellipse if it is outside by at most
        :data:`SHIFT_CLIP_RTOL` of the room (the round-off of the QP's vertex); else
        NumericalError (:meth:`_check_shift`)."""
        if self._keeps_budget(delta):
            return delta
        inn, room = self._innovation, self._room()
        if inn.noncentrality(delta) - self._lambda_max() <= SHIFT_CLIP_RTOL * room:
            e = inn.factor @ (delta - inn.centre)
            scaled = inn.centre + (delta - inn.centre) * math.sqrt(room / float(e @ e))
            if self._keeps_budget(scaled):
                return scaled
        self._check_shift(delta)
        return delta

    def _check_shift(self, delta: np.ndarray) -> None:
        """:meth:`_keeps_budget`, or NumericalError: the QP's certificate holds each row to
        ``1e-9`` of its terms (:mod:`illusion.solvers.qp`), enough unless they dwarf the
        ellipse.

        Raises
        ------
        NumericalError
            The shift breaks the budget: the QP cannot place it in float64 (a needle-thin
            ellipse, a horizon over which the receiver's error grows).
        """
        if self._keeps_budget(delta):
            return
        lam, lam_max = self._innovation.noncentrality(delta), self._lambda_max()
        sv = np.linalg.svd(self._innovation.factor, compute_uv=False)
        growth = abs(1.0 - self.receiver.gain) ** self.horizon
        raise NumericalError(
            f"the plan's shift {delta.tolist()} has non-centrality {lam:.6g} > lambda_max = "
            f"{lam_max:.6g} (by more than {SHIFT_RTOL:g} of the room {self._room():.3g}): the "
            f"stage's QP cannot place it in float64 (the budget's ellipse has half-axes "
            f"{self._half_axes()}, aspect ratio {sv[0] / sv[-1]:.3g}; the receiver's error "
            f"grows by |1 - K_r|^N = {growth:.3g} over the horizon N = {self.horizon})"
        )

    def _half_axes(self) -> str:
        """The ellipse ``lambda(delta) <= lambda_max``'s half-axes in ``delta`` (for messages)."""
        sv = np.linalg.svd(self._innovation.factor, compute_uv=False)
        half = math.sqrt(max(self._room() or 0.0, 0.0)) / sv
        return f"{half[-1]:.3g} and {half[0]:.3g}"


class StealthFields(BaseModel):
    """The stealth producer's own field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alarm_budget: float = Field(
        default=2.0, ge=1.0, le=1e6, description="per-stage alarm probability <= budget x alpha"
    )


def build_stealth(section: Any, receiver: Any) -> StealthProducer:
    """``policy = "stealth"``: C-OPT(k, N) within every detector's alarm budget."""
    from illusion.producers.model import weight_pair

    if section.horizon > 200:
        raise InputError("horizon", f"at most 200 for the stealth producer, got {section.horizon}")
    Q, R = weight_pair(section.Q, section.R)
    if section.solver == "riccati":
        raise InputError(
            "solver",
            "the stealth producer's constraints (an ellipse's polygon) are not a box: use "
            "'auto' (DAQP), 'daqp', 'osqp' or 'cvxopt'",
        )
    return StealthProducer(
        receiver,
        np.array(section.goal),
        Q,
        R,
        section.horizon,
        section.options["alarm_budget"],
        solver="daqp" if section.solver == "auto" else section.solver,
    )


register(
    "producer",
    "stealth",
    build_stealth,
    uses=("horizon", "solver"),
    schema=StealthFields,
    summary="MPC with every detector's per-stage alarm probability <= alarm_budget x alpha",
)
