"""Every bad input: exit code 2 and one line ``error: FILE: field.path: what is wrong``."""

from __future__ import annotations

import copy

import pytest

from illusion.cli import main
from illusion.errors import InputError
from illusion.producers.model import weight_matrix

from .conftest import PAPER_LQR
from .tomlwrite import dumps

NAN, INF = float("nan"), float("inf")
EYE4_ASYM = [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]


def _weight_line(value, n, path):
    """The line of the producer's own weight check (the rule the scenario must apply)."""
    try:
        weight_matrix(value, n, path)
    except InputError as exc:
        return exc.line()
    raise AssertionError(f"{value} passes weight_matrix")


def _set(section, **values):
    def apply(d):
        d[section].update(values)

    return apply


def _pop(section, key=None):
    def apply(d):
        if key is None:
            d.pop(section)
        else:
            d[section].pop(key)

    return apply


CASES = [
    # (id, change, "field.path: message")
    (
        "unknown-section",
        lambda d: d.update(recever={}),
        "recever: unknown key 'recever'; did you mean 'receiver'?",
    ),
    (
        "unknown-key",
        _set("receiver", gian=0.3),
        "receiver.gian: unknown key 'gian'; did you mean 'gain'?",
    ),
    ("missing-key", _pop("receiver", "gain"), "receiver.gain: missing required key"),
    ("missing-section", _pop("towers"), "towers: missing required key"),
    (
        "wrong-type",
        _set("receiver", gain="fast"),
        'receiver.gain: must be a number, not a string "fast"',
    ),
    # Issue 9: strict types, no silent coercion.
    (
        "gain-string",
        _set("receiver", gain="0.3"),
        'receiver.gain: must be a number, not a string "0.3"',
    ),
    (
        "gain-bool",
        _set("receiver", gain=True),
        "receiver.gain: must be a number, not a boolean true",
    ),
    (
        "start-strings",
        _set("receiver", start=["20", "30"]),
        'receiver.start.0: must be a number, not a string "20"',
    ),
    (
        "horizon-string",
        _set("producer", horizon="10"),
        'producer.horizon: must be an integer, not a string "10"',
    ),
    (
        "horizon-float",
        _set("producer", horizon=10.0),
        "producer.horizon: must be an integer, not a number 10.0",
    ),
    (
        "start-table",
        _set("receiver", start={"x": 1.0}),
        "receiver.start: must be an array, not a table",
    ),
    ("name-number", lambda d: d.update(name=3), "name: must be a string, not an integer 3"),
    (
        "nan",
        _set("receiver", gain=NAN),
        "receiver.gain: must be a finite number (not NaN or infinite)",
    ),
    (
        "infinite",
        _set("receiver", goal=[INF, 1.0]),
        "receiver.goal.0: must be a finite number (not NaN or infinite)",
    ),
    (
        "vector-length",
        _set("receiver", goal=[1.0, 2.0, 3.0]),
        "receiver.goal: expected 2 numbers, got 3",
    ),
    (
        "two-towers",
        _set("towers", positions=[[0, 0], [1, 1]], calibration=[1, 1]),
        "towers.positions: at least 3 towers are needed for trilateration, got 2",
    ),
    (
        "collinear",
        _set("towers", positions=[[0, 0], [1, 1], [2, 2]]),
        "towers.positions: towers are collinear; trilateration needs towers in general position",
    ),
    (
        "coincident",
        _set("towers", positions=[[0, 0], [5, 0], [0, 0]]),
        "towers.positions: towers 0 and 2 coincide at [0.0, 0.0]",
    ),
    (
        "calibration-not-positive",
        _set("towers", calibration=[1, -1, 1]),
        "towers.calibration.1: input should be greater than 0",
    ),
    (
        "calibration-length",
        _set("towers", calibration=[1, 1]),
        "towers.calibration: expected 3 numbers (one per tower), got 2",
    ),
    (
        "zero-gain",
        _set("receiver", gain=0.0),
        "receiver.gain: K_r = 0 makes (A, B) uncontrollable (rank Co = 2 < 4); "
        "the gain must be non-zero",
    ),
    (
        "Q-not-positive",
        _set("producer", Q=[1, 1, 1, -1]),
        "producer.Q: must be positive definite (smallest eigenvalue -1)",
    ),
    # The scenario applies the producer's one symmetry rule (weight_matrix), not its own.
    ("Q-not-symmetric", _set("producer", Q=EYE4_ASYM), _weight_line(EYE4_ASYM, 4, "producer.Q")),
    (
        "Q-shape",
        _set("producer", Q=[1, 1, 1]),
        "producer.Q: expected 4 numbers (the diagonal) or a 4x4 matrix, got shape (3,)",
    ),
    (
        "R-not-positive",
        _set("producer", R=[1, 0]),
        "producer.R: must be positive definite (smallest eigenvalue 0)",
    ),
    (
        "horizon-negative",
        _set("producer", horizon=-1),
        "producer.horizon: input should be greater than or equal to 0",
    ),
    (
        "theta-min-above-max",
        _set("receiver", model="advanced", disturbance=[[1, -1], [-1, 1]]),
        "receiver.disturbance: axis 0: min 1 > max -1",
    ),
    (
        "theta-missing",
        _set("receiver", model="advanced"),
        "receiver.disturbance: the 'advanced' receiver model needs Theta, [[min, max], [min, max]]",
    ),
    (
        "unknown-model",
        _set("receiver", model="clever"),
        'receiver.model: unknown receiver "clever", expected one of simple, advanced, '
        "motion-aware, least-squares, kalman, set-valued",
    ),
    ("tolerance-zero", _set("run", tolerance=0), "run.tolerance: input should be greater than 0"),
    # Issue 9: sizes bounded by the machine, magnitudes by float64.
    (
        "horizon-huge",
        _set("producer", policy="mpc", horizon=1_000_000_000),
        "producer.horizon: at most 1000 (each stage's C-OPT(k, N) costs O(N)), got 1000000000",
    ),
    (
        "horizon-condensed",
        _set("producer", policy="mpc", solver="cvxopt", horizon=201),
        "producer.horizon: at most 200 with solver 'cvxopt' (a dense QP of 2 (N + 1) variables, "
        "O(N^3) to set up; 'auto' allows 1000), got 201",
    ),
    (
        "max-stages-huge",
        _set("run", max_stages=10**9),
        "run.max_stages: at most 100000, got 1000000000",
    ),
    (
        "start-overflow",
        _set("receiver", start=[1e308, 1e308]),
        "receiver.start.0: must be within [-1e+09, 1e+09] so that 1 + d^2 and s_c (1 + d^2) "
        "stay finite in float64, got 1e+308",
    ),
    (
        "calibration-overflow",
        _set("towers", calibration=[1, 1, 1e300]),
        "towers.calibration.2: must be within [1e-100, 1e+100] so that s_c / (1 + d^2) and "
        "s_c (1 + d^2) stay finite and non-zero in float64, got 1e+300",
    ),
    (
        "sweep-file",
        lambda d: (d.clear(), d.update(scenario="base.toml", grid={"receiver.gain": [0.1, 0.2]})),
        "this is a sweep file (use `illusion sweep`)",
    ),
]


@pytest.mark.parametrize(("change", "expected"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_scenario(tmp_path, capsys, change, expected):
    data = copy.deepcopy(PAPER_LQR)
    change(data)
    path = tmp_path / "bad.toml"
    path.write_text(dumps(data))
    for command in ("check", "run"):
        argv = [command, str(path)] + (["--out", str(tmp_path / "out")] if command == "run" else [])
        assert main(argv) == 2
        captured = capsys.readouterr()
        assert captured.err == f"error: {path}: {expected}\n"
    assert not (tmp_path / "out").exists()


def test_missing_file(tmp_path, capsys):
    path = tmp_path / "nope.toml"
    assert main(["check", str(path)]) == 2
    assert capsys.readouterr().err == f"error: {path}: no such file\n"


def test_invalid_toml(tmp_path, capsys):
    path = tmp_path / "broken.toml"
    path.write_text("[towers\npositions = 1\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: invalid TOML: ") and err.count("\n") == 1


def test_good_scenario_checks(tmp_path, capsys):
    path = tmp_path / "good.toml"
    path.write_text(dumps(PAPER_LQR))
    assert main(["check", str(path)]) == 0
    assert "ok" in capsys.readouterr().out
