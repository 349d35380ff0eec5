"""Thresholds calibrated by simulation: seeded honest runs of the same scenario, cached.

A detector with no closed-form threshold (``cusum``; ``residual`` with ``calibrate = true``)
is built with its threshold pending; :func:`calibrate` (called by
:func:`illusion.config.build.build_detectors`, which has the scenario) sets it:

1. **Honest runs.** The scenario's receiver and world, with the towers transmitting their true
   calibration every stage (the ``none`` producer,
   :class:`~illusion.producers.stealth.HonestProducer`): world -> readings -> the receiver's
   ITF -> its policy -> world. Each run lasts :data:`RUN_STAGES` stages with no termination test (an
   honest robot that reached its goal goes on being measured there), so the runs are long and mostly
   stationary. Run ``i`` has the seed :func:`calibration_seed` ``(i)``, drawn from
   ``SeedSequence([CALIBRATION_ENTROPY, i])``: never a run's own seed stream, and not the
   scenario's ``[run] seed`` either, so that every run of a study (the seeds of a sweep, of
   ``illusion roc``) is tested against one threshold, computed once. The stages are those of
   :func:`illusion.loop.simulate` with ``policy = "none"``, that seed and no termination
   test, bit for bit (a test checks it on stable, divergent and far scenes), and a run ends
   where that loop would end it, for the same reason: the loop's own tests
   (:mod:`illusion.faults`: a position or an action beyond the coordinate bound, a reading
   that underflows, an ITF that fails, an empty I-state, ...), so that no threshold is
   computed from stages no run of the scenario makes (an honest receiver whose own closed
   loop diverges ends ``numerical`` at its coordinate bound, and so do its honest runs).
   This module runs them itself because the loop builds the detectors (the loop is above
   this layer).
2. **Pooling.** The detector's per-stage input
   (:meth:`~illusion.detectors.innovation.CusumDetector.detector_input`: the NIS, the fix's
   residual) of the first ``K`` runs, ``K`` the fewest that give
   ``S = ceil(CALIBRATION_ALARMS / false_alarm)`` tested stages (about
   :data:`CALIBRATION_ALARMS` honest alarms in the sample, so the rate is estimated to about
   ``1 / sqrt(CALIBRATION_ALARMS)`` relative).
3. **Threshold.** The detector's
   :meth:`~illusion.detectors.innovation.CusumDetector.threshold_from` the pooled inputs: for
   the CUSUM the smallest ``h`` whose replayed recursion (with restarts, each run from ``g = 0``)
   alarms at a per-stage rate ``<= false_alarm`` (bisection); for the residual the empirical
   quantile.
4. **Cost** (:func:`calibration_cost`, refused by :func:`check_calibration` before any
   calibration run, so ``illusion check`` refuses what ``illusion run`` would). The work is
   counted in *evaluations* of the sensor model (one vectorised evaluation of the law at a
   point, about :data:`EVALUATION_SECONDS`; a call over ``m`` values counts
   ``1 + m / ELEMENTS_PER_EVALUATION``), plus :data:`STAGE_EVALUATIONS` per stage for the
   loop itself. Most of it is data-dependent: a maximum-likelihood
   fix (the residual's, the least-squares receiver's) takes a few descent iterations where
   the readings agree and its iteration caps where they do not (heavy noise), a 200-fold
   spread. So it is *counted* on the first :data:`PILOT_STAGES` stages of honest run 0
   (deterministic: the same count on every machine) and projected onto the
   ``ceil(S / (RUN_STAGES - 1))`` runs; above :data:`CALIBRATION_BUDGET` the scenario is
   refused at the detector's field that asks for the simulation. A pilot whose run ends
   within its stages (the receiver's honest loop leaves the scene at once) is refused too:
   no calibration run can last. The honest runs count their work as they go and stop at
   :data:`OVERRUN` times the budget (the projection was that far off): the cost is bounded
   whatever the data.

   What the pilot shows is bad input (:class:`~illusion.errors.InputError`, exit 2), found
   by :func:`check_calibration` before any calibration run, which ``illusion check`` and
   ``illusion run`` both call: they refuse alike. What only the honest runs show (they end
   too early after the pilot's stages, within ``_run_limit`` runs; their work passes
   :data:`OVERRUN` times the budget) is a failure of the run, a
   :class:`~illusion.errors.NumericalError` (``the calibration could not be carried out:
   ...``; ``illusion run`` exits 1, a sweep's case is a failed row).
5. **Caches.** In process: the pooled inputs (keyed by what determines the honest runs: the
   scenario's ``[towers]``, ``[receiver]`` and ``[world]``, the input, the run length and the
   seed entropy, the code, NumPy's version, and ``[run] tolerance`` for a receiver held to
   its exact fix's round-off; not the producer, the rest of ``[run]``, the name or the
   other detectors) and the thresholds (that key plus the detector's settings and ``S``). On
   disk: one small JSON file per threshold in ``$ILLUSION_CACHE/detectors`` (default
   ``~/.cache/illusion``). *The code* is :func:`code_digest`, a SHA-256 of the package's
   source (so an editable install never reuses a threshold computed by older code), with the
   source of any part from outside the package the honest runs use (unreadable: no disk
   cache). An entry is trusted only after its file and every field it holds are checked
   (``_read_entry``: a regular file of this user, at most its largest legitimate size;
   ``_entry_problem``: its format, its full key, runs and stages that are a
   calibration's, a threshold that is finite, within what the statistic can take and at most
   the largest honest value recorded with it, its checksum); a bad one is recomputed and
   replaced (atomically, never written through a link) with one
   :class:`CalibrationCacheWarning`. An unreadable cache folder is a miss; one that cannot
   be written is said once per folder and process (:class:`illusion.notices.CacheWarning`),
   the threshold then kept in process only. The checks catch damage, stale code and hand
   edits, not a forger who recomputes the checksum: the cache is as trusted as the folder it
   is in.
6. **Notice.** Before the first honest run, :func:`illusion.notices.task` announces the wait
   (``calibrating the 'cusum' threshold of detector 'cusum': N honest runs of 1000 stages
   ...``) and each run is a step of its progress; the command line shows it as a line and a
   progress bar.

The detector says where its threshold came from: ``calibration = "simulation (K runs, S
stages)"``.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import importlib.metadata
import json
import math
import os
import stat
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from illusion.detectors.base import PENDING
from illusion.errors import (
    QUOTE_MAX_CHARS,
    IllusionError,
    InputError,
    NumericalError,
    ScenarioWarning,
    one_line,
)
from illusion.faults import (
    NO_FIX,
    action_fault,
    istate_of,
    measurement_fault,
    not_finite,
    position_fault,
    precision_lost,
)
from illusion.istate import IState
from illusion.receivers import Receiver, previous_point
from illusion.world.laws import SignalLaw
from illusion.world.sensing import CalibratedSensor

__all__ = [
    "CACHE_FORMAT",
    "CALIBRATION_ALARMS",
    "CALIBRATION_BUDGET",
    "CALIBRATION_ENTROPY",
    "ENTRY_FIELDS_BYTES",
    "MIN_FALSE_ALARM",
    "PILOT_STAGES",
    "RUN_STAGES",
    "CalibrationCacheWarning",
    "CalibrationCost",
    "HonestStage",
    "cache_dir",
    "calibrate",
    "calibration_cost",
    "calibration_seed",
    "check_calibration",
    "clear_cache",
    "code_digest",
    "honest_inputs",
    "honest_run",
    "needs_calibration",
    "pilot_evaluations",
    "source_digest",
    "stages_needed",
]

#: Honest alarms expected in the pooled sample: ``S = ceil(CALIBRATION_ALARMS / alpha)``.
CALIBRATION_ALARMS = 100
#: Stages of one honest run.
RUN_STAGES = 1000
#: The smallest false-alarm rate calibrated by simulation (``S`` = 10^6 stages, about a
#: minute for a CUSUM on a three-tower Kalman filter).
MIN_FALSE_ALARM = 1e-4
#: The entropy of the calibration runs' seeds (with the run's index).
CALIBRATION_ENTROPY = 0x111D_E7EC_7012
#: Changes when the calibration's method changes (old cached thresholds then miss).
CALIBRATION_VERSION = 3

#: The most work a calibration may take, in evaluations of the sensor model: about 100 s at
#: :data:`EVALUATION_SECONDS`. It admits a CUSUM at :data:`MIN_FALSE_ALARM` on a
#: three-tower Kalman filter (about 2.2e6, a minute) and a calibrated residual on it at
#: ``false_alarm = 1e-3`` under 0.5 dB shadowing (about 3.2e6); it refuses that residual
#: under 100 dB shadowing at ``false_alarm = 1e-2`` (about 4.3e7: 11 runs of 1000 stages
#: whose fixes reach their iteration caps, some 15 minutes).
CALIBRATION_BUDGET = 4e6
#: One evaluation of the sensor model (the law, the noise model and their derivatives at one
#: point for three towers, :func:`illusion.receivers.estimation.ml_fix`'s unit of work), in
#: seconds on one core of the development machine: for the messages only, never a decision.
EVALUATION_SECONDS = 25e-6
#: Values a vectorised evaluation processes in about the time of its call (25-70 ns a value
#: measured, over 3 to 5000 towers and grids of 1000 points): a call over ``m`` values
#: counts ``1 + m / ELEMENTS_PER_EVALUATION`` evaluations.
ELEMENTS_PER_EVALUATION = 500
#: A stage's work beside its sensor model's evaluations (the world's readings, the ITF's
#: algebra, the policy, the motion): a three-tower Kalman stage takes about two evaluations'
#: time, one of which is its linearisation (counted).
STAGE_EVALUATIONS = 1.0
#: Honest stages of run 0 whose work is counted to project the calibration's cost: about 2 %
#: of one run, enough to tell a fix that converges in a few iterations from one at its caps.
PILOT_STAGES = 20
#: The honest runs stop (the calibration is refused) when their counted work exceeds this
#: many times :data:`CALIBRATION_BUDGET`: the pilot's projection was that far below the work.
OVERRUN = 2.0

#: The disk cache's entry format (its fields and their meaning; an entry of another misses).
CACHE_FORMAT = 1
#: The largest legitimate size of an entry beside its key (the key, which holds the scenario's
#: towers, is known when reading): the other fields are a few numbers and a short string,
#: about 300 bytes. A cache file larger than its key plus this is not read.
ENTRY_FIELDS_BYTES = 4096
#: The fields of an entry, each checked before the entry is used.
ENTRY_FIELDS = frozenset(
    {
        "format",
        "key",
        "kind",
        "threshold",
        "largest",
        "runs",
        "stages",
        "calibration",
        "seconds",
        "checksum",
    }
)

#: The pooled inputs of honest runs so far, per honest key (one array per run).
_INPUTS: dict[str, list[np.ndarray]] = {}
#: Why each of those runs ended before :data:`RUN_STAGES` stages (``None``: it did not).
_ENDS: dict[str, list[str | None]] = {}
#: Calibrated thresholds: key -> (threshold, description).
_THRESHOLDS: dict[str, tuple[float, str]] = {}
#: Pilots (:func:`calibration_cost`): honest key -> (stage 1's work, the later stages' mean,
#: the pilot's stages, why its run ended before them or ``None``).
_PILOTS: dict[str, tuple[float, float, int, str | None]] = {}
#: The counted work of every pilot run in this process (:func:`pilot_evaluations`).
_PILOT_WORK = [0.0]
#: :func:`code_digest`, once per process; the digests of modules outside the package.
_DIGEST: list[str] = []
_MODULE_DIGESTS: dict[str, str | None] = {}


class CalibrationCacheWarning(ScenarioWarning):
    """A calibration cache entry that was not used (damaged, edited, another file type): the
    threshold was computed again and the entry replaced. The CLI prints it as one line
    ``warning: FILE: why``."""


@dataclass(frozen=True)
class HonestStage:
    """What a detector's input reads of an honest stage (the fields of
    :class:`illusion.loop.StageRecord` it may use)."""

    stage: int
    measurement: np.ndarray
    istate: IState
    istate_prev: IState | None
    error_bound: float = math.inf


@dataclass(frozen=True)
class CalibrationCost:
    """The projected work of a calibration by simulation (module docstring, item 4).

    Attributes
    ----------
    field : str
        The detector's field that asks for the simulation (``calibrate``, ``false_alarm``).
    tested : int
        ``S``, the tested stages needed.
    runs : int
        The honest runs of :data:`RUN_STAGES` stages that give them.
    first_stage, per_stage : float
        The evaluations of a run's first stage and of each later one, counted on the pilot.
    pilot_stages : int
        The stages the pilot counted.
    threshold : float
        The evaluations of the threshold's computation from the pooled inputs.
    total : float
        ``runs (first_stage + (RUN_STAGES - 1) per_stage) + threshold``.
    ended : str or None
        Why honest run 0 ended within the pilot's stages (the loop's reason), ``None`` when
        it did not: then no calibration run can be made (:func:`check_calibration`).
    """

    field: str
    tested: int
    runs: int
    first_stage: float
    per_stage: float
    pilot_stages: int
    threshold: float
    total: float
    ended: str | None = None

    def describe(self) -> str:
        """The numbers, for a message."""
        return (
            f"about {self.total:.3g} evaluations of the sensor model ({self.runs:,} honest "
            f"runs of {RUN_STAGES} stages for the {self.tested:,} tested stages of "
            f"{CALIBRATION_ALARMS} / false_alarm, at {self.per_stage:.3g} evaluations per "
            f"stage counted on the first {self.pilot_stages}; about "
            f"{self.total * EVALUATION_SECONDS:,.0f} s)"
        )


class _Meter:
    """Counts the work of honest stages in evaluations of the sensor model (module docstring,
    item 4); raises :class:`_Overrun` when the total passes ``limit``."""

    def __init__(self, per_stage: float, limit: float = math.inf, record: bool = False) -> None:
        self.per_stage = per_stage
        self.limit = limit
        self.total = 0.0
        self.stages: list[float] | None = [] if record else None
        self._mark = 0.0

    def count(self, size: int) -> None:
        self.total += 1.0 + size / ELEMENTS_PER_EVALUATION

    def end_stage(self) -> None:
        self.total += self.per_stage
        if self.stages is not None:
            self.stages.append(self.total - self._mark)
            self._mark = self.total
        if self.total > self.limit:
            raise _Overrun(self.total)


class _Overrun(Exception):
    """The honest runs' counted work passed the meter's limit."""


class _CountingLaw(SignalLaw):
    """A signal law that counts its evaluations on a :class:`_Meter` and is otherwise the law
    it wraps.

    ``intensity`` and ``squared_distance`` count (one per evaluation of the sensor model at a
    set of points; the derivatives come with them) and give exactly the wrapped law's values.
    Every other attribute (``flat``, ``amplification``, ``source_for``, a law's parameters, a
    method a new law adds) is the wrapped law's by delegation in ``__getattribute__``, so none
    falls back to :class:`SignalLaw`'s default (a flat region or an amplification the honest
    runs would then not see). It stays a :class:`SignalLaw` for ``isinstance``.
    """

    #: The wrapper's own names; every other one is the wrapped law's.
    _OWN = frozenset({"_law", "_meter", "intensity", "squared_distance"})

    def __init__(self, law: SignalLaw, meter: _Meter) -> None:
        object.__setattr__(self, "_law", law)
        object.__setattr__(self, "_meter", meter)

    def __getattribute__(self, name: str) -> Any:
        if name in _CountingLaw._OWN or name.startswith("__"):
            return object.__getattribute__(self, name)
        return getattr(object.__getattribute__(self, "_law"), name)

    def intensity(self, source, d2):
        self._meter.count(int(np.size(d2)))
        return self._law.intensity(source, d2)

    def squared_distance(self, source, r):
        self._meter.count(int(np.size(r)))
        return self._law.squared_distance(source, r)


def _counted(part: Any, meter: _Meter) -> Any:
    """``part`` (a receiver, a detector) whose sensor model's law counts on ``meter``; the part
    itself when it holds no :class:`CalibratedSensor` as a dataclass field (its work is then
    not counted)."""
    sensor = getattr(part, "sensor", None)
    if not (dataclasses.is_dataclass(part) and isinstance(sensor, CalibratedSensor)):
        return part
    names = {f.name for f in dataclasses.fields(part) if f.init}
    if "sensor" not in names:
        return part
    law = _CountingLaw(sensor.law, meter)
    return dataclasses.replace(part, sensor=dataclasses.replace(sensor, law=law))


def needs_calibration(detector: Any) -> bool:
    """Whether the detector's threshold is pending (to be calibrated by simulation)."""
    return getattr(detector, "calibration", None) == PENDING


