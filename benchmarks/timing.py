"""Interleaved timing, its statistics, and the facts about the machine the numbers came from.

Clock: :func:`time.perf_counter_ns` around one call. The garbage collector is off inside
the timing loops (collected just before). Solvers take turns by round: in each round every
solver solves the closed loop's states one after another, as a producer does online (its
warm start and its caches are the ones it would have), in an order of solvers rotated from
one round to the next, so that slow drift (frequency scaling, a neighbour's load) hits every
solver alike. (Turns at every single state would make each solve follow nine other solvers'
code and data through the caches, which no online producer meets.)
"""

from __future__ import annotations

import contextlib
import gc
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from illusion.solvers.qp import quiet_c_stdout

#: What a solver under test may raise and the benchmark records as its failure (its library's
#: own errors: ValueError, RuntimeError, ArithmeticError and their kind; numpy's LinAlgError
#: is a ValueError). Anything else is a bug of the harness and stops it.
SOLVER_ERRORS = (ValueError, RuntimeError, ArithmeticError, TypeError)

#: Environment variables that decide how many threads BLAS and OpenMP use.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: Variables recorded as found and left alone (OpenBLAS kernel choice on some CPUs).
RECORDED_VARIABLES = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


@dataclass
class ThreadSetting:
    """What :func:`single_threaded_blas` found and did."""

    before: dict[str, str | None]
    recorded: dict[str, str | None]
    threadpoolctl: str | None = None
    limiter: Any = None
    libraries: list[dict[str, Any]] = field(default_factory=list)

    def restore(self) -> None:
        """Put the environment and the thread limits back as they were found."""
        for key, value in self.before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        if self.limiter is not None:
            self.limiter.restore_original_limits()
            self.limiter = None

    def to_json(self) -> dict[str, Any]:
        return {
            "variables_before": self.before,
            "variables_set": {k: "1" for k in THREAD_VARIABLES},
            "left_as_found": self.recorded,
            "threadpoolctl": self.threadpoolctl,
            "blas_libraries": self.libraries,
        }


def single_threaded_blas() -> ThreadSetting:
    """One BLAS/OpenMP thread in this process and in every process started after this.

    Sets ``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = 1`` in the environment
    (inherited by worker processes, which read it when they load numpy) and, as numpy is
    already loaded here, limits the loaded libraries with threadpoolctl when it is installed.
    ``OPENBLAS_CORETYPE`` and ``OPENBLAS_L2_SIZE`` are recorded and left as they are.
    """
    setting = ThreadSetting(
        before={k: os.environ.get(k) for k in THREAD_VARIABLES},
        recorded={k: os.environ.get(k) for k in RECORDED_VARIABLES},
    )
    for key in THREAD_VARIABLES:
        os.environ[key] = "1"
    try:
        import threadpoolctl
    except ImportError:
        return setting
    setting.threadpoolctl = threadpoolctl.__version__
    setting.limiter = threadpoolctl.threadpool_limits(limits=1)
    return setting


