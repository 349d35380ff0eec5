"""Estimation from noisy intensities: the measurement model, its Jacobian, the ML fix.

Beyond the paper the readings are noisy (:mod:`illusion.world.noise`). In the noise model's
measurement space (dB for log-normal shadowing, the linear intensity otherwise) a reading is

    z_i = g(r_i(x)) + v_i,   r_i(x) = law.intensity(s_c^(i), ||t^(i) - x||^2),   v_i ~ (0, std_i^2)

with ``g`` the model's :meth:`~illusion.world.noise.NoiseModel.to_measurement`. Its Jacobian in
``x`` is ``dz_i/dx = g'(r_i) slope_i 2 (x - t^(i))`` (``slope_i = dr/d(d^2)``, the law's), which
the ML fix, the Kalman filter and the Fisher information share.

The ML fix (:func:`ml_fix`) minimises the weighted residuals by damped Newton steps from the
linear trilateration and from the cost's local minima on a grid (the cost of a
received-signal-strength fix has several where the readings disagree); every failure comes
back as a reason (:attr:`MLFix.why`), never as a silent point. :func:`ml_fix_batch` iterates
many readings at once from given starts (studies of many draws).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from illusion.world.sensing import EPS, PRECISION_FRACTION, ROUNDOFF_STEPS, CalibratedSensor

__all__ = [
    "Linearisation",
    "MLFix",
    "ReadingChange",
    "fisher_information",
    "linearise",
    "ml_fix",
    "ml_fix_batch",
    "reading_change",
]

#: Newton iterations before a descent is declared not converged.
MAX_ITERATIONS = 100

#: A step shorter than this fraction of the scene's scale (the point's distance to the
#: towers' centroid plus their extent) ends the iteration.
STEP_RTOL = 1e-10

#: The log-polar grid of starts (``_grid_starts``): radii, angles, starts kept.
GRID_RADII = 30
GRID_ANGLES = 36
GRID_STARTS = 3

#: The perceived circles searched for a start (``_grid_starts``): those of the towers
#: read nearest, where a dominating reading puts the minimum. Every circle costs
#: ``GRID_ANGLES`` evaluations of all ``n`` towers, so all of them made the fix ``O(n^2)``
#: (4.6 GB and 18 s at 2,000 towers); this many keep it ``O(n)``, and scenes of up to this
#: many towers search every circle as before.
GRID_CIRCLES = 8

#: The most values one step of the grid's cost holds at once (points x towers, 2 MB of
#: float64 per temporary): the grid's memory is bounded whatever the number of towers.
GRID_CHUNK_VALUES = 1 << 18

#: Gauss-Newton iterations before the cost's full Hessian is used (``_descend``).
GAUSS_NEWTON_FIRST = 10

#: The central-difference step of the cost's Hessian, relative to the distance to the
#: nearest tower.
HESSIAN_STEP = 1e-5

#: A Newton decrement ``g^T B^-1 g`` (about the cost still to gain, chi-square units) below
#: this ends the iteration: the fix is then within ``1e-6`` of its own standard deviation.
DECREMENT_ATOL = 1e-12

#: The line search's sufficient decrease (Armijo's constant).
ARMIJO = 1e-4

#: The line search gives up below this step (a minimum to round-off): 2^-67.
LINE_SEARCH_FLOOR = 1e-20

#: The most evaluations of the readings' model (each ``O(n)`` in the towers) one
#: :func:`ml_fix` makes, per tower: the grid and the circles' points, then at most
#: ``GRID_STARTS + 2`` descents of ``MAX_ITERATIONS`` iterations, each one cost and Jacobian,
#: four for the Hessian and at most 67 halvings of the line search. So a fix costs ``O(n)``:
#: about 0.2 s at 5,000 towers in practice, ``3.7e4 n`` evaluations at worst (``n <=
#: MAX_TOWERS``, :mod:`illusion.config.scenario`), and its memory is bounded by
#: :data:`GRID_CHUNK_VALUES`.
ML_FIX_EVALUATIONS_PER_TOWER = (GRID_RADII + GRID_CIRCLES) * GRID_ANGLES + (
    GRID_STARTS + 2
) * MAX_ITERATIONS * (1 + 4 + 67)

#: The information ``J^T W J`` at the fix is singular when ``sigma_min / sigma_max`` is below
#: this (the covariance would be round-off).
INFO_RTOL = 1e-14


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
    d2 = diff[:, 0] ** 2 + diff[:, 1] ** 2  # (diff**2).sum(axis=1), without a reduction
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


#: The relative step in ``d^2`` of the difference that gives a reading's second derivative
#: (:func:`reading_change`), relative to the law's own scale there, ``offset + d^2`` (the
#: calibrated law varies on ``1 + d^2``, the others on ``d^2``): truncation ``~1e-8``,
#: round-off ``~1e-12`` relative.
CURVATURE_STEP = 1e-4


@dataclass(frozen=True)
class ReadingChange:
    """How the robot's own motion noise changes the readings of fixed sources, to second
    order (:func:`reading_change`).

    Attributes
    ----------
    J : (n_towers, 2) array
        ``dm_i / dx``, the measurement's gradient at the position for the sources held.
    bias : (n_towers,) array
        ``E[m(x + w)] - m(x) = 1/2 tr(A_i W)`` (``A_i`` the Hessian).
    curvature : (n_towers, 3) array
        ``Q`` with ``Q Q^T = Cov(1/2 w^T A_i w, 1/2 w^T A_j w) = 1/2 tr(A_i W A_j W)``.
    """

    J: np.ndarray
    bias: np.ndarray
    curvature: np.ndarray


def reading_change(
    law, noise, towers: np.ndarray, x: np.ndarray, r: np.ndarray, W: np.ndarray
) -> ReadingChange:
    """The change ``m_i(x + w) - m_i(x)`` of each tower's measurement ``m_i = g(s_i
    phi(d_i^2))`` when the sources ``s_i`` are held at the values read as ``r`` at ``x``
    (``g`` the noise model's :meth:`~illusion.world.noise.NoiseModel.to_measurement`, ``phi``
    the law) and the robot is off by ``w ~ N(0, W)``: its moments to second order, ``J w +
    1/2 w^T A_i w`` with Gaussian ``w`` (:class:`ReadingChange`).

    With ``psi(d^2) = g(s phi(d^2))`` and ``delta = x - t^(i)``: ``J_i = 2 psi' delta``,
    ``A_i = 4 psi'' delta delta^T + 2 psi' I``; ``psi'`` from the law's slope, ``psi''`` by a
    difference of ``psi'`` (any law) over ``h = CURVATURE_STEP (offset + d^2)``
    (:data:`CURVATURE_STEP`; ``offset`` the law's, 1 for the paper's ``s / (1 + d^2)``):
    central where ``d^2 >= h``, else the one-sided ``(-3 psi'(d^2) + 4 psi'(d^2 + h) -
    psi'(d^2 + 2 h)) / (2 h)`` (as accurate, and never at a negative ``d^2``). On a tower of
    a law with no offset (``d^2 = 0``) the step is that fraction of the towers' extent
    squared: ``psi''`` is multiplied by ``delta delta^T = 0`` there, so any finite value
    serves, and the paper's law is smooth there.
    With ``W = C C^T`` and ``B_i = C^T A_i C``: the bias is ``1/2 tr(B_i)`` and the
    covariance ``1/2 tr(B_i B_j)`` (Gaussian fourth moments), whose factor rows are
    ``(B_11, sqrt(2) B_12, B_22) / sqrt(2)``. For the log laws in dB ``tr(A_i) = 0`` (``log
    d`` is harmonic in the plane): the bias of an isotropic ``W`` vanishes, the spread does
    not.

    ``towers : (n, 2)``, ``x : (2,)``, ``r : (n,)`` (positive), ``W : (2, 2)`` symmetric
    positive semi-definite. Values that are not finite (a robot on a free-space tower, whose
    reading is infinite) are returned as they are; the caller says so.
    """
    diff = np.asarray(x, dtype=float) - towers
    d2 = (diff * diff).sum(axis=1)
    w, V = np.linalg.eigh(0.5 * (np.asarray(W, dtype=float) + np.asarray(W, dtype=float).T))
    C = V * np.sqrt(np.maximum(w, 0.0))  # W = C C^T
    with np.errstate(all="ignore"):
        source = law.source_for_reading(np.asarray(r, dtype=float), d2)

        def slope(q: np.ndarray) -> np.ndarray:  # psi'(q)
            return noise.derivative(law.intensity(source, q)) * law.slope(source, q)

        first = slope(d2)
        h = CURVATURE_STEP * (float(getattr(law, "offset", 0.0)) + d2)
        if not np.all(h > 0):  # on a tower of a law with no offset: the towers' scale
            extent = float(np.max(np.ptp(towers, axis=0)))
            h = np.where(h > 0, h, CURVATURE_STEP * extent * extent)
        up = slope(d2 + h)
        near = d2 < h  # a central difference would read psi' at a negative d^2
        second = (up - slope(np.where(near, d2, d2 - h))) / (2.0 * h)
        if near.any():
            onesided = (-3.0 * first + 4.0 * up - slope(d2 + 2.0 * h)) / (2.0 * h)
            second = np.where(near, onesided, second)
        J = (2.0 * first)[:, None] * diff
        # B_i = C^T A_i C = a_i (C^T delta)(C^T delta)^T + b_i C^T C
        a, b = 4.0 * second, 2.0 * first
        e = diff @ C  # (n, 2): C^T delta_i
        CtC = C.T @ C
        B11 = a * e[:, 0] ** 2 + b * CtC[0, 0]
        B12 = a * e[:, 0] * e[:, 1] + b * CtC[0, 1]
        B22 = a * e[:, 1] ** 2 + b * CtC[1, 1]
        bias = 0.5 * (B11 + B22)
        curvature = np.column_stack([B11, math.sqrt(2.0) * B12, B22]) / math.sqrt(2.0)
    return ReadingChange(J, bias, curvature)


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
    #: Whether no fix is a numerical failure (no convergence, a singular information matrix)
    #: rather than readings that cannot be used.
    numerical: bool = False


def unresolved_reading(z: np.ndarray, std: np.ndarray, expected: np.ndarray | None = None):
    """Why readings ``z`` (``(n_towers,)``, in the noise model's measurement space, of noise
    ``std``) carry more round-off than noise, or ``None``.

    A reading is known only to its rounding, about ``ROUNDOFF_STEPS eps |z|`` (and so is the
    prediction ``expected`` it is compared with); beyond
    :data:`~illusion.world.sensing.PRECISION_FRACTION` of its noise the residuals and innovations
    are rounding rather than noise, and a fix or filter update built on them has no stated
    precision. The rule is the trilateration's (README "Numerical safeguards"), in units of the
    noise instead of the tolerance: a reading of 100 dB under 1e-9 dB of shadowing, or of 1e30 under
    Gaussian noise of 1e-9.
    """
    size = np.abs(z) if expected is None else np.maximum(np.abs(z), np.abs(expected))
    rounding = ROUNDOFF_STEPS * EPS * size
    resolved = rounding <= PRECISION_FRACTION * std  # NaN: not resolved (and no warning)
    if resolved.all():  # the filter's every stage: one reduction
        return None
    lost = np.flatnonzero(~resolved)
    i = int(lost[0])
    return (
        f"precision lost: the reading of tower {i + 1} ({float(z[i]):.6g} in the measurement "
        f"space) is known to its rounding {float(rounding[i]):.3g}, more than "
        f"{PRECISION_FRACTION:g} of its noise std {float(std[i]):.3g}: its residuals would be "
        "rounding, not noise"
    )


def _measurement_of(
    sensor: CalibratedSensor, y: np.ndarray
) -> tuple[np.ndarray | None, str | None]:
    """``z = g(y)`` in the noise model's measurement space, or why the readings cannot be used."""
    n = sensor.n_towers
    if sensor.noise.is_none:
        return None, "the sensor models no noise: a maximum-likelihood fix needs a noise model"
    if y.shape != (n,):
        return None, f"expected {n} measured intensities (one per tower), got shape {y.shape}"
    bad = np.flatnonzero(~np.isfinite(y))
    if bad.size:
        i = int(bad[0])
        return None, f"the measured intensity r^({i + 1}) = {float(y[i])} is not finite: no fix"
    with np.errstate(all="ignore"):
        z = sensor.noise.to_measurement(y)
    bad = np.flatnonzero(~np.isfinite(z))
    if bad.size:
        i = int(bad[0])
        return None, (
            f"the measured intensity r^({i + 1}) = {float(y[i])!r} is not positive: its "
            f"{sensor.noise.kind} reading (in dB) is undefined, no fix"
        )
    return z, None


def _linear_start(sensor: CalibratedSensor, y: np.ndarray) -> np.ndarray:
    """The linear trilateration of the readings' perceived distances (readings no distance
    gives, a non-positive one under additive noise, count as the farthest; one above
    calibration as distance 0); the towers' centroid when none is usable. ``(2,)``."""
    with np.errstate(all="ignore"):
        d2 = sensor.law.squared_distance(sensor.calibration, y)
    good = np.isfinite(d2) & (y > 0)
    centroid = sensor.towers.mean(axis=0)
    if not good.any():
        return centroid
    d2 = np.where(good, np.maximum(d2, 0.0), np.max(np.where(good, d2, 0.0)))
    linear = sensor.linear_fix(d2)
    return linear if np.all(np.isfinite(linear)) else centroid


def _grid_starts(sensor: CalibratedSensor, z: np.ndarray, y: np.ndarray, around: np.ndarray):
    """Starts where the readings disagree (the cost of received-signal-strength fixes has
    local minima): the cost's local minima on a log-polar grid about the towers' centroid
    ``c`` (:data:`GRID_RADII` radii from ``1e-3`` of the towers' extent ``E`` to ``3 max(E,
    ||around - c||)``, :data:`GRID_ANGLES` angles; ``around`` is the linear start), the
    :data:`GRID_STARTS` of least cost, then the best point on the towers' perceived circles
    (:data:`GRID_ANGLES` points on each circle ``||x - t^(i)|| = d_i`` of the
    :data:`GRID_CIRCLES` towers read nearest, where the minimum lies when one tower's
    reading dominates, or a law is flat within ``d0``). ``(k, 2)`` array; ``O(n)`` in the
    towers."""
    centroid = sensor.towers.mean(axis=0)
    extent = float(sensor._extent)
    far = 3.0 * max(extent, float(np.linalg.norm(around - centroid)))
    radii = np.geomspace(1e-3 * extent, far, GRID_RADII)
    angles = np.linspace(0.0, 2.0 * math.pi, GRID_ANGLES, endpoint=False)
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)  # (A, 2)
    points = centroid + radii[:, None, None] * unit[None, :, :]  # (R, A, 2)
    cost = _grid_cost(sensor, z, points)  # (R, A)
    padded = np.pad(cost, ((1, 1), (0, 0)), constant_values=np.inf)
    lower = np.ones_like(cost, dtype=bool)
    for dr, da in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)):
        neighbour = np.roll(padded, -da, axis=1)[1 + dr : 1 + dr + cost.shape[0]]
        lower &= cost <= neighbour
    flat = np.flatnonzero(lower & np.isfinite(cost))
    best = points.reshape(-1, 2)[flat[np.argsort(cost.flat[flat])[:GRID_STARTS]]]
    with np.errstate(all="ignore"):
        d = np.sqrt(np.maximum(sensor.law.squared_distance(sensor.calibration, y), 0.0))
    d = np.where(np.isfinite(d), d, np.inf)
    near = np.argsort(d, kind="stable")[:GRID_CIRCLES]  # the towers read nearest
    near = near[np.isfinite(d[near])]
    circles = sensor.towers[near, None, :] + d[near, None, None] * unit[None, :, :]  # (c, A, 2)
    on_circles = _grid_cost(sensor, z, circles)
    if np.isfinite(on_circles).any():
        best = np.vstack([best, circles.reshape(-1, 2)[int(np.argmin(on_circles))]])
    return best


