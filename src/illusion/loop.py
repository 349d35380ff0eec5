"""The closed loop of Fig. (int-ext): world -> sensor -> ITF -> policy -> producer -> world.

Each part does only what it can:

1. the world's sensor map ``h-bar^r`` gives what the receiver measures at its true position
   from the *actual* intensities, by the world's law (eq. extr_sensor_map);
2. the receiver computes its own I-state with its own sensor model and ITF; if it is empty the
   run ends (outcome ``implausible``);
3. if ``||x_G^r - iota_k|| < tolerance`` the run has terminated (the paper's predicate);
4. the receiver moves by its policy (eq. receiver_policy); the producer observes (omniscient:
   the universe and the receiver's state), decides ``u^p_k`` and sets the intensities of the
   next stage (Algorithm 1 / ``pi^p = -K_p z``);
5. the world advances (eq. UTF).

After each stage the loop hands a :class:`StageRecord` (plain data) to the detectors (plain
functions of the record: a statistic and a threshold) and to the observers (recorders,
progress bars, animations). Nothing in the loop depends on an observer's return value, so the
loop can be compiled for the common families without changing its meaning.
"""

from __future__ import annotations

import json
import math
import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from illusion.config.build import (
    build_parts,
    build_producer,
    build_receiver,
)
from illusion.config.scenario import Scenario, scenario_from_dict
from illusion.errors import InfeasibleError, InputError, NumericalError, ScenarioError, one_line
from illusion.faults import NO_FIX
from illusion.faults import action_fault as _action_fault
from illusion.faults import istate_of as _istate_of
from illusion.faults import measurement_fault as _measurement_fault
from illusion.faults import not_finite as _not_finite
from illusion.faults import position_fault as _position_fault
from illusion.faults import precision_lost as _precision_lost
from illusion.istate import Empty, IState
from illusion.producers.producer import Producer
from illusion.receivers import Receiver, previous_point
from illusion.run import Outcome, Run, budget_reason
from illusion.world.sensing import PRECISION_FRACTION
from illusion.world.universe import Universe

__all__ = [
    "PRECISION_FRACTION",
    "Detector",
    "Observer",
    "StageRecord",
    "build_producer",
    "build_receiver",
    "revalidate",
    "simulate",
]


@dataclass(frozen=True)
class StageRecord:
    """What happened at stage ``k`` (plain data: arrays, floats, an I-state, strings).

    Attributes
    ----------
    stage : int
        ``k``, from 1.
    position : (2,) array
        ``omega^r_k``, the robot's true position.
    intensity : (n_towers,) array
        ``omega^t_k``, what the towers transmit.
    measurement : (n_towers,) array
        ``y_k = h-bar^r(omega_k)``, what the receiver measured.
    istate : IState
        ``iota_k``, the receiver's I-state (possibly empty).
    istate_prev : IState or None
        ``iota_{k-1}`` (``None`` at stage 1).
    error_bound : float
        The round-off bound of the receiver's fix (``inf`` when there is none).
    action : (2,) array or None
        ``u^r_k``, the receiver's action (``None`` when the run ended at this stage).
    producer_action : (2,) array or None
        ``u^p_k``.
    intensity_next : (n_towers,) array or None
        ``omega^t_{k+1}``.
    outcome : Outcome or None
        How the run ended at this stage, ``None`` when it goes on.
    """

    stage: int
    position: np.ndarray
    intensity: np.ndarray
    measurement: np.ndarray
    istate: IState
    istate_prev: IState | None
    error_bound: float
    action: np.ndarray | None = None
    producer_action: np.ndarray | None = None
    intensity_next: np.ndarray | None = None
    outcome: Outcome | None = None


#: An observer is called with every stage's record; what it returns is ignored.
Observer = Callable[[StageRecord], Any]


class Detector(Protocol):
    """A receiver-side test: a statistic of each stage's record against a threshold.

    An alarm is ``statistic(record) > threshold``. ``false_alarm`` is the per-stage alarm
    probability when nobody attacks that set the threshold (``None`` when not calibrated).
    ``statistic`` returns ``None`` at a stage with nothing to test (recorded as missing, no
    alarm); any other value that is not a finite number ends the run ``numerical``.
    """

    name: str
    kind: str
    threshold: float
    false_alarm: float | None

    def statistic(self, record: StageRecord) -> float | None: ...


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
                data = scenario.dump()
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
        try:  # plain data only: an array's repr keeps 8 digits, not a key
            key = json.dumps(data, sort_keys=True)
        except (TypeError, ValueError):  # numpy arrays, other objects: validated, not kept
            return scenario_from_dict(data)
        with _VALID_LOCK:
            known = _VALID.get(key)
            if known is not None:
                _VALID.move_to_end(key)
                return known
        checked = scenario_from_dict(data)
        with _VALID_LOCK:
            _VALID[key] = checked
            while len(_VALID) > VALID_MEMO_SIZE:
                _VALID.popitem(last=False)
        return checked


