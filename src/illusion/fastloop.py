"""The closed loop of :mod:`illusion.loop`, compiled, for the paper's family of runs.

The reference loop (``illusion.loop._Loop``) is the specification: readable Python, one
small numpy call per step. For the runs of the paper itself, whose parts are all plain data,
this module runs the same stages in one compiled kernel (numba):

* the world: the paper's law ``r = s / (1 + d^2)``, free space or log-distance (the
  receiver's model the same as the world's), no noise, no motion noise;
* the receiver: ``simple``, ``advanced`` or ``motion-aware`` (a point I-state, the exact
  trilateration of Prop. (circles) with its round-off bound, the box gate with its slack);
* the producer: omniscient, the LQR law ``-K_p z`` or the ``riccati`` C-OPT solver (its own
  compiled, certified solve, ``illusion.solvers.fastmpc._solve_certified``);
* no detectors and no observers (nothing outside the kernel reads a stage).

Each stage does exactly what the reference loop does, in the same order and the same
floating-point operations (the sensor map, the trilateration and its round-off bound and
circle test, the precision test, the gate with :func:`~illusion.receivers.gates.gate_slack`,
the paper's termination test, the stage budget, the receiver's policy, the producer's action,
eq. (Istate_to_intensity), the step). A run that ends ``terminated`` or ``budget`` is finished
in the kernel. Anything else (an empty I-state, a lost precision, a value that is not finite,
a reading of the log-distance law's flat region, whose preimage is a disc, a solve that is not
certified) is rare and has a reason to explain, so the kernel stops and
the run is made again, from its start, by the reference loop, which gives the reason in its
own words: the two never disagree on an outcome they both reach. The run says which engine
made it (:attr:`~illusion.run.Run.engine`: ``"compiled"``, or ``"handed-back"``).

The kernels use numpy's floating-point error model (``error_model="numpy"``): a division
by zero gives ``inf`` or NaN, as in the reference loop's numpy, never Python's
``ZeroDivisionError``; every value the reference tests (a reading, a squared distance, an
intensity, the round-off bound) is tested here the same way, a NaN failing each test, and
the run handed back.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from illusion.notices import compiling, numba_cache_fallback
from illusion.producers.producer import Producer
from illusion.receivers.gates import GATE_RTOL, BoxGate, NoGate
from illusion.receivers.paper import AdvancedReceiver, MotionAwareReceiver, Receiver
from illusion.solvers.fastmpc import _solve_certified
from illusion.world.laws import (
    ABOVE_SOURCE_RTOL,
    SMALLEST_NORMAL,
    CalibratedLaw,
    FreeSpaceLaw,
    LogDistanceLaw,
)
from illusion.world.sensing import (
    CALIBRATION_RTOL,
    EPS,
    MAX_COORDINATE,
    PRECISION_FRACTION,
    ROUNDOFF_STEPS,
    SUBNORMAL_SPACING,
    CalibratedSensor,
)

__all__ = ["Family", "family", "run_family", "simulate_family", "why_not"]

# Before the kernels below are decorated: a cache folder numba cannot write falls back with
# one warning (illusion.notices), never an import that fails.
numba_cache_fallback(__file__)

#: The kernel's ends: the paper's test met, the stage budget spent, or "ask the reference".
TERMINATED, BUDGET, DEFER = 0, 1, 2


@dataclass(frozen=True)
class Family:
    """A run the compiled kernel can make: its parts' numbers as arrays.

    Built by :func:`family`; consumed by :func:`run_family`.
    """

    receiver: Any
    producer: Any
    world: Any
    tolerance: float
    max_stages: int
    sensor: tuple
    gate: tuple
    policy: str


def why_not(receiver: Any, producer: Any, world: Any) -> str | None:
    """Why this run is outside the compiled family (``None``: inside)."""
    if type(receiver) not in (Receiver, AdvancedReceiver, MotionAwareReceiver):
        return f"the receiver is a {type(receiver).__name__}"
    gate = receiver.gate
    if not (type(gate) is NoGate or type(gate) is BoxGate):
        return f"its gate is a {type(gate).__name__}"
    sensor = receiver.sensor
    if type(sensor) is not CalibratedSensor:
        return f"its sensor model is a {type(sensor).__name__}"
    if world.towers.shape != sensor.towers.shape or not np.array_equal(world.towers, sensor.towers):
        return "the world's towers differ from the receiver's"
    if _law_code(sensor.law) is None or world.law != sensor.law:
        return "a signal law the kernel does not know, or the world's differs from the receiver's"
    if not (sensor.noise.is_none and world.noise.is_none and world.motion_noise == 0):
        return "noise"
    if type(producer) is not Producer or not producer.observation.omniscient:
        return "the producer is not the paper's omniscient one"
    if producer.tracker is not None:
        return "the producer estimates"
    if _policy_kind(producer.policy) is None:
        return f"its policy is a {type(producer.policy).__name__}"
    if producer.receiver is not receiver:
        return "the producer models another receiver"
    return None


def _law_code(law: Any) -> tuple[int, float, float, float] | None:
    """``(kind, n, d0, lo)`` of a law the kernel computes: 0 the paper's, 1 free space, 2
    log-distance (its exponent, reference distance and the rest of ``2 / n``,
    :attr:`~illusion.world.laws.LogDistanceLaw.inverse_exponent`); ``None`` for another."""
    if type(law) is CalibratedLaw:
        return (0, 0.0, 0.0, 0.0)
    if type(law) is FreeSpaceLaw:
        return (1, 0.0, 0.0, 0.0)
    if type(law) is LogDistanceLaw:
        lo = law.inverse_exponent[1]
        return (2, float(law.exponent), float(law.reference_distance), lo)
    return None


def _policy_kind(policy: Any) -> str | None:
    from illusion.producers.lqr import LQRPolicy
    from illusion.solvers.fastmpc import RiccatiMPC

    if type(policy) is LQRPolicy:
        return "lqr"
    if type(policy) is RiccatiMPC:
        return "riccati"
    return None


def family(scenario: Any, receiver: Any, producer: Any, world: Any) -> Family | None:
    """The run as a :class:`Family`, or ``None`` when a part is outside it (module
    docstring)."""
    if why_not(receiver, producer, world) is not None:
        return None
    s = receiver.sensor
    sensor = (
        np.ascontiguousarray(s.towers),
        np.ascontiguousarray(s.calibration),
        np.ascontiguousarray(s._centroid),
        np.ascontiguousarray(s._centroid_lo),
        np.ascontiguousarray(s._Tc_pinv),
        np.ascontiguousarray(s._rho),
        np.ascontiguousarray(s._rho_centred),
        float(s._extent),
        float(s._sqrt_n),
        float(s._sigma_min),
        float(s._centroid_norm),
        float(s.rtol),
        float(s.law.offset),
        _law_code(s.law),
        float(s._amplification),
    )
    gate = receiver.gate
    if type(gate) is BoxGate:
        gate_data = (1, np.array(gate.theta_min), np.array(gate.theta_max), float(gate.motion))
    else:
        gate_data = (0, np.zeros(2), np.zeros(2), 0.0)
    return Family(
        receiver,
        producer,
        world,
        float(scenario.run.tolerance),
        int(scenario.run.max_stages),
        sensor,
        gate_data,
        _policy_kind(producer.policy),
    )


def run_family(
    fam: Family,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the kernel: ``(end, positions, istates, error_bounds, actions, intensities)``,
    the arrays cut to the stages made; ``end`` is :data:`TERMINATED`, :data:`BUDGET` or
    :data:`DEFER` (the reference loop must make this run)."""
    world, receiver, producer = fam.world, fam.receiver, fam.producer
    n = world.towers.shape[0]
    K = fam.max_stages
    positions = np.empty((K + 1, 2))
    istates = np.empty((K + 1, 2))
    bounds = np.empty(K + 1)
    actions = np.empty((K, 2))
    intensities = np.empty((K + 1, n))
    common = (
        fam.sensor,
        fam.gate,
        np.ascontiguousarray(world.towers, dtype=float),
        np.array(world.position, dtype=float),
        np.array(world.intensity, dtype=float),
        np.array(receiver.goal, dtype=float),
        float(receiver.gain),
        np.array(producer.goal, dtype=float),
        fam.tolerance,
        K,
        positions,
        istates,
        bounds,
        actions,
        intensities,
    )
    lqr = fam.policy == "lqr"
    solver = placeholder_solver() if lqr else producer.policy
    K_p = np.ascontiguousarray(producer.policy.gain, dtype=float) if lqr else np.zeros((2, 4))
    arguments = (
        *common,
        lqr,
        K_p,
        solver._head,
        np.empty(solver._U_shape),
        solver._tail,
        solver._problem,
        solver._cert_work,
    )
    with compiling(_run, arguments, "the closed loop (the paper's receivers)"):
        end, stages = _run(*arguments)
    return (
        int(end),
        positions[:stages],
        istates[:stages],
        bounds[:stages],
        actions[: stages - 1],
        intensities[:stages],
    )


