"""Producers beyond the paper: ``none`` (honest towers) and ``stealth``.

``none`` (:class:`HonestProducer`) leaves the towers alone: they transmit their true
calibration every stage, so the receiver sees only the world's own noise. It is what the
detectors' false-alarm rates are measured and calibrated against (``illusion roc``).

``stealth`` (:class:`StealthProducer`) is the receding-horizon producer of Algorithm 1 against
a Kalman receiver (:mod:`illusion.receivers.kalman`) with detectors: it steers the robot to
the producer's goal while every detector's per-stage probability of an alarm stays at most
``alarm_budget`` times its false-alarm rate. Bounding the expected statistic would bound
nothing; the constraint is on the distribution. A matched filter's honest innovation is
``N(0, S_k)``; the producer adds ``nu_a`` (the least-NIS reading that moves the posterior mean
by ``delta = u^p_k - u^r_k`` from the filter's prediction, :meth:`KalmanReceiver.intensity_for`),
so the chi-square statistic is non-central chi-square with ``n`` degrees of freedom and
non-centrality ``lambda = delta^T M_k delta`` (``M_k`` of
:meth:`~illusion.receivers.kalman.Prediction.shift_metric`). Its alarm probability
``P(chi2_n(lambda) > h)`` grows with ``lambda``, so "at most ``b alpha``" is
``lambda <= lambda_max`` (:func:`noncentrality_budget`): an ellipse in ``delta``, convex. It is
imposed through an inscribed polygon (:data:`POLYGON_SIDES` sides), so the QP's answer is inside
the ellipse; see :func:`stealth_budgets` for each detector kind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from illusion.errors import InputError
from illusion.producers.model import StageConstraint, producer_model, stage_constraint
from illusion.producers.observation import Observation
from illusion.producers.producer import Producer
from illusion.registry import register

__all__ = [
    "POLYGON_SIDES",
    "HonestProducer",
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
    """
    from scipy.optimize import brentq
    from scipy.stats import ncx2

    from illusion.detectors.base import chi2_threshold

    target = alarm_budget * false_alarm
    if target >= 1.0:
        return math.inf
    h = chi2_threshold(false_alarm, dof)  # the detector's own threshold
    if not math.isfinite(h):
        raise InputError("false_alarm", f"{false_alarm!r} is too small for a chi-square tail")
    h = h / float(inflation)

    def excess(lam: float) -> float:
        return float(ncx2.sf(h, dof, lam)) - target

    if excess(0.0) >= -1e-15 * target:  # a budget of 1: no room beyond the honest rate
        return 0.0
    hi = 1.0
    while excess(hi) < 0:  # the tail tends to 1 as lambda grows: this ends
        hi *= 2.0
        if hi > 1e12:
            raise InputError("false_alarm", "no non-centrality reaches the alarm budget")
    return float(brentq(excess, 0.0, hi, xtol=1e-12, rtol=1e-10))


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