#: Scenarios validated by :func:`revalidate`, by their exact data (validation is a
#: millisecond, a compiled run of the paper's about as much; a study validates the same
#: scenario again and again). Only valid scenarios are kept (an invalid one raises every
#: time), at most this many, the least recently used dropped first. A Scenario is frozen, so
#: the one kept can be shared.
VALID_MEMO_SIZE = 64
_VALID: OrderedDict[str, Scenario] = OrderedDict()
_VALID_LOCK = threading.Lock()


def _said(exc: BaseException) -> str:
    """What an error says, or its kind when it says nothing (a reason is never empty)."""
    return str(exc) or type(exc).__name__


#: What :func:`simulate` uses of a replacement receiver or producer (duck typing allowed).
_RECEIVER_NEEDS = ("sensor", "gain", "goal", "policy", "itf", "gate")
_PRODUCER_NEEDS = ("act", "goal", "policy", "observation")


def _check_part(part: Any, name: str, kind: type, needs: tuple[str, ...]) -> None:
    """A ``TypeError`` naming what a replacement ``receiver``/``producer`` lacks."""
    if part is None or isinstance(part, kind):
        return
    missing = [attr for attr in needs if not hasattr(part, attr)]
    if "gate" in needs and hasattr(part, "gate") and not hasattr(part.gate, "box"):
        missing.append("a gate object (illusion.receivers.Gate; not a method)")
    if missing:
        raise TypeError(
            f"{name} must be an instance of {kind.__module__}.{kind.__name__} (or have "
            f"{', '.join(needs)}), got {type(part).__name__} without {', '.join(missing)}"
        )


