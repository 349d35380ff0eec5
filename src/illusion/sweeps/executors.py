"""Where batches of cases run: in this process, a local process pool, or Dask distributed.

Every executor has one verb, ``run(batches)``: it takes an iterator of lists of case ids and
yields each batch's rows as the batch finishes (completion order), keeping only a bounded
number of batches in flight, so neither the case list nor the results are ever held whole.
The rows of a case depend on the case id alone (:mod:`illusion.sweeps.spec`), so every
executor and every number of workers gives the same rows.

A worker process that dies (killed, out of memory) does not stop the sweep. On the local pool
the cases it was running, and those lost with the broken pool, are run again: first as
one-case tasks, then, if lost again, each alone with nothing else in flight, so that a loss is
the case's own; a case whose worker dies :data:`ALONE_LOSSES` times while it runs alone is
recorded as a failed row (``failed: worker lost ...``). Dask reschedules a lost task itself
(``distributed.scheduler.allowed-failures`` times, then ``KilledWorker``); a batch killed so is
rerun one case per task, and a case that still raises ``KilledWorker`` is a failed row. Every
case appears once either way.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

from illusion.errors import IllusionError, UsageError
from illusion.sweeps.cases import FAILED, failed_row, run_batch
from illusion.sweeps.spec import Sweep

#: Batches kept in flight per worker: enough to keep each busy while results are written.
IN_FLIGHT_PER_WORKER = 2
#: Largest automatic batch; small enough for progress and resume, large enough that a task's
#: scheduling cost (about a millisecond on Dask) is lost in its run time.
MAX_BATCH = 100
#: Aim for at least this many batches per worker, for balance at the end of a sweep.
BATCHES_PER_WORKER = 8
#: A case whose worker process dies this many times while it runs alone is a failed row.
ALONE_LOSSES = 2


class SweepError(IllusionError):
    """A sweep could not be carried out (a worker died, the scheduler is unreachable)."""


#: Most local worker processes per CPU: past that they only queue for the cores.
WORKERS_PER_CPU = 4
#: Memory of one worker process (numpy, scipy and a scenario loaded), for the bound on workers.
WORKER_BYTES = 256 * 2**20
#: How long to try reaching a ``tcp://`` scheduler before giving up.
CONNECT_TIMEOUT = "5s"


def max_workers() -> int:
    """The most workers this machine runs: :data:`WORKERS_PER_CPU` per CPU, and no more than
    its memory holds at :data:`WORKER_BYTES` each."""
    cpus = default_workers()
    bound = WORKERS_PER_CPU * cpus
    try:
        memory = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return bound
    return max(1, min(bound, memory // WORKER_BYTES))


def check_workers(workers: int | None) -> None:
    """Refuse ``--workers`` below 1 or above :func:`max_workers`."""
    if workers is None:
        return
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise UsageError(f"expected a whole number, got {workers!r}", "--workers")
    if workers < 1:
        raise UsageError(f"must be at least 1, got {workers}", "--workers")
    bound = max_workers()
    if workers > bound:
        raise UsageError(
            f"at most {bound} on this machine ({WORKERS_PER_CPU} per CPU on "
            f"{default_workers()} CPUs, about {WORKER_BYTES // 2**20} MiB of memory each), "
            f"got {workers}",
            "--workers",
        )


def check_scheduler(scheduler: str | None) -> None:
    """Refuse a ``--scheduler`` that is neither ``local`` nor ``tcp://HOST:PORT``."""
    if scheduler is None or scheduler == "local":
        return
    usage = f"expected 'local' or tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786), got {scheduler!r}"
    if not isinstance(scheduler, str) or not scheduler.startswith("tcp://"):
        raise UsageError(usage, "--scheduler")
    host, sep, port = scheduler[len("tcp://") :].rpartition(":")
    if host.startswith("[") and host.endswith("]"):  # tcp://[::1]:8786
        host = host[1:-1]
    if not sep or not host or any(c in host for c in "/[]@ ?#") or not host.isprintable():
        raise UsageError(f"no host: {usage}", "--scheduler")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UsageError(f"the port must be 1..65535: {usage}", "--scheduler")