def calibration_seed(i: int) -> int:
    """The seed of honest run ``i``: from ``SeedSequence([CALIBRATION_ENTROPY, i])``, in
    ``[0, 2^63)`` (a valid ``[run] seed``)."""
    word = np.random.SeedSequence([CALIBRATION_ENTROPY, i]).generate_state(1, np.uint64)[0]
    return int(word >> np.uint64(1))


def stages_needed(false_alarm: float) -> int:
    """``S = ceil(CALIBRATION_ALARMS / false_alarm)`` tested stages."""
    return math.ceil(CALIBRATION_ALARMS / false_alarm)


def _runs_needed(stages: int) -> int:
    """The honest runs that give ``stages`` tested stages when each lasts (a run's stage 1 has
    no innovation: ``RUN_STAGES - 1`` tested stages each)."""
    return math.ceil(stages / max(RUN_STAGES - 1, 1))


def _run_limit(stages: int) -> int:
    """The most honest runs tried before the runs are said to end too early."""
    return 2 * _runs_needed(stages) + 10


def _field(detector: Any) -> str:
    """The detector's field that asks for the simulation (``calibration_field``; a detector
    of another package that declares none: ``false_alarm``, which sets its stages)."""
    return str(getattr(detector, "calibration_field", "false_alarm"))