def simulate(
    scenario: Scenario,
    *,
    receiver: Receiver | None = None,
    producer: Producer | None = None,
    world: Universe | None = None,
    detectors: Sequence[Detector] | None = None,
    observers: Sequence[Observer] = (),
    on_stage: Callable[[int], None] | None = None,
    engine: str = "auto",
) -> Run:
    """Run the closed loop of a scenario until termination, an empty I-state or the budget.

    The run ends with one ``outcome`` (:class:`~illusion.run.Outcome`): ``terminated`` (the
    paper's test ``||x_G^r - iota_k|| < tolerance``), ``implausible`` (the receiver's ITF gave
    the empty I-state), ``infeasible`` (the producer's C-OPT has no point), ``detected`` (a
    detector's alarm with ``[run] stop_on_alarm``), ``budget`` (``max_stages`` actions
    applied), or ``numerical``: a state, an action or an intensity is not finite, the
    producer's solver failed, or the trilateration's round-off bound exceeds
    :data:`~illusion.world.sensing.PRECISION_FRACTION` of the tolerance or of the gate's width (then
    the receiver is too far from its towers for this float arithmetic, and an empty I-state would be
    round-off, not an illusion caught).

    Parameters
    ----------
    scenario : Scenario
        Validated again here (see :func:`revalidate`).
    receiver, producer, world : optional
        Replace the parts the scenario describes (to study other receivers or producers, or a
        world that differs from the receiver's model of it).
    detectors : sequence of Detector, optional
        Replace the scenario's ``[[detectors]]``. Each sees every stage's record once the
        receiver has its I-state (before it acts).
    observers : sequence of callables
        Each called with every stage's complete :class:`StageRecord`.
    on_stage : callable, optional
        Called with the stage index after each stage (for progress bars).
    engine : {"auto", "reference", "compiled"}
        ``"reference"``: this module's loop, the specification. ``"compiled"``: the compiled
        kernel of :mod:`illusion.fastloop` (the paper's receivers, law and producers, no noise,
        no detectors, no observers); it hands a run it cannot finish (an empty I-state, a
        numerical failure) back to the reference loop, so the answer is the same. ``"auto"``
        (default): compiled where it applies, else the reference loop.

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
    # The parts as `illusion check` and `illusion run` build and check them (one function,
    # so the API refuses what the command line refuses); a part given replaces its own.
    parts = build_parts(
        scenario, receiver=receiver, producer=producer, world=world, detectors=detectors
    )
    receiver, producer, world, detectors = (
        parts.receiver,
        parts.producer,
        parts.world,
        parts.detectors,
    )
    prepare(producer, detectors, world)
    if engine not in ENGINES:
        raise InputError("engine", f"expected one of {', '.join(ENGINES)}, got {engine!r}")
    applied = False
    if engine != "reference":
        applied, run = _compiled(scenario, receiver, producer, world, detectors, observers, engine)
        if run is not None:
            if on_stage is not None:  # the stages were made in one call: report them now
                for k in range(1, run.stages + 1):
                    on_stage(k)
            return run
    loop = _Loop(scenario, receiver, producer, world, detectors, tuple(observers), on_stage)
    loop.engine = "handed-back" if applied else "reference"
    return loop.run()


#: The engines of :func:`simulate`.
ENGINES = ("auto", "reference", "compiled")


def _compiled(
    scenario, receiver, producer, world, detectors, observers, engine
) -> tuple[bool, Run | None]:
    """``(applies, run)``: whether a compiled kernel applies, and its run, ``None`` (the
    reference loop runs) outside its family or when the kernel handed the run back.
    ``engine = "compiled"`` outside the family is an error naming why."""
    from illusion import fastloop, fastnoise

    if observers:
        why = "observers"
    else:
        why = "detectors" if detectors else fastloop.why_not(receiver, producer, world)
        if why is None:
            return True, fastloop.simulate_family(scenario, receiver, producer, world)
        noisy = fastnoise.why_not(scenario, receiver, producer, world, detectors)
        if noisy is None:
            return True, _compiled_noisy(scenario, receiver, producer, world, detectors)
        why = f"{why}; and for the noisy family, {noisy}"
    if engine == "compiled":
        raise InputError("engine", f"the compiled loop does not apply to this run: {why}")
    return False, None


def prepare(producer: Any, detectors: Sequence[Detector], world: Universe) -> None:
    """What an omniscient producer knows before stage 1: the receiver's tests (a producer
    with ``face``, the stealth one: shown them unless it already faces these very ones, as
    :func:`~illusion.config.build.build_parts` leaves it) and the law the towers really follow
    (it reads the universe)."""
    faced = tuple(getattr(producer, "detectors", None) or ())
    same = len(faced) == len(detectors) and all(
        a is b for a, b in zip(faced, detectors, strict=False)
    )
    if hasattr(producer, "face") and not (same and hasattr(producer, "detectors")):
        producer.face(detectors)
    if isinstance(producer, Producer) and producer.observation.omniscient:
        producer.world_law = world.law
        # It reads the universe, so it knows the robot's true motion noise (eq. UTF's w),
        # not only the receiver's model of it (the stealth producer's innovation spread).
        if hasattr(producer, "motion_noise"):
            producer.motion_noise = float(world.motion_noise)


class _Loop:
    """One run's state and its stages; :meth:`run` is the loop of the module docstring."""

    def __init__(self, scenario, receiver, producer, world, detectors, observers, on_stage):
        self.scenario, self.receiver, self.producer, self.world = (
            scenario,
            receiver,
            producer,
            world,
        )
        self.detectors, self.observers, self.on_stage = detectors, observers, on_stage
        self.start = np.array(world.position, dtype=float)
        self.tolerance = scenario.run.tolerance
        self.max_stages = scenario.run.max_stages
        self.positions: list[np.ndarray] = []
        self.values: list[IState] = []  # the I-states, aligned with positions
        self.actions: list[np.ndarray] = []
        self.intensities: list[np.ndarray] = []
        self.statistics: list[list[float]] = [[] for _ in detectors]
        self.alarms = [0] * len(detectors)
        self.first_alarm: list[int | None] = [None] * len(detectors)
        # The paper's ITF reuses the fix the loop made (its round-off bound is checked here).
        self.reuse_fix = hasattr(receiver, "itf_fix") and type(receiver).itf is Receiver.itf
        noise = getattr(getattr(receiver, "sensor", None), "noise", None)
        self.exact = self.reuse_fix or noise is None or noise.is_none
        self.engine = "reference"  # Run.engine: "compiled" when a kernel makes stages 2 on

    def run(self) -> Run:
        istate_prev: IState | None = None
        u_r_prev = None
        k = 1
        while True:
            outcome, reason, istate, u_r = self.stage(k, istate_prev, u_r_prev)
            if outcome is not None:
                break
            istate_prev, u_r_prev = istate, u_r
            k += 1
        return self.record(outcome, reason)

    def stage(self, k: int, istate_prev: IState | None, u_r_prev: np.ndarray | None):
        """Stage ``k``: ``(outcome or None, reason, iota_k, u^r_k)``."""
        ended, record, istate, u_r = self.receive(k, istate_prev, u_r_prev)
        if ended is not None:
            return ended
        ended = self.produce(k, record, istate, u_r)
        if ended is not None:
            return ended
        return None, None, istate, u_r

    def receive(self, k: int, istate_prev: IState | None, u_r_prev: np.ndarray | None):
        """The receiver's half of stage ``k`` (the world's reading, the ITF, the tests, the
        receiver's action): ``(ended or None, record, iota_k, u^r_k)``, ``ended`` the stage's
        ``(outcome, reason, iota_k, None)`` when the run ends before the producer acts."""
        world, receiver = self.world, self.receiver
        bad = _not_finite(
            f"the receiver's true position omega^r at stage {k}", world.position, "omega^r"
        ) or _not_finite(f"the tower intensities omega^t at stage {k}", world.intensity, "s")
        bad = bad or _position_fault(world.position, k)
        if bad is not None:
            return self.unsensed(k, istate_prev, None, bad), None, None, None
        try:
            y = world.sensor_map()
        except NumericalError as exc:  # the world's reading underflowed: no digit is left
            bad = f"precision lost at stage {k}: {exc}"
            return self.unsensed(k, istate_prev, None, bad), None, None, None
        bad = _measurement_fault(y, world.intensity.shape, k)
        if bad is not None:
            return self.unsensed(k, istate_prev, y, bad), None, None, None
        # The exact trilateration (and its round-off check) is the paper's receivers'; a
        # receiver that models noise makes its own estimate and is not held to it.
        fix = receiver.sensor.trilaterate(y) if self.exact else NO_FIX
        prev_point = previous_point(istate_prev)
        if self.reuse_fix:
            # A fix float64 does not resolve has no I-state (itf_fix refuses it); the stage's
            # precision test below ends the run numerical, saying why.
            lost = fix.lost is not None
            istate = Empty(fix.lost) if lost else receiver.itf_fix(istate_prev, u_r_prev, fix)
        else:
            istate, bad = _istate_of(receiver, istate_prev, u_r_prev, y, k)
            if bad is not None:
                return self.unsensed(k, istate_prev, y, bad), None, None, None
        self.positions.append(world.position)
        self.intensities.append(world.intensity)
        self.values.append(istate)
        record = StageRecord(
            k, world.position, world.intensity, y, istate, istate_prev, fix.error_bound
        )
        ended = self.sense(k, record, fix, prev_point, u_r_prev)
        if ended is not None:
            return (*ended, istate, None), record, istate, None
        u_r = np.asarray(receiver.policy(istate.estimate), dtype=float)
        bad = _action_fault(f"the receiver's action u^r at stage {k}", u_r, "u^r", istate.estimate)
        if bad is not None:
            return self.end(record, Outcome.NUMERICAL, bad, istate), record, istate, None
        return None, record, istate, u_r

    def unsensed(self, k: int, istate_prev: IState | None, y: np.ndarray | None, bad: str):
        """End stage ``k`` as ``numerical`` before the receiver has an I-state (a state, a
        measurement or an ITF's answer that is not finite): its rows are recorded (the
        I-state and every statistic as missing) and the observers told."""
        world = self.world
        self.positions.append(np.array(world.position, dtype=float))
        self.intensities.append(np.array(world.intensity, dtype=float))
        self.values.append(Empty(bad))
        for s in self.statistics:  # no I-state: no statistic (kept aligned with the rows)
            s.append(float("nan"))
        missing = np.full(np.shape(world.intensity), np.nan) if y is None else np.asarray(y)
        record = StageRecord(
            k,
            self.positions[-1],
            self.intensities[-1],
            missing,
            Empty(bad),
            istate_prev,
            float("inf"),
            outcome=Outcome.NUMERICAL,
        )
        self.notify(record, Outcome.NUMERICAL)
        return Outcome.NUMERICAL, bad, None, None

    def sense(self, k, record, fix, prev_point, u_r_prev):
        """The receiver's side of stage ``k``: precision, plausibility, detectors, the
        paper's termination test and the budget. ``(outcome, reason)`` when the run ends."""
        istate = record.istate
        lost = _precision_lost(
            self.receiver,
            prev_point,
            u_r_prev,
            fix,
            self.tolerance,
            k,
            self.start,
            self.world.position,
        )
        outcome, reason = None, None
        if lost is not None:
            outcome, reason = Outcome.NUMERICAL, lost
        elif istate.is_empty:
            why = getattr(istate, "why", "") or "the I-state is empty"
            outcome = Outcome.IMPLAUSIBLE
            reason = f"the receiver's I-state became empty (implausible) at stage {k}: {why}"
        else:
            bad = _not_finite(
                f"the receiver's I-state iota^r at stage {k}", istate.estimate, "iota^r"
            )
            if bad is not None:
                outcome, reason = Outcome.NUMERICAL, bad
        alarm, fault = self.detect(k, record)
        if outcome is None and fault is not None:
            outcome, reason = Outcome.NUMERICAL, fault
        if outcome is None and alarm is not None and self.scenario.run.stop_on_alarm:
            outcome, reason = Outcome.DETECTED, alarm
        if outcome is None and np.linalg.norm(self.receiver.goal - istate.estimate) < (
            self.tolerance
        ):
            outcome = Outcome.TERMINATED
        if outcome is None and len(self.actions) >= self.max_stages:
            outcome = Outcome.BUDGET
            reason = budget_reason(self.max_stages, self.tolerance)
        if outcome is not None:
            self.notify(record, outcome)
            return outcome, reason
        return None

    def detect(self, k: int, record: StageRecord) -> tuple[str | None, str | None]:
        """Every detector's statistic of stage ``k``: ``(the first alarm's reason, a fault)``;
        a statistic that is not a finite number is a fault (the run ends ``numerical``)."""
        first = fault = None
        for i, detector in enumerate(self.detectors):
            raw = detector.statistic(record)
            if raw is None:  # nothing to test at this stage (a filter's first, no innovation)
                self.statistics[i].append(float("nan"))
                continue
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = float("nan")
            self.statistics[i].append(value)
            if not math.isfinite(value):
                fault = fault or (
                    f"detector {detector.name!r} ({detector.kind}) gave a statistic that is not "
                    f"a finite number at stage {k}: {one_line(repr(raw))[:80]}"
                )
                continue
            if value > detector.threshold:
                self.alarms[i] += 1
                if self.first_alarm[i] is None:
                    self.first_alarm[i] = k
                if first is None:
                    first = (
                        f"detector {detector.name!r} ({detector.kind}) alarmed at stage {k}: "
                        f"statistic {value:.6g} > threshold {detector.threshold:.6g}"
                    )
        return first, fault

    def produce(self, k, record, istate, u_r):
        """The producer's side of stage ``k`` and the world's step; the end when it fails."""
        world, producer = self.world, self.producer
        observation = producer.observation.observe(k, world.position, world.intensity, istate, u_r)
        try:
            u_p, intensity_next = producer.act(observation, k)
        except InfeasibleError as exc:
            reason = f"the producer's problem is infeasible at stage {k}: {_said(exc)}"
            return self.end(record, Outcome.INFEASIBLE, reason, istate, u_r)
        except NumericalError as exc:
            reason = f"the producer's problem failed numerically at stage {k}: {_said(exc)}"
            return self.end(record, Outcome.NUMERICAL, reason, istate, u_r)
        bad = _producer_fault(u_p, intensity_next, world.intensity.shape, k)
        if bad is not None:
            return self.end(record, Outcome.NUMERICAL, bad, istate, u_r)
        u_p = np.asarray(u_p, dtype=float)
        intensity_next = np.asarray(intensity_next, dtype=float)
        self.actions.append(u_p)
        world.transition(u_r, intensity_next)
        if self.observers:  # the complete record is made only for someone to read it
            done = _with(record, action=u_r, producer_action=u_p, intensity_next=intensity_next)
            self.notify(done, None)
        if self.on_stage is not None:
            self.on_stage(k)
        return None

    def end(self, record, outcome, reason, istate, u_r=None):
        """End the run at this stage (after the receiver's side was recorded)."""
        self.notify(_with(record, action=u_r, outcome=outcome), outcome)
        return outcome, reason, istate, None

    def notify(self, record: StageRecord, outcome: Outcome | None) -> None:
        """Hand the stage's record to every observer (the last one carries the outcome)."""
        if not self.observers:
            return
        if outcome is not None and record.outcome is None:
            record = _with(record, outcome=outcome)
        for observer in self.observers:
            observer(record)

    def record(self, outcome: Outcome, reason: str | None) -> Run:
        producer = self.producer
        gain = getattr(producer.policy, "gain", None)
        detectors = {
            d.name: {
                "kind": d.kind,
                "threshold": float(d.threshold),
                "false_alarm": None if d.false_alarm is None else float(d.false_alarm),
                "first_alarm": self.first_alarm[i],
                "alarms": self.alarms[i],
                **({"calibration": d.calibration} if hasattr(d, "calibration") else {}),
            }
            for i, d in enumerate(self.detectors)
        }
        return Run(
            name=self.scenario.name,
            scenario=self.scenario.to_dict(),
            positions=np.array(self.positions),
            istates=np.array([v.row() for v in self.values]),
            actions=np.array(self.actions).reshape(-1, 2),
            intensities=np.array(self.intensities),
            terminated=outcome is Outcome.TERMINATED,
            reason=reason,
            receiver_goal=self.receiver.goal,
            producer_goal=producer.goal,
            gain=None if gain is None else np.array(gain),
            outcome=outcome,
            detectors=detectors,
            statistics={
                d.name: np.array(s) for d, s in zip(self.detectors, self.statistics, strict=True)
            },
            receiver=self.receiver,
            producer=producer,
            istate_values=tuple(self.values),
            engine=self.engine,
        )


