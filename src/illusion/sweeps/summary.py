"""``summary.json`` of a sweep, computed from ``results.csv`` (so a resumed sweep is counted whole).

Counts, over the rows present:

* ``failed``: no run was carried out (invalid scenario, or the run raised); the run columns
  are empty and the ``reason`` says why. The other counts and distributions are over the
  cases that ran.
* ``terminated``: ``||e|| < tolerance`` was reached (the receiver believes it is at its goal).
* ``all_plausible``: every I-state along the run was plausible (Definition Plausibility).
* ``producer_goal_reached``: the run's own ``producer_goal_reached`` column where results.csv
  has it (each case with its ``run.goal_radius``, which the sweep's ``goal_radius`` sets),
  else ``producer_goal_error < goal_radius``.
* ``success``: all three at once: the illusion worked.
* ``detectors`` (a base scenario with [[detectors]] only), per detector over the cases that
  ran: ``alarms`` (their sum), ``cases_alarmed`` (cases with at least one), the distribution
  of ``first_alarm`` (over the cases alarmed) and of ``alarm_rate`` (alarms / stages with a
  statistic, per case).
"""

from __future__ import annotations

import csv
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import DamagedOutputError
from illusion.sweeps.spec import (
    DETECTOR_COLUMNS,
    Sweep,
    allow_long_cells,
    split_detector_column,
)

#: The stems of a sweep's figures (:func:`illusion.sweeps.plots.write_plots`, each in PNG and
#: SVG): the map of the cases, the varied fields, the outcome distributions, the rates
#: against a grid field. Named here, below the figures, so the summary's file set
#: (``sweeps.command.SUMMARY_FILES``) knows them without loading matplotlib.
FIGURE_STEMS = ("map", "fields", "distributions", "rates")

#: Percentiles reported in each distribution.
PERCENTILES = (5, 25, 50, 75, 95)
#: At most this many reason patterns are listed; the rest are counted as "other".
MAX_REASONS = 20


@dataclass
class Results:
    """The columns of a results.csv, as arrays (rows sorted by case).

    ``stages``, ``producer_goal_error`` and ``belief_error`` are float arrays with NaN where
    the cell is empty; ``fields`` holds the varied numeric columns asked for.
    """

    case: np.ndarray
    stages: np.ndarray
    terminated: np.ndarray
    all_plausible: np.ndarray
    producer_goal_error: np.ndarray
    belief_error: np.ndarray
    failed: np.ndarray
    reasons: Counter
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    reached: np.ndarray | None = None
    outcomes: Counter | None = None
    #: ``{NAME: {KEY: array}}`` of the detector columns
    #: (:data:`~illusion.sweeps.spec.DETECTOR_COLUMNS`), NaN where
    #: empty.
    detectors: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.case.shape[0])

    def goal_reached(self, radius: float) -> np.ndarray:
        """Per row: the run's ``producer_goal_reached`` if recorded, else error < ``radius``."""
        if self.reached is not None:
            return ~self.failed & self.reached
        return ~self.failed & (np.nan_to_num(self.producer_goal_error, nan=np.inf) < radius)

    def success(self, radius: float) -> np.ndarray:
        return self.terminated & self.all_plausible & self.goal_reached(radius)


def _float(text: str) -> float:
    return float(text) if text else np.nan


def _pattern(reason: str) -> str:
    """A reason with its numbers replaced by ``#`` (so runs ending alike are counted together)."""
    return re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", reason)


