"""``illusion sweep``: many closed loops of one scenario, resumable, on one machine or a cluster.

    illusion sweep SWEEP --out DIR [--workers N] [--scheduler ADDRESS] [--batch-size B]
                   [--bins B] [--quiet] [--no-plots]

writes ``DIR/results.csv`` (one row per case, appended as batches finish), ``DIR/summary.json``,
``DIR/by.csv`` (the per-condition table, :mod:`illusion.sweeps.conditions`, also printed at the
end and in ``summary.json["by"]``), ``DIR/sweep.json`` (the definition, to refuse resuming a
changed sweep) and the figures of :mod:`illusion.sweeps.plots`. A base scenario with
``[[detectors]]`` adds each detector's ``detectors.NAME.alarms``, ``.first_alarm`` and
``.alarm_rate`` to every row, and its counts to the summary (:mod:`illusion.sweeps.summary`).
Running the same command again on the same DIR resumes; a lost worker process is replaced
and its cases rerun (:mod:`illusion.sweeps.executors`).

Everything that can be checked before a case runs is: the sweep file (every grid value,
and every grid point of a grid of at most
:data:`~illusion.sweeps.spec.MAX_CHECKED_POINTS`, each refused where ``illusion run`` would
refuse it before its first stage, its parts built as ``illusion check`` builds them within
:data:`~illusion.sweeps.spec.MAX_CHECK_EVALUATIONS`; random draws that happen to be invalid
are failed rows), ``--workers`` (at most
:func:`~illusion.sweeps.executors.max_workers`), ``--scheduler`` (``local`` or
``tcp://HOST:PORT``, reached within a few seconds), the number of cases (at most
:data:`~illusion.sweeps.spec.MAX_CASES`), ``--out`` (a writable folder with room for
results.csv) and the rows already in it. Exit codes: 0 done; 2 bad input or usage, including
a folder held by another sweep (:class:`~illusion.errors.UsageError`) and a damaged or
hand-edited output folder (:class:`~illusion.errors.DamagedOutputError`, naming the file and
line); 1 the machinery failed while running (:class:`~illusion.sweeps.executors.SweepError`); 130
interrupted (Ctrl-C or SIGTERM). Every error is one line.

Python::

    from illusion.sweeps.command import load_sweep, run_sweep
    sweep = load_sweep("scenarios/sweeps/start-map.toml")
    len(sweep), sweep.case(0), sweep.scenario_dict(0)
    done = run_sweep(sweep, "out/start-map", workers=2)           # or scheduler="local"
    done.summary, done.ran, done.rate                              # summary.json, cases/s
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from illusion.errors import DamagedOutputError, InputError, ScenarioError, UsageError
from illusion.io import FileSet, refuse_empty, write_json
from illusion.sweeps.cases import run_batch, run_case
from illusion.sweeps.conditions import BY_CSV, DEFAULT_BINS, check_bins, format_table
from illusion.sweeps.executors import (
    SweepError,
    auto_batch_size,
    check_scheduler,
    check_workers,
    default_workers,
    make_executor,
)
from illusion.sweeps.spec import ROW_BYTES, Field, Sweep, load_sweep, sweep_from_dict
from illusion.sweeps.store import ResultsFile
from illusion.sweeps.summary import FIGURE_STEMS, load_results, summarise

__all__ = [
    "DamagedOutputError",
    "Field",
    "Sweep",
    "SweepError",
    "SweepRun",
    "load_sweep",
    "run_batch",
    "run_case",
    "run_sweep",
    "summarise_folder",
    "sweep_from_dict",
]


def _batches(pending, size: int):
    batch: list[int] = []
    for i in pending:
        batch.append(i)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


def _progress(total: int, initial: int, name: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit="case",
        desc=name,
        file=sys.stderr,
        disable=not enabled,
        dynamic_ncols=True,
        smoothing=0.1,
    )


#: The files a sweep's summary writes beside its ``results.csv`` (the per-condition table and
#: the figures of :func:`illusion.sweeps.plots.write_figures`, each in both formats), one set
#: whose marker is ``summary.json``: a newer summary replaces an older one with its table and
#: figures as a whole, and a figure a newer summary does not draw (a map of another sweep's
#: fields) is removed.
SUMMARY_FILES = (
    "summary.json",
    BY_CSV,
    *(f"{stem}.{ext}" for stem in FIGURE_STEMS for ext in ("png", "svg")),
)


def summarise_folder(
    sweep: Sweep, out: str | Path, *, plots: bool = True, bins: int = DEFAULT_BINS
) -> dict[str, Any]:
    """Recompute ``summary.json``, ``by.csv`` (``bins`` quantile bins per random field) and
    the figures of ``out`` from its ``results.csv``, and commit them as one set
    (:class:`illusion.io.FileSet`, :data:`SUMMARY_FILES`): a full disk or a kill part-way
    leaves the older summary, table and figures, never a mix.

    With ``plots``, ``summary.json`` has ``"figures"``: per figure stem not drawn, why (one
    line; :func:`illusion.sweeps.plots.write_figures`).
    """
    from illusion.sweeps.conditions import detector_names, table, write_by
    from illusion.sweeps.plots import numeric_columns

    check_bins(bins)
    out = Path(out)
    results = load_results(out / "results.csv", numeric_columns(sweep))
    rows = table(results, sweep, bins)
    summary = summarise(results, sweep, by=rows)
    with FileSet(out, members=SUMMARY_FILES, marker="summary.json") as files:
        write_by(rows, detector_names(rows), files.stage / BY_CSV)
        if plots:
            from illusion.sweeps.plots import write_figures

            drawn = write_figures(results, sweep, files.stage)
            summary["not_drawn"] = {f"{stem}.png": why for stem, why in drawn.notes.items()}
        write_json(files.stage / "summary.json", summary)
    return summary


@dataclass(frozen=True)
class SweepRun:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    summary : dict
        The ``summary.json`` document (all rows present, not only this call's).
    ran : int
        Cases run by this call (the others were already in results.csv).
    seconds : float
        Wall time of running them: from starting the executor to the last row written.
    executor : str
        Where they ran: ``in-process``, ``process pool of 2``, ``dask LocalCluster tcp://...``.
    """

    summary: dict[str, Any]
    ran: int
    seconds: float
    executor: str

    @property
    def rate(self) -> float:
        """Cases per second of this call (0 when nothing ran)."""
        return self.ran / self.seconds if self.seconds > 0 else 0.0


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    batch_size: int | None = None,
    progress: bool = False,
    plots: bool = True,
    bins: int = DEFAULT_BINS,
) -> SweepRun:
    """Run the cases of ``sweep`` not yet in ``out/results.csv``; write the summary and figures.

    Parameters
    ----------
    sweep : Sweep
    out : path
        The sweep's folder; an existing one is resumed (its definition must be the same).
    workers : int, optional
        Local processes (default: the CPUs this process may use; 1 runs in this process), or the
        ``LocalCluster``'s workers with ``scheduler="local"``.
    scheduler : str, optional
        ``"local"`` for a new Dask ``LocalCluster``, or ``"tcp://HOST:PORT"`` of a running
        scheduler. Needs the ``dask`` extra.
    batch_size : int, optional
        Cases per task; by default ``ceil(pending / (8 workers))`` within 1..100.
    progress : bool
        Show a progress bar on stderr (cases done, rate, time left).
    plots : bool
        Write the figures.
    bins : int
        Quantile bins of each ``[random]`` field in the per-condition table (``by.csv``).

    Returns
    -------
    SweepRun
        The summary, and how many cases this call ran, in how long, where.

    Raises
    ------
    UsageError
        Bad arguments (``--workers``, ``--scheduler``, ``--out``, ``--batch-size``), a folder
        held by another sweep or started by another definition.
    DamagedOutputError
        A row of results.csv (or sweep.json) was edited or damaged: the file and line named.
    SweepError
        The machinery failed (a worker died, the scheduler is unreachable); the rows written
        so far stay, and running again resumes.
    """
    _check_options(out, workers, scheduler, batch_size)
    check_bins(bins)
    store = ResultsFile(out, sweep).open()
    try:
        ran, seconds, where = _run_missing(
            sweep, store, out, workers, scheduler, batch_size, progress
        )
    finally:
        store.close()
    return SweepRun(summarise_folder(sweep, out, plots=plots, bins=bins), ran, seconds, where)


