"""The scenario schema at its edges (issue 9): strict types, ignored fields, size bounds,
overflow, nesting, quoting, loading by name, sweep files and immutability.

Expected values are written out by hand (messages, bounds computed from the documented
formulas), never read back from the code under test.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from illusion.cli import main
from illusion.config.scenario import load_scenario, scenario_from_dict, shipped_scenarios
from illusion.errors import InputError, ScenarioError, ScenarioWarning, quote
from illusion.producers.model import weight_matrix

from .conftest import PAPER_LQR
from .tomlwrite import dumps

REPO = Path(__file__).resolve().parents[1]
SHIPPED_DIR = REPO / "scenarios"


def _lqr() -> dict:
    return copy.deepcopy(PAPER_LQR)


def _mpc(**producer) -> dict:
    data = _lqr()
    data["receiver"].update(model="advanced", disturbance=[[-1.0, 1.0], [-1.0, 1.0]])
    data["producer"].update(policy="mpc", **producer)
    return data


def _error(data: dict, **kwargs) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, **kwargs)
    return info.value


def _quiet(data: dict, **kwargs):
    """Validate with every warning turned into an error (none may be emitted)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return scenario_from_dict(data, **kwargs)


# --- 1. strict types ----------------------------------------------------------------------


def test_integers_are_numbers_but_booleans_are_not():
    data = _lqr()
    data["receiver"]["gain"] = 1  # an integer where a float is expected: accepted as 1.0
    scenario = _quiet(data)
    assert scenario.receiver.gain == 1.0 and isinstance(scenario.receiver.gain, float)
    data["receiver"]["start"] = [False, 30.0]
    assert _error(data).line() == "receiver.start.0: must be a number, not a boolean false"
    data = _lqr()
    data["run"]["max_stages"] = True
    assert _error(data).line() == "run.max_stages: must be an integer, not a boolean true"


