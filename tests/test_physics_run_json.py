"""Crafted run.json files are refused like bad scenarios: one ScenarioError naming the file
and the JSON field (issue 9). Before, of these 23 files one ended in a traceback (TypeError)
and 14 were read back silently (a string ``terminated``, a wrong ``stages``, NaN positions,
an invalid scenario); 8 were refused."""

from __future__ import annotations

import copy
import json
import math

import pytest

from illusion import ScenarioError, load_scenario, simulate
from illusion.run import Run

from .conftest import SCENARIOS


@pytest.fixture(scope="module")
def doc() -> dict:
    return simulate(load_scenario(SCENARIOS / "paper-lqr.toml")).to_json()


def _set(path: str, value):
    """A mutation setting the dotted ``path`` (list indices as integers) to ``value``."""

    def mutate(d):
        *parents, last = path.split(".")
        node = d
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return mutate


def _delete(path: str):
    def mutate(d):
        *parents, last = path.split(".")
        node = d
        for key in parents:
            node = node[key]
        del node[last]

    return mutate


def _drop_last(path: str):
    def mutate(d):
        *parents, last = path.split(".")
        node = d
        for key in parents:
            node = node[key]
        node[last] = node[last][:-1]

    return mutate


def _ragged(d):
    d["trajectory"]["position"][4] = [1.0]


CRAFTED = [
    (
        "terminated-string",
        _set("terminated", "yes"),
        "terminated: expected true or false, got a string",
    ),
    (
        "stages-wrong",
        _set("stages", 30),
        "stages: says 30 but the trajectory has 31 actions (32 rows of positions)",
    ),
    ("stages-string", _set("stages", "31"), "stages: expected an integer, got a string"),
    (
        "position-nan",
        _set("trajectory.position.3.0", math.nan),
        "trajectory.position.3.0: must be a finite number, got nan",
    ),
    (
        "position-string",
        _set("trajectory.position.0.1", "30"),
        "trajectory.position.0.1: expected a number, got a string",
    ),
    ("position-ragged", _ragged, "trajectory.position: rows of different lengths"),
    (
        "position-not-rows",
        _set("trajectory.position", {"x": 1}),
        "trajectory.position: expected a list of rows of numbers",
    ),
    (
        "action-short",
        _drop_last("trajectory.action"),
        "trajectory.action: expected 31 rows, got 30",
    ),
    ("action-missing", _delete("trajectory.action"), "trajectory.action: missing required key"),
    (
        "istate-infinite",
        _set("trajectory.istate.5.1", math.inf),
        "trajectory.istate.5.1: must be a finite number, got inf",
    ),
    (
        "intensity-columns",
        _set("scenario.towers", {"positions": [[-5, -5], [50, 10], [20, 60], [0, 90]]}),
        "trajectory.intensity: expected 4 columns (one per tower), got 3",
    ),
    ("trajectory-list", _set("trajectory", []), "trajectory: expected a table of arrays"),
    (
        "scenario-gain-string",
        _set("scenario.receiver.gain", [0.3]),
        # The rest of the line is the scenario's own message (validated as at load).
        "scenario.receiver.gain: ",
    ),
    (
        "scenario-no-receiver",
        _delete("scenario.receiver"),
        "scenario.receiver: missing required key",
    ),
    (
        "scenario-collinear",
        _set("scenario.towers.positions", [[0, 0], [1, 1], [2, 2]]),
        "scenario.towers.positions: towers are collinear; trilateration needs towers in "
        "general position",
    ),
    (
        "outcome-unknown",
        _set("outcome", "exploded"),
        "outcome: expected one of terminated, implausible, infeasible, detected, budget, "
        "numerical, got 'exploded'",
    ),
    (
        "outcome-disagrees",
        _set("outcome", "implausible"),
        "outcome: 'implausible' disagrees with terminated = true",
    ),
    ("reason-number", _set("reason", 42), "reason: expected a string or null, got int"),
    (
        "gain-shape",
        _set("gain", [[1.0, 2.0]]),
        "gain: expected rows of shape (n, 4), got shape (1, 2)",
    ),
    ("name-number", _set("name", 5), "name: expected a string, got int"),
    ("towers-number", _set("scenario.towers.positions", 5), "scenario.towers.positions: "),
    (
        "istate-string",
        _set("trajectory.istate.2", "here"),
        "trajectory.istate: expected a list of rows of numbers",
    ),
    ("scenario-goal-null", _set("scenario.receiver.goal", None), "scenario.receiver.goal: "),
    # Before: each of these four was read back without a word (and 1e308 was plotted, with 5
    # overflow warnings); the bound is the scenario files' |coordinate| <= 1e9.
    (
        "position-huge",
        _set("trajectory.position.3.0", 1e308),
        "trajectory.position.3.0: must be within [-1e+09, 1e+09], got 1e+308",
    ),
    (
        "istate-huge",
        _set("trajectory.istate.2.1", -2.5e9),
        "trajectory.istate.2.1: must be within [-1e+09, 1e+09], got -2.5e+09",
    ),
    (
        "summary-infinite",
        _set("producer_goal_error", math.inf),
        "producer_goal_error: must be a finite number, got inf",
    ),
    (
        "istate-null-mid-run",
        _set("trajectory.istate.5", None),
        "trajectory.istate.5: is null (an empty I-state) but the run went on to row 31; an "
        "empty I-state ends the run, so only the last row may be null",
    ),
]


