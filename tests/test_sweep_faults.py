"""Faults of the machinery under a sweep: a pool worker killed mid-sweep is replaced and its
cases rerun (every case once, the rows of an undisturbed sweep); a case that kills its worker
each time is recorded as a failed row after a bounded number of tries."""

from __future__ import annotations

import functools
import os
import signal
import threading
import time

import psutil

import illusion.sweeps.executors as executors
from illusion.sweeps.cases import run_batch
from illusion.sweeps.command import load_sweep, run_sweep
from illusion.sweeps.executors import ALONE_LOSSES, LocalPool

from .test_sweep import rows_by_case, write_sweep

#: 4 gains x 10 draws = 40 cases.
SWEEP = {
    "seed": 5,
    "grid": {"receiver.gain": [0.2, 0.3, 0.4, 0.5]},
    "random": {"n": 10, "receiver.start": {"low": [-20.0, -20.0], "high": [60.0, 60.0]}},
}
#: The case that kills its worker in :func:`poisoned_batch`.
POISON = 13


def slow_batch(sweep, ids):
    """:func:`run_batch`, slowed so that a worker is surely busy when it is killed."""
    time.sleep(0.15)
    return run_batch(sweep, ids)


def poisoned_batch(sweep, ids):
    """:func:`run_batch`, except that the worker dies outright on case :data:`POISON`."""
    if POISON in ids:
        os._exit(3)
    return run_batch(sweep, ids)


def _pool_workers() -> list[psutil.Process]:
    """This process's pool workers (its spawned children, not the resource tracker)."""
    children = psutil.Process().children()
    return [p for p in children if "spawn_main" in " ".join(p.cmdline())]


def _rows(path) -> int:
    return path.read_bytes().count(b"\n") - 1 if path.exists() else 0


def test_killed_pool_worker_is_replaced_and_its_cases_rerun(tmp_path, monkeypatch):
    sweep = load_sweep(write_sweep(tmp_path, SWEEP))
    assert len(sweep) == 40
    run_sweep(sweep, tmp_path / "whole", workers=1, plots=False)

    monkeypatch.setattr(executors, "LocalPool", functools.partial(LocalPool, task=slow_batch))
    results = tmp_path / "killed" / "results.csv"
    killed: list[tuple[int, int]] = []  # (pid, rows when killed)

    def kill_one_worker() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and _rows(results) < 6:
            time.sleep(0.01)
        workers = _pool_workers()
        if workers:
            killed.append((workers[0].pid, _rows(results)))
            os.kill(workers[0].pid, signal.SIGKILL)

    killer = threading.Thread(target=kill_one_worker)
    killer.start()
    done = run_sweep(sweep, tmp_path / "killed", workers=2, batch_size=2, plots=False)
    killer.join()
    assert killed and 6 <= killed[0][1] < 40, "the worker was killed mid-sweep"
    assert not psutil.pid_exists(killed[0][0]) or (
        psutil.Process(killed[0][0]).status() == psutil.STATUS_ZOMBIE
    )
    assert done.executor == "process pool of 2" and done.ran == 40
    header, rows = rows_by_case(results)
    assert [int(r.split(",")[0]) for r in rows] == list(range(40))  # each case once
    assert (header, rows) == rows_by_case(tmp_path / "whole" / "results.csv")
    assert done.summary["failed"] == 0


def test_a_case_that_kills_its_worker_is_a_failed_row_after_bounded_tries(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path, SWEEP))
    pool = LocalPool(sweep, 2, task=poisoned_batch)
    try:
        batches = [list(range(k, k + 4)) for k in range(0, 40, 4)]
        got = [row for rows in pool.run(batches) for row in rows]
    finally:
        pool.close()
    # Lost with its batch (1 restart), as a one-case task (1), then alone ALONE_LOSSES times.
    assert pool.restarts == 2 + ALONE_LOSSES
    by_case = {int(r[0]): r for r in got}
    assert sorted(by_case) == list(range(40)) and len(got) == 40  # each case once
    expected = run_batch(sweep, list(range(40)))
    for i in range(40):
        if i != POISON:
            assert by_case[i] == expected[i], i
    poison = dict(zip(sweep.columns, by_case[POISON], strict=True))
    want = dict(zip(sweep.columns, expected[POISON], strict=True))
    for name in ("case", "receiver.gain", "receiver.start.0", "receiver.start.1"):
        assert poison[name] == want[name], name
    for name in ("stages", "terminated", "all_plausible", "producer_goal_error"):
        assert poison[name] == "", name  # no run
    assert poison["reason"] == (
        f"failed: worker lost: the process running this case alone died {ALONE_LOSSES} times "
        "(killed, or out of memory)"
    )
    assert not _pool_workers()  # the replaced pools' processes were all reaped


def test_killed_dask_worker_loses_no_case(tmp_path):
    """A Dask worker process killed mid-sweep: the scheduler reruns its tasks elsewhere (the
    nanny starts a new worker); every case appears once, with the rows of an undisturbed run."""
    from distributed import LocalCluster

    sweep = load_sweep(write_sweep(tmp_path, SWEEP))
    run_sweep(sweep, tmp_path / "whole", workers=1, plots=False)
    results = tmp_path / "dask" / "results.csv"
    killed: list[int] = []
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:

        def kill_one_worker() -> None:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and _rows(results) < 4:
                time.sleep(0.005)
            nanny = next(iter(cluster.workers.values()))
            killed.append(_rows(results))
            os.kill(nanny.process.pid, signal.SIGKILL)

        killer = threading.Thread(target=kill_one_worker)
        killer.start()
        done = run_sweep(
            sweep, tmp_path / "dask", scheduler=cluster.scheduler_address, batch_size=1,
            plots=False,
        )  # fmt: skip
        killer.join()
    assert killed and killed[0] < 40, "the worker was killed mid-sweep"
    header, rows = rows_by_case(results)
    assert [int(r.split(",")[0]) for r in rows] == list(range(40))
    assert (header, rows) == rows_by_case(tmp_path / "whole" / "results.csv")
    assert done.summary["failed"] == 0
