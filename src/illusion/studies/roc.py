"""ROC studies of a scenario's detectors: honest runs against attacked runs, per stage and
per run.

    illusion roc SCENARIO --runs N --out DIR [--within T] [--workers N] [--scheduler ADDRESS]

The study is ``2 N`` closed loops of the scenario: ``N`` *honest* runs, with the producer off
(``policy = "none"``: the towers transmit their true calibration, the receiver sees only the
world's noise), and ``N`` *attacked* runs, with the scenario's own producer. Run ``i`` of each
arm has the same seed, ``run.seed = case_seed(S, i)`` (:func:`illusion.sweeps.spec.case_seed`,
``S`` the scenario's ``run.seed``): the honest and the attacked run ``i`` draw the same world
and motion noise streams, and a study of another scenario seed draws other noise. Every run
goes on after an alarm (``stop_on_alarm = false`` in both arms: every stage is tested, whatever
the threshold).

*Per stage*: for each detector ``NAME``, every stage's statistic of the honest runs, pooled, is
a negative and every stage's statistic of the attacked runs a positive (a stage where the
detector had no statistic, NaN, is dropped; so is a non-finite one, which the loop does not
test either). An alarm at threshold ``t`` is ``statistic >= t``; sweeping ``t``
over the pooled values, from just above the largest (no alarm: ``(0, 0)``) down to the
smallest (every stage: ``(1, 1)``), gives the curve::

    false_alarm(t) = #{negatives >= t} / #negatives
    detection(t)   = #{positives >= t} / #positives

and its area by the trapezoid rule, which equals the Mann-Whitney probability
``P(positive > negative) + P(positive = negative) / 2`` (ties are one step of the curve).

*Per run*, over each run's first ``T`` stages (``within``, default
:data:`~illusion.studies.perrun.DEFAULT_WITHIN` = 3), :mod:`illusion.studies.perrun`: the
share of attacked runs the detector caught (at its own threshold) within ``T`` stages and of
honest runs it alarmed in, each with its Clopper-Pearson interval; the attacked runs' time to
first alarm (Kaplan-Meier, censored at a run's end), its median and quartiles; and the per-run
ROC of each run's largest statistic over its first ``T`` stages, whose point at the detector's
own threshold is those two shares. ``T`` is not part of the study: another ``--within`` on the
same ``DIR`` reads the same runs again.

The study is a :class:`~illusion.sweeps.spec.Sweep` over two grid fields, ``arm`` (honest,
attacked) and ``run.seed``: case ``c`` is run ``c % N`` of arm ``c // N``. It runs on the
sweep's executors (in this process, a local pool, Dask), into the sweep's resumable
``DIR/results.csv`` (one row per run, with each detector's per-stage statistics as a JSON list
in ``detectors.NAME.statistics``) pinned by ``DIR/sweep.json``; rerunning the same command
resumes, and every executor gives the same rows, hence the same ``DIR/roc.json``::

    {NAME: {"threshold": [...], "false_alarm": [...], "detection": [...], "auc": float,
            "per_run": {"stages": T,
                        "detection": {"runs": int, "alarmed": int, "p": float,
                                      "interval": [lo, hi]},
                        "false_alarm": {... the honest runs},
                        "first_alarm": {"median": float | null, "q1": ..., "q3": ...,
                                        "censored": int},
                        "threshold": [...], "false_alarm_curve": [...],
                        "detection_curve": [...], "auc": float}}}

(the per-stage ``threshold``, ``false_alarm``, ``detection``, ``auc``: ``auc`` is null, and the
lists empty, when an arm has no statistic of that detector; per run, ``p`` and ``interval``
are null when no run of the arm had a statistic within ``T`` stages, and the per-run
``auc`` is null when an arm has none), beside ``DIR/roc.png`` and ``DIR/roc.svg``
(:func:`figure_roc`: the per-stage and the per-run ROC side by side) and the sweep's
``summary.json`` (over both arms).

The runs are built from the scenario in the worker processes, whose parts come from the
registry's entry points: a part registered at run time in Python
(:func:`~illusion.registry.register`) exists in this process only, so a study of it runs in this
process (``workers=1``); on a pool or on Dask its runs would be failed rows ("unknown detector
kind").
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
from illusion.studies.curve import RocCurve, roc_curve
from illusion.studies.perrun import DEFAULT_WITHIN, PerRun, RunTrace, check_within, per_run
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
    "DEFAULT_WITHIN",
    "RocCurve",
    "RocRun",
    "RocStudy",
    "figure_roc",
    "per_run_of",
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


# -- reading the runs -------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmStatistics:
    """One detector's statistics in the two arms, and its own alarms.

    ``honest``, ``attacked``: every stage's statistic pooled (NaN and non-finite dropped);
    ``alarms``: the alarms the detector raised at its own threshold, per arm; ``runs``: per
    arm, each run's :class:`~illusion.studies.perrun.RunTrace` (its statistics stage by stage
    and its first alarm), in case order, failed runs left out.
    """

    honest: np.ndarray
    attacked: np.ndarray
    alarms: dict[str, int]
    runs: dict[str, tuple[RunTrace, ...]] = field(default_factory=dict)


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
        A row's statistics are not a JSON list of numbers and nulls, or its first alarm is
        neither empty nor a stage of the run.
    """
    names = study.detector_names
    rows = _rows_by_case(results)
    traces: dict[str, dict[str, list[RunTrace]]] = {n: {a: [] for a in ARMS} for n in names}
    alarms = {n: dict.fromkeys(ARMS, 0) for n in names}
    failed = dict.fromkeys(ARMS, 0)
    for case, (lineno, row) in sorted(rows.items()):
        arm = study.arm(case)
        if row["stages"] == "":
            failed[arm] += 1
            continue
        for name in names:
            statistics = _statistics(row, name, lineno, results)
            first = _first_alarm(row, name, statistics.size, lineno, results)
            traces[name][arm].append(RunTrace(statistics, first))
            alarms[name][arm] += int(row[detector_column(name, "alarms")])
    detectors = {
        name: ArmStatistics(
            *(_pooled(traces[name][a]) for a in ARMS),
            alarms[name],
            {a: tuple(traces[name][a]) for a in ARMS},
        )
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
    """A row's per-stage statistics of detector ``name``, ``(stages + 1,)``: NaN for a null."""
    text = row[detector_column(name, STATISTICS)]
    try:
        values = json.loads(text)
        array = np.array([math.nan if v is None else float(v) for v in values], dtype=float)
    except (ValueError, TypeError):
        message = f"{detector_column(name, STATISTICS)} is not a list of numbers; delete the line"
        raise DamagedOutputError(f"line {lineno}", message, str(file)) from None
    return array


def _first_alarm(
    row: Mapping[str, str], name: str, stages: int, lineno: int, file: str | Path
) -> int | None:
    """A row's first alarm of detector ``name``: ``None`` (empty) or a stage ``1 .. stages``."""
    column = detector_column(name, "first_alarm")
    text = row[column]
    if text == "":
        return None
    try:
        stage = int(text)
    except ValueError:
        stage = 0
    if not 1 <= stage <= stages:
        message = f"{column} is {text!r}, not a stage of the run's {stages}; delete the line"
        raise DamagedOutputError(f"line {lineno}", message, str(file))
    return stage


def _pooled(traces: list[RunTrace]) -> np.ndarray:
    """Every finite statistic of ``traces``, in order."""
    parts = [t.statistics[np.isfinite(t.statistics)] for t in traces]
    return np.concatenate(parts) if parts else np.empty(0)


# -- running, writing -------------------------------------------------------------------------


@dataclass(frozen=True)
class RocRun:
    """What :func:`run_roc` did: the per-stage curves, the per-run numbers (over the first
    ``within`` stages), the statistics they came from, the sweep's run, the files written."""

    curves: dict[str, RocCurve]
    statistics: StudyStatistics
    sweep: Any
    written: list[Path]
    per_run: dict[str, PerRun] = field(default_factory=dict)
    within: int = DEFAULT_WITHIN


def per_run_of(statistics: StudyStatistics, within: int = DEFAULT_WITHIN) -> dict[str, PerRun]:
    """Each detector's :func:`~illusion.studies.perrun.per_run` numbers over the first
    ``within`` stages of the runs :func:`read_statistics` read."""
    return {
        name: per_run(arms.runs.get("honest", ()), arms.runs.get("attacked", ()), within)
        for name, arms in statistics.detectors.items()
    }


def run_roc(
    study: RocStudy,
    out: str | Path,
    *,
    within: int = DEFAULT_WITHIN,
    workers: int | None = None,
    scheduler: str | None = None,
    batch_size: int | None = None,
    progress: bool = False,
) -> RocRun:
    """Run the study's missing runs into ``out`` (resuming), then write roc.json and figures.

    ``within`` is ``T``, the stages of the per-run numbers (:mod:`illusion.studies.perrun`);
    it is not part of the study (another ``within`` reads the same runs). ``roc.json``,
    ``roc.png`` and ``roc.svg`` are committed as one set (:class:`illusion.io.FileSet`,
    :data:`ROC_MARKER` last), as ``illusion roc`` writes them: a failed or interrupted write
    leaves the previous set, never a mix of two, and a full disk's error names the file.
    ``workers``, ``scheduler``, ``batch_size``, ``progress`` as for
    :func:`illusion.sweeps.command.run_sweep`, whose errors this raises.

    Raises
    ------
    UsageError
        ``within`` is not a whole number of at least 1 (before any run).
    """
    from illusion.io import FileSet
    from illusion.sweeps.command import run_sweep

    within = check_within(within)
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
    runs = per_run_of(statistics, within)
    with FileSet(out, members=ROC_FILES, marker=ROC_MARKER) as files:
        write_roc(curves, files.stage, title=study.name, runs=study.runs, per_run=runs)
    return RocRun(curves, statistics, done, files.written, runs, within)


def write_roc(
    curves: dict[str, RocCurve],
    out: str | Path,
    *,
    title: str,
    runs: int,
    per_run: dict[str, PerRun] | None = None,
) -> list[Path]:
    """Write ``roc.json``, ``roc.png`` and ``roc.svg`` into ``out``; return the files.

    Each detector's entry is its per-stage curve and, when ``per_run`` has it, its
    ``"per_run"`` numbers. Each file is written atomically but the three are not one set:
    :func:`run_roc` writes them into a :class:`~illusion.io.FileSet`'s staging folder."""
    from illusion.viz.plots import save_figure

    per_run = per_run or {}
    out = Path(out)
    doc = {}
    for name, curve in curves.items():
        doc[name] = curve.to_dict()
        if name in per_run:
            doc[name]["per_run"] = per_run[name].to_dict()
    write_json(out / "roc.json", doc)
    written = [out / "roc.json"]
    figure = figure_roc(curves, title=title, runs=runs, per_run=per_run)
    for fmt in ("png", "svg"):
        save_figure(figure, out / f"roc.{fmt}")
        written.append(out / f"roc.{fmt}")
    return written


#: The colour, line style and marker of detector ``i`` in every panel of :func:`figure_roc`:
#: two detectors whose curves coincide (every run caught at stage 2 by both) both show.
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")
LINES = ("-", (0, (5, 2)), "-.", (0, (1, 1)))
MARKERS = ("o", "s", "D", "^", "v", "P", "X")


def _styles(names) -> dict[str, dict[str, Any]]:
    """``{name: {"color", "linestyle", "marker", "markersize"}}``, by the detector's index."""
    return {
        name: {
            "color": COLOURS[i % len(COLOURS)],
            "linestyle": LINES[i % len(LINES)],
            "marker": MARKERS[i % len(MARKERS)],
            "markersize": max(10.0 - 2.5 * i, 5.0),  # a later point inside an earlier one
        }
        for i, name in enumerate(names)
    }


def figure_roc(
    curves: dict[str, RocCurve],
    *,
    title: str,
    runs: int,
    per_run: dict[str, PerRun] | None = None,
):
    """The study's figure, each panel titled by its view.

    Top, side by side: the per-stage ROC (every stage of every run pooled) and, with
    ``per_run``, the per-run ROC (each run's largest statistic over its first ``T`` stages),
    the detector's own threshold marked on it (its per-run false alarm and detection within
    ``T``); each detector's AUC in the legends, the chance diagonal in both. Bottom: the
    per-stage ROC with the false-alarm axis logarithmic (from ``1 / #negatives``) and the
    attacked runs' time to first alarm (Kaplan-Meier ``F(k) = P(K <= k)``, the stage axis
    logarithmic, ``T`` dotted). Without ``per_run``, the two per-stage panels alone.
    """
    from matplotlib.figure import Figure

    from illusion.viz.plots import literal

    per_run = per_run or {}
    colours = _styles([*curves, *(n for n in per_run if n not in curves)])
    smallest = min((1.0 / c.negatives for c in curves.values() if c.negatives), default=1e-3)
    if not per_run:
        figure = Figure(figsize=(10.0, 4.6), layout="constrained")
        linear, logarithmic = figure.subplots(1, 2)
    else:
        figure = Figure(figsize=(10.0, 9.4), layout="constrained")
        (linear, by_run), (logarithmic, first) = figure.subplots(2, 2)
    for axes, log in ((linear, False), (logarithmic, True)):
        _draw_curves(axes, curves, log, smallest, colours)
        axes.set_title("per-stage ROC" + (", false alarm logarithmic" if log else ""), fontsize=10)
    if per_run:
        _draw_per_run(by_run, per_run, colours)
        _draw_first_alarm(first, per_run, colours)
    figure.suptitle(
        literal(f"{title}: {runs} honest vs {runs} attacked runs (run i of each: one seed)"),
        fontsize=11,
    )
    return figure


def _draw_curves(
    axes, curves: dict[str, RocCurve], log: bool, smallest: float, colours: dict[str, dict]
) -> None:
    """One panel: each detector's per-stage curve (AUC in its label) and the diagonal."""
    from illusion.viz.plots import literal

    _chance(axes, np.geomspace(smallest, 1.0, 200) if log else np.array([0.0, 1.0]))
    for name, curve in curves.items():
        if curve.auc is None:
            label = literal(f"{name} (no statistic in an arm)")
            axes.plot([], [], **_line(colours[name]), label=label)
            continue
        fa, det = curve.false_alarm, curve.detection
        if log:
            keep = fa > 0
            fa, det = fa[keep], det[keep]
        label = literal(f"{name} (AUC {curve.auc:.3f})")
        axes.plot(fa, det, **_line(colours[name]), linewidth=1.5, label=label)  # the trapezoids
    axes.set_xlabel("false alarm (per stage, honest runs)")
    axes.set_ylabel("detection (per stage, attacked runs)")
    _unit_axes(axes, log, smallest)


def _chance(axes, x: np.ndarray) -> None:
    axes.plot(x, x, color="#9e9e9e", linestyle="--", linewidth=1.0, label="chance")


def _unit_axes(axes, log: bool, smallest: float = 1e-3, legend: str = "lower right") -> None:
    """Shares on both axes, the false-alarm axis logarithmic from ``smallest`` or linear."""
    axes.set_ylim(-0.02, 1.02)
    if log:
        axes.set_xscale("log")
        axes.set_xlim(smallest * 0.8, 1.05)
    else:
        axes.set_xlim(-0.02, 1.02)
        axes.set_aspect("equal")
    axes.grid(True, alpha=0.3)
    axes.legend(loc=legend, fontsize=8)


def _line(style: dict[str, Any]) -> dict[str, Any]:
    """A detector's colour and line style (its marker is for points)."""
    return {"color": style["color"], "linestyle": style["linestyle"]}


def _draw_per_run(axes, per_run: dict[str, PerRun], colours: dict[str, dict]) -> None:
    """The per-run ROC of each detector, its own threshold's point marked."""
    from illusion.viz.plots import literal

    within = next(iter(per_run.values())).stages
    _chance(axes, np.array([0.0, 1.0]))
    for name, numbers in per_run.items():
        curve, style = numbers.curve, colours[name]
        if curve.auc is None:
            axes.plot([], [], **_line(style), label=literal(f"{name} (no statistic in an arm)"))
        else:
            label = literal(f"{name} (AUC {curve.auc:.3f})")
            fa, det = curve.false_alarm, curve.detection
            axes.plot(fa, det, **_line(style), linewidth=1.5, label=label)
        fa, det = numbers.false_alarm, numbers.detection
        if fa.p is not None and det.p is not None:
            label = literal(
                f"{name} at its threshold: {det.alarmed}/{det.runs} caught, "
                f"{fa.alarmed}/{fa.runs} false"
            )
            point = {"color": style["color"], "markeredgecolor": "black"}
            point["markersize"] = style["markersize"]
            axes.plot([fa.p], [det.p], style["marker"], **point, zorder=5, label=label)
    axes.set_title(f"per-run ROC: largest statistic over stages 1-{within}", fontsize=10)
    axes.set_xlabel(f"false alarm (share of honest runs, within {within} stages)")
    axes.set_ylabel(f"detection (share of attacked runs, within {within} stages)")
    _unit_axes(axes, log=False, legend="best")


#: The first-alarm panel's stage axis is logarithmic beyond this many stages, linear within.
LOG_STAGES = 30


def _draw_first_alarm(axes, per_run: dict[str, PerRun], colours: dict[str, dict]) -> None:
    """Each detector's Kaplan-Meier ``F(k)`` of the attacked runs' first alarm, ``T`` dotted."""
    from matplotlib.ticker import MaxNLocator, NullFormatter, ScalarFormatter

    from illusion.viz.plots import literal

    within = next(iter(per_run.values())).stages
    end = max((n.first_alarm.end for n in per_run.values()), default=0)
    right = max(end, within, 2)
    for name, numbers in per_run.items():
        km = numbers.first_alarm
        median = "median never" if km.median is None else f"median {km.median:g}"
        label = literal(f"{name} ({median}; {km.censored} of {km.runs} censored)")
        if km.runs == 0:
            axes.plot([], [], **_line(colours[name]), label=literal(f"{name} (no statistic)"))
            continue
        x = np.concatenate([[1.0], km.stage, [max(km.end, 1)]])
        y = np.concatenate([[0.0], km.alarmed, [km.alarmed[-1] if km.alarmed.size else 0.0]])
        axes.step(x, y, where="post", **_line(colours[name]), linewidth=1.5, label=label)
    axes.axvline(within, color="#616161", linestyle=":", linewidth=1.0, label=f"T = {within}")
    if right > LOG_STAGES:  # stage 2 and stage 300 both readable
        axes.set_xscale("log")
        axes.set_xlim(0.9, right * 1.3)
        axes.xaxis.set_major_formatter(ScalarFormatter())
        axes.xaxis.set_minor_formatter(NullFormatter())
    else:
        axes.set_xlim(0.5, right + 0.5)
        axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes.set_ylim(-0.02, 1.02)
    axes.set_title("time to first alarm (attacked runs, Kaplan-Meier)", fontsize=10)
    axes.set_xlabel("stage k")
    axes.set_ylabel("share of attacked runs alarmed by stage k")
    axes.grid(True, alpha=0.3)
    axes.legend(loc="best", fontsize=8)
