"""The closed loop: universe -> sensor map -> receiver ITF -> receiver policy -> UTF.

Each part does only what it can (the loop of Fig. int-ext):

1. the universe's sensor map ``h-bar^r`` gives what the receiver measures at its true position
   from the *actual* intensities (eq. extr_sensor_map);
2. the receiver computes its own I-state with its own ITF; if it is empty the run ends;
3. if ``||x_G^r - iota_k|| < tolerance`` the run has terminated (the paper's predicate);
4. the receiver moves by its policy (eq. receiver_policy); the omniscient producer observes the
   universe and sets the intensities of the next stage (Algorithm 1 / ``pi^p = -K_p w'``);
5. the universe advances (eq. UTF).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

from illusion.config.scenario import MAX_COORDINATE, Scenario, scenario_from_dict
from illusion.errors import InfeasibleError, NumericalError, ScenarioError
from illusion.producers.lqr import LQRPolicy
from illusion.producers.model import producer_model
from illusion.producers.producer import Producer
from illusion.receivers import RECEIVER_MODELS, MotionAwareReceiver, Receiver
from illusion.run import Run
from illusion.world.sensing import PRECISION_FRACTION, CalibratedSensor, Fix
from illusion.world.universe import Universe

__all__ = ["PRECISION_FRACTION", "build_producer", "build_receiver", "revalidate", "simulate"]


def revalidate(scenario: Scenario | dict[str, Any]) -> Scenario:
    """The scenario validated again, as if loaded (``Scenario.model_construct`` or a mutated
    nested list is caught here). Warnings were given when it was first loaded: not repeated.

    Raises
    ------
    ScenarioError
        The first invalid field, with its dotted path.
    """
    with warnings.catch_warnings():
        # Warnings were given when the scenario was loaded (and pydantic's serializer warns
        # about the very values validation is about to refuse): not repeated.
        warnings.simplefilter("ignore")
        if isinstance(scenario, Scenario):
            try:
                data = scenario.model_dump()
            except (AttributeError, TypeError, ValueError) as exc:
                raise ScenarioError(
                    "", f"not a valid scenario ({exc.__class__.__name__}: {exc})"
                ) from None
        elif isinstance(scenario, dict):
            data = scenario
        else:
            raise ScenarioError(
                "", f"expected a Scenario (see load_scenario), got {type(scenario).__name__}"
            )
        return scenario_from_dict(data)


def _not_finite(what: str, values: np.ndarray, symbol: str) -> str | None:
    """``None`` if every value is finite, else a phrase naming the first bad component."""
    values = np.asarray(values, dtype=float)
    # A sum is finite only if every term is (an overflow of finite terms falls through).
    if math.isfinite(values.sum()):
        return None
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size == 0:
        return None
    i = int(bad[0])
    return f"{what}: not finite, {symbol}[{i}] = {float(values.flat[i])} (of {values.tolist()})"


def _action_fault(what: str, u: np.ndarray, symbol: str, istate: np.ndarray) -> str | None:
    """``None`` for a finite ``(2,)`` action that keeps ``istate + u`` within the scene's
    coordinate bound (:data:`illusion.config.scenario.MAX_COORDINATE`), else what is wrong with it."""
    if u.shape != (2,):
        return f"{what} has shape {u.shape}, expected (2,)"
    bad = _not_finite(what, u, symbol)
    if bad is not None:
        return bad
    target = max(abs(v) for v in (istate + u).tolist())
    if target > MAX_COORDINATE:
        return (
            f"{what} is too large for the scene: {symbol} = {u.tolist()} moves by "
            f"{max(abs(v) for v in u.tolist()):.3g}, to coordinates up to {target:.3g}, beyond "
            f"{MAX_COORDINATE:g} (where squared distances leave float64)"
        )
    return None


#: What :func:`simulate` uses of a replacement receiver or producer (duck typing allowed).
_RECEIVER_NEEDS = ("sensor", "gain", "goal", "policy", "itf", "gate", "why_empty")
_PRODUCER_NEEDS = ("act", "goal", "policy")


def _check_part(part: Any, name: str, kind: type, needs: tuple[str, ...]) -> None:
    """A ``TypeError`` naming what a replacement ``receiver``/``producer`` lacks."""
    if part is None or isinstance(part, kind):
        return
    missing = [attr for attr in needs if not hasattr(part, attr)]
    if missing:
        raise TypeError(
            f"{name} must be an instance of {kind.__module__}.{kind.__name__} (or have "
            f"{', '.join(needs)}), got {type(part).__name__} without {', '.join(missing)}"
        )


def build_receiver(scenario: Scenario) -> Receiver:
    """The receiver agent the scenario describes (its model, sensor, gain and goal)."""
    rx = scenario.receiver
    sensor = CalibratedSensor(
        np.array(scenario.towers.positions), np.array(scenario.towers.calibration)
    )
    cls = RECEIVER_MODELS[rx.model]
    kwargs = {} if rx.model == "simple" else {"disturbance": np.array(rx.disturbance)}
    return cls(sensor=sensor, gain=rx.gain, goal=np.array(rx.goal), **kwargs)


def build_producer(scenario: Scenario, receiver: Receiver) -> Producer:
    """The omniscient producer: LQR, or MPC with the constraints the receiver's ITF implies."""
    px = scenario.producer
    A, B = producer_model(receiver.gain)
    if px.policy == "lqr":
        policy = LQRPolicy(A, B, px.Q, px.R)
    else:
        from illusion.producers.mpc import make_mpc_policy

        policy = make_mpc_policy(
            A, B, px.Q, px.R, px.horizon, receiver.stage_constraint(), px.solver
        )
    return Producer(receiver, policy, np.array(px.goal))