@pytest.mark.parametrize(
    ("section", "key", "value", "expected"),
    [
        ("receiver", "goal", "40, 40", 'receiver.goal: must be an array, not a string "40, 40"'),
        ("towers", "positions", {"a": 1}, "towers.positions: must be an array, not a table"),
        ("producer", "Q", [1, 1, "1", 1], 'producer.Q.2: must be a number, not a string "1"'),
        (
            "producer",
            "Q",
            [[1, 0, 0, 0], [0, 1, 0, "x"], [0, 0, 1, 0], [0, 0, 0, 1]],
            'producer.Q.1.3: must be a number, not a string "x"',
        ),
        ("producer", "solver", 3, "producer.solver: must be a string, not an integer 3"),
        ("run", "tolerance", "0.005", 'run.tolerance: must be a number, not a string "0.005"'),
        (
            "receiver",
            "gain",
            10**400,
            "receiver.gain: must be a finite number, not an integer of about 401 digits "
            "(beyond float64)",
        ),
        ("receiver", "start", {1.0, 2.0}, 'receiver.start: must be an array, not a Python "set"'),
        (
            "producer",
            "Q",
            [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            "producer.Q: expected 4 numbers (the diagonal) or a 4x4 matrix, got rows of "
            "4, 3, 4, 4 numbers",
        ),
        (
            "producer",
            "R",
            [1.0] * 1_000_000,
            "producer.R: expected 2 numbers (the diagonal) or a 2x2 matrix, got 1000000 items",
        ),
        (
            "towers",
            "positions",
            [],
            "towers.positions: at least 3 towers are needed for trilateration, got 0",
        ),
    ],
)
def test_wrong_types_name_the_field(section, key, value, expected):
    data = _lqr()
    data[section][key] = value
    assert _error(data).line() == expected


def test_goal_radius():
    assert _quiet(_lqr()).run.goal_radius == 0.01
    for bad, expected in [
        (0, "run.goal_radius: input should be greater than 0"),
        (-1.0, "run.goal_radius: input should be greater than 0"),
        (float("nan"), "run.goal_radius: must be a finite number (not NaN or infinite)"),
        (float("inf"), "run.goal_radius: must be a finite number (not NaN or infinite)"),
        ("0.01", 'run.goal_radius: must be a number, not a string "0.01"'),
    ]:
        data = _lqr()
        data["run"]["goal_radius"] = bad
        assert _error(data).line() == expected


# --- 2. fields the chosen model ignores ----------------------------------------------------

DISTURBANCE_WHY = (
    "ignored: the 'simple' receiver has no gate Theta (advanced, motion-aware and set-valued only)"
)
HORIZON_WHY = "ignored: the 'lqr' policy has no horizon (mpc and stealth only)"
SOLVER_WHY = "ignored: the 'lqr' policy solves no QP (mpc and stealth only)"


def test_ignored_fields_warn_once_each():
    data = _lqr()
    data["receiver"]["disturbance"] = [[-1.0, 1.0], [-1.0, 1.0]]
    data["producer"].update(horizon=5, solver="daqp")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = scenario_from_dict(data, file="base.toml")
    lines = [w.message.line() for w in caught if issubclass(w.category, ScenarioWarning)]
    assert lines == [
        f"base.toml: receiver.disturbance: {DISTURBANCE_WHY}",
        f"base.toml: producer.horizon: {HORIZON_WHY}",
        f"base.toml: producer.solver: {SOLVER_WHY}",
    ]
    assert len(caught) == 3
    assert scenario.ignored_fields() == (
        "receiver.disturbance",
        "producer.horizon",
        "producer.solver",
    )
    applied = scenario.applied_dict()
    expected = copy.deepcopy(scenario.to_dict())
    del expected["receiver"]["disturbance"], expected["producer"]["horizon"]
    del expected["producer"]["solver"]
    _drop_world_defaults(expected)
    assert applied == expected


def test_defaults_that_do_not_apply_are_neither_warned_nor_shown():
    scenario = _quiet(_lqr())  # no horizon, solver or disturbance given: no warning
    assert scenario.ignored_fields() == ()
    assert "horizon" in scenario.to_dict()["producer"]  # to_dict: defaults filled in
    assert set(scenario.applied_dict()["producer"]) == {"policy", "goal", "Q", "R"}
    assert set(scenario.applied_dict()["receiver"]) == {"model", "gain", "goal", "start"}


def test_fields_that_apply_are_not_ignored():
    scenario = _quiet(_mpc(horizon=5, solver="daqp"))
    assert scenario.ignored_fields() == ()
    shown = scenario.to_dict()
    _drop_world_defaults(shown)
    assert scenario.applied_dict() == shown


def _drop_world_defaults(data: dict) -> None:
    """The fields whose ``None`` means "as the world" (the receiver's law, its parameters and
    its noise), "not log-distance" (the world's law parameters) or "no path to track" (the
    producer's reference): not shown when unset."""
    for key in ("law", "exponent", "reference_distance", "noise"):
        assert data["receiver"].pop(key) is None
    for key in ("exponent", "reference_distance"):
        assert data["world"].pop(key) is None
    for key in ("reference", "limits", "observation"):  # no path, no limits, omniscient
        assert data["producer"].pop(key) is None


def test_warn_false_for_sweeps():
    data = _lqr()
    data["producer"]["horizon"] = 5
    for _ in range(2000):  # a sweep's cases: no warning at all
        scenario = _quiet(data, warn=False)
    assert scenario.ignored_fields() == ("producer.horizon",)
    with pytest.warns(ScenarioWarning, match="producer.horizon"):
        load_scenario(_write(data))


def test_shipped_scenarios_load_without_warnings():
    for name in shipped_scenarios():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            load_scenario(name)


# --- 3. sizes ------------------------------------------------------------------------------


def _towers(n: int) -> list[list[float]]:
    # Points on a parabola: no three collinear, none coincide.
    return [[float(i), float(i * i) / n] for i in range(n)]


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda d: d["producer"].update(horizon=1001),
            "producer.horizon: at most 1000 (each stage's C-OPT(k, N) costs O(N)), got 1001",
        ),
        (
            lambda d: d["producer"].update(solver="osqp", horizon=201),
            "producer.horizon: at most 200 with solver 'osqp' (a dense QP of 2 (N + 1) "
            "variables, O(N^3) to set up; 'auto' allows 1000), got 201",
        ),
        # (horizon + 1) x max_stages <= 2e6: with 100000 stages, horizon + 1 <= 20.
        (
            lambda d: (d["producer"].update(horizon=20), d["run"].update(max_stages=100_000)),
            "producer.horizon: at most 19 with max_stages = 100000 ((horizon + 1) x max_stages "
            "<= 2e+06, minutes of solving), got 20",
        ),
        # (horizon + 1)^2 x max_stages <= 201^2 x 1000: with 10000 stages, horizon + 1 <= 63.
        (
            lambda d: (
                d["producer"].update(solver="cvxopt", horizon=63),
                d["run"].update(max_stages=10_000),
            ),
            "producer.horizon: at most 62 with solver 'cvxopt' and max_stages = 10000 "
            "((horizon + 1)^2 x max_stages <= 4e+07, minutes of solving), got 63",
        ),
        (
            lambda d: d["run"].update(max_stages=100_001),
            "run.max_stages: at most 100000, got 100001",
        ),
    ],
)
def test_size_bounds(change, expected):
    data = _mpc()
    change(data)
    assert _error(data).line() == expected


