"""``illusion summary DIR [--by FIELD] [--bins B]``: the per-condition table of a sweep folder.

Prints the table ``illusion sweep`` prints at its end (:mod:`illusion.sweeps.conditions`) from
a sweep's or study's folder (``illusion sweep --out DIR``, ``illusion roc --out DIR``),
finished or partial: a sweep still running, or stopped, is summarised over the rows its
``results.csv`` holds so far (a torn last line left out), and the first line says how many of
the cases those are. Nothing is written. ``--by FIELD`` prints one field's rows (``all``,
``grid``, a varied field, or a random field's column such as ``receiver.start.0``).

Exit codes: 0 printed; 2 no such folder, no ``results.csv`` or ``sweep.json`` in it, an
unknown ``--by`` field (the line names the fields there are), a bad ``--bins``, or a damaged
file (naming it and the line). Every error is one line.
"""

from __future__ import annotations

import argparse

#: :data:`illusion.sweeps.conditions.DEFAULT_BINS`, named here so that building the parser
#: imports nothing beyond the standard library (a test checks that the two agree).
DEFAULT_BINS = 4


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``summary`` to the ``illusion`` command line."""
    p = subparsers.add_parser(
        "summary",
        help="the per-condition table of a sweep or study folder, finished or partial",
        description="Print the per-condition table (success, goal error, alarm rates, with "
        "intervals; run.seed pooled) of a sweep or study folder, from the rows its "
        "results.csv holds so far.",
    )
    p.add_argument("folder", metavar="DIR", help="the --out folder of illusion sweep or roc")
    p.add_argument(
        "--by",
        metavar="FIELD",
        default=None,
        help="only this field's rows (all, grid, a varied field, a random field's column)",
    )
    p.add_argument(
        "--bins",
        type=int,
        default=DEFAULT_BINS,
        help=f"quantile bins of each [random] field (default {DEFAULT_BINS})",
    )
    p.set_defaults(func=cmd_summary)


def _pick(rows: list[dict], field: str) -> list[dict]:
    """The rows of ``field`` (a field's path also picks its columns' rows), else an error."""
    from illusion.errors import UsageError, quote

    picked = [r for r in rows if r["field"] == field or r["field"].startswith(field + ".")]
    if picked:
        return picked
    there = list(dict.fromkeys(r["field"] for r in rows))
    raise UsageError(
        f"no field {quote(field)} in this folder's table; its fields: "
        + ", ".join(quote(f) for f in there),
        "--by",
    )


def cmd_summary(args: argparse.Namespace) -> int:
    """Read the folder, print what it holds and the table (or one field's rows)."""
    from illusion.cli.console import one_line
    from illusion.sweeps.conditions import MAX_PRINTED_ROWS, check_bins, format_table
    from illusion.sweeps.folder import read_folder

    check_bins(args.bins)
    folder = read_folder(args.folder)
    rows = folder.table(args.bins)
    if args.by is not None:
        rows = _pick(rows, args.by)
    done, cases = len(folder.results), len(folder.sweep)
    state = "complete" if folder.complete else "partial: still running, or stopped"
    failed = int(folder.results.failed.sum())
    print(
        one_line(
            f"{folder.sweep.name}: {done} of {cases} cases in results.csv ({state}; "
            f"{failed} failed)"
        )
    )
    for line in format_table(rows, max_rows=len(rows) if args.by else MAX_PRINTED_ROWS):
        print(line)
    return 0
