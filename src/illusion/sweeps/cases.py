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
from illusion.sweeps.spec import SEED_PATH, Sweep, case_seed, split_detector_column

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
    ``alarm_rate`` = alarms / the stages with a finite statistic (``None`` when there is
    none); ``tested``: that count of stages; ``statistics``: its per-stage statistics as a
    JSON list, ``null`` where the stage had none (NaN) or one that is not finite (the loop
    tests no such statistic and ends the run ``numerical``; ``run.json`` writes it ``null``
    too), each number exact (``repr``).
    """
    record = run.detectors[name]
    statistics = np.asarray(run.statistics[name], dtype=float)
    if key in ("alarms", "first_alarm"):
        value = record[key]
        return None if value is None else int(value)
    tested = int(np.count_nonzero(np.isfinite(statistics)))
    if key == "tested":
        return tested
    if key == "alarm_rate":
        return record["alarms"] / tested if tested else None
    if key == "statistics":
        values = [x if math.isfinite(x) else None for x in map(float, statistics)]
        return json.dumps(values, separators=(",", ":"), allow_nan=False)
    raise KeyError(f"no detector column {key!r}")


def failed_row(sweep: Sweep, i: int, reason: str) -> list[str]:
    """The row of case ``i`` when no run was carried out: run columns empty, the reason."""
    blank = [None] * len(RUN_COLUMNS)
    later = [None] * (len(sweep.result_columns) - len(RUN_COLUMNS) - 1)
    return [cell(v) for v in (i, *sweep.cells(sweep.case(i)), *blank, reason, *later)]


def run_batch(sweep: Sweep, ids: list[int]) -> list[list[str]]:
    """The rows of the cases ``ids`` (one task of an executor).

    Where it applies (``_Starts``) the cases share one validated scenario and one
    receiver and producer, and each runs in the compiled loop; every other case, and every
    case the compiled loop hands back, is :func:`run_case`. The rows are the same."""
    starts = _Starts.of(sweep, ids[0]) if ids else None
    if starts is None:
        return [run_case(sweep, i) for i in ids]
    return [starts.row(i) for i in ids]


#: The fields a batch of cases may vary and still share their validated scenario and parts:
#: the robot's start and the run's seed (which neither the receiver nor the producer reads).
SHARED_EXCEPT = frozenset({"receiver.start", SEED_PATH})


class _Starts:
    """Cases that differ only in ``receiver.start`` (and ``run.seed``) of a run in the
    compiled family (:mod:`illusion.fastloop`): the scenario is validated and its receiver
    and producer built once; per case only the start is checked (two finite floats within
    the coordinate bound, as validation would accept them; anything else goes through
    :func:`run_case`) and a new world is made."""

    def __init__(self, sweep: Sweep, scenario: Any, receiver: Any, producer: Any) -> None:
        self.sweep, self.scenario = sweep, scenario
        self.receiver, self.producer = receiver, producer
        self.later = sweep.result_columns[len(RUN_COLUMNS) + 1 :]

    @classmethod
    def of(cls, sweep: Sweep, first: int) -> _Starts | None:
        from illusion import fastloop
        from illusion.config.build import build_producer, build_receiver, build_world
        from illusion.loop import prepare

        if not sweep.fields or any(f.path not in SHARED_EXCEPT for f in sweep.fields):
            return None
        if sweep.detector_names:
            return None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ScenarioWarning)
                scenario = scenario_from_dict(sweep.scenario_dict(first))
            if scenario.producer.reference is not None:  # its first point is the start
                return None
            receiver = build_receiver(scenario)
            producer = build_producer(scenario, receiver)
            world = build_world(scenario, receiver)
        except Exception:  # the case's own row says what is wrong
            return None
        prepare(producer, (), world)
        if fastloop.family(scenario, receiver, producer, world) is None:
            return None
        return cls(sweep, scenario, receiver, producer)

    def row(self, i: int) -> list[str]:
        from illusion import fastloop
        from illusion.config.build import build_world
        from illusion.loop import prepare

        sweep = self.sweep
        overrides = sweep.case(i)
        start = overrides.get("receiver.start", self.scenario.receiver.start)
        if not _plain_point(start):
            return run_case(sweep, i)
        seed = overrides.get(SEED_PATH, case_seed(sweep.seed, i))
        scenario = self.scenario.model_copy(
            update={
                "receiver": self.scenario.receiver.model_copy(
                    update={"start": (float(start[0]), float(start[1]))}
                ),
                "run": self.scenario.run.model_copy(update={"seed": int(seed)}),
            }
        )
        world = build_world(scenario, self.receiver)
        prepare(self.producer, (), world)
        reset = getattr(self.producer.policy, "reset", None)
        if reset is not None:
            reset()  # each case starts cold, as a producer built for it would
        try:
            run = fastloop.simulate_family(
                scenario, self.receiver, self.producer, world, values=False
            )
        except Exception:
            run = None
        if run is None:
            return run_case(sweep, i)
        result = [getattr(run, name) for name in RUN_COLUMNS]
        result += [run.reason, *(later_value(run, name) for name in self.later)]
        return [cell(v) for v in (i, *sweep.cells(overrides), *result)]


def _plain_point(value: Any) -> bool:
    """Two finite Python floats within the coordinate bound: what validation keeps as is."""
    from illusion.config.scenario import MAX_COORDINATE

    return (
        isinstance(value, (list, tuple))
        and len(value) == 2
        and all(type(v) is float and math.isfinite(v) and abs(v) <= MAX_COORDINATE for v in value)
    )
