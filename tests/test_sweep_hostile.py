"""Hostile and careless input to ``illusion sweep``: a table of inputs, each ending in its exit
code and one line on stderr (no traceback), refused before any case runs; damaged or
hand-edited output folders named to the line; the lock taken before anything is written."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest

from illusion import errors
from illusion.cli import main
from illusion.errors import InputError, ScenarioError, UsageError
from illusion.sweeps.command import load_sweep, run_sweep
from illusion.sweeps.executors import max_workers
from illusion.sweeps.spec import MAX_CASES
from illusion.sweeps.store import DamagedOutputError, ResultsFile

from .conftest import PAPER_LQR
from .test_sweep import write_sweep
from .tomlwrite import dumps

GRID = {"grid": {"receiver.gain": [0.2, 0.3, 0.4]}}
START = {"low": [-20.0, -20.0], "high": [60.0, 60.0]}


#: Four fields that a grid may vary together.
FOUR = ("receiver.gain", "receiver.start.0", "receiver.start.1", "receiver.goal.0")


def _closed_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: (id, sweep file content, extra arguments, exit code, the one line's start after "error: ").
#: ``{file}`` in the expected line is the sweep file.
HOSTILE = [
    ("scheduler-bogus", GRID, ["--scheduler", "bogus"], 2, "--scheduler: expected 'local' or"),
    ("scheduler-no-host", GRID, ["--scheduler", "tcp://"], 2, "--scheduler: no host"),
    ("scheduler-no-port", GRID, ["--scheduler", "tcp://127.0.0.1"], 2, "--scheduler: no host"),
    (
        "scheduler-bad-port",
        GRID,
        ["--scheduler", "tcp://127.0.0.1:99999"],
        2,
        "--scheduler: the port must be 1..65535",
    ),
    (
        "scheduler-port-text",
        GRID,
        ["--scheduler", "tcp://localhost:http"],
        2,
        "--scheduler: the port must be 1..65535",
    ),
    (
        "scheduler-newline",
        GRID,
        ["--scheduler", "tcp://a\nerror: forged:1"],
        2,
        "--scheduler: no host",
    ),
    ("workers-zero", GRID, ["--workers", "0"], 2, "--workers: must be at least 1, got 0"),
    ("workers-negative", GRID, ["--workers", "-3"], 2, "--workers: must be at least 1, got -3"),
    (
        "workers-too-many",
        GRID,
        ["--workers", "100000"],
        2,
        f"--workers: at most {max_workers()} on this machine",
    ),
    ("batch-zero", GRID, ["--batch-size", "0"], 2, "--batch-size: must be at least 1"),
    (
        "n-too-big",
        {"seed": 1, "random": {"n": 10**12, "receiver.start": START}},
        [],
        2,
        f"{{file}}: random.n: 1,000,000,000,000 draws: at most {MAX_CASES:,} cases",
    ),
    (
        "grid-too-big",
        {"grid": {path: [float(v) for v in range(100)] for path in FOUR}},
        [],
        2,
        "{file}: grid: 100 x 100 x 100 x 100 = 100,000,000 grid points: at most",
    ),
    (
        "grid-times-n-too-big",
        {
            "seed": 1,
            "grid": {"receiver.gain": [0.1 + k / 1000 for k in range(500)]},
            "random": {"n": 100_000, "receiver.start": START},
        },
        [],
        2,
        "{file}: random.n: 500 grid points x 100,000 draws = 50,000,000: at most",
    ),
    (
        "bounds-overflow",
        {
            "seed": 1,
            "random": {"n": 3, "receiver.start": {"low": [-1e308, 0.0], "high": [1e308, 1.0]}},
        },
        [],
        2,
        "{file}: random.receiver.start: high[0] - low[0] overflows",
    ),
    (
        "scenario-table-in-sweep",
        {**GRID, "receiver": {"gain": 0.3}},
        [],
        2,
        "{file}: receiver: [receiver] is a table of a scenario file, not of a sweep file",
    ),
    (
        "newline-in-key",
        '[grid]\n"receiver.gain\\nerror: forged" = [0.3]\n',
        [],
        2,
        "{file}: 'grid.receiver.gain\\nerror: forged': unknown scenario field",
    ),
    (
        "newline-in-name",
        'name = "a\\nerror: forged"\n[grid]\n"receiver.gain" = [0.3]\n',
        [],
        2,
        "{file}: name: must be one line of printable text, got 'a\\nerror: forged'",
    ),
    (
        "seed-bool",
        {"seed": True, "random": {"n": 2, "receiver.start": START}},
        [],
        2,
        "{file}: seed:",
    ),
    ("radius-text", {**GRID, "goal_radius": "0.01"}, [], 2, "{file}: goal_radius: must be a"),
    ("radius-nan", {**GRID, "goal_radius": float("nan")}, [], 2, "{file}: goal_radius: must be a"),
]


@pytest.mark.parametrize(
    ("sweep", "argv", "code", "line"), [h[1:] for h in HOSTILE], ids=[h[0] for h in HOSTILE]
)
def test_hostile_sweep_input(tmp_path, capsys, sweep, argv, code, line):
    if isinstance(sweep, str):  # TOML text, for what the test's TOML writer does not escape
        file = write_sweep(tmp_path, {})
        file.write_text(file.read_text() + sweep)
    else:
        file = write_sweep(tmp_path, sweep)
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--quiet", *argv]) == code
    captured = capsys.readouterr()
    assert captured.err.startswith("error: " + line.format(file=file)), captured.err
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert captured.out == ""
    assert not out.exists(), "refused before anything was written"


def test_a_scenario_file_given_to_sweep_says_so(tmp_path, capsys):
    scenario = tmp_path / "paper-lqr.toml"
    scenario.write_text(dumps(PAPER_LQR))
    assert main(["sweep", str(scenario), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {scenario}: this is a scenario file (use `illusion run`)")
    assert err.count("\n") == 1 and "did you mean" not in err


def test_deep_nesting_is_one_line(tmp_path, capsys):
    file = tmp_path / "deep.toml"
    file.write_text('scenario = "base.toml"\n[grid]\n"receiver.gain" = ' + "[" * 5000 + "]" * 5000)
    (tmp_path / "base.toml").write_text(dumps(PAPER_LQR))
    assert main(["sweep", str(file), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: ") and err.count("\n") == 1


def test_an_unreachable_scheduler_is_refused_fast(tmp_path, capsys):
    file = write_sweep(tmp_path, GRID)
    address = f"tcp://127.0.0.1:{_closed_port()}"
    start = time.monotonic()
    argv = ["sweep", str(file), "--out", str(tmp_path / "out"), "--scheduler", address, "--quiet"]
    assert main(argv) == 2
    seconds = time.monotonic() - start
    err = capsys.readouterr().err
    assert err.startswith(f"error: --scheduler: cannot reach the Dask scheduler at '{address}'")
    assert err.count("\n") == 1
    assert seconds < 20, seconds  # the connect timeout is 5 s
    assert not (tmp_path / "out" / "results.csv").exists() or (
        (tmp_path / "out" / "results.csv").read_text().count("\n") == 1  # the header, no case
    )


def test_out_that_is_a_file_or_cannot_be_made(tmp_path, capsys):
    file = write_sweep(tmp_path, GRID)
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder")
    for out, message in (
        (blocker, "is a file, not a folder"),
        (blocker / "sub", "cannot create the folder: Not a directory"),
    ):
        assert main(["sweep", str(file), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err == f"error: --out {out}: {message}\n"  # as `illusion run` words it
    assert blocker.read_text() == "not a folder"


# -- a folder read back: rows checked against the case ids ------------------------------------


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished sweep of 3 gains x 4 draws (12 cases), in-process: (file, folder, text)."""
    folder = tmp_path_factory.mktemp("finished")
    sweep = {"seed": 2, **GRID, "random": {"n": 4, "receiver.start": START}}
    file = write_sweep(folder, sweep)
    run_sweep(load_sweep(file), folder / "out", workers=1, plots=False)
    return file, folder / "out", (folder / "out" / "results.csv").read_text()


