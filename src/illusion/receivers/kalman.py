"""Receivers under noise with Gaussian beliefs: ``least-squares`` and ``kalman``.

Both read the noisy intensities through their own sensor model (law, calibration and noise
model, :mod:`illusion.receivers.estimation`) and hold a :class:`~illusion.istate.Gaussian`
I-state, read on its ``1 - alpha`` credible ellipse (docs/paper-notes.md, "I-states beyond
points"); they act on its mean by the paper's policy (eq. receiver_policy).

* ``least-squares`` (:class:`LeastSquaresReceiver`): no memory; each stage's I-state is the
  maximum-likelihood fix of that stage's readings with its covariance ``(H^T W H)^-1``.
* ``kalman`` (:class:`KalmanReceiver`): an extended Kalman filter on the position with the
  motion model ``x_{k+1} = x_k + u^r_k + w_k``, ``w_k ~ N(0, q^2 I)`` (``process_noise = q``)
  and the readings in the noise model's measurement space as measurements. Its innovation
  ``nu_k`` and innovation covariance ``S_k`` (:class:`KalmanBelief`) are what the chi-square
  detectors test. At stage 1 it has no prior: it starts from the maximum-likelihood fix of
  the first reading (and has no innovation yet).

The producer's side (omniscient: it reads the filter's mean and covariance) is
:meth:`KalmanReceiver.prediction` and :meth:`KalmanReceiver.intensity_for`: the reading that
moves the filter's mean exactly to a chosen point with the smallest chi-square statistic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from illusion.errors import InfeasibleError, InputError, NumericalError
from illusion.istate import Empty, Gaussian, IState
from illusion.receivers.estimation import linearise, ml_fix
from illusion.receivers.paper import Receiver
from illusion.registry import register
from illusion.world.sensing import CalibratedSensor

__all__ = ["KalmanBelief", "KalmanReceiver", "LeastSquaresReceiver", "Prediction"]

#: The credible level of the Gaussian I-states unless a scenario says otherwise.
DEFAULT_ALPHA = 0.01

_EYE2 = np.eye(2)
_EYE2.setflags(write=False)


def _gain(H: np.ndarray, P: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``S = H P H^T + diag(var)`` (symmetrised) and ``K = P H^T S^-1``."""
    HP = H @ P
    S = HP @ H.T
    S = 0.5 * (S + S.T) + np.diag(var)
    return S, np.linalg.solve(S, HP).T


@dataclass(frozen=True)
class KalmanBelief(Gaussian):
    """A Kalman receiver's I-state: the posterior ``N(mean, cov)`` and how it was reached.

    Attributes
    ----------
    innovation : (n_towers,) array or None
        ``nu_k = z_k - h(x_k^-)``; ``None`` at stage 1 (no prior).
    innovation_cov : (n_towers, n_towers) array or None
        ``S_k = H P^- H^T + R``.
    residual : float
        For the ML fix (stage 1 and the least-squares receiver): its weighted residual
        ``sum ((z - h(x)) / std)^2``, else the posterior's (``nan`` when not computed).
    """

    innovation: np.ndarray | None = None
    innovation_cov: np.ndarray | None = None
    residual: float = float("nan")

    @property
    def nis(self) -> float | None:
        """``nu^T S^-1 nu``, the normalised innovation squared (``None`` at stage 1)."""
        if self.innovation is None:
            return None
        return float(self.innovation @ np.linalg.solve(self.innovation_cov, self.innovation))


@dataclass(frozen=True)
class Prediction:
    """The filter's prediction step from ``(mean, cov)`` and the action ``u^r``.

    Attributes
    ----------
    mean, cov : (2,), (2, 2) arrays
        ``x^- = mean + u^r``, ``P^- = cov + q^2 I``.
    z : (n_towers,) array
        ``h(x^-)`` in the measurement space.
    H : (n_towers, 2) array
    var : (n_towers,) array
        The readings' variances ``std^2`` at ``x^-`` (``R = diag(var)``).
    S : (n_towers, n_towers) array
        ``H P^- H^T + R``.
    K : (2, n_towers) array
        ``P^- H^T S^-1``.
    """

    mean: np.ndarray
    cov: np.ndarray
    z: np.ndarray
    H: np.ndarray
    var: np.ndarray
    S: np.ndarray
    K: np.ndarray

    @property
    def R(self) -> np.ndarray:
        """``diag(var)``, the readings' covariance."""
        return np.diag(self.var)

    def shift_metric(self) -> np.ndarray:
        """``M = (K S K^T)^-1``, ``(2, 2) array``: moving the posterior mean by ``delta`` from
        ``x^-`` takes an innovation of at least ``delta^T M delta`` in ``nu^T S^-1 nu`` (the
        minimum is reached by :meth:`KalmanReceiver.intensity_for`)."""
        KSK = self.K @ self.S @ self.K.T
        return np.linalg.inv(0.5 * (KSK + KSK.T))