def simulate(
    scenario: Scenario,
    *,
    receiver: Receiver | None = None,
    producer: Producer | None = None,
    on_stage: Callable[[int], None] | None = None,
) -> Run:
    """Run the closed loop of a scenario until termination, an empty I-state or the budget.

    The run ends with one ``outcome`` (see :data:`illusion.run.OUTCOMES`): ``"terminated"``
    (the paper's test ``||x_G^r - iota_k|| < tolerance``), ``"implausible"`` (the receiver's
    ITF gave the empty I-state), ``"infeasible"`` (the producer's C-OPT has no point),
    ``"budget"`` (``max_stages`` actions applied), or ``"numerical"``: a state, an action or an
    intensity is not finite, the producer's solver failed, or the trilateration's round-off
    bound exceeds :data:`PRECISION_FRACTION` of the tolerance or of the gate's width (then
    the receiver is too far from its towers for this float arithmetic, and an empty I-state
    would be round-off, not an illusion caught).

    Parameters
    ----------
    scenario : Scenario
        Validated again here (see :func:`revalidate`).
    receiver, producer : optional
        Replace the parts the scenario describes (to study other receivers or producers).
    on_stage : callable, optional
        Called with the stage index after each stage (for progress bars).

    Returns
    -------
    Run

    Raises
    ------
    ScenarioError
        The scenario is not valid (e.g. built with ``model_construct`` holding NaN).
    """
    scenario = revalidate(scenario)
    _check_part(receiver, "receiver", Receiver, _RECEIVER_NEEDS)
    _check_part(producer, "producer", Producer, _PRODUCER_NEEDS)
    receiver = receiver if receiver is not None else build_receiver(scenario)
    producer = producer if producer is not None else build_producer(scenario, receiver)
    start = np.array(scenario.receiver.start, dtype=float)
    # omega^r_1 = iota^r_1: at stage 1 the towers transmit their calibrated intensities.
    universe = Universe(receiver.sensor.towers, start, receiver.sensor.calibration.copy())
    tolerance, max_stages = scenario.run.tolerance, scenario.run.max_stages

    positions, istates, actions, intensities = [], [], [], []
    istate_prev = u_r_prev = None
    outcome, reason = "budget", None
    k = 1
    while True:
        bad = _not_finite(
            f"the receiver's true position omega^r at stage {k}", universe.position, "omega^r"
        ) or _not_finite(f"the tower intensities omega^t at stage {k}", universe.intensity, "s")
        if bad is not None:
            positions.append(np.array(universe.position, dtype=float))
            intensities.append(np.array(universe.intensity, dtype=float))
            istates.append(np.full(2, np.nan))
            outcome, reason = "numerical", bad
            break
        y = universe.sensor_map()
        fix = receiver.sensor.trilaterate(y)
        if type(receiver).itf is Receiver.itf:  # the ITF of the paper: reuse the fix
            istate = receiver.itf_fix(istate_prev, u_r_prev, fix)
        else:
            istate = receiver.itf(istate_prev, u_r_prev, y)
        positions.append(universe.position)
        intensities.append(universe.intensity)
        istates.append(np.full(2, np.nan) if istate is None else np.asarray(istate, dtype=float))
        lost = _precision_lost(
            receiver, istate_prev, u_r_prev, fix, tolerance, k, start, universe.position
        )
        if lost is not None:
            outcome, reason = "numerical", lost
            break
        if istate is None:
            why = receiver.why_empty(istate_prev, u_r_prev, y)
            outcome = "implausible"
            reason = f"the receiver's I-state became empty (implausible) at stage {k}: {why}"
            break
        bad = _not_finite(f"the receiver's I-state iota^r at stage {k}", istate, "iota^r")
        if bad is not None:
            outcome, reason = "numerical", bad
            break
        if np.linalg.norm(receiver.goal - istate) < tolerance:
            outcome = "terminated"
            break
        if len(actions) >= max_stages:
            reason = f"max_stages ({max_stages}) reached before ||e|| < {float(tolerance)!r}"
            break
        u_r = np.asarray(receiver.policy(istate), dtype=float)
        bad = _action_fault(f"the receiver's action u^r at stage {k}", u_r, "u^r", istate)
        if bad is not None:
            outcome, reason = "numerical", bad
            break
        try:
            u_p, intensity_next = producer.act(universe.position, universe.intensity)
        except InfeasibleError as exc:
            outcome = "infeasible"
            reason = f"the producer's problem is infeasible at stage {k}: {exc}"
            break
        except NumericalError as exc:
            outcome = "numerical"
            reason = f"the producer's problem failed numerically at stage {k}: {exc}"
            break
        bad = _producer_fault(u_p, intensity_next, universe.intensity.shape, k)
        if bad is not None:
            outcome, reason = "numerical", bad
            break
        actions.append(np.asarray(u_p, dtype=float))
        universe.transition(u_r, np.asarray(intensity_next, dtype=float) - universe.intensity)
        istate_prev, u_r_prev = istate, u_r
        if on_stage is not None:
            on_stage(k)
        k += 1

    gain = getattr(producer.policy, "gain", None)
    return Run(
        name=scenario.name,
        scenario=scenario.to_dict(),
        positions=np.array(positions),
        istates=np.array(istates),
        actions=np.array(actions).reshape(-1, 2),
        intensities=np.array(intensities),
        terminated=outcome == "terminated",
        reason=reason,
        receiver_goal=receiver.goal,
        producer_goal=producer.goal,
        gain=None if gain is None else np.array(gain),
        outcome=outcome,
    )