def _statistic_range(detector: Any) -> tuple[float, float]:
    """The values the detector's statistic can take (``statistic_range``; all reals when it
    declares none)."""
    lo, hi = getattr(detector, "statistic_range", (-math.inf, math.inf))
    return float(lo), float(hi)


def _largest(detector: Any, inputs: list[np.ndarray], threshold: float) -> float:
    """The largest honest value of the statistic a threshold can be (``largest``); the
    threshold itself for a detector that declares no such bound."""
    largest = getattr(detector, "largest", None)
    return float(largest(inputs)) if largest is not None else float(threshold)


# --- the code the thresholds come from ---------------------------------------------------------


def _package_version() -> str:
    try:
        return importlib.metadata.version("illusion")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def source_digest(root: Path) -> str | None:
    """``sha256:HEX`` of the ``.py`` files under ``root``, by relative path and content, in
    path order; ``None`` when ``root`` is no folder of source (a zipped install) or a file
    cannot be read."""
    try:
        files = sorted(root.rglob("*.py")) if root.is_dir() else []
        if not files:
            return None
        h = hashlib.sha256()
        for path in files:
            data = path.read_bytes()
            name = path.relative_to(root).as_posix().encode()
            h.update(b"%d:%s:%d:" % (len(name), name, len(data)))
            h.update(data)
    except (OSError, ValueError):
        return None
    return "sha256:" + h.hexdigest()