def _check_options(
    out: str | Path, workers: int | None, scheduler: str | None, batch_size: int | None
) -> None:
    """Refuse a batch size below 1, an empty ``--out``, bad ``--workers`` or ``--scheduler``."""
    if batch_size is not None and batch_size < 1:
        raise UsageError(f"must be at least 1, got {batch_size}", "--batch-size")
    refuse_empty(out)  # "" would be read as the current folder: never meant
    check_workers(workers)
    check_scheduler(scheduler)


def _run_missing(
    sweep: Sweep,
    store: ResultsFile,
    out: str | Path,
    workers: int | None,
    scheduler: str | None,
    batch_size: int | None,
    progress: bool,
) -> tuple[int, float, str]:
    """Run the cases not yet in ``store`` (after the free-disk check).

    Returns the cases run, the seconds they took and where they ran (``"nothing to run"``).
    """
    pending = len(sweep) - store.n_done
    _check_disk(Path(out), pending)
    if not pending:
        return 0, 0.0, "nothing to run"
    start = time.perf_counter()
    where = _run_pending(sweep, store, pending, workers, scheduler, batch_size, progress)
    return pending, time.perf_counter() - start, where


def _check_disk(out: Path, pending: int) -> None:
    """Refuse to start when the disk of ``out`` cannot hold the pending rows of results.csv."""
    need = pending * ROW_BYTES
    free = shutil.disk_usage(out).free
    if need > free:
        raise UsageError(
            f"results.csv needs about {need / 1e6:,.0f} MB for {pending:,} cases but the disk "
            f"has {free / 1e6:,.0f} MB free",
            f"--out {out}",
        )


