"""Per-stage ROC curves of a scenario's detectors: honest runs against attacked runs.

    illusion roc SCENARIO --runs N --out DIR [--workers N] [--scheduler ADDRESS]

The study is ``2 N`` closed loops of the scenario: ``N`` *honest* runs, with the producer off
(``policy = "none"``: the towers transmit their true calibration, the receiver sees only the
world's noise), and ``N`` *attacked* runs, with the scenario's own producer. Run ``i`` of each
arm has the same seed, ``run.seed = case_seed(S, i)`` (:func:`illusion.sweeps.spec.case_seed`,
``S`` the scenario's ``run.seed``): the honest and the attacked run ``i`` draw the same world
and motion noise streams, and a study of another scenario seed draws other noise. Every run
goes on after an alarm (``stop_on_alarm = false`` in both arms: every stage is tested, whatever
the threshold).

For each detector ``NAME``, every stage's statistic of the honest runs, pooled, is a negative
and every stage's statistic of the attacked runs a positive (a stage where the detector had no
statistic, NaN, is dropped). An alarm at threshold ``t`` is ``statistic >= t``; sweeping ``t``
over the pooled values, from just above the largest (no alarm: ``(0, 0)``) down to the
smallest (every stage: ``(1, 1)``), gives the curve::

    false_alarm(t) = #{negatives >= t} / #negatives
    detection(t)   = #{positives >= t} / #positives

and its area by the trapezoid rule, which equals the Mann-Whitney probability
``P(positive > negative) + P(positive = negative) / 2`` (ties are one step of the curve).

The study is a :class:`~illusion.sweeps.spec.Sweep` over two grid fields, ``arm`` (honest,
attacked) and ``run.seed``: case ``c`` is run ``c % N`` of arm ``c // N``. It runs on the
sweep's executors (in this process, a local pool, Dask), into the sweep's resumable
``DIR/results.csv`` (one row per run, with each detector's per-stage statistics as a JSON list
in ``detectors.NAME.statistics``) pinned by ``DIR/sweep.json``; rerunning the same command
resumes, and every executor gives the same rows, hence the same ``DIR/roc.json``::

    {NAME: {"threshold": [...], "false_alarm": [...], "detection": [...], "auc": float}}

(``auc`` is null, and the lists empty, when an arm has no statistic of that detector), beside
``DIR/roc.png`` and ``DIR/roc.svg`` (:func:`figure_roc`) and the sweep's ``summary.json``
(over both arms).

The runs are built from the scenario in the worker processes, whose parts come from the
registry's entry points: a part registered at run time in Python (:func:`illusion.register`)
exists in this process only, so a study of it runs in this process (``workers=1``); on a pool
or on Dask its runs would be failed rows ("unknown detector kind").
"""

from __future__ import annotations

import copy
import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import DamagedOutputError, ScenarioError, UsageError
from illusion.io import write_json
from illusion.sweeps.spec import (
    MAX_CASES,
    SEED_PATH,
    Field,
    Sweep,
    allow_long_cells,
    case_seed,
    detector_column,
)

__all__ = [
    "ARMS",
    "RocCurve",
    "RocRun",
    "RocStudy",
    "figure_roc",
    "read_statistics",
    "roc_curve",
    "roc_study",
    "run_roc",
]

#: Identifies the study's expansion and layout; part of its digest (``sweep.json``).
ROC_FORMAT = "illusion-roc/1"
#: The grid field naming a run's arm, and its values: case ``c`` is in arm ``c // N``.
ARM = "arm"
ARMS = ("honest", "attacked")
#: The detector column holding a run's per-stage statistics (a JSON list, null = none).
STATISTICS = "statistics"
#: Most runs per arm: both arms within a sweep's :data:`~illusion.sweeps.spec.MAX_CASES`.
MAX_RUNS = MAX_CASES // 2
#: The honest producer: the towers transmit their true calibration.
HONEST_POLICY = "none"
#: The files the study writes beside the sweep's, one set (:func:`run_roc`).
ROC_FILES = ("roc.json", "roc.png", "roc.svg")
#: The member of :data:`ROC_FILES` that says the set is complete (renamed into place last).
ROC_MARKER = "roc.json"


