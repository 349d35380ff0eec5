"""Running cases: one row of results.csv per case id, whatever happens to the case.

A case whose scenario is invalid (a drawn ``K_r = 0``) or whose run raises (a Riccati equation
with no stabilising solution) is a row too: the run columns empty and the ``reason`` saying
what went wrong. Only the machinery failing (a worker dying) stops a sweep.
"""

from __future__ import annotations

import json
import math
import warnings
from typing import Any

import numpy as np

from illusion.config.scenario import scenario_from_dict
from illusion.errors import InputError, ScenarioWarning
from illusion.loop import simulate
from illusion.sweeps.spec import Sweep, split_detector_column

#: ``reason`` prefix of a case whose scenario did not validate.
INVALID = "invalid scenario: "
#: ``reason`` prefix of a case whose run raised.
FAILED = "failed: "


def cell(value: Any) -> str:
    """One CSV cell: floats by ``repr`` (round-trip exact), booleans ``true``/``false``,
    ``None`` empty, a table (``world.noise``) as compact JSON with sorted keys, text on one
    line."""
    if value is None:
        return ""
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))
    return " ".join(str(value).split())


def run_case(sweep: Sweep, i: int) -> list[str]:
    """Case ``i`` of ``sweep``, run: its row of results.csv as strings."""
    overrides = sweep.case(i)
    head = [i, *sweep.cells(overrides)]
    later = sweep.result_columns[len(RUN_COLUMNS) + 1 :]
    try:
        # A field the case's model ignores is warned about once, for the base scenario, when
        # the sweep is loaded; not again for each of thousands of cases.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ScenarioWarning)
            scenario = scenario_from_dict(sweep.scenario_dict(i, overrides))
    except InputError as exc:  # a field of this case (a drawn K_r = 0)
        return failed_row(sweep, i, INVALID + exc.line())
    try:
        run = simulate(scenario)
        result = [getattr(run, name) for name in RUN_COLUMNS]
        result += [run.reason, *(later_value(run, name) for name in later)]
    except Exception as exc:  # a case that raises is a result of the sweep, not its end
        return failed_row(sweep, i, f"{FAILED}{type(exc).__name__}: {exc}")
    return [cell(v) for v in (*head, *result)]


#: The result columns read off the run before ``reason``.
RUN_COLUMNS = ("stages", "terminated", "all_plausible", "producer_goal_error", "belief_error")


def later_value(run: Any, column: str) -> Any:
    """The value of a result column after ``reason``: a run attribute (``outcome``), or a
    detector's (``detectors.NAME.KEY``, :func:`detector_value`)."""
    split = split_detector_column(column)
    if split is None:
        return getattr(run, column)
    return detector_value(run, *split)


def detector_value(run: Any, name: str, key: str) -> Any:
    """Detector ``name``'s ``key`` in ``run``.

    ``alarms`` and ``first_alarm`` (``None``: never) as ``run.detectors[name]`` records them;
    ``alarm_rate`` = alarms / the stages with a statistic (``None`` when there is none);
    ``statistics``: its per-stage statistics as a JSON list, ``null`` where the stage had none
    (NaN), each number exact (``repr``).
    """
    record = run.detectors[name]
    statistics = run.statistics[name]
    if key in ("alarms", "first_alarm"):
        value = record[key]
        return None if value is None else int(value)
    if key == "alarm_rate":
        tested = int(np.count_nonzero(~np.isnan(statistics)))
        return record["alarms"] / tested if tested else None
    if key == "statistics":
        values = [None if math.isnan(x) else x for x in map(float, statistics)]
        return json.dumps(values, separators=(",", ":"), allow_nan=False)
    raise KeyError(f"no detector column {key!r}")


def failed_row(sweep: Sweep, i: int, reason: str) -> list[str]:
    """The row of case ``i`` when no run was carried out: run columns empty, the reason."""
    blank = [None] * len(RUN_COLUMNS)
    later = [None] * (len(sweep.result_columns) - len(RUN_COLUMNS) - 1)
    return [cell(v) for v in (i, *sweep.cells(sweep.case(i)), *blank, reason, *later)]


def run_batch(sweep: Sweep, ids: list[int]) -> list[list[str]]:
    """The rows of the cases ``ids`` (one task of an executor)."""
    return [run_case(sweep, i) for i in ids]