def load_results(path: str | Path, fields: tuple[str, ...] = ()) -> Results:
    """Read ``results.csv`` column-wise (streaming its rows; only numbers are kept).

    Raises
    ------
    DamagedOutputError
        The file is missing, unreadable, or a row is not one of a sweep's (naming the line).
    """
    cols: dict[str, list[float]] = {k: [] for k in ("case", "stages", "pge", "be")}
    flags: dict[str, list[bool]] = {
        k: [] for k in ("terminated", "all_plausible", "failed", "reached")
    }
    extra: dict[str, list[float]] = {k: [] for k in fields}
    reasons: Counter = Counter()
    outcomes: Counter = Counter()
    file = str(path)
    lineno = 1
    allow_long_cells()
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(_complete_lines(handle))
            has_reached = "producer_goal_reached" in (reader.fieldnames or ())
            detector_cols = _detector_columns(reader.fieldnames or ())
            detector_values: dict[str, list[float]] = {c: [] for c in detector_cols}
            for lineno, row in enumerate(reader, start=2):  # noqa: B007 (read in the except)
                cols["case"].append(int(row["case"]))
                cols["stages"].append(_float(row["stages"]))
                cols["pge"].append(_float(row["producer_goal_error"]))
                cols["be"].append(_float(row["belief_error"]))
                flags["terminated"].append(row["terminated"] == "true")
                flags["all_plausible"].append(row["all_plausible"] == "true")
                flags["failed"].append(row["stages"] == "")
                flags["reached"].append(row.get("producer_goal_reached") == "true")
                if row["reason"]:
                    reasons[_pattern(row["reason"])] += 1
                if row.get("outcome"):
                    outcomes[row["outcome"]] += 1
                for k in fields:
                    try:
                        extra[k].append(float(row[k]))
                    except ValueError:
                        extra[k].append(np.nan)
                for k in detector_cols:
                    detector_values[k].append(_float(row[k]))
    except OSError as exc:
        raise DamagedOutputError("", f"cannot read it: {exc.strerror}", file) from None
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, csv.Error):
        message = "not a row of a sweep's results.csv (edited or damaged); delete the line"
        raise DamagedOutputError(f"line {lineno}", message, file) from None
    case = np.array(cols["case"], dtype=np.int64)
    order = np.argsort(case, kind="stable")  # by case: sums do not depend on completion order
    return Results(
        case=case[order],
        stages=np.array(cols["stages"], dtype=float)[order],
        terminated=np.array(flags["terminated"], dtype=bool)[order],
        all_plausible=np.array(flags["all_plausible"], dtype=bool)[order],
        producer_goal_error=np.array(cols["pge"], dtype=float)[order],
        belief_error=np.array(cols["be"], dtype=float)[order],
        failed=np.array(flags["failed"], dtype=bool)[order],
        reasons=reasons,
        fields={k: np.array(v, dtype=float)[order] for k, v in extra.items()},
        reached=np.array(flags["reached"], dtype=bool)[order] if has_reached else None,
        outcomes=outcomes if "outcome" in (reader.fieldnames or ()) else None,
        detectors=_by_detector(detector_values, order),
    )


def _complete_lines(handle):
    """The lines of ``handle`` that end with a newline: the torn last line of a sweep that is
    still appending, or was killed mid-write, is left out (a sweep run cuts it off itself)."""
    held = None
    for line in handle:
        if held is not None:
            yield held
        held = line
    if held is not None and held.endswith("\n"):
        yield held


def _detector_columns(names) -> list[str]:
    """The detector columns of a header whose key is one of
    :data:`~illusion.sweeps.spec.DETECTOR_COLUMNS`."""
    return [c for c in names if (split_detector_column(c) or ("", ""))[1] in DETECTOR_COLUMNS]


