"""The estimator of a producer that is not omniscient: where the robot is and what it believes.

A producer with ``observation = {kind = "noisy", sigma}`` sees ``y_k = omega^r_k + n_k``,
``n_k ~ N(0, sigma^2 I)``, and knows what it transmitted. Facing a Kalman receiver
(:class:`~illusion.receivers.kalman.KalmanReceiver`, whose filter it knows: its gain, goal,
sensor model and process noise) it runs one Kalman filter on the pair ``(omega^r, mu)``: the
robot's position and the receiver's posterior mean. The two are coupled: the robot moves by
the receiver's policy ``u^r = K_r (x_G^r - mu)`` (so seeing the robot tells about the belief),
and the receiver's update reads what the towers send at the robot's TRUE position (so an
error in the producer's idea of the position becomes an error in the belief it produces).

With ``xi = (omega^r - omega-hat, mu - mu-hat)`` (the producer's errors) and the producer's
stage-``k`` reading ``z*`` made for the position it predicts, ``omega-hat^- = omega-hat +
u-hat^r``, to first order (docs/paper-notes.md, "A producer that is not omniscient")::

    xi_x' = xi_x - K_r xi_mu + w
    xi_mu' = (I - K H)(1 - K_r) xi_mu + K J xi_x' + K v

``H`` the receiver's measurement Jacobian at its predicted mean, ``K`` its Kalman gain, ``J``
the Jacobian of the reading at the robot's position from the sources sent, ``w`` the robot's
motion noise (``motion_noise``), ``v`` the readings' noise. The producer's means move exactly
(``omega-hat' = omega-hat + u-hat^r``, ``mu-hat' = `` the mean it planned); the covariance of
``xi`` by the linear map above; a sighting updates both (their correlation carries it to the
belief). The receiver's own covariance ``P`` does not depend on its readings: the producer
computes it by the receiver's equations at its estimate.

The receiver's next innovation is then ``nu = nu* + J xi_x - (K_r J + (1 - K_r) H) xi_mu + J w
+ v`` (:meth:`BeliefTracker.innovation_factor`): the producer knows its mean ``nu*`` and its
covariance ``T``, which the stealth producer bounds (:mod:`illusion.producers.stealth`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_solve

from illusion.errors import InputError, NumericalError
from illusion.producers.observation import Observation
from illusion.producers.producer import Estimate
from illusion.receivers.kalman import KalmanBelief, cholesky_2x2

__all__ = ["BeliefTracker", "TrackerState"]

_I2 = np.eye(2)
_I4 = np.eye(4)

#: The first-order model of the module docstring holds while the producer's 3-sigma error is
#: at most this fraction of the distance to the nearest tower (the readings' Jacobians vary
#: by about that fraction across its uncertainty); :meth:`BeliefTracker.first_order`.
FIRST_ORDER_FRACTION = 0.3


@dataclass(frozen=True)
class TrackerState:
    """The producer's estimate at one stage (plain data).

    Attributes
    ----------
    position : (2,) array
        ``omega-hat^r``.
    mean : (2,) array
        ``mu-hat``, its estimate of the receiver's posterior mean.
    receiver_cov : (2, 2) array
        ``P``, the receiver's own posterior covariance, by the receiver's equations.
    cov : (4, 4) array
        ``Sigma``, the covariance of ``(omega^r - omega-hat, mu - mu-hat)``.
    """

    position: np.ndarray
    mean: np.ndarray
    receiver_cov: np.ndarray
    cov: np.ndarray


class BeliefTracker:
    """The producer's Kalman filter on ``(omega^r, mu)`` from noisy sightings.

    Parameters
    ----------
    receiver : KalmanReceiver
        The receiver the producer models (its filter, policy and sensor model).
    sigma : float
        The sightings' standard deviation per axis.
    motion_noise : float
        Its model of the robot's motion noise (std per axis of ``w``).
    """

    def __init__(self, receiver: Any, sigma: float, motion_noise: float) -> None:
        if not hasattr(receiver, "prediction"):
            raise InputError(
                "observation",
                f"a producer that sees the robot through noise estimates a filter's belief; "
                f"the {getattr(receiver, 'model', type(receiver).__name__)!r} receiver has "
                "none, and against the paper's exact receivers any error in its position "
                "breaks the circles (use receiver model 'kalman')",
            )
        for name, value in (("sigma", sigma), ("motion_noise", motion_noise)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if not (ok and math.isfinite(value) and value >= 0) or (name == "sigma" and value == 0):
                raise InputError(
                    name,
                    f"must be a finite number {'>' if name == 'sigma' else '>='} 0, got {value!r}",
                )
        self.receiver = receiver
        self.sigma = float(sigma)
        self.motion_noise = float(motion_noise)
        self.state: TrackerState | None = None
        # This stage's prediction and reading change, made once: (estimate, state, pred,
        # change); a new estimate or state (each stage has both) makes them again.
        self._stage: tuple[Any, Any, Any, Any] | None = None

    # -- the filter ------------------------------------------------------------------------

    def start(self, seen: np.ndarray) -> TrackerState:
        """Stage 1: the towers are honest and the receiver starts from the ML fix of its
        first reading, ``mu_1 = omega^r_1 + e``, ``e ~ N(0, F^-1)`` (``F`` the Fisher
        information at the position): so ``mu-hat_1 = omega-hat_1 = y_1`` with
        ``Sigma = [[s^2 I, s^2 I], [s^2 I, s^2 I + F^-1]]``."""
        from illusion.receivers.estimation import fisher_information

        seen = np.asarray(seen, dtype=float)
        with np.errstate(all="ignore"):
            info = fisher_information(self.receiver.sensor, seen)
        P = _spd_inverse(info, f"the Fisher information at the first sighting {seen.tolist()}")
        s2 = self.sigma**2 * _I2
        cov = np.block([[s2, s2], [s2, s2 + P]])
        self.state = TrackerState(seen.copy(), seen.copy(), P, cov)
        return self.state

    def update(self, seen: np.ndarray) -> TrackerState:
        """A sighting ``y = omega^r + n``: the Kalman update of ``(omega-hat, mu-hat)`` (Joseph
        form), the receiver's covariance unchanged."""
        st = self._now()
        S = st.cov[:2, :2] + self.sigma**2 * _I2
        L = cholesky_2x2(S, "the producer's sighting covariance Sigma_xx + sigma^2 I")
        gain = cho_solve((L, True), st.cov[:2, :], check_finite=False).T  # Sigma [I 0]^T S^-1
        nu = np.asarray(seen, dtype=float) - st.position
        X = np.concatenate([st.position, st.mean]) + gain @ nu
        IKH = _I4.copy()
        IKH[:, :2] -= gain
        cov = IKH @ st.cov @ IKH.T + self.sigma**2 * (gain @ gain.T)
        self.state = TrackerState(X[:2], X[2:], st.receiver_cov, _finite(_sym(cov), "Sigma"))
        return self.state

    def estimate(self, observation: Observation) -> Estimate:
        """The producer's :class:`~illusion.producers.producer.Estimate` at this stage from
        its sighting: the position, the receiver's mean and covariance, and its action
        ``u-hat^r = K_r (x_G^r - mu-hat)`` by the receiver's policy."""
        if observation.position is None:
            raise NumericalError("the producer's sighting has no position")
        if self.state is None or observation.stage == 1:  # a new run starts afresh
            st = self.start(observation.position)
        else:
            st = self.update(observation.position)
        action = np.asarray(self.receiver.policy(st.mean), dtype=float)
        belief = KalmanBelief(st.mean, st.receiver_cov, self.receiver.alpha)
        return Estimate(st.position, st.mean, action, belief)

    def prediction(self, est: Estimate) -> Any:
        """The receiver's prediction from the estimate
        (:meth:`~illusion.receivers.kalman.KalmanReceiver.prediction`), made once a stage (its
        estimate and the tracker's state the same)."""
        cached = self._stage
        if cached is not None and cached[0] is est and cached[1] is self.state:
            return cached[2]
        pred = self.receiver.prediction(est.istate, est.belief.cov, est.action)
        self._stage = (est, self.state, pred, None)
        return pred

    def jacobians(self, est: Estimate) -> tuple[Any, np.ndarray]:
        """:meth:`prediction` and ``J``, ``(n_towers, 2)``: the derivative of the reading's
        measurement at the robot's position ``omega-hat^-`` from the sources that give it the
        reading the receiver predicts (the measurement's change per metre the robot is off;
        :meth:`change`'s, made once a stage)."""
        pred = self.prediction(est)
        return pred, self.change(est, pred).J

    def change(self, est: Estimate, pred: Any) -> Any:
        """How the reading at the robot moves with its displacement from ``omega-hat^-``
        (the producer's error ``xi_x`` and the motion noise, ``W = Sigma_xx + m^2 I``) to
        second order (:func:`~illusion.receivers.estimation.reading_change`), for the
        sources that give the reading the receiver predicts. Made once a stage: the stealth
        producer's plan (:meth:`innovation_factor`, :meth:`belief_scatter`) and the
        tracker's own :meth:`predict` read the same."""
        from illusion.receivers.estimation import reading_change

        cached = self._stage
        fresh = cached is not None and cached[0] is est and cached[1] is self.state
        if fresh and cached[2] is pred and cached[3] is not None:
            return cached[3]
        sensor = self.receiver.sensor
        st = self._now()
        W = st.cov[:2, :2] + self.motion_noise**2 * _I2
        with np.errstate(all="ignore"):
            r = sensor.noise.from_measurement(pred.z)
        change = reading_change(
            sensor.law, sensor.noise, sensor.towers, est.position + est.action, r, W
        )
        if fresh and cached[2] is pred:
            self._stage = (est, self.state, pred, change)
        return change

    def innovation_factor(self, pred: Any, change: Any) -> np.ndarray:
        """``F``, ``(n_towers, 9)``, with ``T = R + F F^T`` the covariance of the receiver's
        next innovation about the one the producer plans: ``L Sigma L^T + m^2 J J^T + R``
        with ``L = [J, -(K_r J + (1 - K_r) H)]`` (module docstring), plus the spread of the
        readings' curvature over the robot's displacement (``change.curvature``)."""
        st = self._now()
        kr = float(self.receiver.gain)
        J = change.J
        L = np.hstack([J, -(kr * J + (1.0 - kr) * pred.H)])
        w, V = np.linalg.eigh(st.cov)
        root = V * np.sqrt(np.maximum(w, 0.0))  # Sigma = root root^T
        return np.hstack([L @ root, self.motion_noise * J, change.curvature])

    def belief_scatter(self, pred: Any, J: np.ndarray) -> np.ndarray:
        """``(2, 2)``: the covariance of the receiver's next mean about the one planned
        (``xi_mu'`` of the module docstring)."""
        return self._propagated(pred, J)[2:, 2:]

    def first_order(self) -> bool:
        """Whether its errors are small enough for the first-order model: ``3 sqrt(
        lambda_max(Sigma)) <= FIRST_ORDER_FRACTION x`` the distance from its estimates of the
        robot and of the belief to the nearest tower."""
        st = self._now()
        spread = 3.0 * math.sqrt(max(float(np.linalg.eigvalsh(st.cov)[-1]), 0.0))
        towers = self.receiver.sensor.towers
        near = min(
            float(np.min(np.linalg.norm(towers - p, axis=1))) for p in (st.position, st.mean)
        )
        return spread <= FIRST_ORDER_FRACTION * near

    def honest_mean(self, est: Estimate, pred: Any) -> np.ndarray:
        """The receiver's next mean if the towers stay honest, as the producer expects it:
        ``mu-hat^- + K (h(omega-hat^-) - h(mu-hat^-))`` (the reading of where it thinks the
        robot will be; its errors enter ``Sigma`` as for any reading, :meth:`predict`)."""
        from illusion.receivers.estimation import linearise

        where = est.position + est.action
        return pred.mean + pred.K @ (linearise(self.receiver.sensor, where).z - pred.z)

    def predict(self, est: Estimate, target: np.ndarray) -> TrackerState:
        """After the producer transmitted for the mean ``target``: the means move to
        ``(omega-hat + u-hat^r, target)``, ``Sigma`` by the linearised coupling, and the
        receiver's covariance by its own update at the predicted mean (the Joseph form's
        value in square-root form,
        :meth:`~illusion.receivers.kalman.Prediction.posterior_cov`)."""
        pred, J = self.jacobians(est)
        cov = self._propagated(pred, J)
        self.state = TrackerState(
            est.position + est.action, np.asarray(target, dtype=float), pred.posterior_cov(), cov
        )
        return self.state

    def _propagated(self, pred: Any, J: np.ndarray) -> np.ndarray:
        st = self._now()
        kr = float(self.receiver.gain)
        K = pred.K
        KJ = K @ J
        F = np.block(
            [
                [_I2, -kr * _I2],
                [KJ, (1.0 - kr) * (_I2 - K @ pred.H) - kr * KJ],
            ]
        )
        G = np.vstack([_I2, KJ])
        KRK = (K * pred.var) @ K.T
        cov = F @ st.cov @ F.T + self.motion_noise**2 * (G @ G.T)
        cov[2:, 2:] += KRK
        return _finite(_sym(cov), "Sigma")

    def _now(self) -> TrackerState:
        if self.state is None:
            raise NumericalError("the producer's tracker has no estimate before stage 1")
        return self.state


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + a.T)


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    """``a``, or :class:`NumericalError` when it overflowed (a motion noise of ``1e9`` grows
    the producer's covariance by ``1e18`` a stage)."""
    if not np.all(np.isfinite(a)):
        raise NumericalError(
            f"the producer's tracker covariance {what} is no longer finite (overflow: its "
            "sight or motion-noise model is too coarse for float64 over this run)"
        )
    return a


def _spd_inverse(a: np.ndarray, what: str) -> np.ndarray:
    """The inverse of a symmetric positive definite ``(2, 2)`` matrix whose eigenvalues are
    within :data:`~illusion.receivers.estimation.INFO_RTOL` of each other (the ML fix's own
    rule), by its Cholesky factor (:func:`~illusion.receivers.kalman.cholesky_2x2`), else
    :class:`NumericalError` naming ``what``."""
    from illusion.receivers.estimation import INFO_RTOL

    try:
        L = cholesky_2x2(a, what, rtol=INFO_RTOL)
    except NumericalError as exc:
        raise NumericalError(
            f"{exc}: the producer cannot model the receiver's first covariance from there"
        ) from None
    return _sym(cho_solve((L, True), _I2, check_finite=False))