def _copy(finished, tmp_path: Path, edit) -> Path:
    """A copy of the finished folder whose results.csv lines are passed through ``edit``."""
    _, source, text = finished
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_bytes((source / "sweep.json").read_bytes())
    lines = text.splitlines(keepends=True)
    (out / "results.csv").write_bytes(edit(lines))
    return out


def _cell(line: str, k: int, value: str) -> str:
    cells = line.rstrip("\n").split(",")
    cells[k] = value
    return ",".join(cells) + "\n"


def _join(lines) -> bytes:
    return "".join(lines).encode()


EDITS = [
    (
        "varied-cell-changed",
        lambda ls: _join([ls[0], ls[1], _cell(ls[2], 1, "0.9"), *ls[3:]]),
        3,
        "case 1: receiver.gain is '0.9' but the sweep gives '0.2'",
    ),
    (
        "start-cell-changed",
        lambda ls: _join([*ls[:5], _cell(ls[5], 2, "1.5"), *ls[6:]]),
        6,
        "case 4: receiver.start.0 is '1.5' but the sweep gives",
    ),
    (
        "case-id-changed",  # the row of case 0 relabelled as case 5: its cells are case 0's
        lambda ls: _join([ls[0], _cell(ls[1], 0, "5"), *ls[2:6], *ls[7:]]),
        2,
        "case 5: receiver.gain is '0.2' but the sweep gives '0.3'",
    ),
    ("duplicate-row", lambda ls: _join([*ls, ls[3]]), 14, "case 2 appears twice"),
    ("case-out-of-range", lambda ls: _join([*ls, _cell(ls[3], 0, "12")]), 14, "not a row"),
    ("case-zero-padded", lambda ls: _join([*ls[:3], _cell(ls[3], 0, "02"), *ls[4:]]), 4, "row"),
    ("garbage-row", lambda ls: _join([*ls[:4], "hello\n", *ls[4:]]), 5, "not a row"),
    (
        "stages-text",
        lambda ls: _join([*ls[:2], _cell(ls[2], 4, "many"), *ls[3:]]),
        3,
        "case 1: stages is 'many', not a count",
    ),
    (
        "flag-text",
        lambda ls: _join([*ls[:2], _cell(ls[2], 5, "yes"), *ls[3:]]),
        3,
        "case 1: terminated is 'yes'",
    ),
    (
        "error-text",
        lambda ls: _join([*ls[:2], _cell(ls[2], 7, "x1"), *ls[3:]]),
        3,
        "case 1: producer_goal_error is 'x1', not a number",
    ),
    (
        "outcome-text",
        lambda ls: _join([*ls[:2], _cell(ls[2], 10, "won"), *ls[3:]]),
        3,
        "case 1: outcome is 'won'",
    ),
    ("not-utf8", lambda ls: _join(ls[:3]) + b"\xff\xfe,\n", 4, "not a row"),
    (
        "header-edited",
        lambda ls: _join([ls[0].replace("stages", "Stages"), *ls[1:]]),
        1,
        "the header is not this sweep's columns",
    ),
]


