"""Running sweeps: the same rows from every executor, resuming after a kill, failures as rows,
the summary against the CSV. The Dask tests need the ``dask`` extra (``make test`` installs it)
and fail, not skip, without it."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest
from distributed import LocalCluster

import illusion.sweeps.cases
from illusion.cli import main
from illusion.errors import UsageError
from illusion.sweeps.command import load_sweep, run_sweep
from illusion.sweeps.executors import make_executor
from illusion.sweeps.store import ResultsFile

from .test_sweep import rows_by_case, write_sweep

#: 2 x 2 grid points x 12 draws = 48 cases: the draws of a tolerance <= 0 are invalid (a grid
#: value cannot be: grid values are checked before running), and the advanced receiver
#: catches the LQR producer, so the rows hold every kind of outcome.
MIXED = {
    "seed": 3,
    "grid": {
        "receiver.gain": [0.3, 0.5],
        "receiver.model": ["simple", "advanced"],
        "receiver.disturbance": [[[-1.0, 1.0], [-1.0, 1.0]]],
    },
    "random": {
        "n": 12,
        "receiver.start": {"low": [-20.0, -20.0], "high": [60.0, 60.0]},
        "run.tolerance": {"low": -0.01, "high": 0.01},
    },
}


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as c:
        yield c


DIRS = ("one", "pool", "dask")


def test_same_rows_in_process_pool_and_dask(tmp_path, cluster):
    sweep = load_sweep(write_sweep(tmp_path, MIXED))
    assert len(sweep) == 48
    run_sweep(sweep, tmp_path / "one", workers=1, plots=False)
    run_sweep(sweep, tmp_path / "pool", workers=2, batch_size=5, plots=False)
    run_sweep(
        sweep, tmp_path / "dask", scheduler=cluster.scheduler_address, batch_size=7, plots=False
    )
    header, one = rows_by_case(tmp_path / "one" / "results.csv")
    assert header == ",".join(sweep.columns) and len(one) == 48
    assert [int(r.split(",")[0]) for r in one] == list(range(48))
    for other in DIRS[1:]:
        assert rows_by_case(tmp_path / other / "results.csv") == (header, one), other
    # The summaries agree too (they are computed from the rows).
    docs = [json.loads((tmp_path / d / "summary.json").read_text()) for d in DIRS]
    assert docs[0] == docs[1] == docs[2]


def test_scheduler_local_starts_a_cluster(tmp_path, capsys):
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.3, 0.4, 0.5]}})
    argv = ["sweep", str(file), "--workers", "2", "--quiet", "--no-plots"]
    assert main([*argv, "--out", str(tmp_path / "dask"), "--scheduler", "local"]) == 0
    assert main([*argv, "--out", str(tmp_path / "one"), "--workers", "1"]) == 0
    assert rows_by_case(tmp_path / "dask" / "results.csv") == rows_by_case(
        tmp_path / "one" / "results.csv"
    )


def test_missing_dask_names_the_extra(tmp_path, monkeypatch):
    sweep = load_sweep(write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2]}}))
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(UsageError, match=r"illusion\[dask\]") as info:
        make_executor(sweep, 2, "local")
    assert info.value.option == "--scheduler"


def _rows(results) -> int:
    return results.read_bytes().count(b"\n") - 1 if results.exists() else 0


def _start_and_wait(cmd, results, more_than: int) -> subprocess.Popen:
    """Start the sweep command; return once results.csv has more than ``more_than`` rows."""
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None and _rows(results) <= more_than:
        time.sleep(0.01)
    if proc.poll() is not None:
        raise AssertionError(f"the sweep ended before it was stopped: {proc.stderr.read()}")
    return proc


def _wait_exited(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    """Wait until every process has exited; return those still running after ``timeout``.

    A process counts as exited once it is a zombie: its parent was killed, so it is init's to
    reap, and init in a container may reap late or never (``psutil.wait_procs`` would wait on
    such a zombie until the timeout, which made this test flaky).
    """
    deadline = time.monotonic() + timeout
    alive = list(procs)
    while alive and time.monotonic() < deadline:
        time.sleep(0.05)
        alive = [p for p in alive if _running(p)]
    return alive


def _running(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_stop_kill_and_resume(tmp_path):
    """Stop a sweep part way (SIGTERM), then kill it part way (SIGKILL), then rerun the same
    command: every case once, rows identical to an uninterrupted run, no worker left behind."""
    start = {"low": [-20.0, -20.0], "high": [60.0, 60.0]}
    file = write_sweep(tmp_path, {"seed": 11, "random": {"n": 400, "receiver.start": start}})
    out = tmp_path / "killed"
    results = out / "results.csv"
    cmd = [sys.executable, "-m", "illusion.cli", "sweep", str(file), "--out", str(out)]
    cmd += ["--workers", "2", "--batch-size", "4", "--quiet", "--no-plots"]

    proc = _start_and_wait(cmd, results, 16)
    proc.terminate()  # SIGTERM: a clean stop, like Ctrl-C
    assert proc.wait(timeout=30) == 130
    assert "interrupted; rerun the same command to resume" in proc.stderr.read()
    proc.stderr.close()
    stopped = _rows(results)
    assert 16 < stopped < 400

    proc = _start_and_wait(cmd, results, stopped + 16)
    workers = psutil.Process(proc.pid).children(recursive=True)
    assert workers
    os.kill(proc.pid, signal.SIGKILL)  # the command only: its workers must notice and go
    proc.wait()
    proc.stderr.close()
    alive = _wait_exited(workers, timeout=15)
    for p in alive:
        p.kill()
    assert not alive, f"pool workers outlived their killed parent: {alive}"
    assert stopped < _rows(results) < 400

    resumed = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    header, rows = rows_by_case(results)
    assert [int(r.split(",")[0]) for r in rows] == list(range(400))  # each case once
    run_sweep(load_sweep(file), tmp_path / "whole", workers=2, plots=False)
    assert rows_by_case(tmp_path / "whole" / "results.csv") == (header, rows)


def test_torn_last_line_is_cut_and_redone(tmp_path):
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7]}})
    sweep = load_sweep(file)
    run_sweep(sweep, tmp_path / "whole", workers=1, plots=False)
    whole = (tmp_path / "whole" / "results.csv").read_text()
    lines = whole.splitlines(keepends=True)
    torn = tmp_path / "torn"
    torn.mkdir()
    shutil.copy(tmp_path / "whole" / "sweep.json", torn / "sweep.json")
    (torn / "results.csv").write_text("".join(lines[:3]) + lines[3][:11])  # no newline
    run_sweep(sweep, torn, workers=1, plots=False)
    assert rows_by_case(torn / "results.csv") == rows_by_case(tmp_path / "whole" / "results.csv")


def test_a_case_that_raises_is_recorded_and_the_others_run(tmp_path, monkeypatch):
    sweep = load_sweep(write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.3, 0.4]}}))
    real = illusion.sweeps.cases.simulate

    def simulate(scenario):
        if scenario.receiver.gain == 0.3:
            raise RuntimeError("boom")
        return real(scenario)

    monkeypatch.setattr(illusion.sweeps.cases, "simulate", simulate)
    done = run_sweep(sweep, tmp_path / "out", workers=1, plots=False)
    summary = done.summary
    assert done.ran == 3 and done.executor == "in-process"
    _, rows = rows_by_case(tmp_path / "out" / "results.csv")
    assert rows[1] == "1,0.3,,,,,,failed: RuntimeError: boom,,"  # no outcome, not reached
    assert rows[0].split(",")[2] != "" and rows[2].split(",")[2] != ""  # stages
    assert summary["failed"] == 1 and summary["ran"] == 2 and summary["complete"]


def test_changed_definition_is_refused(tmp_path, capsys):
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.3]}})
    argv = ["sweep", str(file), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]
    out = tmp_path / "out"
    assert main([*argv, "--no-plots"]) == 0
    write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.35]}})
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out / 'sweep.json'}: grid: the sweep definition changed")
    assert err.count("\n") == 1


def test_one_writer_per_folder(tmp_path, capsys):
    file = write_sweep(tmp_path, {"grid": {"receiver.gain": [0.2, 0.3]}})
    out = tmp_path / "out"
    with ResultsFile(out, load_sweep(file)):  # another sweep is writing to the folder
        assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: another illusion sweep is writing to this folder")
    assert err.count("\n") == 1
    assert main(["sweep", str(file), "--out", str(out), "--workers", "1", "--quiet"]) == 0


def _count(rows, pred):
    return sum(1 for r in rows if pred(r))


def test_summary_counts_match_the_csv(tmp_path, capsys):
    file = write_sweep(tmp_path, {**MIXED, "goal_radius": 0.005})
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out), "--workers", "2"]) == 0
    err = capsys.readouterr().err
    assert "48/48" in err and "case/s" in err  # the progress bar: done, rate, time
    with (out / "results.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    summary = json.loads((out / "summary.json").read_text())
    ran = [r for r in rows if r["stages"] != ""]
    radius = 0.005
    reached = lambda r: float(r["producer_goal_error"]) < radius  # noqa: E731
    assert summary["cases"] == summary["done"] == len(rows) == 48
    invalid = _count(rows, lambda r: float(r["run.tolerance"]) <= 0)  # the drawn tolerance
    assert 0 < invalid < 48
    assert summary["failed"] == 48 - len(ran) == invalid
    assert all(
        r["reason"].startswith("invalid scenario: run.tolerance: ")
        for r in rows
        if float(r["run.tolerance"]) <= 0
    )
    assert summary["terminated"] == _count(rows, lambda r: r["terminated"] == "true")
    assert summary["all_plausible"] == _count(rows, lambda r: r["all_plausible"] == "true")
    assert summary["producer_goal_reached"] == _count(ran, reached)
    assert summary["success"] == _count(
        ran, lambda r: r["terminated"] == r["all_plausible"] == "true" and reached(r)
    )
    assert 0 < summary["success"] < summary["ran"]  # the advanced receiver catches some
    stages = np.array([float(r["stages"]) for r in ran])
    assert summary["stages"]["count"] == len(ran)
    assert summary["stages"]["min"] == stages.min() and summary["stages"]["max"] == stages.max()
    assert summary["stages"]["median"] == np.median(stages)
    assert summary["stages"]["mean"] == pytest.approx(stages.mean())
    pge = np.array([float(r["producer_goal_error"]) for r in ran])
    assert summary["producer_goal_error"]["p95"] == pytest.approx(np.percentile(pge, 95))
    assert sum(summary["reasons"].values()) == _count(rows, lambda r: r["reason"] != "")
    for name in ("map.png", "map.svg", "distributions.png", "distributions.svg"):
        assert (out / name).stat().st_size > 1000, name
    # Rerunning a finished sweep runs nothing and keeps the rows.
    before = (out / "results.csv").read_bytes()
    assert main(["sweep", str(file), "--out", str(out), "--quiet", "--no-plots"]) == 0
    assert (out / "results.csv").read_bytes() == before