def default_workers() -> int:
    """The CPUs this process may run on (``os.cpu_count()`` where affinity is unknown)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def auto_batch_size(pending: int, workers: int) -> int:
    """Cases per task: ``ceil(pending / (8 workers))``, within ``1 .. 100``."""
    want = -(-pending // max(1, workers * BATCHES_PER_WORKER))
    return max(1, min(MAX_BATCH, want))


def one_blas_thread():
    """A context limiting this process's BLAS to one thread, if ``threadpoolctl`` is installed.

    numpy's BLAS is already loaded here, so the variables of :data:`WORKER_ENVIRON` cannot act;
    ``threadpoolctl`` (optional) can. Results do not depend on it, only the speed does.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


class InProcess:
    """Run the batches one after the other in this process (``--workers 1``)."""

    name = "in-process"

    def __init__(self, sweep: Sweep) -> None:
        self.sweep = sweep
        self.workers = 1

    def run(self, batches: Iterable[list[int]]) -> Iterator[list[list[str]]]:
        for ids in batches:
            with one_blas_thread():
                rows = run_batch(self.sweep, ids)
            yield rows

    def close(self) -> None:
        pass


# -- local process pool -------------------------------------------------------------------------

_WORKER_SWEEP: Sweep | None = None


def _init_worker(sweep: Sweep, parent: int) -> None:
    """Set up a pool worker: the sweep, no SIGINT, and a watch on the parent ``parent``.

    The parent's pid is passed in, not read here: a worker still importing when its parent is
    killed outright (SIGKILL) has already been handed to init, and ``os.getppid()`` read now
    would name init, so the watch would never fire and the worker would outlive the sweep.
    """
    global _WORKER_SWEEP
    _WORKER_SWEEP = sweep
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    # Started with SIGINT blocked (see _sigint_held): a Ctrl-C pending since then is discarded
    # by SIG_IGN above; later ones are ignored.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if os.getppid() != parent:  # the parent died while this worker was starting
        os._exit(1)

    def watch() -> None:  # a parent killed outright (SIGKILL) would leave idle workers behind
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


