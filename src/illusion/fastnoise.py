"""The closed loop of :mod:`illusion.loop`, compiled, for runs of a Kalman receiver.

The studies of the noise issue (false-alarm rates, ROC curves, detector calibration, Monte
Carlo) run a Kalman receiver (:class:`~illusion.receivers.kalman.KalmanReceiver`) under
log-normal or Gaussian noise, with motion noise, again and again: honest (``policy =
"none"``, the towers at their calibration) or attacked by the paper's omniscient producers.
This module makes stages ``2, 3, ..`` of such a run in one numba kernel:

* the world's reading at the true position by the law (the paper's, free space or
  log-distance; the receiver's model the same) with its noise, drawn from the run's own
  ``world`` stream (numba's generator gives numpy's draws and advances the same state);
* the receiver's extended Kalman filter: the prediction, the linearisation
  (:func:`~illusion.receivers.estimation.linearise`), the gain and the Joseph update, as
  :meth:`~illusion.receivers.kalman.KalmanReceiver.itf` computes them;
* the paper's termination test on the mean, the budget, the receiver's policy;
* the producer: the honest towers, or the LQR law ``-K_p z`` or the certified riccati C-OPT
  on the filter's mean, with the least-NIS reading that puts the filter's next mean at the
  target (:meth:`~illusion.receivers.kalman.KalmanReceiver.reading_from`) realised at the robot's
  next position;
* the robot's step with its motion noise from the ``motion`` stream.

Stage 1 (the maximum-likelihood fix, a global search) is the reference loop's own. The
detectors (``chi-square``, ``window``, ``cusum``: functions of each stage's innovation) are
then run over the stages as the reference loop runs them (``loop._compiled_noisy``), so
their statistics and alarms are its own; a run that stops at an alarm (``stop_on_alarm``)
is left to the reference loop, as are the stealth producer and producers that are not
omniscient. A run the kernel cannot finish (a reading that is not finite, a mean that is
not, an action beyond the coordinate bound, a reading no positive intensity gives, a solve
that is not certified) is made again from its start by the reference loop, with the world's
random streams and the solver's warm start set back.

As in :mod:`illusion.fastloop`, the kernel computes with numpy's floating-point error model
(a division by zero is ``inf`` or NaN, as in the reference); it hands the run back before a
linear solve would see a value that is not finite (numba's refuses one, numpy's does not),
and when a solve finds its matrix singular (numba's ``LinAlgError``; the reference says
what it makes of that matrix itself).
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from illusion.fastloop import (
    BUDGET,
    DEFER,
    TERMINATED,
    _attenuation,
    _intensity,
    _law_code,
    placeholder_solver,
)
from illusion.notices import compiling, numba_cache_fallback
from illusion.solvers.fastmpc import _solve_certified
from illusion.world.laws import SMALLEST_NORMAL
from illusion.world.noise import DB_PER_NEPER, AdditiveGaussian, LogNormal
from illusion.world.sensing import EPS, MAX_COORDINATE, CalibratedSensor

__all__ = ["restore", "run_stages", "snapshot", "why_not"]

# Before the kernels below are decorated: a cache folder numba cannot write falls back with
# one warning (illusion.notices), never an import that fails.
numba_cache_fallback(__file__)

#: The detector kinds replayed after the kernel (their statistic reads only the innovation).
REPLAYED = frozenset({"chi-square", "window", "cusum"})

#: The kernel makes the reference's numbers to round-off only while each reading's own
#: rounding, ``eps |z|``, is far below its noise ``sigma``: the update moves the mean by
#: about ``sqrt(P) |delta nu| / sigma``, so one unit in the last place of a reading that the
#: two engines compute apart (numba's and numpy's powers and logarithms may differ by one)
#: moves it by ``sqrt(P) eps |z| / sigma``. Beyond ``1e-9 sigma`` (the agreement the kernel
#: keeps, README "The compiled loop") the run is handed back: a reading of 1e30 under
#: Gaussian noise of 1e-9, or of 100 dB under 1e-6 dB; the shipped scenes are below 1e-12.
RESOLVED_FRACTION = 1e-9

#: The most towers the kernel runs. Its filter is the textbook dense one (``S`` formed, ``K``
#: by a dense solve): ``O(n^3)`` a stage, where the reference's square-root form
#: (:class:`~illusion.receivers.kalman.Prediction`) is ``O(n)`` with a constant of about
#: 75 us a stage (Python's overhead, flat up to hundreds of towers). Measured on this machine
#: (2 cores, shared; Kalman runs of 200 stages, per stage, compiled against reference):
#: honest, 48 towers 33 us against 72, 64 towers 51 against 73, 80 towers 71 against 74, 96
#: towers 99 against 75, 112 towers 125 against 76; attacked by LQR (the reference 125-133
#: us), 64 towers 54 us, 96 towers 112, 112 towers 231; 1,000 towers over 9 stages 1.4 s
#: against 0.04 s. The crossover is about 80 towers honest and 100 attacked; at 64 the
#: kernel takes at most 0.7 of the reference's time. Beyond this the run is the reference's.
MAX_DENSE_TOWERS = 64

#: The kernel keeps every stage's innovation covariance densely, ``(max_stages + 1) n^2``
#: numbers for ``n`` towers (the reference keeps its factors, ``O(n)`` a stage): beyond this
#: many (the trajectory's own bound, :data:`illusion.config.scenario.MAX_TRAJECTORY_VALUES`,
#: 80 MB) the run is the reference's. Three towers allow every ``max_stages``;
#: :data:`MAX_DENSE_TOWERS` towers about 2,400 stages.
MAX_COVARIANCE_VALUES = 10_000_000


def _noise_code(noise: Any) -> tuple[int, float] | None:
    """``(kind, level)``: 0 log-normal (``sigma_db``), 1 additive Gaussian (``sigma``)."""
    if type(noise) is LogNormal:
        return (0, float(noise.sigma_db))
    if type(noise) is AdditiveGaussian:
        return (1, float(noise.sigma))
    return None


#: The producers of the kernel: the honest towers, ``-K_p z``, the certified riccati C-OPT.
HONEST, LQR, RICCATI = 0, 1, 2


def _policy_code(producer: Any) -> int | None:
    """:data:`HONEST`, :data:`LQR` or :data:`RICCATI` for a producer the kernel makes (it
    reads the receiver's state: omniscient, no tracker), else ``None``."""
    from illusion.fastloop import _policy_kind
    from illusion.producers.producer import Producer
    from illusion.producers.stealth import HonestProducer

    if not producer.observation.omniscient or getattr(producer, "tracker", None) is not None:
        return None
    if type(producer) is HonestProducer:
        return HONEST
    if type(producer) is not Producer:
        return None
    kind = _policy_kind(producer.policy)
    return {"lqr": LQR, "riccati": RICCATI}.get(kind)


def why_not(scenario: Any, receiver: Any, producer: Any, world: Any, detectors: Any) -> str | None:
    """Why this run is outside the noisy family (``None``: inside)."""
    from illusion.receivers.kalman import KalmanReceiver

    if type(receiver) is not KalmanReceiver:
        return f"the receiver is a {type(receiver).__name__}"
    if _policy_code(producer) is None:
        return "the producer is neither the honest one nor the omniscient LQR or riccati MPC"
    sensor = receiver.sensor
    if _law_code(sensor.law) is None or world.law != sensor.law:
        return "a signal law the kernel does not know, or the world's differs from the receiver's"
    if _noise_code(sensor.noise) is None or _noise_code(world.noise) is None:
        return "a noise model the kernel does not draw"
    if type(sensor) is not CalibratedSensor:
        return f"its sensor model is a {type(sensor).__name__}"
    if world.towers.shape != sensor.towers.shape or not np.array_equal(world.towers, sensor.towers):
        return "the world's towers differ from the receiver's"
    if scenario.run.stop_on_alarm and detectors:
        return "a run that stops at an alarm"
    n = world.towers.shape[0]
    if n > MAX_DENSE_TOWERS:
        return (
            f"{n} towers: the kernel's dense filter is O(n^3) a stage, slower than the "
            f"reference's O(n) beyond {MAX_DENSE_TOWERS} towers"
        )
    if (scenario.run.max_stages + 1) * n * n > MAX_COVARIANCE_VALUES:
        return (
            f"{n} towers over {scenario.run.max_stages} stages: the kernel's dense innovation "
            f"covariances would hold more than {MAX_COVARIANCE_VALUES:g} numbers"
        )
    kinds = {d.kind for d in detectors}
    if not kinds <= REPLAYED:
        return f"a detector of kind {sorted(kinds - REPLAYED)[0]!r}"
    return None


def run_stages(
    scenario: Any, receiver: Any, producer: Any, world: Any, istate: Any, u_r: np.ndarray
):
    """Stages 2, 3, .. in the kernel from stage 1's belief ``istate`` and action ``u_r``
    (the world already stepped): ``(end, stages, rows)``, ``rows`` the arrays ``(positions,
    intensities, means, covariances, innovations, innovation covariances, measurements,
    actions)``, row ``k - 1`` for stage ``k``."""
    K = scenario.run.max_stages
    n = world.towers.shape[0]
    sensor = receiver.sensor
    rows = (
        np.empty((K + 1, 2)),
        np.empty((K + 1, n)),
        np.empty((K + 1, 2)),
        np.empty((K + 1, 2, 2)),
        np.empty((K + 1, n)),
        np.empty((K + 1, n, n)),
        np.empty((K + 1, n)),
        np.empty((K, 2)),
    )
    kind = _policy_code(producer)
    policy = producer.policy if kind == RICCATI else placeholder_solver()
    K_p = (
        np.ascontiguousarray(producer.policy.gain, dtype=float) if kind == LQR else np.zeros((2, 4))
    )
    arguments = (
        kind,
        K_p,
        policy._head,
        np.empty(policy._U_shape),
        policy._tail,
        policy._problem,
        policy._cert_work,
        np.array(producer.goal, dtype=float),
        np.ascontiguousarray(sensor.towers),
        np.ascontiguousarray(sensor.calibration),
        _law_code(sensor.law),
        _noise_code(world.noise),
        _noise_code(sensor.noise),
        float(receiver.process_noise),
        np.array(receiver.goal, dtype=float),
        float(receiver.gain),
        float(scenario.run.tolerance),
        K,
        float(world.motion_noise),
        world.rng,
        world.motion_rng,
        np.array(world.position, dtype=float),
        np.array(world.intensity, dtype=float),
        np.array(istate.mean, dtype=float),
        np.array(istate.cov, dtype=float),
        np.array(u_r, dtype=float),
        *rows,
    )
    try:
        with compiling(_run_kalman, arguments, "the noisy closed loop (a Kalman receiver)"):
            end, stages = _run_kalman(*arguments)
    except np.linalg.LinAlgError:  # a singular matrix: the reference says what it makes of it
        return DEFER, 0, rows
    return int(end), int(stages), rows


def snapshot(world: Any) -> tuple:
    """The world's state and its random streams' (to set it back on a deferral)."""
    return (
        np.array(world.position, dtype=float),
        np.array(world.intensity, dtype=float),
        world.rng.bit_generator.state,
        world.motion_rng.bit_generator.state,
    )


def restore(world: Any, saved: tuple) -> None:
    """Set the world back to :func:`snapshot`'s state."""
    world.position, world.intensity = saved[0].copy(), saved[1].copy()
    world.rng.bit_generator.state = saved[2]
    world.motion_rng.bit_generator.state = saved[3]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _slope(law, source, d2):
    """``SignalLaw.slope``: ``dr / d(d^2)``."""
    kind, n, d0, _lo = law
    if kind == 0:
        return -source / (1.0 + d2) ** 2
    if kind == 1:
        return -source / d2**2
    d02 = d0**2
    if d2 < d02:
        return 0.0
    return -0.5 * n * source * _attenuation(d2, n, d0) / max(d2, d02)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _to_measurement(noise, r):
    if noise[0] == 0:
        return 10.0 * np.log10(r)
    return r


@numba.njit(cache=True, inline="always", error_model="numpy")
def _derivative(noise, r):
    if noise[0] == 0:
        return DB_PER_NEPER / r
    return 1.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _linearised(towers, calib, law, noise, x0, x1, H, zp, var):
    """:func:`~illusion.receivers.estimation.linearise` at ``(x0, x1)`` into ``H``, ``zp``
    (``h(x)`` in the measurement space) and ``var``."""
    for i in range(towers.shape[0]):
        d0_ = x0 - towers[i, 0]
        d1_ = x1 - towers[i, 1]
        d2 = d0_ * d0_ + d1_ * d1_
        r = _intensity(law, calib[i], d2)
        g = 2.0 * (_derivative(noise, r) * _slope(law, calib[i], d2))
        H[i, 0] = g * d0_
        H[i, 1] = g * d1_
        zp[i] = _to_measurement(noise, r)
        var[i] = noise[1] * noise[1]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _finite(H, zp, P):
    """Whether every entry of ``H``, ``zp`` and ``P`` is finite (a sum is finite only if
    every term is; an overflow of finite terms only hands back a run it need not)."""
    return math.isfinite(H.sum() + zp.sum() + P.sum())


@numba.njit(cache=True, inline="always", error_model="numpy")
def _gain(H, P, var):
    """``S = H P H^T + diag(var)`` (symmetrised) and ``K = P H^T S^-1`` (``kalman._gain``)."""
    HP = H @ P
    S = HP @ H.T
    S = 0.5 * (S + S.T) + np.diag(var)
    return S, np.linalg.solve(S, HP).T


@numba.njit(cache=True, error_model="numpy")
def _run_kalman(kind, K_p, head, U, tail, problem, cert, goal_p, towers, calib, law,
                world_noise, noise, q, goal, gain, tolerance, max_stages, motion_noise, rng,
                motion_rng, position, intensity, mean, cov, u_r, positions, intensities,
                means, covs, nus, Ss, ys, actions):  # fmt: skip
    """Stages 2, 3, .. of a Kalman run from ``omega^r_2``, the belief of stage 1 and its
    action ``u^r_1``: ``(end, stages)`` (row ``k - 1`` is stage ``k``'s; row 0, stage 1's,
    is the caller's). ``kind``: the honest towers, ``-K_p z`` or the riccati C-OPT."""
    n = towers.shape[0]
    H = np.empty((n, 2))
    var = np.empty(n)
    zp = np.empty(n)
    z = np.empty(n)
    y = np.empty(n)
    zs = np.empty(4)
    eye = np.eye(2)
    P = eye.copy()
    S = np.eye(n)
    K = np.zeros((2, n))
    predicted = False
    k = 2  # ``position`` is omega^r_2: stage 1's step was the reference loop's
    while True:
        j = k - 1
        positions[j] = position
        intensities[j] = intensity
        # loop._position_fault: the reference ends the run where the robot left the scene.
        if not max(abs(position[0]), abs(position[1])) <= MAX_COORDINATE:
            return DEFER, j
        # The world's noisy reading (eq. extr_sensor_map; Universe.sensor_map, which refuses
        # an intensity or an exact reading that underflowed before it draws).
        for i in range(n):
            a = towers[i, 0] - position[0]
            b = towers[i, 1] - position[1]
            r = _intensity(law, intensity[i], a * a + b * b)
            if not (
                intensity[i] >= SMALLEST_NORMAL
                and r >= SMALLEST_NORMAL
                and r / intensity[i] >= SMALLEST_NORMAL
            ):
                return DEFER, j
            x = rng.standard_normal()
            if world_noise[0] == 0:
                y[i] = r * 10.0 ** (0.1 * world_noise[1] * x)
            else:
                y[i] = r + world_noise[1] * x
            if not math.isfinite(y[i]):
                return DEFER, j
            z[i] = _to_measurement(noise, y[i]) if y[i] > 0 or noise[0] == 1 else np.nan
            if not math.isfinite(z[i]):
                return DEFER, j  # the reference's empty I-state says why
        ys[j] = y
        # The filter (KalmanReceiver.prediction, linearise, _gain, itf).
        x0 = mean[0] + u_r[0]
        x1 = mean[1] + u_r[1]
        if not predicted:  # else the producer made this very prediction last stage
            P = cov + q**2 * eye
            _linearised(towers, calib, law, noise, x0, x1, H, zp, var)
            if not _finite(H, zp, P):
                return DEFER, j  # numba's solve refuses what numpy's makes NaN of
            S, K = _gain(H, P, var)
        nu = z - zp
        for i in range(n):
            if not EPS * max(abs(z[i]), abs(zp[i])) <= RESOLVED_FRACTION * math.sqrt(var[i]):
                return DEFER, j  # the innovation is the readings' rounding, not their noise
        IKH = eye - K @ H
        c = IKH @ P @ IKH.T + (K * var) @ K.T
        mean = np.array([x0, x1]) + K @ nu
        cov = 0.5 * (c + c.T)
        means[j] = mean
        covs[j] = cov
        nus[j] = nu
        Ss[j] = S
        if not (math.isfinite(mean[0]) and math.isfinite(mean[1])):
            return DEFER, j
        e0 = goal[0] - mean[0]
        e1 = goal[1] - mean[1]
        if math.sqrt(e0 * e0 + e1 * e1) < tolerance:
            return TERMINATED, k
        if k - 1 >= max_stages:
            return BUDGET, k
        u_r = np.array([gain * e0, gain * e1])
        if max(abs(mean[0] + u_r[0]), abs(mean[1] + u_r[1])) > MAX_COORDINATE:
            return DEFER, j
        if kind == 0:
            actions[j] = u_r  # the honest towers: the recorded action is the receiver's own
        else:
            # Producer.act: z, the policy, the target, then the least-NIS reading that puts
            # the filter's next mean there (KalmanReceiver.reading_from), realised at the
            # robot's next position by the law (eq. Istate_to_intensity's counterpart).
            zs[0] = position[0] - goal_p[0]
            zs[1] = position[1] - goal_p[1]
            zs[2] = e0
            zs[3] = e1
            if kind == 1:
                u0 = -(
                    K_p[0, 0] * zs[0] + K_p[0, 1] * zs[1] + K_p[0, 2] * zs[2] + K_p[0, 3] * zs[3]
                )
                u1 = -(
                    K_p[1, 0] * zs[0] + K_p[1, 1] * zs[1] + K_p[1, 2] * zs[2] + K_p[1, 3] * zs[3]
                )
            else:
                _, _, ratio = _solve_certified(head, zs, U, tail, problem, cert)
                if not ratio <= 1.0:
                    return DEFER, j
                u0 = U[0, 0]
                u1 = U[0, 1]
            t0 = mean[0] + u0
            t1 = mean[1] + u1
            if not (math.isfinite(t0) and math.isfinite(t1)):
                return DEFER, j
            if max(abs(t0), abs(t1)) > MAX_COORDINATE:
                return DEFER, j
            # The filter's next prediction (KalmanReceiver.prediction): the next stage's
            # update starts from it too (H, zp, var, P, S, K are kept).
            p0 = mean[0] + u_r[0]
            p1 = mean[1] + u_r[1]
            P = cov + q**2 * eye
            _linearised(towers, calib, law, noise, p0, p1, H, zp, var)
            if not _finite(H, zp, P):
                return DEFER, j
            S, K = _gain(H, P, var)
            predicted = True
            KSK = K @ S @ K.T
            M = np.linalg.inv(0.5 * (KSK + KSK.T))
            delta = np.array([t0 - p0, t1 - p1])
            nu_a = H @ (P @ (M @ delta))
            s_next = np.empty(n)
            w0 = position[0] + u_r[0]
            w1 = position[1] + u_r[1]
            for i in range(n):
                zi = zp[i] + nu_a[i]
                reading = 10.0 ** (0.1 * zi) if noise[0] == 0 else zi
                if not (math.isfinite(reading) and reading > 0.0):
                    return DEFER, j  # the reference: infeasible, no positive intensity
                a = towers[i, 0] - w0
                b = towers[i, 1] - w1
                s_next[i] = reading / _intensity(law, 1.0, a * a + b * b)
                if not (math.isfinite(s_next[i]) and s_next[i] > 0.0):
                    return DEFER, j
            actions[j, 0] = u0
            actions[j, 1] = u1
            intensity = s_next
        # The robot's step (eq. UTF), its motion noise from its own stream.
        if motion_noise > 0:
            w0 = motion_rng.standard_normal()
            w1 = motion_rng.standard_normal()
            position = position + np.array([u_r[0] + motion_noise * w0, u_r[1] + motion_noise * w1])
        else:
            position = position + u_r
        k += 1
