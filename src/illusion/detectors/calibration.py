"""Thresholds calibrated by simulation: seeded honest runs of the same scenario, cached.

A detector with no closed-form threshold (``cusum``; ``residual`` with ``calibrate = true``)
is built with its threshold pending; :func:`calibrate` (called by
:func:`illusion.config.build.build_detectors`, which has the scenario) sets it:

1. **Honest runs.** The scenario's receiver and world, with the towers transmitting their true
   calibration every stage (the ``none`` producer, :class:`~illusion.producers.stealth.
   HonestProducer`): world -> readings -> the receiver's ITF -> its policy -> world. Each run
   lasts :data:`RUN_STAGES` stages with no termination test (an honest robot that reached its
   goal goes on being measured there), so the runs are long and mostly stationary. Run ``i``
   has the seed :func:`calibration_seed` ``(i)``, drawn from
   ``SeedSequence([CALIBRATION_ENTROPY, i])``: never a run's own seed stream, and not the
   scenario's ``[run] seed`` either, so that every run of a study (the seeds of a sweep, of
   ``illusion roc``) is tested against one threshold, computed once. The stages are the same
   as those of :func:`illusion.loop.simulate` with ``policy = "none"`` and that seed (a test
   checks it bit for bit); this module runs them itself because the loop builds the detectors
   (the loop is above this layer).
2. **Pooling.** The detector's per-stage input (:meth:`detector_input`: the NIS, the fix's
   residual) of the first ``K`` runs, ``K`` the fewest that give
   ``S = ceil(CALIBRATION_ALARMS / false_alarm)`` tested stages (about
   :data:`CALIBRATION_ALARMS` honest alarms in the sample, so the rate is estimated to about
   ``1 / sqrt(CALIBRATION_ALARMS)`` relative).
3. **Threshold.** The detector's :meth:`threshold_from` the pooled inputs: for the CUSUM the
   smallest ``h`` whose replayed recursion (with restarts, each run from ``g = 0``) alarms at
   a per-stage rate ``<= false_alarm`` (bisection); for the residual the empirical quantile.
4. **Caches.** In process: the pooled inputs (keyed by what determines the honest runs: the
   scenario's ``[towers]``, ``[receiver]`` and ``[world]``, the input, the run length and the
   seed entropy, the versions of this package and NumPy; not the producer, ``[run]``, the name
   or the other detectors) and the thresholds (that key plus the detector's settings and
   ``S``). On disk: one small JSON file per threshold in ``$ILLUSION_CACHE/detectors``
   (default ``~/.cache/illusion``), holding its full key (checked on reading); an unreadable
   or unwritable cache is ignored. The key knows the package's version, not its source: after
   changing a receiver's code in place, delete the directory.

The detector says where its threshold came from: ``calibration = "simulation (K runs, S
stages)"``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from illusion.detectors.base import PENDING
from illusion.errors import IllusionError, InputError
from illusion.istate import IState, as_istate

__all__ = [
    "CALIBRATION_ALARMS",
    "CALIBRATION_ENTROPY",
    "MIN_FALSE_ALARM",
    "RUN_STAGES",
    "HonestStage",
    "cache_dir",
    "calibrate",
    "calibration_seed",
    "clear_cache",
    "honest_inputs",
    "honest_run",
    "needs_calibration",
]

#: Honest alarms expected in the pooled sample: ``S = ceil(CALIBRATION_ALARMS / alpha)``.
CALIBRATION_ALARMS = 100
#: Stages of one honest run.
RUN_STAGES = 1000
#: The smallest false-alarm rate calibrated by simulation (``S`` = 10^6 stages, minutes).
MIN_FALSE_ALARM = 1e-4
#: The entropy of the calibration runs' seeds (with the run's index).
CALIBRATION_ENTROPY = 0x111D_E7EC_7012
#: Changes when the calibration's method changes (old cached thresholds then miss).
CALIBRATION_VERSION = 1

#: The pooled inputs of honest runs so far, per honest key (one array per run).
_INPUTS: dict[str, list[np.ndarray]] = {}
#: Calibrated thresholds: key -> (threshold, description).
_THRESHOLDS: dict[str, tuple[float, str]] = {}


@dataclass(frozen=True)
class HonestStage:
    """What a detector's input reads of an honest stage (the fields of
    :class:`illusion.loop.StageRecord` it may use)."""

    stage: int
    measurement: np.ndarray
    istate: IState
    istate_prev: IState | None
    error_bound: float = math.inf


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


def _code_versions() -> dict[str, str]:
    """The versions of the code the honest runs go through (this package, NumPy's streams)."""
    try:
        package = importlib.metadata.version("illusion")
    except importlib.metadata.PackageNotFoundError:
        package = "unknown"
    return {"illusion": package, "numpy": np.__version__}


def _honest_key(scenario: Any, input_name: str) -> str:
    data = scenario.to_dict()
    return json.dumps(
        {
            "version": CALIBRATION_VERSION,
            "code": _code_versions(),
            "towers": data["towers"],
            "receiver": data["receiver"],
            "world": data["world"],
            "input": input_name,
            "run_stages": RUN_STAGES,
            "entropy": CALIBRATION_ENTROPY,
        },
        sort_keys=True,
    )


def honest_run(
    scenario: Any,
    seed: int,
    stages: int,
    detector_input: Callable[[HonestStage], float | None],
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> tuple[np.ndarray, str | None]:
    """One honest run of ``stages`` stages with ``[run] seed = seed``: the detector inputs of
    its tested stages (``(m,) array``) and why it ended early (``None`` when it did not)."""
    seeded = scenario.with_changes({"run.seed": seed}, warn=False)
    receiver = build_receiver(seeded)
    world = build_world(seeded, receiver)
    values: list[float] = []
    prev: IState | None = None
    action = None
    for k in range(1, stages + 1):
        try:
            y = world.sensor_map()
            istate = as_istate(receiver.itf(prev, action, y))
            value = detector_input(HonestStage(k, y, istate, prev))
        except (IllusionError, np.linalg.LinAlgError) as exc:
            return np.array(values), f"stage {k}: {exc}"
        if value is not None:
            values.append(float(value))
        if istate.is_empty:
            return np.array(values), f"stage {k}: the I-state is empty ({istate.why})"
        estimate = np.asarray(istate.estimate, dtype=float)
        if not np.all(np.isfinite(estimate)):
            return np.array(values), f"stage {k}: the I-state is not finite"
        action = np.asarray(receiver.policy(estimate), dtype=float)
        world.transition(action, world.intensity)
        prev = istate
    return np.array(values), None


def honest_inputs(
    scenario: Any,
    detector: Any,
    stages: int,
    build_receiver: Callable[[Any], Any],
    build_world: Callable[[Any, Any], Any],
) -> list[np.ndarray]:
    """The inputs of the fewest honest runs (in seed order) that give ``stages`` tested
    stages, one array per run (cached in process, extended when more are needed).

    Raises
    ------
    InputError
        At ``kind`` when the honest runs end too early to give them.
    """
    key = _honest_key(scenario, detector.input_name)
    runs = _INPUTS.setdefault(key, [])
    per_run = RUN_STAGES - 1
    limit = 2 * math.ceil(stages / per_run) + 10
    reason = None
    while sum(len(r) for r in runs) < stages:
        if len(runs) >= limit:
            got = sum(len(r) for r in runs)
            raise InputError(
                "kind",
                f"cannot calibrate the {detector.kind!r} detector by simulation: {len(runs)} "
                f"honest runs gave {got} of the {stages} tested stages needed ({reason})",
            )
        seed = calibration_seed(len(runs))
        values, why = honest_run(
            scenario, seed, RUN_STAGES, detector.detector_input, build_receiver, build_world
        )
        reason = why or reason
        runs.append(values)
    total, used = 0, 0
    while total < stages:
        total += len(runs[used])
        used += 1
    return runs[:used]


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


def _read_disk(key: str) -> tuple[float, str] | None:
    path = _cache_file(key)
    if path is None:
        return None
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
        if entry["key"] != key:
            return None
        threshold, description = float(entry["threshold"]), str(entry["calibration"])
    except (OSError, ValueError, TypeError, KeyError):
        return None
    return (threshold, description) if math.isfinite(threshold) else None


def _write_disk(key: str, threshold: float, description: str, seconds: float) -> None:
    path = _cache_file(key)
    if path is None:
        return
    entry = {"key": key, "threshold": threshold, "calibration": description, "seconds": seconds}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(entry, f)
        os.replace(tmp, path)
    except OSError:
        return


def clear_cache() -> None:
    """Forget the in-process inputs and thresholds (the disk cache stays)."""
    _INPUTS.clear()
    _THRESHOLDS.clear()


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
    parts (:mod:`illusion.config.build`'s, passed in by it).

    Raises
    ------
    InputError
        At ``false_alarm`` below :data:`MIN_FALSE_ALARM`; at ``kind`` when honest runs of the
        scenario end too early.
    """
    alpha = float(detector.false_alarm)
    if alpha < MIN_FALSE_ALARM:
        raise InputError(
            "false_alarm",
            f"a {detector.kind!r} threshold is calibrated by simulation on "
            f"{CALIBRATION_ALARMS} / false_alarm honest stages: false_alarm must be at least "
            f"{MIN_FALSE_ALARM:g} ({stages_needed(MIN_FALSE_ALARM):,} stages), got {alpha:g}",
        )
    stages = stages_needed(alpha)
    key = json.dumps(
        {
            "honest": _honest_key(scenario, detector.input_name),
            "detector": detector.settings(),
            "stages": stages,
        },
        sort_keys=True,
    )
    found = _THRESHOLDS.get(key) or _read_disk(key)
    if found is None:
        start = time.perf_counter()
        inputs = honest_inputs(scenario, detector, stages, build_receiver, build_world)
        threshold = float(detector.threshold_from(inputs))
        tested = sum(len(x) for x in inputs)
        found = (threshold, f"simulation ({len(inputs)} runs, {tested} stages)")
        _write_disk(key, *found, seconds=time.perf_counter() - start)
    _THRESHOLDS[key] = found
    return detector.calibrated(*found)
