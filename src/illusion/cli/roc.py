"""``illusion roc SCENARIO --runs N --out DIR [--within T]``: a scenario's detectors per run
and per stage.

``N`` honest runs (producer ``none``) and ``N`` attacked runs (the scenario's producer), run
``i`` of each with the same seed, on the sweep's executors (``--workers``, ``--scheduler``),
resumable: see :mod:`illusion.studies.roc`. Prints, per detector, first its numbers per run
over stages ``1 .. T`` (:mod:`illusion.studies.perrun`: the attacked runs caught and the
honest runs alarmed within ``T`` stages with their Clopper-Pearson intervals, the per-run
AUC), then the attacked runs' time to first alarm (Kaplan-Meier median and quartiles, the
runs censored), then its per-stage AUC and alarms. Writes ``DIR/roc.json``, ``DIR/roc.png``
and ``DIR/roc.svg`` as one set (``roc.json`` last) beside the sweep's ``results.csv``,
``sweep.json`` and ``summary.json``. Another ``--within`` on the same ``DIR`` runs nothing:
it reads the runs again.
Exit codes: 0 done; 2 bad input or usage (a scenario without ``[[detectors]]``, ``--runs``,
``--within``, ``--out``, ``--workers``, ``--scheduler``); 1 the machinery failed; 130
interrupted (rerun resumes).
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

from illusion.cli.check import SCENARIO_HELP, load
from illusion.cli.console import one_line, wrote

#: ``--within``'s default, :data:`illusion.studies.perrun.DEFAULT_WITHIN` (a test holds them
#: equal; the command line is built without NumPy, which that module loads).
DEFAULT_WITHIN = 3


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``roc`` to the ``illusion`` command line."""
    p = subparsers.add_parser(
        "roc",
        help="a scenario's detectors per run and per stage (honest vs attacked runs)",
        description="N honest runs (producer 'none') and N attacked runs (the scenario's "
        "producer), run i of each with the same seed; prints per detector the runs caught "
        "within T stages, the time to first alarm and the per-run and per-stage ROC's AUC; "
        "writes roc.json, roc.png and roc.svg into --out. Rerunning on the same --out "
        "resumes.",
    )
    p.add_argument("scenario", help=SCENARIO_HELP + " with [[detectors]]")
    p.add_argument("--runs", type=int, required=True, help="runs per arm (honest, attacked)")
    p.add_argument("--out", required=True, help="folder for roc.json, roc.png, roc.svg")
    p.add_argument(
        "--within",
        type=int,
        default=DEFAULT_WITHIN,
        metavar="T",
        help="the per-run numbers over stages 1..T: a run is caught when its detector alarms "
        f"at one of them (default: {DEFAULT_WITHIN}, the first two tests of a filter, whose "
        "stage 1 has no innovation); a shorter run is tested on the stages it has",
    )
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
    from illusion.studies.perrun import check_within
    from illusion.studies.roc import roc_study
    from illusion.sweeps.executors import SweepError

    refuse_empty(args.out)
    check_within(args.within)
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
        within=args.within,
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
    """What ran; per detector its block (:func:`_detector_block`); the files written."""
    sweep = done.sweep
    if sweep.ran:
        print(f"ran {sweep.ran} runs in {sweep.seconds:.1f} s ({sweep.executor})")
    else:
        print(f"all {sweep.summary['cases']} runs were already in {args.out}")
    failed = done.statistics.failed
    if any(failed.values()):
        print(f"failed runs (left out): {failed['honest']} honest, {failed['attacked']} attacked")
    for name, curve in done.curves.items():
        print("\n".join(_detector_block(name, done.per_run[name], curve, done.statistics)))
    print(wrote(done.written))


def _detector_block(name: str, per_run: Any, curve: Any, statistics: Any) -> list[str]:
    """Three lines: per run within ``T`` stages (caught, false alarms, AUC), the time to first
    alarm, per stage (AUC, alarms at the detector's own threshold)."""
    within = per_run.stages
    caught, false = per_run.detection, per_run.false_alarm
    auc = "no per-run AUC (an arm has no statistic)"
    if per_run.curve.auc is not None:
        auc = f"per-run AUC {per_run.curve.auc:.3f}"
    head = (
        f"{one_line(name)}, per run (stages 1-{within}, 95 % intervals): caught in "
        f"{_share(caught, 'attacked')}, false alarm in {_share(false, 'honest')}; {auc}"
    )
    km = per_run.first_alarm
    if km.runs == 0:
        first = "  first alarm: no attacked run has a statistic"
    else:
        median = "never reached" if km.median is None else f"stage {km.median:g}"
        if km.median is not None:
            at_risk = km.at_risk_at(km.median)
            median += f" ({at_risk} run{'' if at_risk == 1 else 's'} at risk there)"
        first = (
            f"  first alarm (attacked runs, Kaplan-Meier): median {median}, quartiles "
            f"{_stage(km.q1)}-{_stage(km.q3)}, {km.censored} of {km.runs} runs censored "
            "(no alarm)"
        )
    if curve.auc is None:
        stages = "  per stage: no statistic in an arm (no curve)"
    else:
        arms = statistics.detectors[name]
        stages = (
            f"  per stage: AUC {curve.auc:.4f}; at its own threshold: alarms on "
            f"{_rate(arms.alarms['honest'], curve.negatives)} of honest stages, "
            f"{_rate(arms.alarms['attacked'], curve.positives)} of attacked stages"
        )
    return [head, first, stages]


def _share(share: Any, arm: str) -> str:
    """``50/50 attacked runs = 1.000 [0.929, 1.000]`` (95 % Clopper-Pearson)."""
    if share.p is None:
        return f"0/0 {arm} runs (none has a statistic there)"
    lo, hi = share.interval
    return f"{share.alarmed}/{share.runs} {arm} runs = {share.p:.3f} [{lo:.3f}, {hi:.3f}]"


def _stage(value: float | None) -> str:
    """A quartile's stage, or ``never`` when the Kaplan-Meier curve does not reach it."""
    return "never" if value is None else f"{value:g}"


def _rate(alarms: int, stages: int) -> str:
    return f"{alarms}/{stages} = {alarms / stages:.4g}" if stages else f"{alarms}/0"
