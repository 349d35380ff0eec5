"""Running cases: one row of results.csv per case id, whatever happens to the case.

A case whose scenario is invalid (a drawn ``K_r = 0``) or whose run raises (a Riccati equation
with no stabilising solution) is a row too: the run columns empty and the ``reason`` saying
what went wrong. Only the machinery failing (a worker dying) stops a sweep.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from illusion.errors import ScenarioError
from illusion.scenario import scenario_from_dict
from illusion.simulate import simulate
from illusion.sweeps.spec import RESULT_COLUMNS, Sweep

#: ``reason`` prefix of a case whose scenario did not validate.
INVALID = "invalid scenario: "
#: ``reason`` prefix of a case whose run raised.
FAILED = "failed: "


def cell(value: Any) -> str:
    """One CSV cell: floats by ``repr`` (round-trip exact), booleans ``true``/``false``,
    ``None`` empty, text on one line."""
    if value is None:
        return ""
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
    blank = [None] * (len(RESULT_COLUMNS) - 1)
    try:
        scenario = scenario_from_dict(sweep.scenario_dict(i, overrides))
    except ScenarioError as exc:
        return [cell(v) for v in (*head, *blank, INVALID + exc.line())]
    try:
        run = simulate(scenario)
        result = (
            run.stages,
            run.terminated,
            run.all_plausible,
            run.producer_goal_error,
            run.belief_error,
            run.reason,
        )
    except Exception as exc:  # a case that raises is a result of the sweep, not its end
        result = (*blank, f"{FAILED}{type(exc).__name__}: {exc}")
    return [cell(v) for v in (*head, *result)]


def run_batch(sweep: Sweep, ids: list[int]) -> list[list[str]]:
    """The rows of the cases ``ids`` (one task of an executor)."""
    return [run_case(sweep, i) for i in ids]
