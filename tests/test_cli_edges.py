"""The CLI's edges: which warnings reach the user, matplotlib's folders, --out as a folder.

Before: a library's RuntimeWarning (numpy's "overflow encountered in multiply", 5 of them for a
plotted 1e308) and matplotlib's two cache-folder lines reached stderr on every command; an
``--out o/x7/`` for a report wrote a FILE named ``o/x7``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from illusion.cli import check, main
from illusion.errors import ScenarioWarning

from .conftest import SCENARIOS


def _warn_then_succeed(category, text):
    def command(args) -> int:
        if category is ScenarioWarning:
            warnings.warn(ScenarioWarning("producer.horizon", text, "f.toml"), stacklevel=1)
        else:
            warnings.warn(text, category, stacklevel=1)
        return 0

    return command


@pytest.mark.parametrize(
    ("category", "shown"),
    [
        (ScenarioWarning, True),
        (RuntimeWarning, False),  # numpy's overflow / invalid value in cast
        (UserWarning, False),  # matplotlib's missing glyphs, constrained_layout
        (DeprecationWarning, False),
    ],
)
def test_only_our_warnings_are_printed(monkeypatch, capsys, category, shown):
    monkeypatch.delenv("ILLUSION_TRACEBACK", raising=False)
    monkeypatch.setattr(check, "cmd_check", _warn_then_succeed(category, "overflow in multiply"))
    assert main(["check", "paper-lqr"]) == 0
    err = capsys.readouterr().err
    assert err == ("warning: f.toml: producer.horizon: overflow in multiply\n" if shown else "")


def test_library_warnings_are_shown_with_illusion_traceback(monkeypatch, capsys):
    monkeypatch.setenv("ILLUSION_TRACEBACK", "1")
    monkeypatch.setattr(check, "cmd_check", _warn_then_succeed(RuntimeWarning, "overflow"))
    assert main(["check", "paper-lqr"]) == 0
    assert capsys.readouterr().err == "warning: (RuntimeWarning) overflow\n"


def _fresh(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess:
    """``illusion ARGV`` in a fresh interpreter (matplotlib not yet imported)."""
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from illusion.cli import main; sys.exit(main())",
            *argv,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_an_unwritable_home_prints_nothing_about_matplotlib(tmp_path):
    """HOME is a file: ~/.config/matplotlib cannot be made (as for a read-only home).

    Before: 2 lines ("mkdir -p failed ...", "Matplotlib created a temporary cache directory
    ...") on every command, --version included. After: none, and the private folder is gone.
    """
    home = tmp_path / "home-is-a-file"
    home.write_text("")
    env = {k: v for k, v in os.environ.items() if k not in ("MPLCONFIGDIR", "XDG_CONFIG_HOME")}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home), TMPDIR=str(tmp_path))
    done = _fresh(env, "--version")
    assert (done.returncode, done.stderr) == (0, "")
    assert done.stdout.startswith("illusion ")
    # The same interpreter imports matplotlib and reports where its folder went.
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "from illusion.cli import private_mplconfigdir; made = private_mplconfigdir(); "
            "import matplotlib; print(made == matplotlib.get_configdir())",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (probe.stdout, probe.stderr) == ("True\n", "")
    assert not list(tmp_path.glob("illusion-matplotlib-*"))  # removed at exit


def test_a_writable_mplconfigdir_is_kept(tmp_path):
    env = dict(os.environ, MPLCONFIGDIR=str(tmp_path / "mpl"))
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; from illusion.cli import private_mplconfigdir; "
            "print(private_mplconfigdir(), os.environ['MPLCONFIGDIR'])",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert probe.stdout == f"None {tmp_path / 'mpl'}\n"


def test_report_out_with_a_trailing_slash_is_a_folder(tmp_path, monkeypatch, capsys):
    """Before: `report RUN --out x7/` (x7 missing) wrote a file named x7. After: x7/report.html."""
    monkeypatch.chdir(tmp_path)
    text = (SCENARIOS / "paper-lqr.toml").read_text()
    Path("short.toml").write_text(text.replace("max_stages = 1000", "max_stages = 2"))
    assert main(["run", "short.toml", "--out", "one", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["report", "one/run.json", "--out", "x7/"]) == 0
    assert Path("x7").is_dir() and Path("x7/report.html").is_file()
    assert capsys.readouterr().out == "wrote x7/report.html\n"
    # Without the slash, a missing path is the report file itself.
    assert main(["report", "one/run.json", "--out", "x8"]) == 0
    assert Path("x8").is_file()