def _noise_needed(sensor: CalibratedSensor, model: str) -> None:
    if sensor.noise.is_none:
        raise InputError(
            "noise",
            f"the {model!r} receiver needs a noise model: set [world] noise or [receiver] noise",
        )


@dataclass(frozen=True)
class LeastSquaresReceiver(Receiver):
    """The maximum-likelihood fix of each stage's readings, with no memory.

    Parameters
    ----------
    alpha : float
        The credible level of the I-state's ellipse, ``0 < alpha < 1``.
    """

    alpha: float = DEFAULT_ALPHA
    model: ClassVar[str] = "least-squares"

    def __post_init__(self) -> None:
        super().__post_init__()
        _noise_needed(self.sensor, self.model)
        _check_alpha(self.alpha)

    def itf(self, istate_prev: IState | None, action_prev: Any, y: np.ndarray) -> IState:
        """The ML fix of ``y`` (:func:`~illusion.receivers.estimation.ml_fix`) as a Gaussian."""
        return _fix_belief(self.sensor, y, self.alpha)


@dataclass(frozen=True)
class KalmanReceiver(Receiver):
    """An extended Kalman filter on ``omega^r`` with motion model ``x + u^r + w``.

    Parameters
    ----------
    process_noise : float
        ``q > 0``, the standard deviation per axis of ``w`` in its motion model.
    alpha : float
        The credible level of the I-state's ellipse.
    """

    process_noise: float = field(kw_only=True)  # required: a noise level is never a default
    alpha: float = DEFAULT_ALPHA
    model: ClassVar[str] = "kalman"

    def __post_init__(self) -> None:
        super().__post_init__()
        _noise_needed(self.sensor, self.model)
        _check_alpha(self.alpha)
        q = self.process_noise
        if isinstance(q, bool) or not (isinstance(q, (int, float)) and np.isfinite(q) and q > 0):
            raise InputError("process_noise", f"must be a finite number > 0, got {q!r}")

    def prediction(self, mean: np.ndarray, cov: np.ndarray, action: np.ndarray) -> Prediction:
        """The prediction step ``x^- = mean + u^r``, ``P^- = cov + q^2 I`` and the linearised
        measurement model at ``x^-`` (:func:`~illusion.receivers.estimation.linearise`):
        ``S = H P^- H^T + R``, ``K = P^- H^T S^-1``."""
        x = np.asarray(mean, dtype=float) + np.asarray(action, dtype=float)
        P = np.asarray(cov, dtype=float) + self.process_noise**2 * _EYE2
        lin = linearise(self.sensor, x)
        var = lin.std * lin.std
        S, K = _gain(lin.H, P, var)
        return Prediction(x, P, lin.z, lin.H, var, S, K)

    def itf(self, istate_prev: IState | None, action_prev: Any, y: np.ndarray) -> IState:
        """``iota_k``: the EKF update of ``iota_{k-1}`` by ``u^r_{k-1}`` and ``y_k`` (Joseph
        form ``(I - K H) P^- (I - K H)^T + K R K^T``, so the covariance stays symmetric
        positive definite); the ML fix at stage 1.

        Its innovation ``nu_k = z_k - h(x^-)`` and ``S_k`` are kept in the
        :class:`KalmanBelief`. A reading that is not finite, or not positive under
        log-normal noise, gives the empty I-state with the reason."""
        y = np.asarray(y, dtype=float)
        if istate_prev is None:
            return _fix_belief(self.sensor, y, self.alpha)
        if not isinstance(istate_prev, Gaussian):
            raise InputError("istate_prev", "the Kalman receiver's I-state is a Gaussian belief")
        with np.errstate(all="ignore"):
            z = self.sensor.noise.to_measurement(y)
        if not np.isfinite(z.sum()):
            bad = int(np.flatnonzero(~np.isfinite(z))[0])
            return Empty(
                f"the measured intensity r^({bad + 1}) = {y[bad]!r} is not "
                + ("finite" if not np.isfinite(y[bad]) else "positive")
                + f" (a {self.sensor.noise.kind} reading): the filter cannot use it"
            )
        pred = self.prediction(istate_prev.mean, istate_prev.cov, action_prev)
        K = pred.K
        nu = z - pred.z
        IKH = _EYE2 - K @ pred.H
        cov = IKH @ pred.cov @ IKH.T + (K * pred.var) @ K.T
        return KalmanBelief(pred.mean + K @ nu, 0.5 * (cov + cov.T), self.alpha, nu, pred.S)

    def reading_for(self, target: np.ndarray, istate: IState, action: np.ndarray) -> np.ndarray:
        """The reading (``(n_towers,)`` intensities) that moves the filter's next mean exactly
        to ``target`` from ``istate`` after the action ``action``.

        With ``delta = target - x^-``, the innovation ``nu = S K^T (K S K^T)^-1 delta =
        H P^- M delta`` (``M`` of :meth:`Prediction.shift_metric`) is the one of least
        ``nu^T S^-1 nu`` with ``K nu = delta``. It lies in the range of ``H``: for a small
        shift it is, to first order, the reading of the point ``x^- + P^- M delta``; for a
        large one it is no point's reading, and a trilateration residual sees it.

        Raises
        ------
        InfeasibleError
            When that reading is not a positive intensity (additive noise, a large shift).
        """
        return self.reading_from(self.prediction(istate.mean, istate.cov, action), target)

    def reading_from(self, pred: Prediction, target: np.ndarray) -> np.ndarray:
        """:meth:`reading_for` from the filter's :meth:`prediction` already made."""
        delta = np.asarray(target, dtype=float) - pred.mean
        nu = pred.H @ (pred.cov @ (pred.shift_metric() @ delta))
        with np.errstate(over="ignore"):
            reading = self.sensor.noise.from_measurement(pred.z + nu)
        if not (np.all(np.isfinite(reading)) and reading.min() > 0):
            raise InfeasibleError(
                f"no positive intensity gives the reading that moves the filter by {delta.tolist()}"
            )
        return reading

    def intensity_for(
        self, target: np.ndarray, position: np.ndarray, istate: IState, action: np.ndarray
    ) -> np.ndarray:
        """The source intensities, by this receiver's own law, that make the robot at its true
        next ``position`` read :meth:`reading_for` (the producer realises it by the world's
        law when it knows the world, :meth:`illusion.producers.producer.Producer.intensities`).
        """
        reading = self.reading_for(target, istate, action)
        d2 = ((self.sensor.towers - np.asarray(position, dtype=float)) ** 2).sum(axis=1)
        return self.sensor.law.source_for_reading(reading, d2)