def _precision_lost(
    receiver: Receiver,
    istate_prev: np.ndarray | None,
    u_r_prev: np.ndarray | None,
    fix: Fix,
    tolerance: float,
    k: int,
    start: np.ndarray,
    position: np.ndarray,
) -> str | None:
    """Why the receiver's fix is too imprecise for the run's tests, or ``None``.

    The round-off bound of the trilateration is compared with :data:`PRECISION_FRACTION` of
    the termination tolerance and of the gate's largest width (when the receiver has a gate).
    The reason says where the I-state and the robot (``omega^r``, ``position``) are now
    against where the run started (``start``): a scene placed far from its towers, or a
    closed loop that carried them away (:func:`_why_far`).
    """
    if fix.point is None:
        return None
    lengths = [("the termination tolerance", float(tolerance))]
    if istate_prev is not None:
        box = receiver.gate(istate_prev, u_r_prev)
        if box is not None:
            width = max(h - lo for lo, h in zip(box[0].tolist(), box[1].tolist(), strict=True))
            if width > 0:
                lengths.append(("the gate's width", width))
    for what, length in lengths:
        if fix.error_bound > PRECISION_FRACTION * length:
            sensor = receiver.sensor
            return (
                f"precision lost at stage {k}: the trilateration's round-off bound "
                f"{fix.error_bound:.3g} exceeds {PRECISION_FRACTION:g} x {what} {length:g} "
                f"(the towers' layout amplifies round-off {sensor.conditioning:.3g}-fold); "
                + _why_far(receiver, fix.point, start, position)
            )
    return None