def code_digest() -> str:
    """The digest of this package's source (:func:`source_digest` of the installed
    ``illusion`` folder), once per process: about 2 ms for its ~75 files.

    The whole package rather than a list of modules: the honest runs reach the scenario's
    defaults (``config``), the registry, the receivers, the world's laws and noise, the
    I-states and the detectors, and which modules a receiver reaches changes as code moves; a
    list would go stale silently, while a change elsewhere (a figure) costs one recomputation.
    Where the source cannot be read (a zipped install), ``version:V@LOCATION``: that install
    reuses its own thresholds, no other does.
    """
    if not _DIGEST:
        import illusion

        location = str(getattr(illusion, "__file__", None) or "unknown")
        digest = source_digest(Path(location).parent)
        if digest is None:
            digest = f"version:{_package_version()}@{os.path.abspath(location)}"
        _DIGEST.append(digest)
    return _DIGEST[0]


def _module_digest(module_name: str) -> str | None:
    """The SHA-256 of a module's source file (``None`` when it cannot be read)."""
    if module_name not in _MODULE_DIGESTS:
        module = sys.modules.get(module_name)
        path = getattr(module, "__file__", None)
        try:
            digest = hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
        except OSError:
            digest = None
        _MODULE_DIGESTS[module_name] = digest
    return _MODULE_DIGESTS[module_name]


def _outside_parts(scenario: Any, detector: Any) -> dict[str, str | None] | None:
    """The digests of the modules outside this package that define a part of the honest runs
    (a receiver model, a law, the detector registered by a user), by module name; ``None``
    when the registry cannot name them."""
    from illusion.registry import component

    try:
        builders = [
            component("receiver", scenario.receiver.model).build,
            component("law", scenario.receiver_law_section().law).build,
            component("law", scenario.world.law).build,
        ]
    except (AttributeError, IllusionError):
        return None
    modules = {getattr(b, "__module__", None) for b in builders} | {type(detector).__module__}
    return {
        m: _module_digest(m)
        for m in sorted(x for x in modules if x)
        if m != "illusion" and not m.startswith("illusion.")
    }


def _honest_key(
    scenario: Any,
    input_name: str,
    detector: Any = None,
    build_receiver: Callable[[Any], Any] | None = None,
) -> str:
    """What determines the honest runs of a detector's input (module docstring, item 5). A
    receiver held to its exact fix's round-off (:func:`_exactness`, built by
    ``build_receiver``) is tested against ``[run] tolerance`` (:func:`illusion.faults.
    precision_lost`), which is then part of the key too."""
    data = scenario.to_dict()
    exact = build_receiver is not None and _exactness(build_receiver(scenario))[1]
    return json.dumps(
        {
            "version": CALIBRATION_VERSION,
            "code": {
                "illusion": code_digest(),
                "parts": _outside_parts(scenario, detector) if detector is not None else {},
                "numpy": np.__version__,
            },
            "towers": data["towers"],
            "receiver": data["receiver"],
            "world": data["world"],
            "input": input_name,
            "run_stages": RUN_STAGES,
            "entropy": CALIBRATION_ENTROPY,
            "tolerance": data["run"]["tolerance"] if exact else None,
        },
        sort_keys=True,
    )


def _exactness(receiver: Any) -> tuple[bool, bool]:
    """``(reuse_fix, exact)`` as the loop decides them (:class:`illusion.loop._Loop`): the
    paper's ITF reuses the exact fix the loop makes; a receiver that models noise is not
    trilaterated exactly, nor held to the fix's round-off."""
    reuse_fix = hasattr(receiver, "itf_fix") and type(receiver).itf is Receiver.itf
    noise = getattr(getattr(receiver, "sensor", None), "noise", None)
    return reuse_fix, reuse_fix or noise is None or noise.is_none


# --- the honest runs ---------------------------------------------------------------------------