@pytest.mark.parametrize(("label", "mutate", "message"), CRAFTED, ids=[c[0] for c in CRAFTED])
def test_crafted_run_json_is_one_scenario_error(doc, tmp_path, label, mutate, message):
    crafted = copy.deepcopy(doc)
    mutate(crafted)
    path = tmp_path / f"{label}.json"
    path.write_text(json.dumps(crafted))  # NaN and Infinity as Python's json writes them
    with pytest.raises(ScenarioError) as info:
        Run.load(path)
    if message.endswith(": "):
        assert str(info.value).startswith(f"{path}: {message}")
    else:
        assert str(info.value) == f"{path}: {message}"
    assert info.value.file == str(path)


def test_the_untouched_file_reads_back(doc, tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(doc))
    run = Run.load(path)
    assert run.to_json() == doc
    assert (run.outcome, run.stages, run.producer_goal_reached) == ("terminated", 31, True)


def test_an_older_run_json_without_outcome_reads_its_outcome_off_its_reason(doc):
    caught = simulate(load_scenario(SCENARIOS / "paper-lqr-vs-advanced.toml")).to_json()
    for d, outcome in ((doc, "terminated"), (caught, "implausible")):
        old = {k: v for k, v in d.items() if k not in ("outcome", "producer_goal_reached")}
        assert Run.from_json(old).outcome == outcome


def test_a_deeply_nested_file_is_one_line(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ScenarioError) as info:
        Run.load(path)
    assert str(info.value) == f"{path}: not a run.json: nested too deeply"


def test_the_coordinate_bound_is_inclusive_and_a_last_empty_istate_is_read(doc, tmp_path):
    """|x| = 1e9 exactly (the scenario's MAX_COORDINATE) is a coordinate; a null last I-state
    (the run ended on an empty I-state) reads back as a row of NaN."""
    crafted = copy.deepcopy(doc)
    crafted["trajectory"]["position"][3][0] = -1e9
    crafted["trajectory"]["istate"][-1] = None
    crafted.pop("outcome", None)
    path = tmp_path / "edge.json"
    path.write_text(json.dumps(crafted))
    run = Run.load(path)
    assert run.positions[3, 0] == -1e9
    assert run.final_istate is None
    assert math.isnan(run.istates[-1, 0]) and math.isnan(run.istates[-1, 1])
