"""Sweep files: expansion of [grid] x [random], the seed, the columns, and bad input.

The helpers at the top are shared with ``test_sweep_run.py``.
"""

from __future__ import annotations

import copy
import itertools
import zlib
from pathlib import Path

import numpy as np
import pytest

from illusion.cli import main
from illusion.config.scenario import scenario_from_dict
from illusion.errors import ScenarioError
from illusion.sweeps import cases
from illusion.sweeps.command import load_sweep, run_case
from illusion.sweeps.spec import RESULT_COLUMNS, case_seed

from .conftest import PAPER_LQR, SCENARIOS
from .tomlwrite import dumps


def write_sweep(folder: Path, sweep: dict, scenario: dict | None = None, name: str = "s") -> Path:
    """``folder/base.toml`` (the paper's LQR example unless given) and ``folder/NAME.toml``."""
    folder.mkdir(parents=True, exist_ok=True)
    base = copy.deepcopy(PAPER_LQR if scenario is None else scenario)
    (folder / "base.toml").write_text(dumps(base))
    path = folder / f"{name}.toml"
    path.write_text(dumps({"scenario": "base.toml", **sweep}))
    return path


def rows_by_case(csv_path: Path) -> tuple[str, list[str]]:
    """The header line and the row lines of a results.csv, sorted by case id."""
    header, *body = csv_path.read_text(encoding="utf-8").splitlines()
    return header, sorted(body, key=lambda line: int(line.split(",", 1)[0]))


GAINS = [0.2, 0.3, 0.4]
GOALS = [[0.0, 0.0], [10.0, 10.0]]
LOW, HIGH = [-20.0, -10.0], [60.0, 50.0]
BOTH = {
    "seed": 7,
    "grid": {"receiver.gain": GAINS, "producer.goal": GOALS},
    "random": {
        "n": 5,
        "receiver.start": {"low": LOW, "high": HIGH},
        "run.tolerance": {"low": 0.001, "high": 0.01},
    },
}


def test_grid_times_random_by_hand(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, BOTH))
    assert len(sweep) == 3 * 2 * 5
    points = list(itertools.product(GAINS, GOALS))  # first grid field slowest
    draws = {}
    for i in range(len(sweep)):
        case = sweep.case(i)
        gain, goal = points[i // 5]
        assert case["receiver.gain"] == gain and case["producer.goal"] == goal
        start, tol = case["receiver.start"], case["run.tolerance"]
        assert all(lo <= x <= hi for x, lo, hi in zip(start, LOW, HIGH, strict=True))
        assert 0.001 <= tol <= 0.01
        # Every grid point meets the same draws.
        assert draws.setdefault(i % 5, (start, tol)) == (start, tol)
        # The scenario of the case is the base with the overrides, defaults filled.
        data = sweep.scenario_dict(i)
        assert data["receiver"]["start"] == start and data["producer"]["goal"] == goal
        assert data["towers"]["positions"] == PAPER_LQR["towers"]["positions"]
        assert data["run"]["max_stages"] == 1000
    # Five different draws, and the documented generator of draw r of a field.
    assert len({tuple(s) for s, _ in draws.values()}) == 5
    rng = np.random.default_rng(
        np.random.SeedSequence(7, spawn_key=(3, zlib.crc32(b"receiver.start")))
    )
    assert draws[3][0] == rng.uniform(LOW, HIGH).tolist()


def test_same_seed_same_values_other_seed_other_values(tmp_path):
    a = load_sweep(write_sweep(tmp_path / "a", BOTH))
    b = load_sweep(write_sweep(tmp_path / "b", BOTH))
    c = load_sweep(write_sweep(tmp_path / "c", {**BOTH, "seed": 8}))
    assert [a.case(i) for i in range(len(a))] == [b.case(i) for i in range(len(b))]
    assert a.digest == b.digest != c.digest
    for i in range(len(a)):
        assert a.case(i)["receiver.start"] != c.case(i)["receiver.start"]
        assert a.case(i)["receiver.gain"] == c.case(i)["receiver.gain"]


def _seeds(sweep) -> list[int]:
    """Each case's ``run.seed``, read off the scenario it runs."""
    return [
        scenario_from_dict(sweep.scenario_dict(i), warn=False).run.seed for i in range(len(sweep))
    ]


def test_each_case_gets_its_own_seed(tmp_path, monkeypatch):
    """README "Sweeps": each case's seed is derived from the sweep's seed and the case index."""
    sweep = load_sweep(write_sweep(tmp_path / "a", BOTH))
    seeds = _seeds(sweep)
    assert len(set(seeds)) == len(sweep) == 30  # every case its own, grid points included
    assert seeds == _seeds(load_sweep(write_sweep(tmp_path / "b", BOTH)))  # the same sweep again
    assert seeds == [  # the documented derivation, and two values frozen
        int(np.random.SeedSequence([7, i]).generate_state(1)[0]) for i in range(30)
    ]
    assert (seeds[0], seeds[29]) == (2083679832, 1082245721)
    other = _seeds(load_sweep(write_sweep(tmp_path / "c", {**BOTH, "seed": 8})))
    assert not set(other) & set(seeds)
    # The case's run is run with it.
    ran: list[int] = []
    real = cases.simulate
    monkeypatch.setattr(cases, "simulate", lambda sc: ran.append(sc.run.seed) or real(sc))
    run_case(sweep, 7), run_case(sweep, 0)
    assert ran == [seeds[7], seeds[0]]


def test_a_varied_run_seed_is_kept_as_given(tmp_path):
    grid = {"seed": 7, "grid": {"run.seed": [5, 5, 123]}}
    sweep = load_sweep(write_sweep(tmp_path / "grid", grid))
    assert _seeds(sweep) == [5, 5, 123]
    assert [run_case(sweep, i)[1] for i in range(3)] == ["5", "5", "123"]  # its column
    start = {"low": LOW, "high": HIGH}
    both = {"seed": 7, "grid": {"run.seed": [9, 0]}, "random": {"n": 2, "receiver.start": start}}
    assert _seeds(load_sweep(write_sweep(tmp_path / "both", both))) == [9, 9, 0, 0]
    # Without a sweep seed (a grid only), the cases' seeds are derived from 0.
    bare = load_sweep(write_sweep(tmp_path / "bare", {"grid": {"receiver.gain": GAINS}}))
    assert _seeds(bare) == [case_seed(0, i) for i in range(3)] != [0, 0, 0]


def test_a_field_s_draws_do_not_depend_on_the_other_fields(tmp_path):
    only_start = {"seed": 7, "random": {"n": 5, "receiver.start": {"low": LOW, "high": HIGH}}}
    a = load_sweep(write_sweep(tmp_path / "a", only_start))
    b = load_sweep(write_sweep(tmp_path / "b", BOTH))
    assert [a.case(i)["receiver.start"] for i in range(5)] == [
        b.case(i)["receiver.start"] for i in range(5)
    ]


def test_columns_flatten_vectors(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, BOTH))
    assert sweep.columns == [
        "case",
        "receiver.gain",
        "producer.goal.0",
        "producer.goal.1",
        "receiver.start.0",
        "receiver.start.1",
        "run.tolerance",
        *RESULT_COLUMNS,
        "outcome",
        "producer_goal_reached",
    ]
    row = run_case(sweep, 7)
    assert len(row) == len(sweep.columns)
    case = sweep.case(7)
    assert row[:7] == [
        "7",
        "0.2",
        "10.0",
        "10.0",
        *map(repr, case["receiver.start"]),
        repr(case["run.tolerance"]),
    ]
    # Floats are written with repr: they read back exactly.
    assert float(row[4]) == case["receiver.start"][0]