def _run_pending(sweep, store, pending, workers, scheduler, batch_size, progress) -> str:
    if workers is None:
        workers = default_workers()
    if scheduler is None:
        size = batch_size or auto_batch_size(pending, workers)
        workers = min(workers, -(-pending // size))  # no idle processes for a small rest
    executor = make_executor(sweep, workers, scheduler)
    try:
        size = batch_size or auto_batch_size(pending, executor.workers)
        bar = _progress(len(sweep), store.n_done, sweep.name, progress)
        try:
            for rows in executor.run(_batches(store.pending(), size)):
                store.append(rows)
                bar.update(len(rows))
        except KeyboardInterrupt:
            abort = getattr(executor, "abort", None)  # the pool's workers end now
            if abort is not None:
                abort()
            raise
        except (InputError, UsageError, SweepError):
            raise
        except Exception as exc:
            raise SweepError(
                f"the sweep stopped after {store.n_done} of {len(sweep)} cases "
                f"({executor.name}): {type(exc).__name__}: {exc}; rerun to resume"
            ) from exc
        finally:
            bar.close()
    finally:
        executor.close()
    return executor.name


# -- command line -------------------------------------------------------------------------------


def register(subparsers) -> None:
    """Add ``illusion sweep`` to the command line."""
    p = subparsers.add_parser(
        "sweep",
        help="many runs of a scenario with fields varied (grid and random), resumable",
        description="Run a sweep file's cases; rerunning on the same --out resumes.",
    )
    p.add_argument(
        "sweep", help="the sweep file (TOML), or a shipped sweep's name (illusion scenarios)"
    )
    p.add_argument("--out", required=True, help="folder for results.csv, summary.json, figures")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local processes, or LocalCluster workers (default: the CPU count; "
        "1 runs in this process)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask: 'local' starts a LocalCluster, tcp://HOST:PORT joins one "
        "(needs the dask extra)",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="cases per task (default: pending / (8 workers), within 1..100)",
    )
    p.add_argument(
        "--bins",
        type=int,
        default=DEFAULT_BINS,
        help=f"quantile bins of each [random] field in the per-condition table by.csv "
        f"(default {DEFAULT_BINS})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="do not write the figures")
    p.set_defaults(func=_sweep_command)


def _load_sweep_argument(name: str) -> Sweep:
    """``load_sweep(name)``: a file, else a shipped sweep's name (``sight``, as
    ``illusion scenarios`` lists it); a shipped scenario's name (``paper-mpc``) is said to be
    one. A file of that name wins over the shipped one."""
    from illusion.config.scenario import shipped_name
    from illusion.config.shipped import find_shipped

    path = Path(name)
    if path.exists():
        return load_sweep(path)
    try:
        shipped = find_shipped(name)
    except InputError:
        shipped = None
    if shipped is not None and shipped.kind == "sweep":
        return load_sweep(shipped.path)
    stem = shipped_name(path)
    if stem is not None:
        raise ScenarioError(
            "",
            f"no such file; {stem!r} is a shipped scenario (use `illusion run {stem}`, or "
            f'name it as a sweep file\'s base: scenario = "{stem}")',
            name,
        )
    return load_sweep(path)


def _interrupted(out: str) -> int:
    print(f"interrupted; rerun the same command to resume ({out})", file=sys.stderr)
    return 130


def _sweep_command(args: argparse.Namespace) -> int:
    """``illusion sweep``: run the sweep file's cases into ``--out`` and print what was done.

    Ctrl-C and SIGTERM stop cleanly (the rows written stay; rerunning resumes); returns the
    exit code (0 done, 1 the machinery failed, 130 stopped); bad input raises for the CLI's
    error boundary (exit 2).
    """
    sweep = _load_sweep_argument(args.sweep)
    # SIGTERM (kill, a batch system) stops like Ctrl-C: cleanly. Both are recorded: a library
    # that turns the KeyboardInterrupt into an error of its own (matplotlib, drawing the
    # figures: "Invalid bounding box") still ends as the stop it was, not an internal error.
    stopped: list[int] = []

    def stop(signum: int, frame: object) -> None:
        stopped.append(signum)
        raise KeyboardInterrupt

    signals = [signal.SIGTERM]
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not if ignored
        signals.append(signal.SIGINT)
    previous = {s: signal.signal(s, stop) for s in signals}
    try:
        done = run_sweep(
            sweep,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            batch_size=args.batch_size,
            progress=not args.quiet,
            plots=not args.no_plots,
            bins=args.bins,
        )
    except KeyboardInterrupt:
        return _interrupted(args.out)
    except (UsageError, DamagedOutputError):
        raise  # exit 2 (the CLI's boundary), even after a stop
    except SweepError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    except Exception:
        if not stopped:
            raise
        return _interrupted(args.out)
    finally:
        for s, handler_ in previous.items():
            signal.signal(s, handler_)
    _print_done(sweep, done, args)
    return 0


def _print_done(sweep: Sweep, done: SweepRun, args: argparse.Namespace) -> None:
    """Print what this call ran (or that nothing was left), the summary's counts, the files."""
    summary = done.summary
    if done.ran:
        print(
            f"ran {done.ran} cases in {done.seconds:.1f} s ({done.rate:.1f} cases/s, "
            f"{done.executor})"
        )
    else:
        print(f"all {summary['cases']} cases were already in {args.out}")
    print(
        f"{sweep.name}: {summary['cases']} cases ({summary['failed']} failed): "
        f"{summary['terminated']} terminated, {summary['all_plausible']} plausible throughout, "
        f"{summary['producer_goal_reached']} reached the producer goal "
        f"(< {summary['goal_radius']:g}), {summary['success']} successes"
    )
    every = (summary.get("by") or [{}])[0]
    for name, counts in summary.get("detectors", {}).items():
        rate = every.get(f"detectors.{name}.alarm_rate")
        pooled = "" if rate is None else f", pooled alarm rate {rate:.4g} per stage tested"
        print(
            f"{' '.join(name.split())}: {counts['alarms']} alarms, in "
            f"{counts['cases_alarmed']} of {summary['ran']} cases run{pooled}"
        )
    print()
    for line in format_table(_table_rows(summary)):
        print(line)
    print()
    for name, why in summary.get("not_drawn", {}).items():
        print(f"{name} not drawn: {why}")
    extra = "" if args.no_plots else " and the figures"
    print(f"wrote {Path(args.out) / 'results.csv'}, summary.json, {BY_CSV}{extra}")


def _table_rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """``summary["by"]`` with ``None`` read back as NaN (the table's rows)."""
    import math

    return [{k: (math.nan if v is None else v) for k, v in row.items()} for row in summary["by"]]