@dataclass(frozen=True, eq=False)
class RocStudy(Sweep):
    """The ``2 N`` runs of a ROC study: a sweep over ``arm`` and ``run.seed``.

    Attributes
    ----------
    runs : int
        ``N``, the runs per arm.
    honest_producer : dict
        The ``[producer]`` table of the honest arm (``policy = "none"``, the scenario's goal).
    """

    runs: int = 0
    honest_producer: dict[str, Any] = field(default_factory=dict)

    @property
    def result_columns(self) -> tuple[str, ...]:
        """The sweep's result columns, then each detector's per-stage statistics."""
        statistics = (detector_column(name, STATISTICS) for name in self.detector_names)
        return (*super().result_columns, *statistics)

    def arm(self, case: int) -> str:
        """The arm of case ``case``: ``honest`` for ``0 .. N-1``, ``attacked`` after."""
        return ARMS[case // self.runs]

    def scenario_dict(self, i: int, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """Case ``i``'s scenario: the base with its seed, and the honest arm's producer off."""
        overrides = dict(self.case(i) if overrides is None else overrides)
        arm = overrides.pop(ARM)
        data = super().scenario_dict(i, overrides)
        if arm == "honest":
            data["producer"] = copy.deepcopy(self.honest_producer)
        return data

    def definition(self) -> dict[str, Any]:
        """Everything that decides the rows: the sweep's, the runs and the honest producer."""
        return {
            **super().definition(),
            "format": ROC_FORMAT,
            "study": "roc",
            "runs": self.runs,
            "honest_producer": self.honest_producer,
        }


def roc_study(scenario: Any, runs: int, *, file: str | None = None) -> RocStudy:
    """The ROC study of ``scenario`` (a :class:`~illusion.config.scenario.Scenario` or its
    dictionary) with ``runs`` runs per arm.

    Raises
    ------
    UsageError
        ``--runs`` below 1 or above :data:`MAX_RUNS`.
    ScenarioError
        The scenario has no ``[[detectors]]``, or its producer is already ``none`` (there would
        be nothing to tell apart), or an arm's scenario does not validate or its parts do
        not build (a Kalman receiver without a noise model).
    """
    _check_runs(runs)
    base = _base(scenario)
    _check_scenario(base, file)
    base["run"]["stop_on_alarm"] = False  # every stage tested, whatever the threshold
    seed = int(base["run"].get("seed") or 0)
    seeds = tuple(case_seed(seed, i) for i in range(runs))
    study = RocStudy(
        name=str(base.get("name") or "roc"),
        base=base,
        grid=(Field(ARM, "grid", (), values=ARMS), Field(SEED_PATH, "grid", (), values=seeds)),
        seed=seed,
        goal_radius=float(base["run"]["goal_radius"]),
        file=file,
        scenario_file=file,
        runs=runs,
        honest_producer={"policy": HONEST_POLICY, "goal": base["producer"]["goal"]},
    )
    _check_arms(study, file)
    return study


def _base(scenario: Any) -> dict[str, Any]:
    """The scenario as a dictionary, validated, defaults filled."""
    from illusion.config.scenario import scenario_from_dict

    if hasattr(scenario, "to_dict"):
        return scenario.to_dict()
    return scenario_from_dict(scenario).to_dict()


def _check_runs(runs: Any) -> None:
    """Refuse ``--runs`` that is not a whole number in ``1 .. MAX_RUNS``."""
    if isinstance(runs, bool) or not isinstance(runs, int):
        raise UsageError(f"expected a whole number, got {runs!r}", "--runs")
    if not 1 <= runs <= MAX_RUNS:
        raise UsageError(f"must be 1..{MAX_RUNS:,}, got {runs}", "--runs")


def _check_scenario(base: dict[str, Any], file: str | None) -> None:
    """Refuse a scenario without detectors, or whose producer is already honest."""
    if not base.get("detectors"):
        raise ScenarioError(
            "detectors",
            "no [[detectors]]: a ROC curve is of a detector (add e.g. [[detectors]] kind = "
            '"chi-square", false_alarm = 1e-3)',
            file,
        )
    if base["producer"]["policy"] == HONEST_POLICY:
        raise ScenarioError(
            "producer.policy",
            f"is {HONEST_POLICY!r}: the study compares honest runs with the scenario's own "
            "producer; choose an attacking policy (lqr, mpc, stealth)",
            file,
        )


def _check_arms(study: RocStudy, file: str | None) -> None:
    """Each arm's run 0 must validate and its parts build (the other runs differ in the seed
    alone), so that a scenario ``illusion run`` refuses is refused here too, before any run.

    Building the parts validates each arm's scenario again: its field warnings
    (:class:`~illusion.errors.ScenarioWarning`) were given when the scenario was loaded, or
    are of the honest arm's own producer table, and are not repeated. Every other warning is
    passed on, among them the calibration cache's (a
    :class:`~illusion.detectors.calibration.CalibrationCacheWarning`, a ScenarioWarning: the
    damaged entry is replaced here, so this is the only time it is seen), once however many
    arms met it.
    """
    import warnings

    from illusion.detectors.calibration import CalibrationCacheWarning
    from illusion.errors import InputError, ScenarioWarning

    passed: set[tuple[type, str]] = set()
    for case in (study.runs, 0):  # the scenario itself first, then its honest arm
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                _build_parts(study.scenario_dict(case))
            except InputError as exc:
                where = f"the honest arm ({HONEST_POLICY!r} producer): " if case == 0 else ""
                raise ScenarioError(exc.path, where + exc.message, file) from None
            finally:
                kept = list(caught)
        for w in kept:
            category = w.category
            if issubclass(category, ScenarioWarning) and not issubclass(
                category, CalibrationCacheWarning
            ):
                continue
            seen = (category, str(w.message))
            if seen in passed:
                continue
            passed.add(seen)
            warnings.warn_explicit(w.message, category, w.filename, w.lineno, source=w.source)


def _build_parts(data: dict[str, Any]) -> None:
    """Validate ``data`` and build and check its parts as a run does
    (:func:`illusion.config.build.build_parts`)."""
    from illusion.config.build import build_parts
    from illusion.config.scenario import scenario_from_dict

    build_parts(scenario_from_dict(data))


# -- the curve --------------------------------------------------------------------------------


@dataclass(frozen=True)
class RocCurve:
    """One detector's per-stage ROC.

    Attributes
    ----------
    threshold, false_alarm, detection : (m,) arrays
        ``t_j`` decreasing, and the fractions of negatives and of positives ``>= t_j``
        (non-decreasing, from 0 to 1); empty when an arm has no statistic.
    auc : float or None
        The trapezoid area under ``(false_alarm, detection)``.
    negatives, positives : int
        The statistics pooled in each arm.
    """

    threshold: np.ndarray
    false_alarm: np.ndarray
    detection: np.ndarray
    auc: float | None
    negatives: int
    positives: int

    def to_dict(self) -> dict[str, Any]:
        """The curve's entry of roc.json."""
        return {
            "threshold": [float(t) for t in self.threshold],
            "false_alarm": [float(f) for f in self.false_alarm],
            "detection": [float(d) for d in self.detection],
            "auc": self.auc,
        }


def roc_curve(
    negatives: np.ndarray, positives: np.ndarray, *, every_threshold: bool = False
) -> RocCurve:
    """The ROC of ``positives`` (attacked) against ``negatives`` (honest), alarm ``s >= t``.

    Thresholds: just above the largest pooled value (``np.nextafter``: no alarm), then every
    distinct pooled value, decreasing. NaN values are dropped. The AUC is the trapezoid rule
    over the points, which is ``(#{p > n} + #{p = n} / 2) / (#p #n)`` over all pairs.

    Unless ``every_threshold``, only the curve's corners are kept (:func:`_corners`): a
    threshold inside a run of steps that move along the false-alarm axis alone (or the
    detection axis alone) adds a point on a straight segment, so leaving it out changes
    neither the curve nor its area (the paper's LQR against chi-square, 50 runs per arm:
    569 of 1,393 points; arms far apart: three points, whatever the stages).
    """
    neg = np.sort(_finite(negatives))
    pos = np.sort(_finite(positives))
    if neg.size == 0 or pos.size == 0:
        empty = np.empty(0)
        return RocCurve(empty, empty, empty, None, int(neg.size), int(pos.size))
    values = np.unique(np.concatenate([neg, pos]))[::-1]
    threshold = np.concatenate([[np.nextafter(values[0], np.inf)], values])
    false_alarm = _fraction_at_least(neg, threshold)
    detection = _fraction_at_least(pos, threshold)
    auc = float(np.sum(np.diff(false_alarm) * (detection[1:] + detection[:-1]) / 2.0))
    keep = slice(None) if every_threshold else _corners(false_alarm, detection)
    return RocCurve(
        threshold[keep], false_alarm[keep], detection[keep], auc, int(neg.size), int(pos.size)
    )


def _corners(false_alarm: np.ndarray, detection: np.ndarray) -> np.ndarray:
    """The points of a curve that are not inside a straight axis-parallel run: the ends, and
    every point whose steps before and after do not both keep ``detection`` (or both keep
    ``false_alarm``) fixed. A boolean mask."""
    flat = np.diff(detection) == 0  # step j -> j+1 along the false-alarm axis only
    upright = np.diff(false_alarm) == 0  # along the detection axis only
    inside = (flat[:-1] & flat[1:]) | (upright[:-1] & upright[1:])
    return np.concatenate([[True], ~inside, [True]])


def _finite(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values, dtype=float).ravel()
    return values[~np.isnan(values)]


def _fraction_at_least(ordered: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """``#{ordered >= t} / n`` for each ``t`` (``ordered`` sorted increasing)."""
    return (ordered.size - np.searchsorted(ordered, threshold, side="left")) / ordered.size


# -- reading the runs -------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmStatistics:
    """One detector's statistics in the two arms, and its own alarms.

    ``honest``, ``attacked``: every stage's statistic pooled (NaN dropped); ``alarms``: the
    alarms the detector raised at its own threshold, per arm.
    """

    honest: np.ndarray
    attacked: np.ndarray
    alarms: dict[str, int]


@dataclass(frozen=True)
class StudyStatistics:
    """What :func:`read_statistics` read: per detector, and the runs that failed per arm."""

    detectors: dict[str, ArmStatistics]
    failed: dict[str, int]


def read_statistics(study: RocStudy, results: str | Path) -> StudyStatistics:
    """Each detector's pooled per-stage statistics per arm, from ``results.csv``.

    Rows are read in case order (the pooled arrays do not depend on the order the runs
    finished in). A run that failed (no statistics) is counted in ``failed``.

    Raises
    ------
    DamagedOutputError
        A row's statistics are not a JSON list of numbers and nulls.
    """
    names = study.detector_names
    rows = _rows_by_case(results)
    pooled: dict[str, dict[str, list[np.ndarray]]] = {n: {a: [] for a in ARMS} for n in names}
    alarms = {n: dict.fromkeys(ARMS, 0) for n in names}
    failed = dict.fromkeys(ARMS, 0)
    for case, (lineno, row) in sorted(rows.items()):
        arm = study.arm(case)
        if row["stages"] == "":
            failed[arm] += 1
            continue
        for name in names:
            pooled[name][arm].append(_statistics(row, name, lineno, results))
            alarms[name][arm] += int(row[detector_column(name, "alarms")])
    detectors = {
        name: ArmStatistics(*(_concatenate(pooled[name][a]) for a in ARMS), alarms[name])
        for name in names
    }
    return StudyStatistics(detectors, failed)


def _rows_by_case(results: str | Path) -> dict[int, tuple[int, dict[str, str]]]:
    """``{case: (line, row)}`` of results.csv (cells of any length)."""
    allow_long_cells()
    rows = {}
    with open(results, newline="", encoding="utf-8") as handle:
        for lineno, row in enumerate(csv.DictReader(handle), start=2):
            rows[int(row["case"])] = (lineno, row)
    return rows


def _statistics(row: Mapping[str, str], name: str, lineno: int, file: str | Path) -> np.ndarray:
    """A row's per-stage statistics of detector ``name`` (NaN for a null)."""
    text = row[detector_column(name, STATISTICS)]
    try:
        values = json.loads(text)
        array = np.array([math.nan if v is None else float(v) for v in values], dtype=float)
    except (ValueError, TypeError):
        message = f"{detector_column(name, STATISTICS)} is not a list of numbers; delete the line"
        raise DamagedOutputError(f"line {lineno}", message, str(file)) from None
    return array[~np.isnan(array)]


def _concatenate(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.empty(0)


# -- running, writing -------------------------------------------------------------------------


@dataclass(frozen=True)
class RocRun:
    """What :func:`run_roc` did: the curves, the statistics they came from, the sweep's run."""

    curves: dict[str, RocCurve]
    statistics: StudyStatistics
    sweep: Any
    written: list[Path]


def run_roc(
    study: RocStudy,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    batch_size: int | None = None,
    progress: bool = False,
) -> RocRun:
    """Run the study's missing runs into ``out`` (resuming), then write roc.json and figures.

    ``roc.json``, ``roc.png`` and ``roc.svg`` are committed as one set
    (:class:`illusion.io.FileSet`, :data:`ROC_MARKER` last), as ``illusion roc`` writes
    them: a failed or interrupted write leaves the previous set, never a mix of two, and a
    full disk's error names the file. ``workers``, ``scheduler``, ``batch_size``,
    ``progress`` as for :func:`illusion.sweeps.command.run_sweep`, whose errors this raises.
    """
    from illusion.io import FileSet
    from illusion.sweeps.command import run_sweep

    done = run_sweep(
        study,
        out,
        workers=workers,
        scheduler=scheduler,
        batch_size=batch_size,
        progress=progress,
        plots=False,
    )
    statistics = read_statistics(study, Path(out) / "results.csv")
    curves = {
        name: roc_curve(arms.honest, arms.attacked) for name, arms in statistics.detectors.items()
    }
    with FileSet(out, members=ROC_FILES, marker=ROC_MARKER) as files:
        write_roc(curves, files.stage, title=study.name, runs=study.runs)
    return RocRun(curves, statistics, done, files.written)


def write_roc(curves: dict[str, RocCurve], out: str | Path, *, title: str, runs: int) -> list[Path]:
    """Write ``roc.json``, ``roc.png`` and ``roc.svg`` into ``out``; return the files.

    Each file is written atomically but the three are not one set: :func:`run_roc` writes
    them into a :class:`~illusion.io.FileSet`'s staging folder."""
    from illusion.viz.plots import save_figure

    out = Path(out)
    write_json(out / "roc.json", {name: curve.to_dict() for name, curve in curves.items()})
    written = [out / "roc.json"]
    figure = figure_roc(curves, title=title, runs=runs)
    for fmt in ("png", "svg"):
        save_figure(figure, out / f"roc.{fmt}")
        written.append(out / f"roc.{fmt}")
    return written


def figure_roc(curves: dict[str, RocCurve], *, title: str, runs: int):
    """Two panels of the curves, one per detector with its AUC in the legend, and the chance
    diagonal: linear axes, and the false-alarm axis logarithmic (from ``1 / #negatives``)."""
    from matplotlib.figure import Figure

    from illusion.viz.plots import literal

    figure = Figure(figsize=(10.0, 4.6), layout="constrained")
    linear, logarithmic = figure.subplots(1, 2)
    smallest = min((1.0 / c.negatives for c in curves.values() if c.negatives), default=1e-3)
    for axes, log in ((linear, False), (logarithmic, True)):
        _draw_curves(axes, curves, log, smallest)
    figure.suptitle(
        literal(f"{title}: per-stage ROC, {runs} honest vs {runs} attacked runs"), fontsize=11
    )
    return figure


def _draw_curves(axes, curves: dict[str, RocCurve], log: bool, smallest: float) -> None:
    """One panel: each detector's curve (AUC in its label) and the diagonal ``d = f``."""
    from illusion.viz.plots import literal

    chance = np.geomspace(smallest, 1.0, 200) if log else np.array([0.0, 1.0])
    axes.plot(chance, chance, color="#9e9e9e", linestyle="--", linewidth=1.0, label="chance")
    for name, curve in curves.items():
        if curve.auc is None:
            axes.plot([], [], label=literal(f"{name} (no statistic in an arm)"))
            continue
        fa, det = curve.false_alarm, curve.detection
        if log:
            keep = fa > 0
            fa, det = fa[keep], det[keep]
        label = literal(f"{name} (AUC {curve.auc:.3f})")
        axes.plot(fa, det, linewidth=1.5, label=label)  # the trapezoids' polygon
    axes.set_xlabel("false alarm (per stage, honest runs)")
    axes.set_ylabel("detection (per stage, attacked runs)")
    axes.set_ylim(-0.02, 1.02)
    if log:
        axes.set_xscale("log")
        axes.set_xlim(smallest * 0.8, 1.05)
    else:
        axes.set_xlim(-0.02, 1.02)
        axes.set_aspect("equal")
    axes.grid(True, alpha=0.3)
    axes.legend(loc="lower right", fontsize=8)