def test_grid_only_random_only_and_unquoted_dotted_keys(tmp_path):
    grid = load_sweep(write_sweep(tmp_path / "g", {"grid": {"receiver": {"gain": GAINS}}}))
    assert len(grid) == 3 and grid.case(2) == {"receiver.gain": 0.4}
    rand = load_sweep(
        write_sweep(
            tmp_path / "r",
            {
                "seed": 1,
                "random": {
                    "n": 4,
                    "towers.positions.1": {"low": [45.0, 5.0], "high": [55.0, 15.0]},
                },
            },
        )
    )
    assert len(rand) == 4 and rand.columns[1:3] == ["towers.positions.1.0", "towers.positions.1.1"]
    assert rand.scenario_dict(0)["towers"]["positions"][0] == [-5.0, -5.0]
    with pytest.raises(IndexError):
        rand.case(4)


def test_invalid_case_is_a_row_with_its_reason(tmp_path):
    """A random draw that happens to be invalid is a row (grid values are refused up front)."""
    # Every draw of run.tolerance in [-2, -1) is invalid (it must be > 0); the grid point is
    # valid, so the sweep loads and its cases are failed rows.
    spec = {"seed": 1, "random": {"n": 2, "run.tolerance": {"low": -2.0, "high": -1.0}}}
    bad_sweep = load_sweep(write_sweep(tmp_path, spec))
    sweep = load_sweep(write_sweep(tmp_path / "ok", {"grid": {"receiver.gain": [0.3]}}))
    ok = dict(zip(sweep.columns, run_case(sweep, 0), strict=True))
    bad = dict(zip(bad_sweep.columns, run_case(bad_sweep, 1), strict=True))
    assert (ok["receiver.gain"], ok["stages"], ok["reason"]) == ("0.3", "31", "")
    assert (ok["outcome"], ok["producer_goal_reached"]) == ("terminated", "true")
    assert bad["case"] == "1" and -2.0 <= float(bad["run.tolerance"]) < -1.0
    for name in (*RESULT_COLUMNS[:-1], "outcome", "producer_goal_reached"):
        assert bad[name] == "", name
    assert bad["reason"].startswith("invalid scenario: run.tolerance: ")