@contextlib.contextmanager
def _sigint_held():
    """Hold Ctrl-C back while pool processes are spawned (around the pool's ``submit``).

    A spawned worker imports numpy and scipy for a second or two before its initializer can
    ignore SIGINT; a Ctrl-C then would print the worker's ``KeyboardInterrupt`` traceback.
    SIGINT is blocked in this (the spawning) thread while a process may be started: the mask is
    inherited through fork and exec, so the worker starts with SIGINT blocked and unblocks it
    only once ignored (:func:`_init_worker`). Here a Ctrl-C that came meanwhile is delivered
    when the block ends (not lost): this process alone handles it and shuts the pool down.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _run_in_worker(task: Callable[[Sweep, list[int]], list[list[str]]], ids: list[int]):
    if _WORKER_SWEEP is None:  # _init_worker always runs first
        raise RuntimeError("the pool worker was not initialised")
    return task(_WORKER_SWEEP, ids)


def lost_row(sweep: Sweep, i: int, losses: int) -> list[str]:
    """The failed row of case ``i`` after its worker process died ``losses`` times."""
    reason = (
        f"{FAILED}worker lost: the process running this case alone died {losses} times "
        "(killed, or out of memory)"
    )
    return failed_row(sweep, i, reason)


#: Set in the pool's workers (unless already set), as Dask's nanny does: the parallelism is
#: over cases, and BLAS threads spinning beside the other workers only slow tiny matrices.
WORKER_ENVIRON = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class _Flight:
    """The tasks of one :meth:`LocalPool.run`: in flight, refused, and queued to run again."""

    #: The batches not yet submitted.
    source: Iterator[list[int]]
    #: Cases lost with a batch: rerun as one-case tasks.
    retry: deque[int] = field(default_factory=deque)
    #: Cases lost again: rerun by itself, nothing else in flight.
    alone: deque[int] = field(default_factory=deque)
    #: Times each case was lost while running alone.
    losses: Counter = field(default_factory=Counter)
    #: Each task in flight: its case ids and kind ("batch", "retry", "alone").
    running: dict[Future, tuple[list[int], str]] = field(default_factory=dict)
    #: Tasks submitted to a pool already broken.
    refused: list[tuple[list[int], str]] = field(default_factory=list)
    #: ``source`` has no more batches.
    exhausted: bool = False


class LocalPool:
    """A pool of ``workers`` local processes (started by ``spawn``; each gets the sweep once).

    The workers start with one BLAS thread each (:data:`WORKER_ENVIRON`); this process's
    environment carries those variables while the pool is open (new workers inherit it).
    A worker that dies is replaced and its cases rerun (see the module docstring).

    Parameters
    ----------
    sweep : Sweep
    workers : int
    task : callable, optional
        ``task(sweep, ids) -> rows``, run in a worker for each batch:
        :func:`~illusion.sweeps.cases.run_batch` unless given (a module-level function, so that
        ``spawn`` can import it).
    """

    def __init__(self, sweep: Sweep, workers: int, task=run_batch) -> None:
        self.sweep = sweep
        self.workers = workers
        self.name = f"process pool of {workers}"
        self.restarts = 0
        self._task = task
        self._interrupted = False
        self._saved = {k: os.environ.get(k) for k in WORKER_ENVIRON}
        for key, value in WORKER_ENVIRON.items():
            os.environ.setdefault(key, value)
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        with _sigint_held():  # some Pythons start the processes here, not on submit
            return ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(self.sweep, os.getpid()),
            )

    def _restart(self) -> None:
        """Replace a broken pool (its processes are ended and reaped first)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._start()
        self.restarts += 1

    def run(self, batches: Iterable[list[int]]) -> Iterator[list[list[str]]]:
        """Yield each task's rows as it finishes; rerun the cases of a broken pool.

        Each turn submits what may run (``_submit_next``), waits for tasks to finish
        (``_finished``) and yields their rows; after a loss the pool is restarted and the
        lost cases queued again (``_requeue``).
        """
        flight = _Flight(source=iter(batches))
        window = self.workers * IN_FLIGHT_PER_WORKER
        try:
            while True:
                self._submit_next(flight, window)
                if not flight.running and not flight.refused:
                    break
                lost: list[tuple[list[int], str]] = []
                for future in self._finished(flight):
                    ids, kind = flight.running.pop(future)
                    if _broken(future):
                        lost.append((ids, kind))
                        continue
                    if kind == "alone":
                        flight.alone.popleft()
                    yield future.result()
                if not lost and not flight.refused:
                    continue
                self._restart()
                yield from self._requeue(flight, lost)
        except KeyboardInterrupt:
            self.abort()
            raise
        finally:
            if not self._interrupted:
                for future in flight.running:
                    future.cancel()

    def _submit(self, flight: _Flight, ids: list[int], kind: str) -> None:
        """Submit the task of ``ids``; one refused by a pool broken since is kept aside."""
        try:
            with _sigint_held():  # submit may spawn a worker process
                future = self._pool.submit(_run_in_worker, self._task, ids)
            flight.running[future] = (ids, kind)
        except BrokenProcessPool:  # a worker died since the last wait: not these cases'
            flight.refused.append((ids, kind))

    def _submit_next(self, flight: _Flight, window: int) -> None:
        """Fill the window: the next case alone (with nothing else in flight), else retries
        one case per task, then new batches, up to ``window`` tasks in flight."""
        if flight.alone:
            if not flight.running and not flight.refused:
                self._submit(flight, [flight.alone[0]], "alone")
            return
        while (
            len(flight.running) < window
            and (flight.retry or not flight.exhausted)
            and not flight.refused
        ):
            if flight.retry:
                self._submit(flight, [flight.retry.popleft()], "retry")
                continue
            ids = next(flight.source, None)
            if ids is None:
                flight.exhausted = True
            else:
                self._submit(flight, ids, "batch")

    def _finished(self, flight: _Flight) -> set[Future]:
        """The tasks finished: the first to complete, or all of them once the pool broke."""
        finished: set[Future] = set()
        if flight.running and not flight.refused:
            finished, _ = wait(flight.running, return_when=FIRST_COMPLETED)
        if flight.refused or any(_broken(f) for f in finished):
            wait(flight.running)  # the others end with the pool, or had finished
            finished = set(flight.running)
        return finished

    def _requeue(
        self, flight: _Flight, lost: list[tuple[list[int], str]]
    ) -> Iterator[list[list[str]]]:
        """Queue again the tasks refused and lost; yield the failed row of a case lost alone
        :data:`ALONE_LOSSES` times.

        Refused tasks never ran: back where they came from. A lost batch's cases are retried
        one per task, a lost retry's case runs alone, a case lost alone counts a loss.
        """
        for ids, kind in flight.refused:  # never ran: back where they came from
            if kind != "alone":
                flight.retry.extendleft(reversed(ids))
        flight.refused.clear()
        for ids, kind in lost:
            if kind == "batch":
                flight.retry.extend(ids)
            elif kind == "retry":
                flight.alone.extend(ids)
            else:
                flight.losses[ids[0]] += 1
                if flight.losses[ids[0]] >= ALONE_LOSSES:
                    flight.alone.popleft()
                    yield [lost_row(self.sweep, ids[0], flight.losses[ids[0]])]

    def abort(self) -> None:
        """Ctrl-C: end the workers now (their unfinished rows are not written; rerun resumes).

        A worker still starting (unpickling the pool's queues) when the pool is shut down
        would fail with a traceback, and Python 3.11's pool then fails on the futures it had
        cancelled; so the processes are ended first (SIGTERM: silent, nothing to clean up in a
        worker) and no future is cancelled: the pool marks them broken and shuts down at once.
        """
        self._interrupted = True
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=10)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=not self._interrupted)
        for key, value in self._saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _broken(future: Future) -> bool:
    """Whether ``future`` ended because its pool broke (a worker process died)."""
    return not future.cancelled() and isinstance(future.exception(), BrokenProcessPool)


