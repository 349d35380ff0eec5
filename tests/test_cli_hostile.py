"""Hostile and careless command lines: for each, the exit code and the exact one line on stderr.

Every case runs ``main`` in this process (fast) and checks that stderr is exactly one line, the
expected one, with no traceback, and that nothing was written where nothing should be.
The expected lines are written out by hand here, from what each input is.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
from pathlib import Path

import pytest

from illusion.cli import main

from .conftest import SCENARIOS


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    """One short run (3 stages) of the paper's example, made once for the module."""
    folder = tmp_path_factory.mktemp("template")
    text = (SCENARIOS / "paper-lqr.toml").read_text().replace("max_stages = 1000", "max_stages = 3")
    (folder / "short.toml").write_text(text)
    assert main(["run", str(folder / "short.toml"), "--out", str(folder / "one"), "--quiet"]) == 0
    return folder


@pytest.fixture
def place(tmp_path, monkeypatch, short_run):
    """A working folder with a short scenario, a file, a run folder and a reproduce folder."""
    monkeypatch.chdir(tmp_path)
    shutil.copy(short_run / "short.toml", "short.toml")
    Path("runs").mkdir()
    shutil.copytree(short_run / "one", "runs/one")
    Path("afile").write_text("not a folder\n")
    paper = Path("paper")
    paper.mkdir()
    (paper / "summary.json").write_text('{"runs": {}, "paper": {}}\n')
    (paper / "sensor-model.png").write_bytes(b"reproduce's")
    (paper / "report.html").write_text("reproduce's report")
    shutil.copy("runs/one/run.json", paper / "run.json")
    Path("outside.png").write_bytes(b"\x89PNG\r\n\x1a\n secret")
    return tmp_path


def _summary(folder: str, doc: object) -> None:
    Path(folder).mkdir(parents=True, exist_ok=True)
    text = doc if isinstance(doc, str) else json.dumps(doc)
    (Path(folder) / "summary.json").write_text(text)


COMMANDS = (
    "'run', 'check', 'reproduce', 'plot', 'report', 'roc', 'reach', 'scenarios', 'summary', 'sweep'"
)