@pytest.mark.parametrize(
    ("edit", "lineno", "message"), [e[1:] for e in EDITS], ids=[e[0] for e in EDITS]
)
def test_damaged_rows_are_named_to_the_line(finished, tmp_path, capsys, edit, lineno, message):
    file, _, _ = finished
    out = _copy(finished, tmp_path, edit)
    before = (out / "results.csv").read_bytes()
    with pytest.raises(DamagedOutputError, match=message) as info:
        ResultsFile(out, load_sweep(file)).open()
    assert info.value.file == str(out / "results.csv") and info.value.path == f"line {lineno}"
    assert main(["sweep", str(file), "--out", str(out), "--quiet", "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out / 'results.csv'}: line {lineno}: ")
    assert message in err and err.count("\n") == 1
    assert (out / "results.csv").read_bytes() == before  # nothing rewritten or re-run


def test_deleting_the_damaged_line_reruns_its_case(finished, tmp_path):
    file, _, text = finished
    out = _copy(
        finished, tmp_path, lambda ls: _join([ls[0], ls[1], _cell(ls[2], 1, "0.9"), *ls[3:]])
    )
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    (out / "results.csv").write_text("".join([*lines[:2], *lines[3:]]))  # as the message says
    done = run_sweep(load_sweep(file), out, workers=1, plots=False)
    assert done.ran == 1
    assert sorted((out / "results.csv").read_text().splitlines()) == sorted(text.splitlines())


def test_damaged_sweep_json_is_one_line(finished, tmp_path, capsys):
    file, _, _ = finished
    out = _copy(finished, tmp_path, _join)
    (out / "sweep.json").write_text("{ not json")
    assert main(["sweep", str(file), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out / 'sweep.json'}: unreadable or not a sweep.json")
    assert err.count("\n") == 1


def test_the_lock_is_taken_before_sweep_json_is_written(tmp_path, capsys):
    """A second command on a folder being started must not touch sweep.json: with the lock
    held, a sweep of another definition is refused without writing anything."""
    first = write_sweep(tmp_path, GRID, name="first")
    other = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.5]}}, name="other")
    out = tmp_path / "out"
    with ResultsFile(out, load_sweep(first)):
        meta = (out / "sweep.json").read_bytes()
        (out / "sweep.json").unlink()  # as if the first command had not written it yet
        assert main(["sweep", str(other), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "another illusion sweep is writing to this folder" in err
        assert not (out / "sweep.json").exists()  # before the fix: the other's definition
        (out / "sweep.json").write_bytes(meta)
    assert json.loads(meta)["digest"] == load_sweep(first).digest


def test_each_refusal_is_of_its_kind(finished, tmp_path):
    """A flag or a folder this sweep cannot use is a UsageError naming the flag (or the
    folder); a damaged file read back is an InputError of that file, its path the line; only a
    field of the sweep file itself is a ScenarioError."""
    file, _, _ = finished
    sweep = load_sweep(file)
    with pytest.raises(UsageError) as info:
        run_sweep(sweep, tmp_path / "new", workers=0)
    assert info.value.line() == "--workers: must be at least 1, got 0"
    assert info.value.option == "--workers" and not (tmp_path / "new").exists()
    out = _copy(finished, tmp_path, lambda ls: _join([*ls[:2], _cell(ls[2], 6, "many"), *ls[3:]]))
    with pytest.raises(InputError) as damaged:
        ResultsFile(out, sweep).open()
    assert type(damaged.value) is DamagedOutputError is errors.DamagedOutputError
    assert (damaged.value.file, damaged.value.path) == (str(out / "results.csv"), "line 3")
    assert not isinstance(damaged.value, ScenarioError | UsageError)
    with ResultsFile(tmp_path / "held", sweep), pytest.raises(UsageError) as held:
        ResultsFile(tmp_path / "held", sweep).open()
    assert held.value.line() == (
        f"{tmp_path / 'held'}: another illusion sweep is writing to this folder; wait for it or "
        "stop it"
    )
    assert not isinstance(held.value, InputError)
    other = load_sweep(write_sweep(tmp_path / "other", {"grid": {"receiver.gain": [0.5]}}))
    with pytest.raises(UsageError, match="the sweep definition changed") as changed:
        ResultsFile(tmp_path / "held", other).open()
    meta = tmp_path / "held" / "sweep.json"
    assert changed.value.line().startswith(f"{meta}: seed: the sweep definition changed")
    bad = write_sweep(tmp_path / "bad", {"grid": {"receiver.gain": [0.5]}, "seed": -1})
    with pytest.raises(ScenarioError) as field:
        load_sweep(bad)
    assert (field.value.path, field.value.file) == ("seed", str(bad))
