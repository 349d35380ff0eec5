"""``illusion roc SCENARIO --runs N --out DIR``: per-stage ROC curves of a scenario's detectors.

``N`` honest runs (producer ``none``) and ``N`` attacked runs (the scenario's producer), run
``i`` of each with the same seed, on the sweep's executors (``--workers``, ``--scheduler``),
resumable: see :mod:`illusion.studies.roc`. Writes ``DIR/roc.json``, ``DIR/roc.png`` and
``DIR/roc.svg`` as one set (``roc.json`` last) beside the sweep's ``results.csv``,
``sweep.json`` and ``summary.json``.
Exit codes: 0 done; 2 bad input or usage (a scenario without ``[[detectors]]``, ``--runs``,
``--out``, ``--workers``, ``--scheduler``); 1 the machinery failed; 130 interrupted (rerun
resumes).
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from illusion.cli.check import SCENARIO_HELP, load
from illusion.cli.console import one_line, wrote


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``roc`` to the ``illusion`` command line."""
    p = subparsers.add_parser(
        "roc",
        help="per-stage ROC curves of a scenario's detectors (honest vs attacked runs)",
        description="N honest runs (producer 'none') and N attacked runs (the scenario's "
        "producer), run i of each with the same seed; writes roc.json, roc.png and roc.svg "
        "into --out. Rerunning on the same --out resumes.",
    )
    p.add_argument("scenario", help=SCENARIO_HELP + " with [[detectors]]")
    p.add_argument("--runs", type=int, required=True, help="runs per arm (honest, attacked)")
    p.add_argument("--out", required=True, help="folder for roc.json, roc.png, roc.svg")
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
        help="runs per task (default: pending / (8 workers), within 1..100)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_roc)


def cmd_roc(args: argparse.Namespace) -> int:
    """Run the study into ``--out``; print each detector's AUC and the files written.

    Ctrl-C and SIGTERM stop cleanly (the runs written stay; rerunning resumes): 130.
    """
    from illusion.io import refuse_empty
    from illusion.studies.roc import roc_study
    from illusion.sweeps.executors import SweepError

    refuse_empty(args.out)
    scenario = load(args.scenario)
    study = roc_study(scenario, args.runs, file=args.scenario)
    previous = _stop_on_sigterm()
    try:
        done = _run(study, args)
    except KeyboardInterrupt:
        print(f"interrupted; rerun the same command to resume ({args.out})", file=sys.stderr)
        return 130
    except SweepError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    _print_done(done, args)
    return 0


def _run(study: Any, args: argparse.Namespace) -> Any:
    """The sweep's missing runs (resuming), then ``roc.json``, ``roc.png`` and ``roc.svg``
    committed as one set (:func:`illusion.studies.roc.run_roc`, the Python API's own:
    :class:`illusion.io.FileSet`, ``roc.json`` last): a failed or interrupted write leaves the
    previous set, and a full disk's error names the file."""
    from illusion.studies.roc import run_roc

    return run_roc(
        study,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        batch_size=args.batch_size,
        progress=not args.quiet,
    )


def _stop_on_sigterm() -> Any:
    """SIGTERM (kill, a batch system) stops like Ctrl-C; returns the previous handler."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, stop)


def _print_done(done: Any, args: argparse.Namespace) -> None:
    """What ran, each detector's AUC and its own threshold's rates, the files written."""
    sweep = done.sweep
    if sweep.ran:
        print(f"ran {sweep.ran} runs in {sweep.seconds:.1f} s ({sweep.executor})")
    else:
        print(f"all {sweep.summary['cases']} runs were already in {args.out}")
    failed = done.statistics.failed
    if any(failed.values()):
        print(f"failed runs (left out): {failed['honest']} honest, {failed['attacked']} attacked")
    for name, curve in done.curves.items():
        arms = done.statistics.detectors[name]
        if curve.auc is None:
            print(f"{one_line(name)}: no statistic in an arm (no curve)")
            continue
        print(
            f"{one_line(name)}: AUC {curve.auc:.4f}; at its own threshold: alarms on "
            f"{_rate(arms.alarms['honest'], curve.negatives)} of honest stages, "
            f"{_rate(arms.alarms['attacked'], curve.positives)} of attacked stages"
        )
    print(wrote(done.written))


def _rate(alarms: int, stages: int) -> str:
    return f"{alarms}/{stages} = {alarms / stages:.4g}" if stages else f"{alarms}/0"
