"""The CLI's outputs and its error boundary: file sets, names that never collide, one line per
failure (exit 2 before running, 1 while running, 130 on Ctrl-C), help and progress."""

from __future__ import annotations

import errno
import importlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import illusion
from illusion import load_scenario, simulate
from illusion.cli import main, parser
from illusion.errors import NumericalError
from illusion.io import STAGING_PREFIX, FileSet, atomic_open, write_json

from .conftest import SCENARIOS

#: The module (the package's attribute ``illusion.simulate`` is the function).
SIMULATE = importlib.import_module("illusion.loop")


@pytest.fixture(scope="module")
def short(tmp_path_factory) -> Path:
    """The paper's example cut to 3 stages (a run of it takes a fraction of a second)."""
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    text = (SCENARIOS / "paper-lqr.toml").read_text().replace("max_stages = 1000", "max_stages = 3")
    path.write_text(text)
    return path


def _no_simulation(*args, **kwargs):
    raise AssertionError("the simulation ran before the output was checked")


# ---------------------------------------------------------------------------------------------
# Outputs checked before the simulation runs (exit 2)


def test_unwritable_out_is_usage_found_before_running(short, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(SIMULATE, "simulate", _no_simulation)

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)
    out = tmp_path / "ro" / "new"
    assert main(["run", str(short), "--out", str(out)]) == 2
    expected = f"error: --out {out}: cannot write in {tmp_path} (its parent): Permission denied\n"
    assert capsys.readouterr().err == expected
    assert not (tmp_path / "ro").exists()  # nothing created


# ---------------------------------------------------------------------------------------------
# A run's files are one set


def test_a_run_replaces_an_older_run_as_a_whole(short, tmp_path, capsys):
    """Before: an older --animate run's trajectory.gif/.mp4 stayed beside the new run.json."""
    out = tmp_path / "out"
    assert main(["run", str(short), "--out", str(out), "--animate", "--quiet"]) == 0
    assert (out / "trajectory.gif").exists()
    assert main(["plot", str(out), "--formats", "png", "--quiet"]) == 0
    assert main(["report", str(out)]) == 0
    assert (out / "scene.png").exists() and (out / "report.html").exists()
    (out / "mine.txt").write_text("the user's own file")
    capsys.readouterr()
    assert main(["run", str(SCENARIOS / "paper-lqr.toml"), "--out", str(out), "--quiet"]) == 0
    # Only the new run's files, and what no command of ours wrote.
    names = sorted(p.name for p in out.iterdir())
    assert names == ["mine.txt", "run.json", "trajectory.csv", "trajectory.png"]
    assert json.loads((out / "run.json").read_text())["stages"] == 31
    printed = capsys.readouterr().out.splitlines()
    assert printed[-1] == f"wrote {out}/: trajectory.csv, trajectory.png, run.json"