def _run(
    scenario: Any,
    seed: int,
    stages: int,
    source: Any,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
    meter: _Meter | None,
) -> tuple[np.ndarray, str | None]:
    """One honest run of at most ``stages`` stages with ``[run] seed = seed``: the per-stage
    input of a detector (``source``: the detector, or its ``detector_input`` function) at
    its tested stages (``(m,) array``), and why the run ended before ``stages`` (``None``:
    it did not); its work counted on ``meter`` when given.

    The stages are :func:`illusion.loop.simulate`'s with ``producer.policy = "none"``, that
    seed and ``max_stages = stages - 1``, without the termination test (module docstring,
    item 1), and the run ends where that loop ends it, with its reason: the same tests
    (:mod:`illusion.faults`) in the loop's order, a true position or intensities not finite
    or beyond the coordinate bound, a reading that underflows or is not finite, an ITF that
    fails, an exact fix whose precision is lost, an empty I-state (implausible), an I-state
    or an action that is not finite or leaves the scene. An input is pooled at every stage
    the loop tests (the one that ends the run too, as the loop records its statistic); one
    that is not a finite number ends the run there (the loop's statistic fault). An error
    the loop lets through (a bug in a part) is let through here too.
    """
    seeded = scenario.with_changes({"run.seed": seed}, warn=False)
    receiver = build_receiver(seeded)
    world = build_world(seeded, receiver)
    is_detector = hasattr(source, "detector_input")
    detector_input = source.detector_input if is_detector else source
    if meter is not None:
        receiver = _counted(receiver, meter)
        if is_detector:
            detector_input = _counted(source, meter).detector_input
    reuse_fix, exact = _exactness(receiver)
    tolerance = float(scenario.run.tolerance)
    start = np.array(world.position, dtype=float)
    values: list[float] = []
    prev: IState | None = None
    action: np.ndarray | None = None
    for k in range(1, stages + 1):
        end = (
            not_finite(
                f"the receiver's true position omega^r at stage {k}", world.position, "omega^r"
            )
            or not_finite(f"the tower intensities omega^t at stage {k}", world.intensity, "s")
            or position_fault(world.position, k)
        )
        if end is not None:
            return np.array(values), end
        try:
            y = world.sensor_map()
        except NumericalError as exc:  # the world's reading underflowed: no digit is left
            return np.array(values), f"precision lost at stage {k}: {exc}"
        end = measurement_fault(y, world.intensity.shape, k)
        if end is not None:
            return np.array(values), end
        fix = receiver.sensor.trilaterate(y) if exact else NO_FIX
        if reuse_fix:
            istate = receiver.itf_fix(prev, action, fix)
        else:
            istate, end = istate_of(receiver, prev, action, y, k)
            if end is not None:
                return np.array(values), end
        raw = detector_input(HonestStage(k, y, istate, prev, fix.error_bound))
        if meter is not None:
            meter.end_stage()
        end = precision_lost(
            receiver, previous_point(prev), action, fix, tolerance, k, start, world.position
        )
        if end is None and istate.is_empty:
            why = getattr(istate, "why", "") or "the I-state is empty"
            end = f"the receiver's I-state became empty (implausible) at stage {k}: {why}"
        if end is None:
            end = not_finite(
                f"the receiver's I-state iota^r at stage {k}", istate.estimate, "iota^r"
            )
        if raw is not None:
            try:
                value = float(raw)
            except (TypeError, ValueError):
                value = math.nan
            if math.isfinite(value):
                values.append(value)
            else:
                end = end or (
                    f"the detector's input at stage {k} is not a finite number: "
                    f"{one_line(repr(raw))[:80]}"
                )
        if end is not None:
            return np.array(values), end
        if k == stages:  # the loop's budget: the last stage makes no action
            break
        action = np.asarray(receiver.policy(istate.estimate), dtype=float)
        end = action_fault(
            f"the receiver's action u^r at stage {k}", action, "u^r", istate.estimate
        )
        if end is not None:
            return np.array(values), end
        world.transition(action, world.intensity)  # the honest towers: omega^t unchanged
        prev = istate
    return np.array(values), None