def test_sizes_at_the_bounds_pass():
    _quiet(_mpc(horizon=1000))
    _quiet(_mpc(solver="daqp", horizon=100))
    data = _mpc(horizon=19)
    data["run"]["max_stages"] = 100_000
    _quiet(data)
    data = _mpc(solver="cvxopt", horizon=30)
    data["run"]["max_stages"] = 10_000
    _quiet(data)


def test_tower_count_bounds():
    data = _lqr()
    data["towers"] = {"positions": _towers(5000)}
    assert len(_quiet(data).towers.calibration) == 5000
    data["towers"] = {"positions": _towers(5001)}
    assert _error(data).line() == (
        "towers.positions: at most 5000 towers (a stage costs O(n_towers)), got 5001"
    )
    # The trajectory keeps (max_stages + 1) x (n_towers + 6) <= 1e7 numbers: with 5000
    # towers, max_stages + 1 <= 10_000_000 // 5006 = 1997.
    data["towers"] = {"positions": _towers(5000)}
    data["run"]["max_stages"] = 1996
    _quiet(data)
    data["run"]["max_stages"] = 1997
    assert _error(data).line() == (
        "run.max_stages: at most 1996 with 5000 towers (the trajectory keeps "
        "(max_stages + 1) x (n_towers + 6) <= 1e+07 numbers), got 1997"
    )


def test_oversized_run_is_refused_before_running(tmp_path, capsys):
    data = _mpc(horizon=1_000_000_000)
    path = _write(data, tmp_path)
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (
        f"error: {path}: producer.horizon: at most 1000 (each stage's C-OPT(k, N) costs O(N)), "
        "got 1000000000\n"
    )
    assert not (tmp_path / "out").exists()


# --- 4. magnitudes -------------------------------------------------------------------------

COORD = "must be within [-1e+09, 1e+09] so that 1 + d^2 and s_c (1 + d^2) stay finite in float64"


@pytest.mark.parametrize(
    ("section", "key", "value", "path"),
    [
        ("receiver", "start", [1e308, 1e308], "receiver.start.0"),
        ("receiver", "goal", [0.0, -2e9], "receiver.goal.1"),
        ("producer", "goal", [1e10, 0.0], "producer.goal.0"),
        (
            "towers",
            "positions",
            [[-5.0, -5.0], [50.0, 10.0], [20.0, 1e200]],
            "towers.positions.2.1",
        ),
    ],
)
def test_coordinates_bounded(section, key, value, path):
    data = _lqr()
    data[section][key] = value
    bad = next(v for v in np.ravel(value) if abs(v) > 1e9)
    assert _error(data).line() == f"{path}: {COORD}, got {bad:g}"


def test_bounds_of_theta_calibration_gain_weights():
    data = _mpc()
    data["receiver"]["disturbance"] = [[-1.0, 1.0], [-1e10, 1.0]]
    assert _error(data).line() == f"receiver.disturbance.1.0: {COORD}, got -1e+10"
    data = _lqr()
    data["towers"]["calibration"] = [1.0, 1e-101, 1.0]
    assert _error(data).line() == (
        "towers.calibration.1: must be within [1e-100, 1e+100] so that s_c / (1 + d^2) and "
        "s_c (1 + d^2) stay finite and non-zero in float64, got 1e-101"
    )
    data = _lqr()
    data["receiver"]["gain"] = -2e6
    assert _error(data).line() == (
        "receiver.gain: |K_r| must be at most 1e+06 so that Co = [B, AB, A^2 B, A^3 B] "
        "(entries up to K_r^3) stays meaningful in float64, got -2e+06"
    )
    data = _lqr()
    data["producer"]["R"] = [1.0, 1e101]
    assert _error(data).line() == (
        "producer.R.1: must be within [-1e+100, 1e+100] so that the cost stays finite in "
        "float64, got 1e+101"
    )