@numba.njit(cache=True, inline="always", error_model="numpy")
def _attenuation(d2, n, d0):
    """Log-distance ``(max(d^2, d0^2) / d0^2)^(-n/2)`` (``LogDistanceLaw._attenuation``)."""
    d02 = d0**2
    return (max(d2, d02) / d02) ** (-0.5 * n)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _intensity(law, source, d2):
    """``SignalLaw.intensity``: the reading of ``source`` at squared distance ``d2``."""
    kind, n, d0, _lo = law
    if kind == 0:
        return source / (1.0 + d2)
    if kind == 1:
        return source / d2
    return source * _attenuation(d2, n, d0)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _squared_distance(law, source, r):
    """``SignalLaw.squared_distance``: the squared distance a reading ``r`` says."""
    kind, n, d0, lo = law
    if kind == 0:
        return source / r - 1.0
    if kind == 1:
        return source / r
    ratio = source / r
    if ratio >= 1.0 - ABOVE_SOURCE_RTOL:
        m = max(ratio, 1.0)
        return d0**2 * (m ** (2.0 / n) * (1.0 + lo * math.log(m)))
    return ratio - 1.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _source_for(law, source, d2_true, d2_believed):
    """``SignalLaw.source_for``: eq. (Istate_to_intensity) in the law's terms."""
    kind, n, d0, _lo = law
    if kind == 0:
        return source * (1.0 + d2_true) / (1.0 + d2_believed)
    if kind == 1:
        return source * d2_true / d2_believed
    return source * _attenuation(d2_believed, n, d0) / _attenuation(d2_true, n, d0)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _receive(sensor, gate, towers, position, intensity, prev, u_prev, k, tolerance, x_out):
    """The receiver's half of stage ``k``: the world's reading, the trilateration, the
    precision test and the ITF (``loop._Loop.receive`` and ``sense``). Returns ``(ok,
    error_bound)``; ``ok`` False when the reference loop must take over."""
    (_, calib, centroid, centroid_lo, Tc_pinv, rho, rho_centred, extent, sqrt_n,
     sigma_min, centroid_norm, rtol, offset, law, amp) = sensor  # fmt: skip
    n = towers.shape[0]
    d = np.empty(n)
    d2 = np.empty(n)
    y = np.empty(n)
    # The world's sensor map (eq. extr_sensor_map): the law at the true position. An
    # intensity, a reading or an attenuation below the smallest normal number underflowed
    # (Universe.sensor_map); a reading that is not finite is the loop's to report.
    for i in range(n):
        a = towers[i, 0] - position[0]
        b = towers[i, 1] - position[1]
        y[i] = _intensity(law, intensity[i], a * a + b * b)
        if not (
            intensity[i] >= SMALLEST_NORMAL
            and y[i] >= SMALLEST_NORMAL
            and y[i] / intensity[i] >= SMALLEST_NORMAL
            and y[i] < np.inf
        ):
            return False, 0.0
    # Prop. (circles): radii (CalibratedSensor.radii: the attenuation a reading says must be
    # normal too), the centred linear system, the round-off bound, the circles.
    for i in range(n):
        if not y[i] / calib[i] >= SMALLEST_NORMAL:
            return False, 0.0
        if law[0] == 2 and abs(calib[i] / y[i] - 1.0) <= ABOVE_SOURCE_RTOL:
            return False, 0.0  # LogDistanceLaw.flat: a disc, not a circle; the reference's
        v = _squared_distance(law, calib[i], y[i])
        if not (v >= -CALIBRATION_RTOL and v < np.inf):
            return False, 0.0
        d[i] = math.sqrt(max(v, 0.0))
        d2[i] = d[i] * d[i]
    total = 0.0
    for i in range(n):
        total += d2[i]
    mean = total / n
    w0 = 0.0
    w1 = 0.0
    for i in range(n):
        r = 0.5 * (rho_centred[i] - d2[i] + mean)
        w0 += Tc_pinv[0, i] * r
        w1 += Tc_pinv[1, i] * r
    x0 = centroid[0] + (centroid_lo[0] + w0)
    x1 = centroid[1] + (centroid_lo[1] + w1)
    if not (math.isfinite(x0) and math.isfinite(x1)):
        return False, 0.0
    scale = extent
    top = amp * d2[0] + rho[0]
    for i in range(n):
        scale = max(scale, d[i])
        top = max(top, amp * d2[i] + rho[i])
    error_bound = (
        ROUNDOFF_STEPS
        * EPS
        * (sqrt_n * (amp * offset + top) / sigma_min + centroid_norm + math.hypot(w0, w1))
    )
    for i in range(n):
        a = towers[i, 0] - x0
        b = towers[i, 1] - x1
        misfit = abs(math.sqrt(a * a + b * b) - d[i])
        dd2 = ROUNDOFF_STEPS * EPS * (amp * (offset + d2[i])) + SUBNORMAL_SPACING
        allowed = (rtol * scale + error_bound) + dd2 / (d[i] + math.sqrt(dd2))
        if not misfit <= allowed:
            return False, 0.0  # the circles do not meet: the reference says why
    # The precision test (loop._precision_lost), then the gate (Receiver.itf_fix).
    if not error_bound <= PRECISION_FRACTION * tolerance:
        return False, 0.0
    kind, theta_min, theta_max, motion = gate
    if kind == 1 and k > 1:
        c0 = prev[0]
        c1 = prev[1]
        if motion != 0.0:
            c0 = prev[0] + u_prev[0]
            c1 = prev[1] + u_prev[1]
        lo0 = c0 + theta_min[0]
        lo1 = c1 + theta_min[1]
        hi0 = c0 + theta_max[0]
        hi1 = c1 + theta_max[1]
        width = max(hi0 - lo0, hi1 - lo1)  # the box's own, as the reference measures it
        if width > 0 and not error_bound <= PRECISION_FRACTION * width:
            return False, 0.0
        corners = max(max(abs(lo0), abs(lo1)), max(abs(hi0), abs(hi1)))
        slack = GATE_RTOL * width + error_bound + ROUNDOFF_STEPS * EPS * corners
        if x0 < lo0 - slack or x0 > hi0 + slack or x1 < lo1 - slack or x1 > hi1 + slack:
            return False, 0.0  # implausible: the reference gives the reason
    x_out[0] = x0
    x_out[1] = x1
    return True, error_bound