def test_shipped_sweeps_load():
    files = sorted((SCENARIOS / "sweeps").glob("*.toml"))
    assert files, "scenarios/sweeps/ holds at least one sweep"
    for path in files:
        sweep = load_sweep(path)
        assert len(sweep) >= 100
        if path.name.startswith("start-map"):  # the maps vary the start
            assert {"receiver.start.0", "receiver.start.1"} <= set(sweep.columns)
        else:  # sight.toml: the producer's sight over seeds
            assert {"producer.observation.sigma", "run.seed"} <= set(sweep.columns)


# -- bad sweep files: exit 2 and one line naming the file and the field ------------------------

RANDOM_START = {"n": 3, "receiver.start": {"low": LOW, "high": HIGH}}
BAD = [
    (
        {"grid": {"receiver.gian": [0.1]}},
        "grid.receiver.gian",
        "unknown scenario field 'receiver.gian'; did you mean 'receiver.gain'?",
    ),
    ({"grid": {"producer.Qs": [[1, 1, 1, 1]]}}, "grid.producer.Qs", "did you mean 'producer.Q'?"),
    (
        {"seed": 1, "random": {"n": 3, "receiver.start": {"low": [0.0, 9.0], "high": [5.0, 1.0]}}},
        "random.receiver.start",
        r"low\[1\] = 9.0 > high\[1\] = 1.0",
    ),
    (
        {"seed": 1, "random": {"n": 3, "receiver.gain": {"low": 0.5, "high": 0.1}}},
        "random.receiver.gain",
        "low = 0.5 > high = 0.1",
    ),
    ({"seed": 1, "random": {**RANDOM_START, "n": 0}}, "random.n", "must be at least 1, got 0"),
    (
        {"seed": 1, "random": {"receiver.start": RANDOM_START["receiver.start"]}},
        "random.n",
        "missing required key",
    ),
    ({"random": RANDOM_START}, "seed", "missing required key"),
    ({"seed": -1, "random": RANDOM_START}, "seed", "non-negative integer"),
    (
        {"seed": 1, "random": {"n": 3, "receiver.start": {"low": LOW}}},
        "random.receiver.start.high",
        "missing required key",
    ),
    (
        {"seed": 1, "random": {"n": 3, "receiver.start": {"low": 0.0, "high": 1.0}}},
        "random.receiver.start",
        "low and high must each be a list of numbers",
    ),
    (
        {"seed": 1, "random": {"n": 3, "run.max_stages": {"low": 5, "high": 50}}},
        "random.run.max_stages",
        "integer field",
    ),
    (
        {"seed": 1, "random": {"n": 3, "receiver.model": {"low": 0, "high": 1}}},
        "random.receiver.model",
        "text field",
    ),
    (
        {"grid": {"receiver.start": [20.0, 30.0]}},
        "grid.receiver.start",
        r"each value must be a list of numbers.*write \[\[20.0, 30.0\]\]",
    ),
    ({"grid": {"receiver.gain": []}}, "grid.receiver.gain", "non-empty list"),
    (
        {"grid": {"producer.goal": [[0.0, 0.0], [1.0, 2.0, 3.0]]}},
        "grid.producer.goal.1",
        "differs from value 0's",
    ),
    (
        {
            "grid": {"receiver.gain": [0.2]},
            "seed": 1,
            "random": {"n": 2, "receiver.gain": {"low": 0.1, "high": 0.6}},
        },
        "random.receiver.gain",
        r"varied in both \[grid\] and \[random\]",
    ),
    (
        {"grid": {"receiver.start": [[1.0, 1.0]], "receiver.start.0": [2.0]}},
        "grid.receiver.start.0",
        "overlaps grid.receiver.start",
    ),
    ({"seeds": 3}, "seeds", "unknown key 'seeds'; did you mean 'seed'?"),
    ({"goal_radius": 0}, "goal_radius", "positive finite number"),
]


@pytest.mark.parametrize(("sweep", "path", "message"), BAD, ids=[b[1] for b in BAD])
def test_bad_sweep_file(tmp_path, capsys, sweep, path, message):
    file = write_sweep(tmp_path, sweep)
    with pytest.raises(ScenarioError, match=message) as info:
        load_sweep(file)
    assert info.value.path == path and info.value.file == str(file)
    assert main(["sweep", str(file), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: {path}: ") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_bad_base_scenario_names_the_scenario_file(tmp_path, capsys):
    bad = copy.deepcopy(PAPER_LQR)
    bad["receiver"]["gain"] = 0.0
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": GAINS}}, scenario=bad)
    assert main(["sweep", str(file), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {tmp_path / 'base.toml'}: receiver.gain: ")
    assert err.count("\n") == 1


def test_missing_base_scenario(tmp_path, capsys):
    file = tmp_path / "s.toml"
    file.write_text('scenario = "nowhere.toml"\n[grid]\n"receiver.gain" = [0.2]\n')
    assert main(["sweep", str(file), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: scenario: no such file: ")
    assert "nor a shipped scenario (" in err and "paper-mpc" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--batch-size", "0"]])
def test_bad_arguments(tmp_path, capsys, argv):
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": GAINS}})
    assert main(["sweep", str(file), "--out", str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {argv[0]}: must be at least 1") and err.count("\n") == 1