# -- Dask distributed ---------------------------------------------------------------------------


def _distributed():
    try:
        import distributed
    except ImportError:
        raise UsageError(
            "needs Dask distributed, the optional 'dask' extra: pip install 'illusion[dask]'",
            "--scheduler",
        ) from None
    return distributed


class DaskCluster:
    """Dask distributed: an existing cluster (``tcp://HOST:PORT``) or a new ``LocalCluster``.

    Workers of an existing cluster need :mod:`illusion` installed (the same version) to
    unpickle the tasks.
    """

    def __init__(self, sweep: Sweep, scheduler: str, workers: int) -> None:
        distributed = _distributed()
        self._cluster = None
        try:
            if scheduler == "local":
                self._cluster = distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # any free port: never clash with 8787
                    silence_logs=logging.ERROR,
                )
                self.client = distributed.Client(self._cluster)
            else:
                self.client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            self.close()
            if self._cluster is not None:
                raise SweepError(f"cannot start a Dask LocalCluster: {exc}") from None
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise UsageError(
                f"cannot reach the Dask scheduler at {scheduler!r} within {CONNECT_TIMEOUT}: "
                f"{reason}",
                "--scheduler",
            ) from None
        self.address = self.client.scheduler.address
        info = self.client.scheduler_info()
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info["workers"].values()))
        kind = "LocalCluster" if self._cluster is not None else "cluster"
        self.name = f"dask {kind} {self.address}, {self.workers} worker threads"
        self._local_sweep = sweep
        self._sweep = self.client.scatter(sweep, broadcast=True, hash=False)
        self._as_completed = distributed.as_completed
        self._killed = distributed.KilledWorker

    def run(self, batches: Iterable[list[int]]) -> Iterator[list[list[str]]]:
        window = self.workers * IN_FLIGHT_PER_WORKER
        finished = self._as_completed()
        ids_of: dict[str, list[int]] = {}  # the tasks in flight

        def submit(ids: list[int]) -> None:
            future = self.client.submit(run_batch, self._sweep, ids, pure=False)
            ids_of[future.key] = ids
            finished.add(future)

        def result(future) -> Iterator[list[list[str]]]:
            ids = ids_of.pop(future.key)
            try:
                yield future.result()
            except self._killed:  # the scheduler gave up on it: rerun its cases one by one
                if len(ids) > 1:
                    for i in ids:
                        submit([i])
                    return
                reason = f"{FAILED}worker lost: KilledWorker (Dask's allowed failures reached)"
                yield [failed_row(self._local_sweep, ids[0], reason)]

        try:
            for ids in batches:
                while len(ids_of) >= window:
                    yield from result(next(finished))
                submit(ids)
            for future in finished:  # as_completed also yields what is added while iterating
                yield from result(future)
        finally:
            finished.clear()

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(sweep: Sweep, workers: int | None = None, scheduler: str | None = None):
    """The executor for ``--workers`` and ``--scheduler`` (see the module docstring)."""
    check_workers(workers)
    check_scheduler(scheduler)
    if workers is None:
        workers = default_workers()
    if scheduler is not None:
        return DaskCluster(sweep, scheduler, workers)
    if workers == 1:
        return InProcess(sweep)
    return LocalPool(sweep, workers)