def _by_detector(values: dict[str, list[float]], order: np.ndarray) -> dict[str, dict]:
    """``{NAME: {KEY: array by case}}`` of the detector columns read."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for column, cells in values.items():
        name, key = split_detector_column(column)
        out.setdefault(name, {})[key] = np.array(cells, dtype=float)[order]
    return out


def detector_summary(results: Results) -> dict[str, dict[str, Any]]:
    """Per detector, over the cases that ran: alarms, cases alarmed, first alarm, alarm rate."""
    ran = ~results.failed
    out = {}
    for name, columns in results.detectors.items():
        alarms = columns["alarms"][ran]
        first = columns["first_alarm"][ran]
        out[name] = {
            "alarms": int(np.nansum(alarms)),
            "cases_alarmed": int(np.count_nonzero(alarms > 0)),
            "first_alarm": distribution(first[np.isfinite(first)]),
            "alarm_rate": distribution(columns["alarm_rate"][ran]),
        }
    return out


def distribution(values: np.ndarray) -> dict[str, Any]:
    """``count``, ``min``, percentiles, ``median``, ``mean`` and ``max`` of the finite values
    (``non_finite`` counts the others; every statistic is ``None`` when none is finite)."""
    finite = values[np.isfinite(values)]
    out: dict[str, Any] = {"count": int(finite.size), "non_finite": int(values.size - finite.size)}
    names = ["min", *(f"p{p}" for p in PERCENTILES), "mean", "max"]
    if finite.size == 0:
        return {**out, **dict.fromkeys([*names, "median"])}
    pct = np.percentile(finite, PERCENTILES)
    out["min"] = float(finite.min())
    out.update({f"p{p}": float(v) for p, v in zip(PERCENTILES, pct, strict=True)})
    out["median"] = float(np.median(finite))
    out["mean"] = float(finite.mean())
    out["max"] = float(finite.max())
    return out


def summarise(
    results: Results, sweep: Sweep, by: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """The ``summary.json`` document of ``results`` (the rows present) of ``sweep``; with
    ``by``, the per-condition table (:func:`illusion.sweeps.conditions.table`) as ``"by"``."""
    radius = sweep.goal_radius
    ran = ~results.failed
    reasons = sorted(results.reasons.items(), key=lambda kv: (-kv[1], kv[0]))
    listed = dict(reasons[:MAX_REASONS])
    if len(reasons) > MAX_REASONS:
        listed["other"] = sum(n for _, n in reasons[MAX_REASONS:])
    return {
        "sweep": sweep.name,
        "sweep_file": sweep.file,
        "scenario": sweep.base.get("name"),
        "scenario_file": sweep.scenario_file,
        "digest": sweep.digest,
        "seed": sweep.seed,
        "varied": [f.path for f in sweep.fields],
        "goal_radius": radius,
        "cases": len(sweep),
        "done": len(results),
        "complete": len(results) == len(sweep),
        "failed": int(results.failed.sum()),
        "ran": int(ran.sum()),
        "terminated": int(results.terminated.sum()),
        "all_plausible": int(results.all_plausible.sum()),
        "producer_goal_reached": int(results.goal_reached(radius).sum()),
        "success": int(results.success(radius).sum()),
        "definitions": {
            "failed": "no run: the case's scenario is invalid or its run raised (see reason)",
            "terminated": "||e|| < tolerance was reached",
            "all_plausible": "every I-state along the run was plausible",
            "producer_goal_reached": f"producer_goal_error < run.goal_radius ({radius:g})",
            "success": "terminated and all_plausible and producer_goal_reached",
            "outcomes": "cases per outcome of the run (see illusion.run.OUTCOMES)",
            "distributions": "over the cases that ran",
            **(
                {
                    "by": "per condition (by.csv): run.seed pooled; shares of the cases that "
                    "ran with 95 % Clopper-Pearson intervals; a detector's alarm_rate pooled "
                    "(alarms / stages tested), runs_alarmed the share of runs with an alarm"
                }
                if by is not None
                else {}
            ),
            **(
                {
                    "detectors": "per detector: alarms summed, cases with an alarm, the first "
                    "alarm's stage (cases alarmed), alarms / stages with a statistic (per case)"
                }
                if results.detectors
                else {}
            ),
        },
        **({"outcomes": dict(sorted(results.outcomes.items()))} if results.outcomes else {}),
        "reasons": listed,
        "stages": distribution(results.stages[ran]),
        "producer_goal_error": distribution(results.producer_goal_error[ran]),
        "belief_error": distribution(results.belief_error[ran]),
        **({"detectors": detector_summary(results)} if results.detectors else {}),
        **({"by": _by_json(by)} if by is not None else {}),
    }


def _by_json(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The table's rows with NaN as ``None`` (strict JSON)."""
    return [
        {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()}
        for r in rows
    ]
