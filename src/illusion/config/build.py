"""The parts a scenario describes, built through the registry (:mod:`illusion.registry`).

Each builder gets the validated section and the parts it depends on; a part's own error (an
:class:`~illusion.errors.InputError` naming its argument, ``gain``) is reported at the
scenario's field (``receiver.gain``).

:func:`build_parts` builds all of them and checks how they fit together: it is the one
place where a scenario that the schema accepts can still be refused before a run, so
``illusion check`` (without calibrating), ``illusion run``, :func:`illusion.loop.simulate` and
a sweep's checks of its grid all refuse the same scenarios, at the same field.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import illusion.detectors.calibration as _calibration  # its functions looked up when called
from illusion.config.scenario import Scenario
from illusion.detectors.calibration import needs_calibration
from illusion.errors import InputError, ScenarioError
from illusion.registry import component
from illusion.world.noise import noise_model
from illusion.world.sensing import CalibratedSensor
from illusion.world.universe import Universe

__all__ = [
    "Parts",
    "build_detectors",
    "build_parts",
    "build_producer",
    "build_receiver",
    "build_world",
    "seed_streams",
]

#: The independent random streams of a run, in the order they are spawned from ``[run] seed``:
#: the world's measurement noise, its motion noise, the producer's observation noise. A new
#: source is appended, so turning one on never changes another's draws.
STREAMS = ("world", "motion", "observation")


def _within(prefix: str, build: Callable[[], Any]) -> Any:
    """``build()``; its :class:`InputError` (at the part's own argument, ``gain``) becomes a
    :class:`ScenarioError` at the scenario's field (``receiver.gain``)."""
    try:
        return build()
    except InputError as exc:
        raise ScenarioError(f"{prefix}.{exc.path}" if exc.path else prefix, exc.message) from None


def seed_streams(seed: int) -> dict[str, np.random.Generator]:
    """One ``numpy.random.Generator`` per source of randomness (:data:`STREAMS`), spawned
    from ``numpy.random.SeedSequence(seed)``."""
    children = np.random.SeedSequence(seed).spawn(len(STREAMS))
    pairs = zip(STREAMS, children, strict=True)
    return {name: np.random.default_rng(child) for name, child in pairs}


def _law(section: Any, field: str):
    """The law ``section.law`` names; an unknown name is an error at ``field``."""
    try:
        part = component("law", section.law)
    except InputError as exc:
        raise ScenarioError(field, exc.message) from None
    return part.build(section)


#: Receivers built by :func:`build_receiver`, by the data they are built from: a study builds
#: the same receiver for every case (its sensor model's checks and factorisation cost a
#: millisecond). Only immutable ones (frozen dataclasses) are kept, at most this many.
RECEIVER_MEMO_SIZE = 64
_RECEIVERS: OrderedDict[str, Any] = OrderedDict()
_RECEIVERS_LOCK = threading.Lock()

#: The receiver models whose builders do not read ``receiver.start`` (the package's own): a
#: sweep of starts builds them once.
_START_FREE = frozenset(
    {"simple", "advanced", "motion-aware", "least-squares", "kalman", "set-valued"}
)


def build_receiver(scenario: Scenario):
    """The receiver agent the scenario describes: its own sensor model and its model part.

    The same data give the same (immutable) receiver: it is built once and shared."""
    rx = scenario.receiver
    section = rx.model_dump(mode="json")
    section.update(rx.options)
    if rx.model in _START_FREE:
        section.pop("start", None)
    try:  # plain data only (as validated); anything else is built, not kept
        key = json.dumps(
            [
                scenario.towers.model_dump(mode="json"),
                section,
                scenario.receiver_law_section().model_dump(mode="json"),
                scenario.receiver_noise(),
            ],
            sort_keys=True,
        )
    except (TypeError, ValueError):
        return _build_receiver(scenario)
    with _RECEIVERS_LOCK:
        known = _RECEIVERS.get(key)
        if known is not None:
            _RECEIVERS.move_to_end(key)
            return known
    receiver = _build_receiver(scenario)
    params = getattr(type(receiver), "__dataclass_params__", None)
    if params is not None and params.frozen:
        with _RECEIVERS_LOCK:
            _RECEIVERS[key] = receiver
            while len(_RECEIVERS) > RECEIVER_MEMO_SIZE:
                _RECEIVERS.popitem(last=False)
    return receiver


def _build_receiver(scenario: Scenario):
    rx = scenario.receiver
    field = "world.law" if scenario.receiver.law is None else "receiver.law"
    law = _law(scenario.receiver_law_section(), field)
    try:
        sensor = CalibratedSensor(
            np.array(scenario.towers.positions),
            np.array(scenario.towers.calibration),
            law=law,
            noise=noise_model(scenario.receiver_noise()),
        )
    except InputError as exc:  # the sensor's arguments are [towers] positions, calibration
        path = {"towers": "positions"}.get(exc.path, exc.path)
        raise ScenarioError(f"towers.{path}", exc.message) from None
    part = component("receiver", rx.model)
    return _within("receiver", lambda: part.build(rx, sensor))


def build_producer(scenario: Scenario, receiver: Any):
    """The producer the scenario describes, facing ``receiver`` (omniscient: it knows it)."""
    px = scenario.producer
    part = component("producer", px.policy)
    producer = _within("producer", lambda: part.build(px, receiver))
    seen = px.observation
    if seen is not None and seen.kind == "noisy" and px.policy != "none":  # honest: nothing to see
        _within("producer", lambda: _sight(producer, scenario, receiver))
    return producer


def _sight(producer: Any, scenario: Scenario, receiver: Any) -> None:
    """A producer that sees the robot through noise (``observation = {kind = "noisy"}``):
    its sightings draw from the ``observation`` stream of :func:`seed_streams`; it models the
    robot's motion noise as ``motion_noise``, by default the receiver's own process noise."""
    from illusion.producers.observation import NoisyObservation
    from illusion.producers.tracker import BeliefTracker

    seen = scenario.producer.observation
    motion = seen.motion_noise
    if motion is None:
        motion = getattr(receiver, "process_noise", 0.0)
    tracker = BeliefTracker(receiver, seen.sigma, motion)
    rng = seed_streams(scenario.run.seed)["observation"]
    producer.sees_through(NoisyObservation(seen.sigma, rng), tracker)


def build_world(scenario: Scenario, receiver: Any) -> Universe:
    """The world (the truth): ``[world]`` where given, else what the receiver believes.

    At stage 1 the towers transmit their true calibration and the robot is at
    ``receiver.start`` (``omega^r_1 = iota^r_1``). Its measurement noise draws from the
    ``world`` stream of :func:`seed_streams`, its motion noise from the ``motion`` stream.
    """
    w = scenario.world
    calibration = (
        np.array(scenario.towers.calibration)
        if w.calibration is None
        else np.array(w.calibration, dtype=float)
    )
    law = _law(w, "world.law")
    streams = seed_streams(scenario.run.seed)
    return Universe(
        towers=np.array(scenario.towers.positions, dtype=float),
        position=np.array(scenario.receiver.start, dtype=float),
        intensity=calibration.copy(),
        calibration=calibration,
        law=law,
        rng=streams["world"],
        noise=noise_model(w.noise),
        motion_noise=float(w.motion_noise),
        motion_rng=streams["motion"],
    )


def build_detectors(
    scenario: Scenario, receiver: Any, *, calibrate: bool = True
) -> tuple[Any, ...]:
    """The scenario's ``[[detectors]]``, each built by its kind's part.

    A detector whose threshold has no closed form (its ``calibration`` pending: ``cusum``,
    ``residual`` with ``calibrate = true``) is, with ``calibrate``, calibrated here on seeded
    honest runs of this scenario (:func:`illusion.detectors.calibration.calibrate`, cached);
    without, only the calibration's cost is checked
    (:func:`illusion.detectors.calibration.check_calibration`, which ``calibrate`` calls
    first: both refuse alike) and the threshold stays pending. An error of any step is
    reported at ``detectors.N.<field>``.
    """
    out = []
    for i, section in enumerate(scenario.detectors):
        part = component("detector", section.kind)
        prefix = f"detectors.{i}"
        detector = _within(prefix, lambda p=part, s=section: p.build(s, receiver))
        if needs_calibration(detector):
            # The calibration's cost is bounded before any honest run, by one function
            # (check_calibration: false_alarm, the projected work); calibrate calls it first.
            step = _calibration.calibrate if calibrate else _calibration.check_calibration
            result = _within(
                prefix,
                lambda d=detector, f=step: f(
                    d, scenario, build_receiver=build_receiver, build_world=build_world
                ),
            )
            if calibrate:
                detector = result
        out.append(detector)
    return tuple(out)


@dataclass(frozen=True)
class Parts:
    """Everything a run of a scenario is made of, built and checked (:func:`build_parts`).

    Attributes
    ----------
    receiver : Receiver
    producer : Producer
    world : Universe
    detectors : tuple of Detector
        With their thresholds pending where ``build_parts(..., calibrate=False)``.
    """

    receiver: Any
    producer: Any
    world: Universe
    detectors: tuple[Any, ...]


def build_parts(
    scenario: Scenario,
    *,
    calibrate: bool = True,
    receiver: Any = None,
    producer: Any = None,
    world: Any = None,
    detectors: Sequence[Any] | None = None,
) -> Parts:
    """Build every part of ``scenario`` and check that they fit together, without running.

    The receiver (:func:`build_receiver`), the producer facing it (:func:`build_producer`),
    the world (:func:`build_world`) and the detectors (:func:`build_detectors`; calibrated by
    simulation only with ``calibrate``); then the detectors' names are distinct, and a
    producer that knows the receiver's tests (``face``, the stealth producer) is shown them,
    which refuses a test it cannot bound. A part given (``receiver = ...``, as
    :func:`illusion.loop.simulate` takes) replaces the one the scenario describes.

    Raises
    ------
    ScenarioError
        At the scenario field that is wrong (``producer.horizon``, ``detectors.0.kind``).
    InputError
        ``detectors``: two detectors given with one name.
    NumericalError
        A part whose set-up has no solution (a Riccati equation with no stabilising one).
    """
    receiver = build_receiver(scenario) if receiver is None else receiver
    producer = build_producer(scenario, receiver) if producer is None else producer
    world = build_world(scenario, receiver) if world is None else world
    if detectors is None:
        detectors = build_detectors(scenario, receiver, calibrate=calibrate)
    detectors = tuple(detectors)
    names = [d.name for d in detectors]
    if len(set(names)) != len(names):
        raise InputError("detectors", f"detectors need distinct names, got {names}")
    if hasattr(producer, "face"):  # it learns the tests here, once (loop.prepare keeps them)
        try:
            producer.face(detectors)
        except InputError as exc:  # at a detector's field it cannot bound, or at detectors
            path = exc.path if exc.path.startswith("detectors") else f"detectors.{exc.path}"
            raise ScenarioError(path if exc.path else "detectors", exc.message) from None
    return Parts(receiver, producer, world, detectors)
