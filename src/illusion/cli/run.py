"""``illusion run SCENARIO --out DIR``: one closed-loop run, its files written as one set."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from illusion.cli.check import SCENARIO_HELP, load, load_parts
from illusion.cli.console import error, wrote

if TYPE_CHECKING:
    from illusion.run import Run


@contextmanager
def _stage_progress(name: str, quiet: bool) -> Iterator[Callable[[int], None] | None]:
    """A progress bar of stages on stderr, shown only for runs that take more than a second."""
    if quiet:
        yield None
        return
    from tqdm import tqdm

    with tqdm(desc=name, unit=" stages", delay=1.0, leave=False, file=sys.stderr) as bar:
        yield lambda k: bar.update(1)


def write_run(run: Run, out: Path, *, animate: bool = False) -> list[Path]:
    """``run.json``, ``trajectory.csv`` and ``trajectory.png`` (README "Command line"), as one set.

    With ``animate``, ``trajectory.gif`` (and ``.mp4`` with ffmpeg) too. The files are
    committed together (:class:`illusion.io.FileSet`, ``run.json`` last); files of an older
    run in ``out`` that this one does not write (an animation, the figures of ``illusion plot``
    and the ``report.html`` of that run) are removed, so the folder never mixes two runs.
    Returns the files written.
    """
    from illusion.cli.outputs import RUN_FILES, owners, plot_files
    from illusion.io import FileSet, write_csv, write_json
    from illusion.viz.plots import figure_run, save_figure

    claimed = owners(out)
    stale = [n for n in (*plot_files(""), "report.html") if claimed.get(n) in ("plot", "report")]
    with FileSet(out, members=(*RUN_FILES, *stale), marker="run.json") as files:
        write_json(files.stage / "run.json", run.to_json())
        columns = run.trajectory_columns()
        rows = ([k + 1, *row] for k, row in enumerate(zip(*columns.values(), strict=True)))
        write_csv(files.stage / "trajectory.csv", ["stage", *columns], rows)
        save_figure(figure_run(run), files.stage / "trajectory.png")
        if animate:
            from illusion.viz.animate import write_animations

            write_animations(run, files.stage)
    return files.written


def cmd_run(args: argparse.Namespace) -> int:
    """Simulate, write the run's files, print the run and what was written.

    Exit 0, also for a run that ends early (a result); 1 when it ended ``numerical``.
    """
    from illusion.cli.notices import console
    from illusion.io import check_output_folder

    scenario = load(args.scenario, args.solver)
    out = check_output_folder(args.out)  # before the simulation: a usage error, exit 2
    with console(args.quiet):  # a calibration or a compilation says so before it starts
        return _simulate_and_write(scenario, args, out)


def _simulate_and_write(scenario, args: argparse.Namespace, out: Path) -> int:
    from illusion.errors import InputError
    from illusion.loop import simulate

    # The parts as `check` builds them (and checks how they fit), calibrated: exit 2 here.
    parts = load_parts(scenario, args.scenario, calibrate=True)
    with _stage_progress(scenario.name, args.quiet) as on_stage:
        try:
            run = simulate(
                scenario,
                receiver=parts.receiver,
                producer=parts.producer,
                world=parts.world,
                detectors=parts.detectors,
                on_stage=on_stage,
            )
        except InputError as exc:  # raised while building the parts: this file's fault
            raise exc if exc.file else exc.with_file(args.scenario) from None
    written = write_run(run, out, animate=args.animate)
    _warn_lag(run, args.scenario)
    print(repr(run))
    print(wrote(written))
    if getattr(run, "outcome", None) == "numerical":
        error(f"{scenario.name}: {run.reason}")  # the reason names what failed
        return 1
    return 0


def _warn_lag(run: Run, file: str) -> None:
    """A reference the robot did not follow: one warning naming where it fell behind (the
    run's ``tracking_lag`` keeps the numbers)."""
    behind = getattr(run, "tracking_lag", None)
    if behind is not None:
        import warnings

        from illusion.producers.tracking import TrackingWarning

        warnings.warn(
            TrackingWarning("producer.reference", f"not followed: {behind.describe()}", file),
            stacklevel=2,
        )


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``run`` to the ``illusion`` command line."""
    r = subparsers.add_parser(
        "run",
        help="one closed-loop run of a scenario",
        description="One closed-loop run of a scenario; writes run.json, trajectory.csv and "
        "trajectory.png into --out.",
    )
    r.add_argument("scenario", help=SCENARIO_HELP)
    r.add_argument(
        "--out", required=True, help="folder for run.json, trajectory.csv and trajectory.png"
    )
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--solver",
        help="C-OPT solver of an MPC producer, replacing producer.solver "
        "(auto, riccati, daqp, osqp, cvxopt; default: the scenario's)",
    )
    r.add_argument(
        "--animate",
        action="store_true",
        help="also write trajectory.gif (and trajectory.mp4 when ffmpeg is on the PATH)",
    )
    r.set_defaults(func=cmd_run)