@numba.njit(cache=True, inline="always", error_model="numpy")
def _produce(sensor, towers, position, x, u_r, target, s_next):
    """Eq. (Istate_to_intensity) for the I-state ``target`` at ``omega^r + u^r`` into
    ``s_next``; False when the reference loop must take over (a coordinate too large, an
    intensity not finite or not positive)."""
    calib = sensor[1]
    law = sensor[13]
    if max(abs(target[0]), abs(target[1])) > MAX_COORDINATE:
        return False
    p0 = position[0] + u_r[0]
    p1 = position[1] + u_r[1]
    for i in range(towers.shape[0]):
        a = towers[i, 0] - p0
        b = towers[i, 1] - p1
        c = towers[i, 0] - target[0]
        e = towers[i, 1] - target[1]
        s_next[i] = _source_for(law, calib[i], a * a + b * b, c * c + e * e)
        if not (math.isfinite(s_next[i]) and s_next[i] > 0.0):
            return False
    return True


@numba.njit(cache=True, inline="always", error_model="numpy")
def _action_ok(x, u_r):
    """``loop._action_fault``: the receiver's action is finite and keeps ``iota + u^r``
    within the coordinate bound."""
    if not (math.isfinite(u_r[0]) and math.isfinite(u_r[1])):
        return False
    return max(abs(x[0] + u_r[0]), abs(x[1] + u_r[1])) <= MAX_COORDINATE