# (id, argv, setup or None, exit code, the one stderr line ({cwd} is the working folder))
CASES = [
    (
        "run without arguments",
        ["run"],
        None,
        2,
        "error: illusion run: the following arguments are required: scenario, --out "
        "(see `illusion run --help`)",
    ),
    (
        "unknown command",
        ["frobnicate"],
        None,
        2,
        f"error: illusion: argument COMMAND: invalid choice: 'frobnicate' (choose from {COMMANDS}) "
        "(see `illusion --help`)",
    ),
    (
        "unknown option",
        ["check", "short.toml", "--bogus"],
        None,
        2,
        "error: illusion: unrecognized arguments: --bogus (see `illusion --help`)",
    ),
    (
        "--out is a file",
        ["run", "short.toml", "--out", "afile"],
        None,
        2,
        "error: --out afile: is not a folder",
    ),
    (
        "--out below a file",
        ["run", "short.toml", "--out", "afile/sub"],
        None,
        2,
        "error: --out afile/sub: is not a folder ({cwd}/afile is a file)",
    ),
    (
        "reproduce --out is a file",
        ["reproduce", "--out", "afile"],
        None,
        2,
        "error: --out afile: is not a folder",
    ),
    (
        "sweep --out is a file",
        ["sweep", "short.toml", "--out", "afile", "--quiet"],
        None,
        2,
        None,  # sweep's own check (sweep.py), before the sweep file is read
    ),
    (
        "plot --out is a file",
        ["plot", "runs/one/run.json", "--out", "afile"],
        None,
        2,
        "error: --out afile: is not a folder",
    ),
    (
        "report --out below a file",
        ["report", "runs/one", "--out", "afile/r.html"],
        None,
        2,
        "error: --out afile/r.html: is not in a folder ({cwd}/afile is a file)",
    ),
    (
        "plot --formats not a format",
        ["plot", "runs/one", "--formats", "gif"],
        None,
        2,
        'error: --formats: expected some of png, svg, pdf, got "gif"',
    ),
    (
        "plot --formats with a newline",
        ["plot", "runs/one", "--formats", "png\nerror: forged"],
        None,
        2,
        'error: --formats: expected some of png, svg, pdf, got "png\\nerror: forged"',
    ),
    (
        "plot a run.json in a reproduce folder",
        ["plot", "paper/run.json", "--formats", "png"],
        None,
        2,
        "error: paper: would overwrite sensor-model.png, written by `illusion reproduce`; "
        "choose another --out, or add --force",
    ),
    (
        "reproduce into a run folder holding its report",
        ["reproduce", "--out", "runs/one"],
        lambda: Path("runs/one/report.html").write_text("the run's report"),
        2,
        "error: runs/one: would overwrite report.html, written by `illusion report`; "
        "choose another --out, or add --force",
    ),
    (
        "a scenario name with a newline",
        ["check", "no\nerror: forged.toml"],
        None,
        2,
        None,  # the scenario loader's message; checked for one line below
    ),
    (
        "summary.json naming ../outside",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"../outside": {"stages": 1}}}),
        2,
        'error: evil/summary.json: runs: run name "../outside" is not a plain file name '
        "(letters, digits, _ . + -)",
    ),
    (
        "summary.json naming an absolute path",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"/etc/passwd": {}}}),
        2,
        'error: evil/summary.json: runs: run name "/etc/passwd" is not a plain file name '
        "(letters, digits, _ . + -)",
    ),
    (
        "summary.json naming a newline",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"a\nerror: forged": {}}}),
        2,
        'error: evil/summary.json: runs: run name "a\\nerror: forged" is not a plain file name '
        "(letters, digits, _ . + -)",
    ),
    (
        "summary.json with a run that is not a table",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"x": 5}}),
        2,
        "error: evil/summary.json: runs.x: expected a table (a run's summary)",
    ),
    (
        "summary.json with stages a string (before: exit 0)",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"x": {"stages": "31"}}}),
        2,
        'error: evil/summary.json: runs.x.stages: expected a whole number >= 0, got "31"',
    ),
    (
        "summary.json with an infinite error (before: exit 0)",
        ["report", "evil"],
        lambda: _summary("evil", '{"runs": {"x": {"producer_goal_error": Infinity}}}'),
        2,
        "error: evil/summary.json: runs.x.producer_goal_error: expected a finite number, "
        "got Infinity",
    ),
    (
        "summary.json with no runs (before: exit 0)",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {}, "paper": {}}),
        2,
        "error: evil/summary.json: runs: is empty: a summary of `illusion reproduce` lists runs",
    ),
    (
        "summary.json with a run without files (before: exit 0)",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"ghost": {"stages": 31}}}),
        2,
        "error: evil/summary.json: runs.ghost: has none of its files in the folder "
        "(ghost.run.json, ghost.png, ghost-scene.png)",
    ),
    (
        "run --out empty (before: exit 0, run.json in the working folder)",
        ["run", "short.toml", "--out", ""],
        None,
        2,
        "error: --out: is empty; name a folder (--out . for the current one)",
    ),
    (
        "plot --out empty (before: the run's folder)",
        ["plot", "runs/one/run.json", "--out", "", "--formats", "png"],
        None,
        2,
        "error: --out: is empty; name a folder (--out . for the current one)",
    ),
    (
        "report --out empty (before: beside the run)",
        ["report", "runs/one/run.json", "--out", ""],
        None,
        2,
        "error: --out: is empty; name a folder (--out . for the current one)",
    ),
    (
        "reproduce --out empty",
        ["reproduce", "--out", " "],
        None,
        2,
        "error: --out: is empty; name a folder (--out . for the current one)",
    ),
    (
        "sweep --out empty (before: a 10,000-case sweep into the working folder)",
        ["sweep", "short.toml", "--out", "", "--quiet"],
        None,
        2,
        "error: --out: is empty; name a folder (--out . for the current one)",
    ),
    (
        "summary.json with paper not a table",
        ["report", "evil"],
        lambda: _summary("evil", {"runs": {"x": {}}, "paper": [1]}),
        2,
        "error: evil/summary.json: paper: expected a table of the paper's numbers per run",
    ),
    (
        "summary.json nested 100000 deep",
        ["report", "evil"],
        lambda: _summary("evil", "[" * 100_000 + "]" * 100_000),
        2,
        "error: evil/summary.json: invalid JSON (nested too deeply)",
    ),
    (
        "summary.json not UTF-8",
        ["report", "evil"],
        lambda: (Path("evil").mkdir(), Path("evil/summary.json").write_bytes(b"\xff\xfe{")),
        2,
        "error: evil/summary.json: cannot read the file (UnicodeDecodeError)",
    ),
    (
        "run.json nested 100000 deep",
        ["report", "deep.json"],
        lambda: Path("deep.json").write_text("[" * 100_000 + "]" * 100_000),
        2,
        None,  # Run.load's message (run.py); checked for one line below
    ),
    (
        "run.json that is a list",
        ["plot", "list.json"],
        lambda: Path("list.json").write_text("[1, 2]"),
        2,
        "error: list.json: not a run.json: no 'trajectory' (write one with `illusion run`)",
    ),
]


@pytest.mark.parametrize(
    ("argv", "setup", "code", "line"),
    [c[1:] for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_hostile_command_line(place, capsys, argv, setup, code, line):
    if setup is not None:
        setup()
    capsys.readouterr()
    before = {p: p.stat().st_mtime_ns for p in place.rglob("*") if p.is_file()}
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    if line is None:
        assert err.startswith("error: ") and "\nerror" not in err[:-1]
    else:
        assert err == line.format(cwd=os.getcwd()) + "\n"
    # Bad input or usage: nothing was written or replaced.
    after = {p: p.stat().st_mtime_ns for p in place.rglob("*") if p.is_file()}
    assert after == before


def test_the_outside_file_is_never_embedded(place, capsys):
    """Before: `report` embedded outside.png (2 images) for the run name ../outside."""
    _summary("evil", {"runs": {"../outside": {"stages": 1}}})
    assert main(["report", "evil"]) == 2
    assert not Path("evil/report.html").exists()
    # A symlink inside the folder that points out of it is not followed either.
    _summary("evil", {"runs": {"link": {"stages": 1}}})
    Path("evil/link.png").symlink_to(place / "outside.png")
    Path("evil/link-scene.png").symlink_to(place / "outside.png")
    # A run the summary lists has its run.json, from which the figures are drawn instead.
    shutil.copy("runs/one/run.json", "evil/link.run.json")
    assert main(["report", "evil"]) == 0
    text = Path("evil/report.html").read_text()
    secret = base64.b64encode(Path("outside.png").read_bytes()).decode()
    assert secret not in text and "<p>1 stage, ended: -.</p>" in text