#: A fix this many times farther from the towers than the start was is a run that carried
#: the scene away (a diverging closed loop), not a scene placed far.
DIVERGENCE_FACTOR = 10.0


def _why_far(receiver: Receiver, point: np.ndarray, start: np.ndarray, position: np.ndarray) -> str:
    """Why the fix is far from the towers: the scene was placed far, or the run diverged.

    Distances are to the farthest tower. When the I-state is more than
    :data:`DIVERGENCE_FACTOR` times farther than the start, the run diverged; for a receiver
    whose gate is centred on its own motion (``iota_{k-1} + u^r_{k-1}``) with
    ``|1 - K_r| > 1``, the gate forces ``e_{k+1} = (1 - K_r) e_k + theta``: the receiver's
    own closed loop is unstable and no producer can hold the illusion.
    """
    towers = receiver.sensor.towers
    now = float(np.max(np.linalg.norm(towers - point, axis=1)))
    robot = float(np.max(np.linalg.norm(towers - position, axis=1)))
    first = float(np.max(np.linalg.norm(towers - start, axis=1)))
    where = (
        f"the I-state is {now:.6g} and the robot {robot:.6g} from the farthest tower, "
        f"{first:.6g} at the start"
    )
    if max(now, robot) <= DIVERGENCE_FACTOR * first:
        return f"{where}; bring the scene closer to its towers"
    loop = abs(1.0 - float(receiver.gain))
    if isinstance(receiver, MotionAwareReceiver) and loop > 1.0:
        return (
            f"{where}: the run diverged. The receiver's own closed loop is unstable: its gate "
            f"is centred on its own motion, which forces e_(k+1) = (1 - K_r) e_k + theta, "
            f"|1 - K_r| = {loop:.3g} > 1 with gain K_r = {float(receiver.gain):g}, so e grows "
            f"{loop:.3g}-fold per stage and the producer cannot hold the illusion; use a gain "
            "in (0, 2)"
        )
    return f"{where}: the run diverged (the closed loop carried the scene away from its towers)"


def _producer_fault(u_p: Any, intensity_next: Any, shape: tuple[int, ...], k: int) -> str | None:
    """What is wrong with a producer's answer (non-finite, wrong shape, not positive)."""
    u_p = np.asarray(u_p, dtype=float)
    s = np.asarray(intensity_next, dtype=float)
    if (
        u_p.shape == (2,)
        and s.shape == shape
        and math.isfinite(u_p.sum())
        and math.isfinite(s.sum())
        and s.min() > 0
    ):
        return None  # the common case, in three reductions
    if u_p.shape != (2,):
        return f"the producer's action u^p at stage {k} has shape {u_p.shape}, expected (2,)"
    if s.shape != shape:
        return (
            f"the producer's intensities for stage {k + 1} have shape {s.shape}, expected {shape}"
        )
    bad = _not_finite(f"the producer's action u^p at stage {k}", u_p, "u^p") or _not_finite(
        f"the producer's intensities for stage {k + 1} (omega^t_{k + 1})", s, "s"
    )
    if bad is not None:
        return bad
    if np.any(s <= 0):
        i = int(np.flatnonzero(s <= 0)[0])
        return (
            f"the producer's intensities for stage {k + 1} are not positive: "
            f"s[{i}] = {float(s[i])!r} (a source cannot transmit a non-positive intensity)"
        )
    return None
