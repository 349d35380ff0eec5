"""The commands and files the README's "Command line" documents."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np

from illusion.cli import main

from .conftest import SCENARIOS


def test_run_writes_the_files(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(SCENARIOS / "paper-lqr.toml"), "--out", str(out)]) == 0
    doc = json.loads((out / "run.json").read_text())
    assert doc["name"] == "paper-lqr" and doc["stages"] == 31
    assert doc["terminated"] is True and doc["reason"] is None
    assert doc["illusion"] is True and doc["all_plausible"] is True
    assert doc["producer_goal_error"] < 0.01
    with (out / "trajectory.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 32
    np.testing.assert_allclose(
        [float(rows[-1]["istate_1"]), float(rows[-1]["istate_2"])], doc["final_istate"]
    )
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # No temporary files are left behind by the atomic writes.
    assert sorted(p.name for p in out.iterdir()) == ["run.json", "trajectory.csv", "trajectory.png"]


def test_reproduce_table_and_summary(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["reproduce", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "paper-lqr" in printed and "31" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"]["paper-lqr"]["stages"] == summary["paper"]["paper-lqr"]["stages"] == 31
    assert "trajectory" not in summary["runs"]["paper-lqr"]
    assert (out / "paper-lqr.png").exists()
    # The set: summary.json, report.html, sensor-model.{png,svg,pdf}, and per example
    # NAME.run.json, NAME.{png,svg,pdf}, NAME-scene.{png,svg,pdf}; no staging folder left.
    names = {p.name for p in out.iterdir()}
    assert len(names) == 2 + 3 + 4 * 7 and not [n for n in names if n.startswith(".")]
    assert {"summary.json", "report.html", "sensor-model.svg", "paper-mpc-scene.pdf"} <= names
    assert printed.isascii()  # one style of symbols in the table


def test_console_script_exit_code(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "illusion.cli", "check", str(bad)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


def test_long_run_shows_progress_unless_quiet(capsys):
    """The stage bar appears on stderr once a run has taken over a second; --quiet: never."""
    import time

    from illusion.cli.run import _stage_progress

    with _stage_progress("slow", quiet=False) as on_stage:
        for k in range(12):
            time.sleep(0.1)
            on_stage(k)
    assert "slow" in capsys.readouterr().err
    with _stage_progress("slow", quiet=True) as on_stage:
        assert on_stage is None
    assert capsys.readouterr().err == ""