def _compiled_noisy(scenario, receiver, producer, world, detectors) -> Run | None:
    """An honest Kalman run with stages 2 on in :mod:`illusion.fastnoise`'s kernel: stage 1
    and the detectors by this loop's own code (:meth:`_Loop.stage`, :meth:`_Loop.detect`),
    so their records, statistics and alarms are the reference's. ``None`` (the world set
    back to its start) when the kernel defers."""
    from illusion import fastnoise
    from illusion.receivers.kalman import KalmanBelief

    saved = fastnoise.snapshot(world)
    loop = _Loop(scenario, receiver, producer, world, tuple(detectors), (), None)
    loop.engine = "compiled"  # its stage 1 is the reference's code, as the kernel's family says
    outcome, reason, istate, u_r = loop.stage(1, None, None)
    if outcome is not None:  # ended at stage 1: the reference loop's own run
        return loop.record(outcome, reason)
    end, stages, rows = fastnoise.run_stages(scenario, receiver, producer, world, istate, u_r)

    def deferred() -> None:  # the detectors start again by themselves at stage 1
        fastnoise.restore(world, saved)
        reset = getattr(producer.policy, "reset", None)
        if reset is not None:  # the riccati solver's warm start: cold, as the run begins
            reset()

    if end == fastnoise.DEFER:
        deferred()
        return None
    positions, intensities, means, covs, nus, Ss, ys, actions = rows
    prev = istate
    for j in range(1, stages):  # stage k = j + 1 is row j
        k = j + 1
        belief = KalmanBelief(
            means[j].copy(), covs[j].copy(), receiver.alpha, nus[j].copy(), Ss[j].copy()
        )
        loop.positions.append(positions[j].copy())
        loop.intensities.append(intensities[j].copy())
        loop.values.append(belief)
        record = StageRecord(
            k, loop.positions[-1], loop.intensities[-1], ys[j].copy(), belief, prev, math.inf
        )
        _, fault = loop.detect(k, record)
        if fault is not None:  # a statistic that is not finite: the reference says so
            deferred()
            return None
        if j < stages - 1:
            loop.actions.append(actions[j].copy())
        prev = belief
    world.position = positions[stages - 1].copy()
    if end == fastnoise.TERMINATED:
        return loop.record(Outcome.TERMINATED, None)
    return loop.record(Outcome.BUDGET, budget_reason(loop.max_stages, loop.tolerance))


def _with(record: StageRecord, **changes: Any) -> StageRecord:
    """The record with some fields replaced (records are frozen)."""
    return replace(record, **changes)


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
        why = "a source cannot transmit a non-positive intensity"
        if s[i] == 0:  # eq. (Istate_to_intensity) of positive numbers gives 0 by underflow
            why += "; 0 is also what float64 gives when it underflows"
        return (
            f"the producer's intensities for stage {k + 1} are not positive: "
            f"s[{i}] = {float(s[i])!r} ({why})"
        )
    return None