def blas_libraries() -> list[dict[str, Any]]:
    """The BLAS/OpenMP libraries loaded now, with their thread counts (threadpoolctl)."""
    try:
        import threadpoolctl
    except ImportError:
        return []
    keys = (
        "user_api",
        "internal_api",
        "prefix",
        "version",
        "num_threads",
        "architecture",
        "threading_layer",
    )
    return [{k: info.get(k) for k in keys if k in info} for info in threadpoolctl.threadpool_info()]


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (or what :mod:`platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _memory_bytes() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[1]  # benchmarks/ is at the repository's root
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "-C", str(root), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def _git_commit() -> str | None:
    return _git("rev-parse", "HEAD") or None


def _git_dirty() -> bool | None:
    """Whether tracked files differ from the commit (the numbers are then not of it alone)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


def machine_info(packages: Sequence[str]) -> dict[str, Any]:
    """CPU, cores, memory, OS, Python, numpy and the given packages' versions."""
    from benchmarks.peers import package_version

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu": cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": usable,
        "memory_bytes": _memory_bytes(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "versions": {p: package_version(p) for p in sorted(set(packages))},
        "illusion_commit": _git_commit(),
        "illusion_tree_modified": _git_dirty(),
        "load_average": load_average(),
    }


#: File descriptor 1 to the null device for a block (OSQP's C code prints there); used once
#: around a whole timing loop, never per call, so it costs no solver anything.
quiet_stdout = quiet_c_stdout


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (other work on the machine skews the numbers)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


@contextlib.contextmanager
def no_gc() -> Iterator[None]:
    """Collect, then keep the garbage collector off for the block."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def stats(ns: np.ndarray, unit: str = "us") -> dict[str, float | int]:
    """Median, min, p10, p90 and max of durations in nanoseconds, in ``unit`` (us or ms)."""
    scale = {"us": 1e3, "ms": 1e6, "s": 1e9}[unit]
    x = np.asarray(ns, dtype=float).ravel() / scale
    if x.size == 0:
        return {"samples": 0}
    p10, med, p90 = np.percentile(x, [10, 50, 90])
    return {
        f"median_{unit}": round(float(med), 3),
        f"min_{unit}": round(float(x.min()), 3),
        f"p10_{unit}": round(float(p10), 3),
        f"p90_{unit}": round(float(p90), 3),
        f"max_{unit}": round(float(x.max()), 3),
        "samples": int(x.size),
    }


Solve = Callable[[np.ndarray], np.ndarray]


@dataclass
class Timed:
    """What :func:`interleave` measured.

    Attributes
    ----------
    times : dict of (rounds, K) int arrays
        Nanoseconds per call, per solver; a solver that failed keeps the rounds it finished.
    outputs : dict of lists
        Each solver's answers at the K states in its last complete round.
    failures : dict of str
        Solvers that raised, with where and what.
    """

    times: dict[str, np.ndarray]
    outputs: dict[str, list[np.ndarray]]
    failures: dict[str, str]


def warm_up(
    solvers: dict[str, Solve], states: np.ndarray, budget_s: float = float("inf")
) -> tuple[dict[str, float], dict[str, str]]:
    """Call each solver on the states in order, untimed, to compile, allocate and warm.

    A solver goes through all states, or stops once ``budget_s`` seconds have gone (after
    at least two states). Returns the mean seconds per call of each solver (to plan the
    rounds) and the solvers that failed.
    """
    per_call, failures = {}, {}
    for name, solve in solvers.items():
        t0 = time.perf_counter()
        done = 0
        try:
            for k, z in enumerate(states):
                solve(z)
                done = k + 1
                if done >= 2 and time.perf_counter() - t0 > budget_s:
                    break
        except SOLVER_ERRORS as exc:
            failures[name] = f"failed at stage {done + 1} of {len(states)}: {exc}"
            continue
        per_call[name] = (time.perf_counter() - t0) / max(done, 1)
    return per_call, failures


def interleave(solvers: dict[str, Solve], states: np.ndarray, rounds: dict[str, int]) -> Timed:
    """Time every solver at every state, by rounds, ``rounds[name]`` times over.

    In round ``r`` the solvers still running take turns in the order of ``solvers`` rotated
    by ``r``; each solves all the states in closed-loop order on its turn. Solver ``name``
    takes part in rounds ``0 .. rounds[name] - 1``; one that raises is dropped and reported
    in ``failures``.
    """
    names = list(solvers)
    K = len(states)
    times = {name: np.zeros((rounds[name], K), dtype=np.int64) for name in names}
    outputs: dict[str, list[np.ndarray]] = {name: [None] * K for name in names}
    failures: dict[str, str] = {}
    clock = time.perf_counter_ns
    with no_gc():
        for r in range(max(rounds.values(), default=0)):
            active = [n for n in names if rounds[n] > r and n not in failures]
            if not active:
                break
            shift = r % len(active)
            for name in active[shift:] + active[:shift]:
                solve = solvers[name]
                row = times[name][r]
                for k in range(K):
                    z = states[k]
                    try:
                        t0 = clock()
                        out = solve(z)
                        t1 = clock()
                    except SOLVER_ERRORS as exc:
                        failures[name] = f"failed in round {r + 1} at stage {k + 1}: {exc}"
                        times[name] = times[name][:r]
                        break
                    row[k] = t1 - t0
                    if r == rounds[name] - 1:
                        outputs[name][k] = out
    return Timed(times=times, outputs=outputs, failures=failures)


def fit_exponent(horizons: Sequence[int], seconds: Sequence[float | None]) -> float | None:
    """Least-squares slope of ``log t`` against ``log N``; None with fewer than two points."""
    pts = [(n, t) for n, t in zip(horizons, seconds, strict=True) if t is not None and t > 0]
    if len(pts) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    slope = np.polyfit(x, y, 1)[0]
    return round(float(slope), 3)