def _grid_cost(sensor: CalibratedSensor, z: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The cost at every point of a ``(..., 2)`` array (``inf`` where not finite), in blocks
    of at most :data:`GRID_CHUNK_VALUES` point-tower pairs."""
    flat = points.reshape(-1, 2)
    cost = np.empty(flat.shape[0])
    step = max(1, GRID_CHUNK_VALUES // sensor.n_towers)
    with np.errstate(all="ignore"):
        for start in range(0, flat.shape[0], step):
            block = flat[start : start + step]
            d2 = ((block[:, None, :] - sensor.towers) ** 2).sum(axis=-1)  # (m, n)
            r = sensor.law.intensity(sensor.calibration, d2)
            e = (z - sensor.noise.to_measurement(r)) / sensor.noise.std(r)
            cost[start : start + step] = (e * e).sum(axis=-1)
    cost = cost.reshape(points.shape[:-1])
    return np.where(np.isfinite(cost), cost, np.inf)


def _weighted(sensor: CalibratedSensor, z: np.ndarray, x: np.ndarray):
    """``(cost, e, J)`` at ``x``: the weighted residuals ``e_i = (z_i - g(r_i(x))) /
    std_i(x)``, ``cost = e^T e`` (``inf`` where not finite) and ``J = -de/dx`` (``(n, 2)``):
    ``(g'(r) + e std'(r)) / std * dr/dx``, the formulas of :func:`linearise` plus the
    derivative of the weights where the noise depends on the intensity (bounded relative
    noise; 0 otherwise). The caller ignores floating-point warnings (a point at a tower of a
    free-space law gives ``inf``)."""
    diff = x - sensor.towers
    d2 = (diff * diff).sum(axis=1)
    law, noise, s_c = sensor.law, sensor.noise, sensor.calibration
    r = law.intensity(s_c, d2)
    std = noise.std(r)
    e = (z - noise.to_measurement(r)) / std
    de_dr = (noise.derivative(r) + e * noise.std_derivative(r)) / std
    J = diff * (2.0 * de_dr * law.slope(s_c, d2))[:, None]
    cost = float(e @ e)
    if not (math.isfinite(cost) and math.isfinite(float(J.sum()))):
        cost = math.inf
    return cost, e, J


@dataclass(frozen=True)
class _Descent:
    """One descent (``_descend``): where it ended and whether it converged."""

    x: np.ndarray
    cost: float
    J: np.ndarray
    iterations: int
    converged: bool


def _hessian(sensor: CalibratedSensor, z: np.ndarray, x: np.ndarray, e, J) -> np.ndarray:
    """``B = J^T J - sum_i e_i d J_i / dx``, the Hessian of ``cost / 2`` at ``x`` (``(2, 2)``):
    Gauss-Newton's ``J^T J`` plus the residuals' curvature, the second term by central
    differences of ``J^T e`` (``e`` held) over a step of :data:`HESSIAN_STEP` of the distance
    to the nearest tower. Where the readings disagree (a large residual) the curvature term
    turns the slow zig-zag of Gauss-Newton along a flat valley into Newton's steps."""
    h = HESSIAN_STEP * float(np.sqrt(np.min(((sensor.towers - x) ** 2).sum(axis=1))))
    if not (h > 0 and math.isfinite(h)):
        return J.T @ J
    columns = []
    for k in range(2):
        dx = np.zeros(2)
        dx[k] = h
        _, _, J_plus = _weighted(sensor, z, x + dx)
        _, _, J_minus = _weighted(sensor, z, x - dx)
        columns.append((J_plus - J_minus).T @ e / (2.0 * h))
    B = J.T @ J - np.column_stack(columns)
    B = 0.5 * (B + B.T)
    return B if np.all(np.isfinite(B)) else J.T @ J


def _newton_direction(B: np.ndarray, JtJ: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``B^-1 g`` where ``B`` is positive definite, else ``(J^T J)^-1 g`` (Gauss-Newton, a
    descent direction whenever ``J`` has rank 2), with a ridge of ``1e-14 trace`` when even
    that is singular; ``(2,)``, possibly not finite."""
    g0, g1 = float(g[0]), float(g[1])
    for k in range(3):
        M = (B, JtJ, JtJ)[k]
        a, b, c = float(M[0, 0]), float(M[0, 1]), float(M[1, 1])
        if k == 2:
            ridge = 1e-14 * (a + c)
            a, c = a + ridge, c + ridge
        det = a * c - b * b
        if a > 0 and det > 0 and math.isfinite(det):
            return np.array([(c * g0 - b * g1) / det, (a * g1 - b * g0) / det])
    return np.full(2, np.nan)


def _descend(sensor: CalibratedSensor, z: np.ndarray, x0: np.ndarray) -> _Descent:
    """Minimise ``sum_i ((z_i - g(r_i(x))) / std_i)^2`` from ``x0`` by Newton's method with a
    backtracking (Armijo) line search: the direction ``B^-1 J^T e`` with ``B`` Gauss-Newton's
    ``J^T J`` for the first :data:`GAUSS_NEWTON_FIRST` iterations (enough where the readings
    agree), then the cost's Hessian (:func:`_hessian`) where it is positive definite
    (:func:`_newton_direction`). Both are affine invariant, so a fix whose
    information spans many orders of magnitude (a strong and a weak tower) converges as fast
    as a round one. Converged: the Newton decrement ``g^T B^-1 g`` (half the cost still to
    gain, in chi-square units) is below :data:`DECREMENT_ATOL`, the step is below
    :data:`STEP_RTOL` of the scene (``||x - c||`` plus the towers' extent), or no step along
    the direction lowers the cost (a minimum to round-off)."""
    x = np.asarray(x0, dtype=float)
    cost, e, J = _weighted(sensor, z, x)
    if not math.isfinite(cost):
        return _Descent(x, cost, J, 0, False)
    scene = float(sensor._extent)
    centroid = sensor.towers.mean(axis=0)
    for iteration in range(1, MAX_ITERATIONS + 1):
        g = J.T @ e
        JtJ = J.T @ J
        B = JtJ if iteration <= GAUSS_NEWTON_FIRST else _hessian(sensor, z, x, e, J)
        step = _newton_direction(B, JtJ, g)
        decrement = float(g @ step)
        if not (math.isfinite(decrement) and decrement > DECREMENT_ATOL):
            # Converged, or stationary where the readings hold no information (g = 0).
            stationary = math.isfinite(decrement) or not np.any(g)
            return _Descent(x, cost, J, iteration - 1, stationary)
        t = 1.0
        while True:
            trial = x + t * step
            new_cost, new_e, new_J = _weighted(sensor, z, trial)
            if new_cost <= cost - ARMIJO * 2.0 * t * decrement:
                break
            t *= 0.5
            if t < LINE_SEARCH_FLOOR:  # no step lowers the cost: a minimum to round-off
                return _Descent(x, cost, J, iteration, True)
        moved = t * math.hypot(float(step[0]), float(step[1]))
        x, cost, e, J = trial, new_cost, new_e, new_J
        offset = math.hypot(float(x[0] - centroid[0]), float(x[1] - centroid[1]))
        if moved <= STEP_RTOL * (offset + scene):
            return _Descent(x, cost, J, iteration, True)
    return _Descent(x, cost, J, MAX_ITERATIONS, False)


def ml_fix(sensor: CalibratedSensor, y: np.ndarray, start: np.ndarray | None = None) -> MLFix:
    """The fix maximising the likelihood of ``y`` under ``sensor``'s law and noise model.

    Minimises ``sum_i ((g(y_i) - g(r_i(x))) / std_i)^2`` by a damped Newton method
    (``_descend``) from ``start``, or from each of the linear trilateration of the
    readings (``_linear_start``) and the cost's best local minima on a grid over the
    scene (``_grid_starts``), keeping the lowest cost. For noise
    whose variance depends on the intensity (bounded relative noise) the weights are those at
    ``x`` and their derivative is in the Jacobian: the fix minimises the weighted residuals
    ``sum_i ((y_i - r_i(x)) / std(r_i(x)))^2`` (a second-moment fit, not the likelihood of
    the uniform noise; the set-valued receiver uses the bound itself).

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
        With ``x = None`` and the reason in ``why`` when the readings cannot be used (not
        finite; not positive under log-normal noise; no noise model), when no descent
        converged within :data:`MAX_ITERATIONS`, or when the information ``J^T J`` at the fix
        is singular (e.g. a log-distance law flat within ``d0`` of the towers).
    """
    y = np.asarray(y, dtype=float)
    z, why = _measurement_of(sensor, y)
    if why is None and start is not None:
        start = np.asarray(start, dtype=float)
        if start.shape != (2,) or not np.all(np.isfinite(start)):
            why = f"the start must be a finite (2,) point, got {start.tolist()}"
    if why is not None:
        return MLFix(None, None, math.inf, 0, why)
    # Readings float64 does not resolve (a law that keeps no digit, an underflow), then
    # readings whose rounding exceeds their noise: no fix has a stated precision.
    lost = sensor.lost_precision(y) or unresolved_reading(z, sensor.noise.std(y))
    if lost is not None:
        return MLFix(None, None, math.inf, 0, lost, numerical=True)
    best: _Descent | None = None
    iterations = 0
    starts = 0

    def descend_from(x0: np.ndarray) -> None:
        nonlocal best, iterations, starts
        descent = _descend(sensor, z, x0)
        iterations += descent.iterations
        starts += 1
        if descent.converged and (best is None or descent.cost < best.cost):
            best = descent

    with np.errstate(all="ignore"):
        if start is not None:
            descend_from(np.asarray(start, dtype=float))
        else:
            linear = _linear_start(sensor, y)
            descend_from(linear)
            for x0 in _grid_starts(sensor, z, y, linear):
                descend_from(x0)
    if best is None:
        return MLFix(
            None,
            None,
            math.inf,
            iterations,
            f"the least-squares fix did not converge within {MAX_ITERATIONS} iterations "
            f"from {starts} start(s)",
            numerical=True,
        )
    info = fisher_information(sensor, best.x)  # H^T W H (J^T J without the weights' term)
    sv = np.linalg.svd(info, compute_uv=False)
    if not (np.all(np.isfinite(best.x)) and sv[1] > INFO_RTOL * sv[0]):
        return MLFix(
            None,
            None,
            best.cost,
            iterations,
            "the fix is not determined: the information J^T W J at "
            f"{best.x.tolist()} is singular (sigma_min / sigma_max = "
            f"{sv[1] / sv[0] if sv[0] > 0 else 0.0:.3g}); the readings do not locate the "
            "receiver (towers' law flat there, or the point too far from them)",
            numerical=True,
        )
    cov = _inverse_2x2(info)
    return MLFix(best.x, cov, best.cost, iterations)


def _inverse_2x2(A: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive definite ``(2, 2)`` matrix, symmetric."""
    a, b, c = float(A[0, 0]), 0.5 * float(A[0, 1] + A[1, 0]), float(A[1, 1])
    det = a * c - b * b
    return np.array([[c, -b], [-b, a]]) / det


def _weighted_batch(sensor: CalibratedSensor, Z: np.ndarray, X: np.ndarray):
    """:func:`_weighted` for ``m`` points at once: ``cost (m,)``, ``e (m, n)``, ``J (m, n, 2)``."""
    with np.errstate(all="ignore"):
        diff = X[:, None, :] - sensor.towers  # (m, n, 2)
        d2 = (diff * diff).sum(axis=2)
        law, noise, s_c = sensor.law, sensor.noise, sensor.calibration
        r = law.intensity(s_c, d2)
        std = noise.std(r)
        e = (Z - noise.to_measurement(r)) / std
        de_dr = (noise.derivative(r) + e * noise.std_derivative(r)) / std
        J = diff * (2.0 * de_dr * law.slope(s_c, d2))[:, :, None]
        cost = (e * e).sum(axis=1)
        cost = np.where(np.isfinite(cost) & np.isfinite(J.sum(axis=(1, 2))), cost, np.inf)
    return cost, e, J


def _solve_2x2_batch(A: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``A_k^-1 g_k`` for ``(m, 2, 2)`` symmetric ``A`` and ``(m, 2)`` ``g`` (NaN where
    ``A_k`` is not positive definite)."""
    a, b, c = A[:, 0, 0], 0.5 * (A[:, 0, 1] + A[:, 1, 0]), A[:, 1, 1]
    det = a * c - b * b
    ok = (a > 0) & (det > 0)
    with np.errstate(all="ignore"):
        x = np.stack([c * g[:, 0] - b * g[:, 1], a * g[:, 1] - b * g[:, 0]], axis=1) / det[:, None]
    return np.where(ok[:, None], x, np.nan)


def ml_fix_batch(
    sensor: CalibratedSensor, Y: np.ndarray, start: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximum-likelihood fixes of ``m`` readings at once (for studies of many draws): the
    iteration of ``_descend`` (Gauss-Newton, then the cost's Hessian where it is positive
    definite, an Armijo line search), vectorised over the rows, from ``start``.

    Unlike :func:`ml_fix` it makes no search for the global minimum: start it near the truth
    (e.g. at the true position, for the Cramer-Rao comparisons of an estimator's RMSE).

    Parameters
    ----------
    sensor : CalibratedSensor
        With a noise model.
    Y : (m, n_towers) array
        The readings.
    start : (2,) or (m, 2) array

    Returns
    -------
    X : (m, 2) array
        The fixes (NaN rows where a reading is unusable or the iteration did not converge).
    cost : (m,) array
        The weighted residuals' sum of squares there.
    converged : (m,) bool array
    """
    Y = np.asarray(Y, dtype=float)
    m = Y.shape[0]
    with np.errstate(all="ignore"):
        Z = sensor.noise.to_measurement(Y)
    usable = np.all(np.isfinite(Z), axis=1)
    X = np.broadcast_to(np.asarray(start, dtype=float), (m, 2)).copy()
    cost, e, J = _weighted_batch(sensor, Z, X)
    active = usable & np.isfinite(cost)
    converged = np.zeros(m, dtype=bool)
    for iteration in range(1, MAX_ITERATIONS + 1):
        if not active.any():
            break
        g = np.einsum("kni,kn->ki", J, e)
        JtJ = np.einsum("kni,knj->kij", J, J)
        step = _solve_2x2_batch(JtJ, g)
        if iteration > GAUSS_NEWTON_FIRST:
            newton = _solve_2x2_batch(_hessian_batch(sensor, Z, X, e, J), g)
            step = np.where(np.isfinite(newton), newton, step)
        decrement = np.einsum("ki,ki->k", g, step)
        done = active & ~(decrement > DECREMENT_ATOL)
        converged |= done & np.isfinite(decrement)
        active &= ~done
        t = np.where(active, 1.0, 0.0)
        trial_cost = cost.copy()
        pending = active.copy()
        while pending.any():
            trial = X + t[:, None] * np.nan_to_num(step)
            c, _, _ = _weighted_batch(sensor, Z, trial)
            ok = pending & (c <= cost - ARMIJO * 2.0 * t * decrement)
            trial_cost = np.where(ok, c, trial_cost)
            pending &= ~ok
            t = np.where(pending, 0.5 * t, t)
            stuck = pending & (t < LINE_SEARCH_FLOOR)
            converged |= stuck
            active &= ~stuck
            pending &= ~stuck
            t = np.where(stuck, 0.0, t)
        X = X + (t * active)[:, None] * np.nan_to_num(step)
        cost, e, J = _weighted_batch(sensor, Z, X)
    X = np.where(converged[:, None], X, np.nan)
    return X, cost, converged


def _hessian_batch(sensor, Z, X, e, J) -> np.ndarray:
    """:func:`_hessian` for ``m`` points at once, ``(m, 2, 2)``."""
    d = np.sqrt(np.min(((X[:, None, :] - sensor.towers) ** 2).sum(axis=2), axis=1))
    h = HESSIAN_STEP * d
    columns = []
    for k in range(2):
        dx = np.zeros_like(X)
        dx[:, k] = h
        _, _, J_plus = _weighted_batch(sensor, Z, X + dx)
        _, _, J_minus = _weighted_batch(sensor, Z, X - dx)
        with np.errstate(all="ignore"):
            columns.append(np.einsum("kni,kn->ki", J_plus - J_minus, e) / (2.0 * h[:, None]))
    B = np.einsum("kni,knj->kij", J, J) - np.stack(columns, axis=2)
    B = 0.5 * (B + np.swapaxes(B, 1, 2))
    return np.where(np.isfinite(B), B, np.einsum("kni,knj->kij", J, J))
