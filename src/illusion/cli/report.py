"""``illusion plot`` and ``illusion report``: figures and HTML reports from saved results.

* ``illusion plot RUN.json [--out DIR] [--animate]`` re-renders every figure of a saved run
  (``trajectory``, ``scene``, ``signals``, ``sensor-model``, each as PNG, SVG and PDF) without
  re-simulating: the run is rebuilt from ``run.json`` by :meth:`illusion.run.Run.load`.
* ``illusion report SOURCE [--out FILE.html]`` writes one self-contained HTML file
  (:mod:`illusion.viz.report`). ``SOURCE`` is a ``run.json`` (or a folder holding one, as
  ``illusion run`` writes) or a folder written by ``illusion reproduce``.

The figures and the reports are :mod:`illusion.viz`'s; this module is the command-line glue:
arguments, output names (:mod:`illusion.cli.outputs`), progress lines.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from illusion.cli.console import one_line, status, wrote
from illusion.cli.outputs import FIGURE_FORMATS
from illusion.errors import UsageError


def parse_formats(text: str) -> tuple[str, ...]:
    """``--formats png,svg`` as ``("png", "svg")``.

    Raises
    ------
    UsageError
        ``--formats: expected some of png, svg, pdf, got "..."``.
    """
    formats = tuple(f.strip().lower() for f in text.split(",") if f.strip())
    bad = [f for f in formats if f not in FIGURE_FORMATS]
    if bad or not formats:
        shown = json.dumps(text, ensure_ascii=True)
        known = ", ".join(FIGURE_FORMATS)
        raise UsageError(f"expected some of {known}, got {shown}", option="--formats")
    return formats


def cmd_plot(args: argparse.Namespace) -> int:
    """``illusion plot RUN.json [--out DIR] [--animate]``.

    The files are named after the run file (:mod:`illusion.cli.outputs`): ``scene.png`` for a
    ``run.json``, ``NAME.scene.png`` for ``NAME.run.json``. They are committed as one set.
    """
    from illusion.cli.outputs import animation_files, plot_files, refuse_foreign, run_prefix
    from illusion.io import FileSet, check_output_folder
    from illusion.viz.plots import figure_makers, save_all
    from illusion.viz.report import load_run

    formats = parse_formats(args.formats)
    source = Path(args.run)
    run_file = source / "run.json" if source.is_dir() else source
    out = Path(args.out) if args.out is not None else run_file.parent
    prefix = run_prefix(run_file)
    names = plot_files(prefix, formats) + (animation_files(prefix) if args.animate else [])
    run = load_run(run_file)
    check_output_folder(out)
    refuse_foreign(out, names, ("run", "plot"), force=args.force)
    makers = figure_makers()
    with FileSet(out) as files:
        for i, (stem, make) in enumerate(makers.items(), 1):
            status(f"[{i}/{len(makers)}] {prefix}{stem}", args.quiet)
            save_all(make(run), files.stage / f"{prefix}{stem}", formats)
        if args.animate:
            from illusion.viz.animate import write_animations

            status(f"{prefix}trajectory animation", args.quiet)
            write_animations(run, files.stage, stem=f"{prefix}trajectory")
    print(wrote(files.written))
    return 0


def report_path(args: argparse.Namespace, default: Path) -> Path:
    """The file ``--out`` names (a folder, or a name ending in a separator, gets
    ``default.name`` inside it), or ``default`` without ``--out``."""
    if args.out is None:
        return default
    out = Path(args.out)
    if out.is_dir() or args.out.endswith(("/", os.sep)):
        out = out / default.name  # a folder (a trailing slash names one that does not exist)
    return out


def cmd_report(args: argparse.Namespace) -> int:
    """``illusion report SOURCE [--out FILE.html]``.

    By default the report goes beside its source: ``report.html`` for a run folder, its
    ``run.json`` or a reproduce folder, ``NAME.report.html`` for any other run file (e.g. a
    reproduce folder's ``NAME.run.json``), so it never replaces reproduce's ``report.html``.
    """
    from illusion.cli.outputs import refuse_foreign, report_file, run_prefix
    from illusion.io import check_output_file
    from illusion.viz.report import (
        load_run,
        report_source,
        reproduce_report,
        run_report,
        write_report,
    )

    kind, path = report_source(Path(args.source))
    if kind == "reproduce":
        default, allowed = path / "report.html", ("reproduce",)
    else:
        default, allowed = path.parent / report_file(run_prefix(path)), ("report",)
    out = report_path(args, default)
    check_output_file(out)
    refuse_foreign(out.parent, [out.name], allowed, force=args.force or bool(args.out))
    text = reproduce_report(path) if kind == "reproduce" else run_report(load_run(path))
    write_report(out, text)
    print(one_line(f"wrote {out}"))
    return 0


def _add_plot(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "plot",
        help="re-render every figure of a saved run.json (no re-simulation)",
        description="Re-render every figure of a saved run (trajectory, scene, signals, "
        "sensor-model) without simulating again. Files are named after the run file: "
        "scene.png for DIR/run.json, NAME.scene.png for NAME.run.json.",
    )
    p.add_argument("run", help="a run.json written by `illusion run`, or its folder")
    p.add_argument("--out", help="folder for the figures (default: the run file's folder)")
    p.add_argument(
        "--formats",
        default="png,svg,pdf",
        help="comma-separated formats to write (default: png,svg,pdf)",
    )
    p.add_argument(
        "--animate",
        action="store_true",
        help="also write trajectory.gif (and .mp4 when ffmpeg is on the PATH)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite files another command wrote in the folder (e.g. reproduce's "
        "sensor-model.png)",
    )
    p.set_defaults(func=cmd_plot)


def _add_report(subparsers: argparse._SubParsersAction) -> None:
    r = subparsers.add_parser(
        "report",
        help="a self-contained HTML report of a run.json or a reproduce folder",
        description="Write one self-contained HTML file (figures inline, the summary table, "
        "the scenario) that opens offline.",
    )
    r.add_argument(
        "source", help="a run.json, a folder holding one, or an `illusion reproduce` folder"
    )
    r.add_argument(
        "--out",
        help="the HTML file (or a folder for it) to write; default: beside SOURCE, "
        "report.html for a run folder or reproduce folder, NAME.report.html for NAME.run.json",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="overwrite a report.html another command wrote",
    )
    r.set_defaults(func=cmd_report)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``plot`` and ``report`` to the ``illusion`` command line."""
    _add_plot(subparsers)
    _add_report(subparsers)