def test_a_full_disk_is_exit_1_and_keeps_the_older_set(short, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    assert main(["run", str(short), "--out", str(out), "--quiet"]) == 0
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    real_fdopen = os.fdopen

    def full(fd, mode="r", **kwargs):  # every atomic write goes to a disk that is full
        os.close(fd)
        return real_fdopen(os.open("/dev/full", os.O_WRONLY), mode, **kwargs)

    monkeypatch.setattr(os, "fdopen", full)
    capsys.readouterr()
    assert main(["run", str(SCENARIOS / "paper-lqr.toml"), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err == f"error: {out}/run.json: No space left on device\n"
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old  # untouched, no staging left


def test_a_file_set_commits_the_marker_last_and_removes_stale_members(tmp_path):
    folder = tmp_path / "set"
    with FileSet(folder, members=("a", "b", "m"), marker="m") as files:
        for name in ("a", "b", "m"):
            (files.stage / name).write_text("old")
    order = []
    real_replace = os.replace

    def spy(src, dst):
        order.append(Path(dst).name)
        real_replace(src, dst)

    os.replace = spy
    try:
        with FileSet(folder, members=("a", "b", "m"), marker="m") as files:
            (files.stage / "m").write_text("new")
            (files.stage / "a").write_text("new")
            assert (folder / "m").read_text() == "old"  # nothing changes before the commit
    finally:
        os.replace = real_replace
    assert order == ["a", "m"]
    assert sorted(p.name for p in folder.iterdir()) == ["a", "m"]
    with pytest.raises(RuntimeError), FileSet(folder, members=("a", "m"), marker="m") as files:
        (files.stage / "m").write_text("broken")
        raise RuntimeError
    assert (folder / "m").read_text() == "new" and len(list(folder.iterdir())) == 2


def _killed_writer(tmp_path: Path, code: str) -> None:
    """Run ``code`` in a process, wait until it says ready, and kill it (SIGKILL)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=tmp_path, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "ready"
    proc.kill()
    proc.wait()


def test_temporaries_of_killed_runs_are_cleaned(tmp_path):
    """Before: a killed write left .run.json.XXXX.tmp for ever (1 file after the next write)."""
    out = tmp_path / "out"
    _killed_writer(
        tmp_path,
        "from illusion.io import atomic_open\nimport time\n"
        "with atomic_open('out/run.json') as h:\n    h.write('x'); print('ready', flush=True)"
        "; time.sleep(60)",
    )
    (left,) = out.iterdir()
    assert left.name.startswith(".run.json.") and left.name.endswith(".tmp")
    write_json(out / "run.json", {})
    assert [p.name for p in out.iterdir()] == ["run.json"]
    _killed_writer(
        tmp_path,
        "from illusion.io import FileSet\nimport time\n"
        "with FileSet('out') as f:\n    (f.stage / 'run.json').write_text('x')"
        "; print('ready', flush=True); time.sleep(60)",
    )
    (left,) = [p for p in out.iterdir() if p.name != "run.json"]
    assert left.name.startswith(STAGING_PREFIX) and (left / "run.json").exists()
    # A live writer's temporary file is not touched (this process is alive).
    with atomic_open(out / "other.json") as handle:
        handle.write("{}")
        mine = [p for p in out.iterdir() if p.name.startswith(".other.json.")]
        with FileSet(out):
            pass
        assert len(mine) == 1 and mine[0].exists()
    assert sorted(p.name for p in out.iterdir()) == ["other.json", "run.json"]
    assert json.loads((out / "run.json").read_text()) == {}


# ---------------------------------------------------------------------------------------------
# plot and report never overwrite reproduce's files


@pytest.fixture
def reproduce_like(short, tmp_path) -> Path:
    """A reproduce folder (summary.json, sensor-model.png, report.html) holding a NAME.run.json."""
    folder = tmp_path / "paper"
    folder.mkdir()
    write_json(folder / "paper-lqr.run.json", simulate(load_scenario(short)).to_json())
    write_json(folder / "summary.json", {"runs": {}, "paper": {}})
    (folder / "sensor-model.png").write_bytes(b"reproduce's figure")
    (folder / "report.html").write_text("reproduce's report")
    return folder


def test_plot_and_report_of_a_reproduce_run_write_names_of_their_own(reproduce_like, capsys):
    """Before: both replaced reproduce's sensor-model.png and report.html (exit 0, silently)."""
    folder = reproduce_like
    run = folder / "paper-lqr.run.json"
    assert main(["plot", str(run), "--formats", "png", "--quiet"]) == 0
    assert main(["report", str(run)]) == 0
    assert (folder / "sensor-model.png").read_bytes() == b"reproduce's figure"
    assert (folder / "report.html").read_text() == "reproduce's report"
    stems = ("trajectory", "scene", "signals", "sensor-model")
    expected = {f"paper-lqr.{s}.png" for s in stems} | {"paper-lqr.report.html"}
    assert expected <= {p.name for p in folder.iterdir()}
    out = capsys.readouterr().out.splitlines()
    assert out == [
        f"wrote {folder}/: " + ", ".join(sorted(f"paper-lqr.{s}.png" for s in stems)),
        f"wrote {folder}/paper-lqr.report.html",
    ]


def test_force_overwrites_another_commands_file(reproduce_like, capsys):
    folder = reproduce_like
    (folder / "run.json").write_bytes((folder / "paper-lqr.run.json").read_bytes())
    assert main(["plot", str(folder / "run.json"), "--formats", "png", "--quiet"]) == 2
    assert "would overwrite sensor-model.png" in capsys.readouterr().err
    assert not (folder / "scene.png").exists()  # refused before writing anything
    assert main(["plot", str(folder / "run.json"), "--formats", "png", "--force"]) == 0
    assert (folder / "sensor-model.png").read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------------------------------------
# What goes wrong while running: exit 1, one line


class _Lost:
    """A run whose outcome is ``numerical`` (precision lost), around a real run."""

    def __init__(self, run) -> None:
        self._run = run
        self.outcome = "numerical"
        self.reason = "the trilateration lost 9 digits"

    def __getattr__(self, name):
        return getattr(self._run, name)

    def __repr__(self) -> str:
        return repr(self._run)


@pytest.mark.parametrize(
    ("failure", "code", "line"),
    [
        (
            "numerical outcome",
            1,
            "error: paper-lqr: the trilateration lost 9 digits",
        ),
        (
            NumericalError("DARE: no stabilising solution"),
            1,
            "error: DARE: no stabilising solution",
        ),
        (
            TypeError("bad\nforged"),
            1,
            "error: internal error: TypeError: bad\\nforged (rerun with "
            "ILLUSION_TRACEBACK=1 for the traceback, and please report it)",
        ),
        (KeyboardInterrupt(), 130, "interrupted"),
        (MemoryError(), 1, "error: out of memory"),
    ],
    ids=["numerical", "NumericalError", "internal", "ctrl-c", "memory"],
)
def test_failures_while_running_are_one_line(
    short, tmp_path, capsys, monkeypatch, failure, code, line
):
    real = SIMULATE.simulate

    def failing(scenario, **kwargs):
        if failure == "numerical outcome":
            return _Lost(real(scenario, **kwargs))
        raise failure

    monkeypatch.setattr(SIMULATE, "simulate", failing)
    assert main(["run", str(short), "--out", str(tmp_path / "o"), "--quiet"]) == code
    err = capsys.readouterr().err
    assert err == line + "\n"


def test_ctrl_c_answers_at_once(short, tmp_path):
    """A real SIGINT: exit 130 within seconds, one line. Before: a 69-line traceback, -SIGINT."""
    code = (
        # A terminal's Ctrl-C: SIGINT at its default, whatever this test process inherited
        # (a process started with SIGINT ignored passes that on, and Python keeps it ignored).
        "import signal, sys, time\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "from illusion.cli import main\n"
        "def slow(*a, **k):\n    print('ready', file=sys.stderr, flush=True); time.sleep(60)\n"
        "import illusion.loop\nillusion.loop.simulate = slow\n"
        f"sys.exit(main(['run', {str(short)!r}, '--out', 'o', '--quiet']))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=tmp_path, stderr=subprocess.PIPE, text=True
    )
    assert proc.stderr.readline() == "ready\n"
    start = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        exit_code = proc.wait(timeout=30)
    finally:
        proc.kill()
    rest = proc.stderr.read()
    assert (exit_code, rest) == (130, "interrupted\n")
    assert time.monotonic() - start < 10


# ---------------------------------------------------------------------------------------------
# Help, version, progress, warnings


def test_version_and_bare_help(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out == f"illusion {illusion.__version__}\n"
    assert main([]) == 0
    text = capsys.readouterr().out
    for command in ("run", "check", "reproduce", "plot", "report", "sweep"):
        assert re.search(rf"^    {command}\b", text, flags=re.M), command
    assert "examples:" in text and "illusion run scenarios/paper-lqr.toml --out out/lqr" in text


def _subparsers():
    p = parser()
    (sub,) = [a for a in p._actions if a.__class__.__name__ == "_SubParsersAction"]
    return p, sub.choices


def test_every_argument_has_help_and_its_default_and_no_markup(capsys):
    top, commands = _subparsers()
    markup = re.compile(r"``|:(class|func|mod|meth|data|attr):`")
    for name, sub in [("illusion", top), *commands.items()]:
        text = sub.format_help()
        assert not markup.search(text), (name, markup.search(text).group(0))
        for action in sub._actions:
            if action.dest in ("help", "version", "command"):
                continue
            assert action.help, (name, action.dest)
            default = action.default
            if action.option_strings and default not in (None, False, (), []):
                line = " ".join(text.split())
                assert str(default) in line, (name, action.dest, default)


def test_progress_lines_unless_quiet(short, tmp_path, capsys, monkeypatch):
    import illusion.reproduce
    from illusion.viz import plots

    run = simulate(load_scenario(short))

    def one_run(names=None, on_run=None):
        on_run(1, "paper-lqr")
        return {"paper-lqr": run}

    monkeypatch.setattr(illusion.reproduce, "reproduce_runs", one_run)

    def stand_in(fig, stem, formats=("png",), **kwargs):  # drawing is test_plots' business
        paths = [Path(f"{stem}.{fmt}") for fmt in formats]
        for path in paths:
            path.write_bytes(b"\x89PNG\r\n\x1a\n")
        return paths

    monkeypatch.setattr(plots, "save_all", stand_in)
    assert main(["reproduce", "--out", str(tmp_path / "p")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["[1/4] paper-lqr: running", "[1/1] paper-lqr: figures", "report.html"]
    write_json(tmp_path / "r" / "run.json", run.to_json())
    assert main(["plot", str(tmp_path / "r"), "--formats", "png"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == ["[1/4] trajectory", "[2/4] scene", "[3/4] signals", "[4/4] sensor-model"]
    assert main(["reproduce", "--out", str(tmp_path / "q"), "--quiet"]) == 0
    assert main(["plot", str(tmp_path / "r"), "--formats", "png", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_scenario_warnings_are_one_line_each(short, tmp_path, capsys):
    text = short.read_text().replace("[run]", "horizon = 5\nsolver = 'daqp'\n\n[run]")
    path = tmp_path / "warn.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2
    assert all(re.fullmatch(rf"warning: {re.escape(str(path))}: producer\.\w+: .+", e) for e in err)
    assert [e.split(": ")[2] for e in err] == ["producer.horizon", "producer.solver"]