def test_derived_quantities_finite_at_the_bounds():
    """At the extreme corners allowed, 1 + d^2, s_c (1 + d^2), its square and s_c / (1 + d^2)
    are finite, non-zero float64 numbers, and the scenario writes as strict JSON."""
    data = _lqr()
    data["towers"] = {
        "positions": [[-1e9, -1e9], [1e9, -1e9], [-1e9, 1e9]],
        "calibration": [1e100, 1e-100, 1.0],
    }
    data["receiver"]["start"] = [1e9, 1e9]
    # Towers 1e9 apart resolve ~1e-5 at best: the default tolerance 0.005 is refused there.
    data.setdefault("run", {})["tolerance"] = 0.1
    scenario = _quiet(data)
    towers = np.array(scenario.towers.positions)
    s_c = np.array(scenario.towers.calibration)
    with np.errstate(all="raise"):
        d2 = np.sum((towers - np.array(scenario.receiver.start)) ** 2, axis=1)
        assert d2.max() == pytest.approx(8e18)
        big = s_c * (1.0 + d2)
        assert np.all(np.isfinite(big * big))
        small = s_c / (1.0 + d2)
        assert np.all(small > np.finfo(float).tiny)
    json.dumps(scenario.to_dict(), allow_nan=False)


# --- 5. nesting ----------------------------------------------------------------------------


def _deep_list(n: int):
    value = 1.0
    for _ in range(n):
        value = [value]
    return value


def test_deep_python_nesting_is_one_error():
    data = _lqr()
    data["receiver"]["start"] = _deep_list(5000)
    assert _error(data).line() == "receiver.start: arrays or tables nested more than 16 levels deep"
    data = _lqr()
    deep: dict = {}
    node = deep
    for _ in range(5000):
        node["a"] = {}
        node = node["a"]
    data["producer"] = deep
    assert _error(data).line() == "producer.a: arrays or tables nested more than 16 levels deep"


@pytest.mark.parametrize(
    ("replace", "expected"),
    [
        (
            ("start = [20.0, 30.0]", "start = " + "[" * 5000 + "1" + "]" * 5000),
            "receiver.start: invalid TOML: arrays or tables nested too deeply (line {line}; "
            "a scenario needs at most 16 levels)",
        ),
        (
            ("start = [20.0, 30.0]", "start = " + "{a=" * 5000 + "1" + "}" * 5000),
            "receiver.start: invalid TOML: arrays or tables nested too deeply (line {line}; "
            "a scenario needs at most 16 levels)",
        ),
        (
            ("[run]", "[run]\n[run." + ".".join(["a"] * 5000) + "]\nx = 1\n[producer.b]"),
            "run.a: arrays or tables nested more than 16 levels deep",
        ),
    ],
)
def test_deep_toml_nesting_is_one_line_exit_2(tmp_path, capsys, replace, expected):
    text = (SHIPPED_DIR / "paper-lqr.toml").read_text().replace(*replace)
    line = next((i for i, t in enumerate(text.splitlines(), 1) if t.startswith("start = ")), 0)
    path = tmp_path / "deep.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    assert capsys.readouterr().err == f"error: {path}: {expected.format(line=line)}\n"


# --- 6. quoting ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("toml_key", "shown"),
    [
        (r'"gain\nerror: forged"', r'"gain\nerror: forged"'),
        (r'"a\rb"', r'"a\rb"'),
        (r'"a\u0085b"', r'"a\u0085b"'),
        (r'"a\u2028b"', r'"a\u2028b"'),
        (r'"a\u001bb"', r'"a\u001bb"'),
        (r'"a\u202eb"', r'"a\u202eb"'),
    ],
)
def test_odd_keys_are_quoted_on_one_line(tmp_path, capsys, toml_key, shown):
    text = (
        (SHIPPED_DIR / "paper-lqr.toml")
        .read_text()
        .replace("[receiver]\n", f"[receiver]\n{toml_key} = 1\n")
    )
    path = tmp_path / "odd.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.endswith("\n")
    assert err.startswith(f"error: {path}: receiver.{shown}: unknown key {shown}")