def innovation_inflation(S: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """``(rho, tr(S^-1 T))`` for an innovation ``nu ~ N(nu*, T)`` tested as if ``N(0, S)``.

    With ``nu = T^(1/2) (a + zeta)``, ``zeta ~ N(0, I)``, ``a = T^(-1/2) nu*``: ``nu^T S^-1 nu
    <= rho |a + zeta|^2`` with ``rho = lambda_max(S^-1 T)``, and ``|a + zeta|^2`` is
    chi-square with non-centrality ``nu*^T T^-1 nu*``; so ``P(NIS > h) <= P(rho
    chi2_n(nu*^T T^-1 nu*) > h)`` (:func:`noncentrality_budget` with ``inflation = rho``).
    """
    from scipy.linalg import eigh

    rho = float(eigh(T, S, eigvals_only=True)[-1])
    return rho, float(np.trace(np.linalg.solve(S, T)))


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

    With ``inflation = (rho, trace)`` (:func:`innovation_inflation`: a producer that is not
    omniscient, whose innovation is ``N(nu*, T)``), the budgets bound ``nu*^T T^-1 nu*``
    instead: the chi-square tails are those of ``rho chi2``, and the CUSUM's mean NIS
    ``trace + nu*^T S^-1 nu* <= trace + rho lambda`` is kept at most ``n + d / 2``.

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

    At stage ``k`` it reads the receiver's filter (omniscient: mean and covariance), forms
    ``M_k`` and adds, at every stage of the horizon, the inscribed polygon of
    ``(u_i - K_r e_i)^T M_k (u_i - K_r e_i) <= lambda_max`` (``u_i - K_r e_i`` is the shift of
    the posterior mean from the filter's prediction, in the model of eq. lin_model) and the
    box of a ``gate`` detector. Only the first action is applied and ``M`` is formed again at
    the next stage, so the bound is exact for the action applied and a model of the future
    for the rest of the plan.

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
        self._metric: np.ndarray | None = None  # M of the polygon: lambda = delta^T M delta
        self._weight: np.ndarray | None = None  # W of the NIS bounded: lambda = nu^T W nu
        self._scatter: np.ndarray | None = None  # the next mean's scatter about the plan
        self._prediction: Any = None
        self._condensed: Any = None
        self.consistent = False
        #: Whether it has begun to steer (a producer that is not omniscient waits first).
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
        ``x^- + s P^- M delta`` (the point whose reading is, to first order, the least-NIS
        one), with the largest ``s <= 1`` whose innovation keeps ``nu^T S^-1 nu <=
        lambda_max``. The receiver then reads a real point's reading plus the world's noise,
        so the fix's residual has exactly its honest distribution; the mean lands within
        second order of ``target`` (the plan is redone next stage). Otherwise the least-NIS
        reading itself (:meth:`KalmanReceiver.reading_for`), which lands exactly."""
        receiver, pred = self.receiver, self._prediction  # this stage's, made in act
        if not self.consistent:
            return self.realise(receiver.reading_from(pred, target), est)
        from illusion.receivers.estimation import linearise

        step = pred.cov @ (pred.shift_metric() @ (np.asarray(target) - pred.mean))
        weight = self._weight
        lam = self._lambda_max()

        def nis(scale: float) -> float:
            nu = linearise(receiver.sensor, pred.mean + scale * step).z - pred.z
            return float(nu @ weight @ nu)

        scale = 1.0
        if lam is not None and math.isfinite(lam) and not nis(1.0) <= lam:
            low, high = 0.0, 1.0  # nis(0) = 0 <= lam
            for _ in range(40):
                mid = 0.5 * (low + high)
                low, high = (mid, high) if nis(mid) <= lam else (low, mid)
            scale = low
        return self.realise(receiver.sensor.h(pred.mean + scale * step), est)

    def _lambda_max(self) -> float | None:
        bounds = [b.noncentrality for b in self.budgets if b.noncentrality is not None]
        return min(bounds) if bounds else None

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """One stage (:meth:`Producer.act`). A producer that is not omniscient keeps the towers
        honest until it can act within its budget: while its budget leaves no room
        (``lambda_max = 0``: its own uncertainty alone would exceed the alarm budget) or its
        errors are too large for the first-order model it bounds the alarms by
        (:meth:`BeliefTracker.first_order`). An honest reading has exactly the honest
        statistics; a reading made for a position it does not know yet does not."""
        if stage == 1:  # a new run: the producer has not acted yet
            self.started = False
        if self.tracker is None or self.started:
            return super().act(observation, stage)
        est = self.estimate(observation)
        self.plan_for(est)
        if self._lambda_max() != 0.0 and self.tracker.first_order():
            self.started = True
            return self._act_on(est, stage)
        target = self.tracker.honest_mean(est, self._prediction)
        self.tracker.predict(est, target)
        return target - est.istate, np.array(observation.intensity, dtype=float)

    def plan_for(self, est: Any) -> None:
        """This stage's filter prediction (from the belief read, or estimated by the
        producer's tracker) and the metric of its budgets.

        Omniscient: the innovation it makes is ``nu* + v``, bounded as if it were ``N(nu*,
        S)`` (``v ~ N(0, R)``, ``R <= S``: conservative), ``lambda = delta^T M delta``. Not
        omniscient: its own errors make it ``N(nu*, T)`` (:meth:`BeliefTracker.
        innovation_cov`); the budgets bound ``nu*^T T^-1 nu*`` with the inflation of
        :func:`innovation_inflation`, and the gates' margins grow by its scatter of the
        receiver's next mean."""
        belief = est.belief
        if self.tracker is None:
            pred = self.receiver.prediction(belief.mean, belief.cov, est.action)
            self._prediction = pred
            self._metric = pred.shift_metric()
            self._weight = np.linalg.inv(pred.S)
            self._scatter = np.linalg.inv(self._metric)
            return
        pred, J = self.tracker.jacobians(est)
        self._prediction = pred
        T = self.tracker.innovation_cov(pred, J)
        N = pred.H @ pred.cov @ pred.shift_metric()  # nu* = N delta (reading_from)
        self._weight = np.linalg.inv(T)
        metric = N.T @ self._weight @ N
        self._metric = 0.5 * (metric + metric.T)
        self._scatter = self.tracker.belief_scatter(pred, J)
        n = self.receiver.sensor.n_towers
        inflation = innovation_inflation(pred.S, T)
        self.budgets = stealth_budgets(self.detectors, n, self.alarm_budget, inflation)

    def constraint(self) -> StageConstraint | None:
        """The stage constraint of this stage's C-OPT: the polygon rows and the gates' rows."""
        gain = self.receiver.gain
        parts = [self._gate_rows(g, gain) for g in self.gates]
        lam = self._lambda_max()
        if lam is not None and math.isfinite(lam):
            L = np.linalg.cholesky(self._metric)  # M = L L^T, |L^T delta|^2 = delta^T M delta
            angles = 2.0 * np.pi * (np.arange(POLYGON_SIDES) + 0.5) / POLYGON_SIDES
            normals = np.column_stack([np.cos(angles), np.sin(angles)]) @ L.T  # rows a_j^T L^T
            radius = math.sqrt(lam) * math.cos(math.pi / POLYGON_SIDES)
            policy_map = np.hstack([np.zeros((2, 2)), gain * np.eye(2)])  # u^r_i = K_r [0,I] z
            rows = np.full(POLYGON_SIDES, radius)
            lower = np.full(POLYGON_SIDES, -np.inf)  # one-sided: the polygon's inside
            parts.append(StageConstraint(-normals @ policy_map, normals, lower, rows))
        parts = [p for p in parts if p is not None]
        if not parts:
            return None
        return StageConstraint(
            np.vstack([p.F for p in parts]),
            np.vstack([p.G for p in parts]),
            np.concatenate([p.lower for p in parts]),
            np.concatenate([p.upper for p in parts]),
        )

    def _gate_rows(self, gate: Any, gain: float) -> StageConstraint:
        """A ``gate`` detector's box as stage rows, tightened by :data:`GATE_MARGIN_SIGMAS`
        standard deviations of the scatter of the posterior mean about the plan (``K S K^T =
        M^-1`` when omniscient, the tracker's when not): the producer plans the mean, the
        noise (and its own errors) move it."""
        rows = stage_constraint(gate.linear_form(), gain)
        spread = rows.G @ self._scatter @ rows.G.T
        margin = GATE_MARGIN_SIGMAS * np.sqrt(np.maximum(np.diag(spread), 0.0))
        mid = 0.5 * (rows.lower + rows.upper)
        lower = np.minimum(rows.lower + margin, mid)  # a box narrower than the margin: its centre
        upper = np.maximum(rows.upper - margin, mid)
        return StageConstraint(rows.F, rows.G, lower, upper)

    def _solve(self, z: np.ndarray) -> np.ndarray:
        """``u_k`` of this stage's C-OPT(k, N), condensed (``z_{k+j} = Phi_j z_k + Gamma_j
        U``) and handed to DAQP; the prediction and the Hessian are built once, the
        constraint rows (which move with ``M_k``) every stage."""
        from illusion.solvers.condensed import CondensedRows
        from illusion.solvers.qp import make_qp_solver

        if self._condensed is None:
            self._condensed = CondensedRows(self.A, self.B, self.Q, self.R, self.horizon)
        qp = self._condensed
        constraint = self.constraint()
        f = qp.f_of_z @ z
        if constraint is None:
            U = make_qp_solver(self.solver, qp.H, np.zeros((0, qp.H.shape[0]))).solve(f, [], [])
        else:
            C, E = qp.rows(constraint.F, constraint.G)
            lower = np.tile(constraint.lower, qp.steps) - E @ z
            upper = np.tile(constraint.upper, qp.steps) - E @ z
            U = make_qp_solver(self.solver, qp.H, C).solve(f, lower, upper)
        return U[: self.B.shape[1]]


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