@numba.njit(cache=True, inline="always", error_model="numpy")
def _stage_start(position, intensity, positions, istates, intensities, k):
    for j in range(2):
        positions[k - 1, j] = position[j]
    for i in range(intensity.shape[0]):
        intensities[k - 1, i] = intensity[i]
    # Finite and within the coordinate bound (loop._position_fault); NaN fails both.
    ok = max(abs(position[0]), abs(position[1])) <= MAX_COORDINATE
    for i in range(intensity.shape[0]):
        ok = ok and math.isfinite(intensity[i])
    return ok


@numba.njit(cache=True, error_model="numpy")
def _run(sensor, gate, towers, position, intensity, goal_r, gain, goal_p, tolerance,
         max_stages, positions, istates, bounds, actions, intensities, lqr, K_p, head, U,
         tail, problem, cert):  # fmt: skip
    """The closed loop with ``u^p = -K_p z`` (``lqr``) or the certified ``riccati`` C-OPT
    solve: ``(end, stages recorded)``."""
    n = towers.shape[0]
    x = np.empty(2)
    prev = np.zeros(2)
    u_prev = np.zeros(2)
    u_r = np.empty(2)
    z = np.empty(4)
    target = np.empty(2)
    s_next = np.empty(n)
    k = 1
    while True:
        if not _stage_start(position, intensity, positions, istates, intensities, k):
            return DEFER, k
        ok, eb = _receive(sensor, gate, towers, position, intensity, prev, u_prev, k, tolerance, x)
        if not ok:
            return DEFER, k
        istates[k - 1, 0] = x[0]
        istates[k - 1, 1] = x[1]
        bounds[k - 1] = eb
        e0 = goal_r[0] - x[0]
        e1 = goal_r[1] - x[1]
        if math.sqrt(e0 * e0 + e1 * e1) < tolerance:
            return TERMINATED, k
        if k - 1 >= max_stages:
            return BUDGET, k
        u_r[0] = gain * e0
        u_r[1] = gain * e1
        if not _action_ok(x, u_r):
            return DEFER, k  # loop._action_fault: the reference says why
        z[0] = position[0] - goal_p[0]
        z[1] = position[1] - goal_p[1]
        z[2] = e0
        z[3] = e1
        if lqr:
            for j in range(2):
                acc = 0.0
                for c in range(4):
                    acc += K_p[j, c] * z[c]
                actions[k - 1, j] = -acc
        else:
            _, _, ratio = _solve_certified(head, z, U, tail, problem, cert)
            if not ratio <= 1.0:
                return DEFER, k  # the Python solver falls back (Riccati step, DAQP) and says so
            actions[k - 1, 0] = U[0, 0]
            actions[k - 1, 1] = U[0, 1]
        for j in range(2):
            target[j] = x[j] + actions[k - 1, j]
        if not (math.isfinite(target[0]) and math.isfinite(target[1])):
            return DEFER, k
        if not _produce(sensor, towers, position, x, u_r, target, s_next):
            return DEFER, k
        position = position + u_r
        intensity = s_next.copy()
        prev[0] = x[0]
        prev[1] = x[1]
        u_prev[0] = u_r[0]
        u_prev[1] = u_r[1]
        k += 1