def honest_run(
    scenario: Any,
    seed: int,
    stages: int,
    detector_input: Callable[[HonestStage], float | None],
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> tuple[np.ndarray, str | None]:
    """One honest run of at most ``stages`` stages with ``[run] seed = seed``: the detector
    inputs of its tested stages (``(m,) array``) and why it ended early, in the words of
    :func:`illusion.loop.simulate`'s reason (``None`` when it did not); see ``_run``."""
    return _run(scenario, seed, stages, detector_input, build_receiver, build_world, None)


def _not_carried_out(detector: Any, what: str) -> NumericalError:
    """The run-time failure of a calibration (module docstring, item 4): what only its honest
    runs could show. ``illusion run`` exits 1 with this one line."""
    name = getattr(detector, "name", None)
    which = f"the {detector.kind!r} detector" + (f" {name!r}" if name else "")
    return NumericalError(f"the calibration could not be carried out: {which}: {what}")


def _overrun_error(detector: Any, work: float, runs: int) -> NumericalError:
    return _not_carried_out(
        detector,
        f"its honest runs were stopped after {work:.3g} evaluations of the sensor model in "
        f"{runs} run(s), more than {OVERRUN:g} x the budget of {CALIBRATION_BUDGET:.3g} (the "
        f"first {PILOT_STAGES} stages had promised less: the later ones are costlier); "
        + _remedy(detector),
    )


def honest_inputs(
    scenario: Any,
    detector: Any,
    stages: int,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
    advance: Callable[[int], None] | None = None,
) -> list[np.ndarray]:
    """The inputs of the fewest honest runs (in seed order) that give ``stages`` tested
    stages, one array per run (cached in process, extended when more are needed). The new
    runs' work is counted and stops at :data:`OVERRUN` times :data:`CALIBRATION_BUDGET`;
    ``advance(1)`` is called after each new run (a progress bar's step).

    Raises
    ------
    NumericalError
        ``the calibration could not be carried out: ...``: when the honest runs end too early
        to give them within ``_run_limit`` runs (the receiver's honest loop leaves the
        scene after the pilot's stages, say), or when their work passes the limit. Neither
        is known before the runs (what the pilot shows is refused by
        :func:`check_calibration`, as bad input).
    """
    key = _honest_key(scenario, detector.input_name, detector, build_receiver)
    runs = _INPUTS.setdefault(key, [])
    ends = _ENDS.setdefault(key, [])
    limit = _run_limit(stages)
    meter = _Meter(STAGE_EVALUATIONS, OVERRUN * CALIBRATION_BUDGET)
    while sum(len(r) for r in runs) < stages:
        if len(runs) >= limit:
            got = sum(len(r) for r in runs)
            last = next((why for why in reversed(ends) if why is not None), None)
            raise _not_carried_out(
                detector,
                f"{len(runs)} honest runs of {RUN_STAGES} stages gave {got} of the {stages} "
                f"tested stages needed, and a calibration tries at most {limit} (the last "
                f"that ended early: {last})",
            )
        seed = calibration_seed(len(runs))
        try:
            values, why = _run(
                scenario, seed, RUN_STAGES, detector, build_receiver, build_world, meter
            )
        except _Overrun as exc:
            raise _overrun_error(detector, exc.args[0], len(runs) + 1) from None
        runs.append(values)
        ends.append(why)
        if advance is not None:
            advance(1)
    total, used = 0, 0
    while total < stages:
        total += len(runs[used])
        used += 1
    return runs[:used]


# --- the cost ----------------------------------------------------------------------------------


def _remedy(detector: Any) -> str:
    """What to change to calibrate less, for the messages."""
    if _field(detector) == "calibrate":
        return "raise false_alarm or use the first-order threshold (calibrate = false)"
    return "raise false_alarm"


def _pilot_stages() -> int:
    """The stages of the pilot: :data:`PILOT_STAGES`, at most a run's."""
    return max(1, min(PILOT_STAGES, RUN_STAGES))


def _pilot(
    scenario: Any,
    detector: Any,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> tuple[float, float, int, str | None]:
    """The counted work of the first :data:`PILOT_STAGES` stages of honest run 0: (its first
    stage's, the mean of the later ones', the stages counted, why the run ended before them
    or ``None``); cached in process."""
    key = _honest_key(scenario, detector.input_name, detector, build_receiver)
    if key not in _PILOTS:
        meter = _Meter(STAGE_EVALUATIONS, record=True)
        _, why = _run(
            scenario,
            calibration_seed(0),
            _pilot_stages(),
            detector,
            build_receiver,
            build_world,
            meter,
        )
        work = meter.stages or [meter.total + meter.per_stage]  # ended at once: one stage's
        later = work[1:]
        first = work[0]
        mean = math.fsum(later) / len(later) if later else first
        _PILOTS[key] = (first, mean, len(work), why)
        _PILOT_WORK[0] += meter.total
    return _PILOTS[key]


def pilot_evaluations() -> float:
    """The counted work, in evaluations of the sensor model, of every pilot this process has
    run (:func:`calibration_cost`; a pilot found in the cache costs nothing): how a sweep
    bounds the work of its checks before any case runs. It only grows."""
    return _PILOT_WORK[0]


def calibration_cost(
    detector: Any,
    scenario: Any,
    *,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> CalibrationCost:
    """The projected work of calibrating ``detector`` on ``scenario`` (module docstring, item
    4): its honest runs' stages, each at the work counted on the first :data:`PILOT_STAGES`
    stages of honest run 0 (which this runs once per process and scenario: at most
    ``PILOT_STAGES`` stages), plus the threshold's computation. ``false_alarm`` must be at
    least :data:`MIN_FALSE_ALARM` (:func:`check_calibration` checks it first)."""
    tested = stages_needed(float(detector.false_alarm))
    runs = _runs_needed(tested)
    first, per_stage, counted, ended = _pilot(scenario, detector, build_receiver, build_world)
    threshold = tested * float(getattr(detector, "threshold_evaluations", 0.0))
    total = runs * (first + (RUN_STAGES - 1) * per_stage) + threshold
    return CalibrationCost(
        _field(detector), tested, runs, first, per_stage, counted, threshold, total, ended
    )


def check_calibration(
    detector: Any,
    scenario: Any,
    *,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> CalibrationCost:
    """Refuse, before any calibration run, a calibration by simulation that cannot be carried
    out or afforded; its projected cost (:func:`calibration_cost`) otherwise.
    :func:`calibrate` calls it; ``illusion check`` calls it without calibrating, so both
    refuse alike.

    Raises
    ------
    InputError
        At ``false_alarm`` below :data:`MIN_FALSE_ALARM`; at ``kind`` (``calibrate`` for a
        detector that asks for the simulation there) when honest run 0 ends within the
        pilot's stages (the receiver's own closed loop leaves the scene, say: no calibration
        run can be made); at the detector's
        :attr:`~illusion.detectors.innovation.CusumDetector.calibration_field` (``calibrate``,
        ``false_alarm``) when the projected work exceeds :data:`CALIBRATION_BUDGET`, with the
        numbers.
    """
    alpha = float(detector.false_alarm)
    if not alpha >= MIN_FALSE_ALARM:
        raise InputError(
            "false_alarm",
            f"a {detector.kind!r} threshold is calibrated by simulation on "
            f"{CALIBRATION_ALARMS} / false_alarm honest stages: false_alarm must be at least "
            f"{MIN_FALSE_ALARM:g} ({stages_needed(MIN_FALSE_ALARM):,} stages), got {alpha:g}",
        )
    cost = calibration_cost(
        detector, scenario, build_receiver=build_receiver, build_world=build_world
    )
    if cost.ended is not None:
        # The simulation itself cannot be made (any false_alarm): at the field that asks
        # for it, `calibrate`, else at the kind whose threshold needs it.
        field = "calibrate" if cost.field == "calibrate" else "kind"
        other = "; use the first-order threshold (calibrate = false)" if field != "kind" else ""
        raise InputError(
            field,
            f"cannot calibrate the {detector.kind!r} threshold by simulation: its honest runs "
            f"(the towers transmitting their calibration) must last {RUN_STAGES} stages, and "
            f"run 0 ends within the first {_pilot_stages()} counted before calibrating: "
            f"{cost.ended}{other}",
        )
    if cost.total > CALIBRATION_BUDGET:
        raise InputError(
            cost.field,
            f"calibrating the {detector.kind!r} threshold by simulation at false_alarm = "
            f"{alpha:g} would take {cost.describe()}, more than the budget of "
            f"{CALIBRATION_BUDGET:.3g} evaluations (about "
            f"{CALIBRATION_BUDGET * EVALUATION_SECONDS:.0f} s); " + _remedy(detector),
        )
    return cost


# --- the disk cache ----------------------------------------------------------------------------


def cache_dir() -> Path | None:
    """``$ILLUSION_CACHE/detectors`` (default ``~/.cache/illusion/detectors``); ``None`` when
    no home directory is known."""
    root = os.environ.get("ILLUSION_CACHE")
    if not root:
        try:
            root = str(Path.home() / ".cache" / "illusion")
        except (RuntimeError, KeyError):
            return None
    return Path(root) / "detectors"


def _cache_file(key: str) -> Path | None:
    folder = cache_dir()
    if folder is None:
        return None
    return folder / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.json"


def _checksum(entry: dict[str, Any]) -> str:
    """The SHA-256 of an entry's fields but its checksum (canonical JSON)."""
    body = {k: v for k, v in entry.items() if k != "checksum"}
    text = json.dumps(body, sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _max_entry_bytes(key: str) -> int:
    """The largest legitimate size of the entry of ``key``: the key as JSON (escaped, up to 6
    bytes per character) plus :data:`ENTRY_FIELDS_BYTES`."""
    return 6 * len(key) + ENTRY_FIELDS_BYTES


def _is_number(value: Any) -> bool:
    """A JSON number that is a float64 (an integer of 400 digits is not one)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _shown(value: Any) -> str:
    """``repr(value)`` cut to :data:`~illusion.errors.QUOTE_MAX_CHARS` characters."""
    try:
        text = repr(value)
    except ValueError:  # an integer beyond Python's digit limit
        text = f"<a {type(value).__name__}>"
    return text if len(text) <= QUOTE_MAX_CHARS else text[: QUOTE_MAX_CHARS - 3] + "..."


def _entry_problem(entry: Any, key: str, detector: Any, stages: int) -> str | None:
    """Why a disk entry cannot be trusted for ``key`` (``None``: it can). Every field is read
    and checked: the format and the full key; the runs and tested stages are those the
    calibration of ``stages`` stages makes (the fewest runs of at most :data:`RUN_STAGES`
    tested stages each, within the runs it may try) and the description says them; the
    threshold is a finite number in the statistic's range (``detector.statistic_range``)
    and at most the largest honest value recorded beside it (the CUSUM's bisection and the
    residual's quantile never exceed it); the seconds are a finite number >= 0; the checksum
    is the entry's."""
    if not isinstance(entry, dict):
        return f"not a JSON object but {type(entry).__name__}"
    if set(entry) != ENTRY_FIELDS:
        missing, extra = sorted(ENTRY_FIELDS - set(entry)), sorted(set(entry) - ENTRY_FIELDS)
        return f"its fields are not an entry's (missing {missing}, unknown {_shown(extra)})"
    if entry["format"] != CACHE_FORMAT or not _is_count(entry["format"]):
        return f"format {_shown(entry['format'])}, not {CACHE_FORMAT}"
    if entry["key"] != key:
        return "its key is not this calibration's (another scenario, code or version)"
    if entry["kind"] != detector.kind:
        return f"it is a {_shown(entry['kind'])} threshold, not a {detector.kind!r} one"
    runs, tested = entry["runs"], entry["stages"]
    if not (_is_count(runs) and _is_count(tested)):
        return f"runs {_shown(runs)} and stages {_shown(tested)} are not integers"
    # The fewest runs giving `stages`: all but the last gave fewer, so the total is short of
    # `stages` plus one run's; each run tests at most RUN_STAGES stages.
    if not (stages <= tested < stages + RUN_STAGES and tested <= runs * RUN_STAGES):
        return (
            f"{runs} runs and {tested} tested stages are not the fewest runs of at most "
            f"{RUN_STAGES} tested stages giving the {stages} needed"
        )
    if not 1 <= runs <= _run_limit(stages):
        return f"{runs} runs is not within the 1 to {_run_limit(stages)} a calibration tries"
    if entry["calibration"] != f"simulation ({runs} runs, {tested} stages)":
        return f"its description {_shown(entry['calibration'])} is not its runs' and stages'"
    h, largest = entry["threshold"], entry["largest"]
    if not (_is_number(h) and _is_number(largest)):
        return f"threshold {_shown(h)} and largest {_shown(largest)} are not numbers"
    lo, hi = _statistic_range(detector)
    if not (math.isfinite(h) and math.isfinite(largest)):
        return f"threshold {_shown(h)} or largest value {_shown(largest)} is not finite"
    if h < lo:
        return f"threshold {_shown(h)} is below {lo:g}, the least value of the statistic"
    if h > hi:
        return f"threshold {_shown(h)} is above {hi:g}, the largest value of the statistic"
    if not h <= largest <= hi:
        return (
            f"threshold {_shown(h)} exceeds the largest honest value {_shown(largest)} "
            "recorded with it"
        )
    seconds = entry["seconds"]
    if not (_is_number(seconds) and math.isfinite(seconds) and seconds >= 0):
        return f"seconds {_shown(seconds)} is not a finite number >= 0"
    if entry["checksum"] != _checksum(entry):
        return "its checksum does not match its fields (edited or damaged)"
    return None


def _read_entry(path: Path, key: str) -> tuple[Any, str | None]:
    """The parsed JSON of the cache file ``path`` and ``None``, or ``None`` and why it cannot
    be read as an entry; ``(None, None)`` when there is no such file.

    Only a regular file owned by this user is read, and at most its largest legitimate size
    (:func:`_max_entry_bytes`): opened without following a symbolic link and without waiting
    on a FIFO (``O_NOFOLLOW | O_NONBLOCK``), then checked on the open descriptor (``fstat``),
    so that what is checked is what is read."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    flags |= getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return None, None
    except NotADirectoryError:  # the cache folder is a file: no cache
        return None, None
    except OSError as exc:
        if exc.errno == errno.ELOOP or path.is_symlink():
            return None, "it is a symbolic link, not a file this cache wrote"
        return None, f"it cannot be read ({exc.strerror or exc})"
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            return None, f"it is not a regular file (mode {stat.filemode(info.st_mode)})"
        getuid = getattr(os, "getuid", None)
        if getuid is not None and info.st_uid != getuid():
            return None, f"it belongs to user {info.st_uid}, not to this one"
        cap = _max_entry_bytes(key)
        if info.st_size > cap:
            return None, f"it holds {info.st_size:,} bytes, more than an entry's {cap:,}"
        chunks, size = [], 0
        while size <= cap:
            chunk = os.read(fd, cap + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > cap:
            return None, f"it holds more than an entry's {cap:,} bytes"
    except OSError as exc:
        return None, f"it cannot be read ({exc.strerror or exc})"
    finally:
        os.close(fd)
    try:
        return json.loads(b"".join(chunks).decode("utf-8")), None
    except (ValueError, RecursionError) as exc:
        return None, f"it is not JSON ({type(exc).__name__})"


def _read_disk(key: str, detector: Any, stages: int) -> tuple[tuple[float, str] | None, bool]:
    """The cached ``(threshold, description)`` of ``key`` and ``False``, or ``None`` and
    whether a bad entry stands there (it was warned about: one
    :class:`CalibrationCacheWarning`)."""
    path = _cache_file(key)
    if path is None:
        return None, False
    entry, why = _read_entry(path, key)
    if entry is None and why is None:
        return None, False
    if why is None:
        why = _entry_problem(entry, key, detector, stages)
    if why is not None:
        warnings.warn(
            CalibrationCacheWarning(
                "",
                f"calibration cache entry of the {detector.kind!r} detector "
                f"{getattr(detector, 'name', '')!r} not used: {why}; recomputed and replaced",
                str(path),
            ),
            stacklevel=4,
        )
        return None, True
    return (float(entry["threshold"]), str(entry["calibration"])), False


def _write_disk(
    key: str, detector: Any, threshold: float, largest: float, runs: int, tested: int, seconds
) -> None:
    """Write the entry of ``key`` atomically beside its file (a new file, then renamed over
    the name: a symbolic link, FIFO or damaged file standing there is replaced, never written
    through); an unwritable cache is no error."""
    path = _cache_file(key)
    if path is None:
        return
    entry: dict[str, Any] = {
        "format": CACHE_FORMAT,
        "key": key,
        "kind": detector.kind,
        "threshold": float(threshold),
        "largest": float(largest),
        "runs": int(runs),
        "stages": int(tested),
        "calibration": f"simulation ({runs} runs, {tested} stages)",
        "seconds": float(seconds),
    }
    try:
        entry["checksum"] = _checksum(entry)
        text = json.dumps(entry, allow_nan=False)
    except ValueError:  # a threshold that is not finite is not kept
        return
    tmp = None
    try:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
        except OSError as exc:  # the folder: said once (a full disk, a folder that is a file)
            _unwritable(path, exc)
            return
        os.replace(tmp, path)  # a folder standing at the entry's name: already warned about
        tmp = None
    except OSError:
        return
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _unwritable(path: Path, exc: OSError) -> None:
    """One :class:`~illusion.notices.CacheWarning` per folder and process: the threshold is
    kept in this process only."""
    from illusion.notices import cache_unwritable

    folder = path.parent
    cache_unwritable(
        folder,
        f"the calibration cache folder {folder} cannot be written "
        f"({exc.strerror or type(exc).__name__}): thresholds calibrated by simulation are "
        "kept in this process only and computed again in the next; set ILLUSION_CACHE to a "
        "writable folder",
    )


def clear_cache() -> None:
    """Forget the in-process inputs, thresholds and pilots (the disk cache stays)."""
    _INPUTS.clear()
    _ENDS.clear()
    _THRESHOLDS.clear()
    _PILOTS.clear()


def _announced(
    detector: Any,
    scenario: Any,
    cost: CalibrationCost,
    on_disk: bool,
    build_receiver: Callable[[Any], Any],
) -> AbstractContextManager[Callable[[int], None] | None]:
    """The notice of a calibration's honest runs (:func:`illusion.notices.task`), before the
    first: ``calibrating the 'cusum' threshold of detector 'cusum': N honest runs of 1000
    stages (once per scenario and machine; cached in FOLDER)``, one step per run. No notice when the
    runs are already in this process (the pooled inputs of another detector of the same
    input): there is no wait."""
    from contextlib import nullcontext

    from illusion.notices import task

    key = _honest_key(scenario, detector.input_name, detector, build_receiver)
    have = _INPUTS.get(key, [])
    runs = _runs_needed(cost.tested)
    if sum(len(r) for r in have) >= cost.tested:
        return nullcontext(None)
    pending = max(runs - len(have), 1)
    folder = cache_dir() if on_disk else None
    where = f"cached in {folder}" if folder is not None else "not cached on disk"
    name = getattr(detector, "name", None)
    which = f"the {detector.kind!r} threshold" + (f" of detector {name!r}" if name else "")
    message = (
        f"calibrating {which}: {pending:,} honest run{'s' if pending != 1 else ''} of "
        f"{RUN_STAGES} stages (once per scenario and machine; {where})"
    )
    return task("calibrate", message, total=pending, unit="runs")


def calibrate(
    detector: Any,
    scenario: Any,
    *,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> Any:
    """The detector with its threshold calibrated on honest runs of ``scenario`` (module
    docstring), from the caches when they have it.

    ``build_receiver(scenario)`` and ``build_world(scenario, receiver)`` build the honest runs'
    parts (:mod:`illusion.config.build`'s, passed in by it). The cost is checked first
    (:func:`check_calibration`), cached or not: a scenario is refused or not whatever the
    cache holds.

    Raises
    ------
    InputError
        What :func:`check_calibration` refuses (before any calibration run).
    NumericalError
        What only the honest runs show (:func:`honest_inputs`): they end too early, or their
        work passes :data:`OVERRUN` times the budget.
    """
    cost = check_calibration(
        detector, scenario, build_receiver=build_receiver, build_world=build_world
    )
    stages = stages_needed(float(detector.false_alarm))
    key = json.dumps(
        {
            "honest": _honest_key(scenario, detector.input_name, detector, build_receiver),
            "detector": detector.settings(),
            "stages": stages,
        },
        sort_keys=True,
    )
    parts = _outside_parts(scenario, detector)
    # A part from outside the package whose source cannot be read: no digest, no disk cache.
    on_disk = parts is not None and None not in parts.values()
    found = _THRESHOLDS.get(key)
    if found is None and on_disk:
        found, _ = _read_disk(key, detector, stages)
    if found is None:
        start = time.perf_counter()
        with _announced(detector, scenario, cost, on_disk, build_receiver) as advance:
            inputs = honest_inputs(scenario, detector, stages, build_receiver, build_world, advance)
        threshold = float(detector.threshold_from(inputs))
        largest = _largest(detector, inputs, threshold)
        tested = sum(len(x) for x in inputs)
        found = (threshold, f"simulation ({len(inputs)} runs, {tested} stages)")
        seconds = time.perf_counter() - start
        if on_disk:
            _write_disk(key, detector, threshold, largest, len(inputs), tested, seconds)
    _THRESHOLDS[key] = found
    return detector.calibrated(*found)
