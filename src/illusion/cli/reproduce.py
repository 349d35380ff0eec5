"""``illusion reproduce``: the paper's examples, the paper's numbers beside ours, and a report."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from illusion.cli.console import one_line, status

if TYPE_CHECKING:
    from illusion.run import Run


def write_reproduce(runs: dict[str, Run], stage: Path, quiet: bool) -> None:
    """Into ``stage``: per run ``NAME.run.json`` and the figures ``NAME`` and ``NAME-scene``
    (png, svg, pdf), then ``sensor-model.*``, ``summary.json`` and ``report.html``."""
    from illusion.io import write_json
    from illusion.reproduce import summary
    from illusion.viz.plots import (
        figure_run,
        figure_scene,
        figure_sensor_model,
        save_all,
        sensor_example,
    )
    from illusion.viz.report import reproduce_report, write_report

    for i, (name, run) in enumerate(runs.items(), 1):
        status(f"[{i}/{len(runs)}] {name}: figures", quiet)
        write_json(stage / f"{name}.run.json", run.to_json())
        save_all(figure_run(run), stage / name)  # NAME.png, NAME.svg, NAME.pdf
        save_all(figure_scene(run), stage / f"{name}-scene")
    example = sensor_example(next(iter(runs.values()))) if runs else None
    save_all(figure_sensor_model(example), stage / "sensor-model")
    write_json(stage / "summary.json", summary(runs))
    status("report.html", quiet)
    write_report(stage / "report.html", reproduce_report(stage))


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Run every example of :data:`illusion.reproduce.PAPER`, write its files as one set and
    print the paper-beside-ours table."""
    from illusion.cli.outputs import refuse_foreign, reproduce_files
    from illusion.io import FileSet, check_output_folder
    from illusion.reproduce import PAPER, reproduce_runs, table

    out = check_output_folder(args.out)
    members = reproduce_files(PAPER)
    refuse_foreign(out, members, ("reproduce",), force=args.force)
    total = len(PAPER)

    def progress(i: int, name: str) -> None:
        status(f"[{i}/{total}] {name}: running", args.quiet)

    runs = reproduce_runs(on_run=progress)
    with FileSet(out, members=members, marker="summary.json") as files:
        write_reproduce(runs, files.stage, args.quiet)
    print(table(runs))
    print()
    print(
        one_line(
            f"wrote {out / 'summary.json'}, {out / 'report.html'}, and per run NAME.run.json "
            f"and the figures NAME and NAME-scene (png, svg, pdf) in {out}/"
        )
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``reproduce`` to the ``illusion`` command line."""
    rp = subparsers.add_parser(
        "reproduce",
        help="the paper's examples, paper beside ours",
        description="Run the paper's examples; print the paper's numbers beside ours and write "
        "summary.json, one NAME.run.json and figures per example, and report.html.",
    )
    rp.add_argument("--out", default="out/paper", help="folder for the files")
    rp.add_argument("--quiet", action="store_true", help="no progress lines")
    rp.add_argument(
        "--force",
        action="store_true",
        help="overwrite files another command wrote in --out (a run folder's report.html)",
    )
    rp.set_defaults(func=cmd_reproduce)