@functools.cache
def placeholder_solver() -> Any:
    """A riccati solver whose arrays have the types of any (the kernels' arguments when the
    producer has none; never solved)."""
    from illusion.producers.model import producer_model, stage_constraint
    from illusion.solvers.fastmpc import RiccatiMPC

    A, B = producer_model(0.5)
    c = stage_constraint(BoxGate(np.array([[-1.0, 1.0], [-1.0, 1.0]])).linear_form(), 0.5)
    return RiccatiMPC(A, B, (1.0, 1.0, 1.0, 1.0), (1.0, 1.0), 1, c)


def simulate_family(
    scenario: Any, receiver: Any, producer: Any, world: Any, *, values: bool = True
):
    """The run by the compiled kernel as a :class:`~illusion.run.Run` (the same fields as
    the reference loop's ``illusion.loop._Loop.record``), or ``None`` when the run is
    outside the family or the kernel deferred (the caller then runs the reference loop; the
    producer's warm start is reset first). ``values = False`` leaves out
    :attr:`~illusion.run.Run.istate_values` (the I-states as :class:`~illusion.istate.Point`
    objects, with their round-off bounds; the rows hold the same points), for a sweep's rows."""
    from illusion.istate import Point
    from illusion.run import Outcome, Run, budget_reason

    fam = family(scenario, receiver, producer, world)
    if fam is None:
        return None
    if receiver.sensor._law_lost is not None:  # no fix keeps a digit: the reference says so
        end = DEFER
    else:
        end, positions, istates, bounds, actions, intensities = run_family(fam)
    if end == DEFER:
        reset = getattr(producer.policy, "reset", None)
        if reset is not None:
            reset()
        return None
    outcome = Outcome.TERMINATED if end == TERMINATED else Outcome.BUDGET
    reason = None
    if end == BUDGET:
        reason = budget_reason(fam.max_stages, fam.tolerance)
    gain = getattr(producer.policy, "gain", None)
    return Run(
        name=scenario.name,
        scenario=scenario.to_dict(),
        positions=positions.copy(),
        istates=istates.copy(),
        actions=actions.reshape(-1, 2).copy(),
        intensities=intensities.copy(),
        terminated=outcome is Outcome.TERMINATED,
        reason=reason,
        receiver_goal=receiver.goal,
        producer_goal=producer.goal,
        gain=None if gain is None else np.array(gain),
        outcome=outcome,
        detectors={},
        statistics={},
        receiver=receiver,
        producer=producer,
        istate_values=(
            tuple(Point(x, b) for x, b in zip(istates.copy(), bounds.tolist(), strict=True))
            if values
            else None  # the rows are the points (Run reads them so)
        ),
        engine="compiled",
    )
