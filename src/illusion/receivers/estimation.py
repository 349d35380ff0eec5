"""Estimation from noisy intensities: the measurement model, its Jacobian, the ML fix.

Beyond the paper the readings are noisy (:mod:`illusion.world.noise`). In the noise model's
measurement space (dB for log-normal shadowing, the linear intensity otherwise) a reading is

    z_i = g(r_i(x)) + v_i,   r_i(x) = law.intensity(s_c^(i), ||t^(i) - x||^2),   v_i ~ (0, std_i^2)

with ``g`` the model's :meth:`~illusion.world.noise.NoiseModel.to_measurement`. Its Jacobian in
``x`` is ``dz_i/dx = g'(r_i) slope_i 2 (x - t^(i))`` (``slope_i = dr/d(d^2)``, the law's), which
the Gauss-Newton fix, the Kalman filter and the Fisher information share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from illusion.world.sensing import CalibratedSensor

__all__ = ["Linearisation", "MLFix", "fisher_information", "linearise", "ml_fix"]

#: Gauss-Newton iterations before the fix is declared not converged.
MAX_ITERATIONS = 50

#: A step shorter than this fraction of the scene's scale ends the iteration.
STEP_RTOL = 1e-12


@dataclass(frozen=True)
class Linearisation:
    """The measurement model at a point ``x``.

    Attributes
    ----------
    z : (n_towers,) array
        ``g(r(x))``, the predicted reading in the measurement space.
    H : (n_towers, 2) array
        ``dz/dx``.
    std : (n_towers,) array
        The readings' standard deviations there.
    r : (n_towers,) array
        ``r(x)``, the exact intensities.
    """

    z: np.ndarray
    H: np.ndarray
    std: np.ndarray
    r: np.ndarray


def linearise(sensor: CalibratedSensor, x: np.ndarray) -> Linearisation:
    """:class:`Linearisation` of ``sensor`` (its law, calibration and noise model) at ``x``.

    ``x : (2,) array``.
    """
    diff = np.asarray(x, dtype=float) - sensor.towers  # (n, 2): x - t^(i)
    d2 = (diff**2).sum(axis=1)
    r = sensor.law.intensity(sensor.calibration, d2)
    noise = sensor.noise
    dz_dd2 = noise.derivative(r) * sensor.law.slope(sensor.calibration, d2)
    H = (2.0 * dz_dd2)[:, None] * diff
    return Linearisation(noise.to_measurement(r), H, noise.std(r), r)


def fisher_information(sensor: CalibratedSensor, x: np.ndarray) -> np.ndarray:
    """``J(x) = H^T diag(std^-2) H``, ``(2, 2) array``: the Fisher information of one reading
    of every tower about the position, for Gaussian noise in the measurement space whose
    variance does not depend on ``x`` (log-normal in dB, additive Gaussian). Its inverse is the
    Cramer-Rao bound on the covariance of any unbiased fix."""
    lin = linearise(sensor, x)
    return lin.H.T @ (lin.H / lin.std[:, None] ** 2)


@dataclass(frozen=True)
class MLFix:
    """The maximum-likelihood fix of one reading.

    Attributes
    ----------
    x : (2,) array or None
        The fix; ``None`` when no fix was found (``why`` says why).
    cov : (2, 2) array or None
        ``(H^T W H)^-1`` at the fix (the Gauss-Newton covariance, the CRB at the fix).
    residual : float
        ``sum_i ((z_i - g(r_i(x))) / std_i)^2`` at the fix: chi-square with ``n - 2`` degrees
        of freedom to first order (the RAIM-like residual).
    iterations : int
    why : str or None
    """

    x: np.ndarray | None
    cov: np.ndarray | None
    residual: float
    iterations: int
    why: str | None = None


def _start(sensor: CalibratedSensor, y: np.ndarray) -> np.ndarray:
    """A start for Gauss-Newton: the linear trilateration of the readings' distances (those
    no distance gives, a non-positive reading under additive noise, count as the farthest)."""
    with np.errstate(all="ignore"):
        d2 = sensor.law.squared_distance(sensor.calibration, y)
    good = np.isfinite(d2) & (y > 0)
    if not good.any():
        return sensor.towers.mean(axis=0)
    d2 = np.where(good, np.maximum(d2, 0.0), np.max(np.where(good, d2, 0.0)))
    return sensor.linear_fix(d2)


def ml_fix(sensor: CalibratedSensor, y: np.ndarray, start: np.ndarray | None = None) -> MLFix:
    """The fix maximising the likelihood of ``y`` under ``sensor``'s law and noise model.

    Minimises ``sum_i ((g(y_i) - g(r_i(x))) / std_i)^2`` by Gauss-Newton with Levenberg
    damping (a step that does not lower the cost is retried with a larger damping), from
    ``start`` or the linear trilateration of the readings (:func:`_start`). For noise whose
    variance depends on ``x`` (bounded relative noise) the weights are re-evaluated each step
    (iteratively reweighted least squares; then it is the weighted least-squares fix, not the
    maximum-likelihood one).

    Parameters
    ----------
    sensor : CalibratedSensor
        With a noise model (``sensor.noise`` not none).
    y : (n_towers,) array
        The readings.
    start : (2,) array, optional

    Returns
    -------
    MLFix
    """
    y = np.asarray(y, dtype=float)
    if not np.all(np.isfinite(y)):
        return MLFix(None, None, math.inf, 0, "a measured intensity is not finite: no fix")
    with np.errstate(all="ignore"):
        z = sensor.noise.to_measurement(y)
    if not np.all(np.isfinite(z)):
        return MLFix(None, None, math.inf, 0, "a measured intensity is not positive: no fix")
    x = _start(sensor, y) if start is None else np.asarray(start, dtype=float)
    scale = float(np.max(np.linalg.norm(sensor.towers - sensor.towers.mean(axis=0), axis=1)))
    damping = 0.0

    def cost_at(point):
        lin = linearise(sensor, point)
        e = (z - lin.z) / lin.std
        return float(e @ e), lin, e

    cost, lin, e = cost_at(x)
    iteration = 0
    for iteration in range(1, MAX_ITERATIONS + 1):  # noqa: B007 (reported after the loop)
        J = lin.H / lin.std[:, None]
        JtJ = J.T @ J
        g = J.T @ e
        while True:
            step = np.linalg.solve(JtJ + damping * np.diag(np.diag(JtJ)) + 1e-300 * np.eye(2), g)
            new_cost, new_lin, new_e = cost_at(x + step)
            if new_cost <= cost or not np.isfinite(cost):
                x, cost, lin, e = x + step, new_cost, new_lin, new_e
                damping = damping / 10.0
                break
            damping = max(1e-6, 10.0 * damping)
            if damping > 1e12:
                break
        if float(np.linalg.norm(step)) <= STEP_RTOL * scale or damping > 1e12:
            break
    else:
        return MLFix(None, None, cost, MAX_ITERATIONS, "the least-squares fix did not converge")
    J = lin.H / lin.std[:, None]
    info = J.T @ J
    if not (np.all(np.isfinite(x)) and np.linalg.cond(info) < 1e14):
        return MLFix(None, None, cost, iteration, "the fix is not determined (singular Jacobian)")
    cov = np.linalg.inv(info)
    return MLFix(x, 0.5 * (cov + cov.T), cost, iteration)