def _fix_belief(sensor: CalibratedSensor, y: np.ndarray, alpha: float) -> IState:
    """The ML fix of ``y`` as a Gaussian I-state (the least-squares receiver's every stage,
    the Kalman receiver's first)."""
    fix = ml_fix(sensor, y)
    if fix.x is None:
        return _no_fix(fix)
    return KalmanBelief(fix.x, fix.cov, alpha, residual=fix.residual)


def _no_fix(fix: Any) -> IState:
    """The empty I-state of readings no fix can use; a numerical failure is an error."""
    if fix.numerical:
        raise NumericalError(fix.why)
    return Empty(fix.why)


def _check_alpha(alpha: float) -> None:
    if isinstance(alpha, bool) or not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise InputError("alpha", f"must be a number in (0, 1), got {alpha!r}")


class GaussianFields(BaseModel):
    """The least-squares receiver's own field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    alpha: float = Field(
        default=DEFAULT_ALPHA, gt=0, lt=1, description="the credible ellipse's level 1 - alpha"
    )


class KalmanFields(GaussianFields):
    """The Kalman receiver's own fields."""

    process_noise: float = Field(
        gt=0, le=1e6, description="q, std per axis of w in its motion model (required)"
    )


def _build_least_squares(section: Any, sensor: CalibratedSensor) -> LeastSquaresReceiver:
    return LeastSquaresReceiver(
        sensor, section.gain, np.array(section.goal), alpha=section.options["alpha"]
    )


def _build_kalman(section: Any, sensor: CalibratedSensor) -> KalmanReceiver:
    options = section.options
    return KalmanReceiver(
        sensor,
        section.gain,
        np.array(section.goal),
        process_noise=options["process_noise"],
        alpha=options["alpha"],
    )


register(
    "receiver",
    "least-squares",
    _build_least_squares,
    uses=("noise",),
    schema=GaussianFields,
    summary="the maximum-likelihood fix of each stage's noisy readings (no memory)",
)
register(
    "receiver",
    "kalman",
    _build_kalman,
    uses=("noise",),
    schema=KalmanFields,
    summary="an extended Kalman filter with motion model x + u^r + w",
)