def test_printable_keys_keep_their_python_quotes(tmp_path, capsys):
    path = tmp_path / "dotted.toml"
    path.write_text(
        (SHIPPED_DIR / "paper-lqr.toml")
        .read_text()
        .replace("[receiver]\n", '[receiver]\n"a.b" = 1\n')
    )
    assert main(["check", str(path)]) == 2
    assert capsys.readouterr().err == (
        f"error: {path}: receiver.\"a.b\": unknown key 'a.b'; did you mean 'law'?\n"
    )


def test_odd_values_and_names_are_quoted():
    data = _mpc(solver="da\nqp")
    assert _error(data).line() == (
        'producer.solver: unknown solver "da\\nqp", expected one of auto, riccati, daqp, '
        "osqp, cvxopt; did you mean 'daqp'?"
    )
    data = _lqr()
    data["name"] = "run\nerror: forged"
    assert _error(data).line() == (
        'name: must not contain control characters, got "run\\nerror: forged"'
    )
    data["name"] = "x" * 201
    assert _error(data).line() == "name: at most 200 characters, got 201"
    data = _lqr()
    data["receiver"]["gain"] = "0" * 1000
    assert _error(data).line() == f'receiver.gain: must be a number, not a string "{"0" * 60}..."'


def test_file_name_with_newline(tmp_path, capsys):
    path = tmp_path / "a\nerror: b.toml"
    path.write_text("[towers\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert err.startswith(f"error: {tmp_path!s}/a\\nerror: b.toml: invalid TOML")


def test_quote():
    assert quote('a"b\\c') == '"a\\"b\\\\c"'
    assert quote("tab\there") == '"tab\\there"'
    assert quote("\U0001f600") == '"\U0001f600"'  # printable: kept
    assert quote("\U000e0001") == '"\\U000e0001"'  # a format character: escaped
    assert ScenarioError("a\nb", "c\u2028d", "e\rf").line() == "e\\rf: a\\nb: c\\u2028d"


# --- 7. one symmetry rule --------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.0, 1e-16, 1e-14, 1e-13, 1e-12, 1e-10, 1e-6, 1e-2])
@pytest.mark.parametrize(("key", "n"), [("Q", 4), ("R", 2)])
def test_scenario_uses_the_producers_symmetry_rule(key, n, eps):
    W = np.eye(n)
    W[0, 1] = eps
    try:
        weight_matrix(W.tolist(), n, f"producer.{key}")
        rule = None
    except InputError as exc:
        rule = exc.line()
    data = _lqr()
    data["producer"][key] = W.tolist()
    try:
        scenario_from_dict(data)
        ours = None
    except ScenarioError as exc:
        ours = exc.line()
    assert ours == rule
    if eps >= 1e-6:
        assert ours is not None  # a plain typo in a weight is refused, never symmetrised


# --- 8. loading by name --------------------------------------------------------------------


def test_load_shipped_scenario_by_name_from_anywhere(tmp_path, monkeypatch):
    names = sorted(p[: -len(".toml")] for p in os.listdir(SHIPPED_DIR) if p.endswith(".toml"))
    assert list(shipped_scenarios()) == names
    expected = load_scenario(SHIPPED_DIR / "paper-mpc.toml").to_dict()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper-mpc").to_dict() == expected
    assert load_scenario("paper-mpc.toml").to_dict() == expected
    assert expected["name"] == "paper-mpc" and expected["producer"]["horizon"] == 10
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-mcp")
    assert info.value.line() == (
        f"paper-mcp: no such file, nor a shipped scenario (shipped: {', '.join(names)})"
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(tmp_path / "sub" / "paper-mpc.toml")
    assert info.value.line() == f"{tmp_path / 'sub' / 'paper-mpc.toml'}: no such file"


def test_a_local_file_wins_over_a_shipped_name(tmp_path, monkeypatch):
    data = _lqr()
    data["receiver"]["gain"] = 0.7
    (tmp_path / "paper-mpc.toml").write_text(dumps(data))
    monkeypatch.chdir(tmp_path)
    assert load_scenario("paper-mpc.toml").receiver.gain == 0.7


class _BytesPath:
    """An ``os.PathLike`` whose path is bytes (``Path`` refuses it)."""

    def __fspath__(self) -> bytes:
        return b"paper-lqr"


@pytest.mark.parametrize(
    ("argument", "what"),
    [
        (None, "None"),
        (5, "an integer 5"),
        (3.5, "a number 3.5"),
        (True, "a boolean true"),
        (b"paper-lqr", 'a Python "bytes"'),
        (["paper-lqr"], "an array of 1 item"),
    ],
)
def test_load_scenario_refuses_what_is_no_path_naming_the_argument(argument, what):
    # Issue 19: load_scenario(None) and load_scenario(5) raised TypeError from pathlib.
    with pytest.raises(InputError) as info:
        load_scenario(argument)
    assert not isinstance(info.value, ScenarioError)  # the argument, not a scenario field
    assert info.value.path == "path"
    assert info.value.message == (
        "expected a scenario file (str or os.PathLike), a shipped scenario's name or a "
        f"mapping of its tables, not {what}"
    )


def test_load_scenario_refuses_a_pathlike_of_bytes():
    with pytest.raises(InputError) as info:
        load_scenario(_BytesPath())
    assert info.value.path == "path"
    assert info.value.message.startswith("not a usable file name (")


def test_load_scenario_of_a_mapping_validates_its_tables():
    assert load_scenario(_lqr()).to_dict() == scenario_from_dict(_lqr()).to_dict()
    bad = _lqr()
    bad["receiver"]["gain"] = "0.3"
    with pytest.raises(ScenarioError) as info:
        load_scenario(bad)
    assert info.value.line() == 'receiver.gain: must be a number, not a string "0.3"'


def test_cli_check_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["check", "paper-lqr"]) == 0
    assert "ok" in capsys.readouterr().out


# --- 9. sweep files ------------------------------------------------------------------------


def test_sweep_file_is_named_as_such(capsys):
    path = SHIPPED_DIR / "sweeps" / "start-map.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.line() == f"{path}: this is a sweep file (use `illusion sweep`)"
    assert main(["check", str(path)]) == 2
    assert (
        capsys.readouterr().err == f"error: {path}: this is a sweep file (use `illusion sweep`)\n"
    )


def test_a_stray_grid_table_in_a_scenario_is_an_unknown_key():
    data = _lqr()
    data["grid"] = {}
    assert _error(data).line().startswith("grid: unknown key 'grid'")


# --- 10. immutability ------------------------------------------------------------------------


def test_validated_scenario_is_immutable():
    scenario = _quiet(_mpc())
    assert isinstance(scenario.towers.positions, tuple)
    assert isinstance(scenario.towers.positions[0], tuple)
    assert isinstance(scenario.receiver.disturbance[1], tuple)
    assert isinstance(scenario.producer.Q, tuple)
    with pytest.raises(TypeError):
        scenario.towers.positions[0][0] = 99.0
    with pytest.raises(AttributeError):
        scenario.receiver.start.append(1.0)
    with pytest.raises(ValueError):  # pydantic's frozen model: a ValidationError
        scenario.receiver.gain = 2.0
    data = scenario.to_dict()
    assert type(data["towers"]["positions"]) is list
    assert type(data["towers"]["positions"][0]) is list
    assert type(data["receiver"]["disturbance"][0]) is list
    assert data["towers"]["positions"] == [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]
    assert _quiet(data, warn=False) == scenario


def _write(data: dict, folder: Path | None = None) -> Path:
    import tempfile

    folder = folder or Path(tempfile.mkdtemp(prefix="scenario-edges-"))
    path = folder / "scenario.toml"
    path.write_text(dumps(data))
    return path


def test_with_changes_warns_only_about_what_changed():
    scenario = _quiet(_lqr())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        changed = scenario.with_changes({"producer.solver": "daqp"}, file="x.toml (--solver)")
    assert [w.message.line() for w in caught] == [
        f"x.toml (--solver): producer.solver: {SOLVER_WHY}"
    ]
    assert changed.producer.solver == "daqp" and scenario.producer.solver == "auto"
    mpc = _quiet(_mpc())
    assert _quiet_changes(mpc, {"producer.horizon": 20}).producer.horizon == 20
    with pytest.raises(ScenarioError) as info:
        mpc.with_changes({"producer.horizon": 10**9}, file="x.toml")
    assert info.value.line() == (
        "x.toml: producer.horizon: at most 1000 (each stage's C-OPT(k, N) costs O(N)), "
        "got 1000000000"
    )
    with pytest.raises(ScenarioError) as info:
        mpc.with_changes({"producer.horizn": 1})
    assert info.value.line() == "producer.horizn: not a field of a scenario"


def _quiet_changes(scenario, changes):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return scenario.with_changes(changes)
