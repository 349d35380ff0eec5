"""``illusion scenarios``: the shipped scenarios and sweeps; show one, copy one to edit.

    illusion scenarios                          one line each: NAME  KIND  DESCRIPTION
    illusion scenarios show NAME                the file as shipped, byte for byte
    illusion scenarios copy NAME [DEST] [--force] [--with-base]

``copy`` writes ``DEST`` (a file, or a folder that receives ``NAME.toml``; the current folder
by default) and refuses to overwrite a file without ``--force``. A sweep's copy names its base
scenario ``BASE.toml``: the one beside it when there is one (``--with-base`` copies it there
too), else the shipped one, so ``illusion sweep COPY`` runs from any folder
(:mod:`illusion.config.shipped`). Exit codes: 0 done; 2 an unknown NAME (the line names the
closest, or every name), a file that exists, a DEST that cannot be written.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import sys

from illusion.cli.console import one_line


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``scenarios`` (and its ``list``, ``show``, ``copy``) to the command line."""
    p = subparsers.add_parser(
        "scenarios",
        help="list the shipped scenarios and sweeps; show one, copy one to edit",
        description="The scenarios and sweeps shipped with illusion, one line each (name, "
        "kind, description); `show NAME` prints one as shipped, `copy NAME [DEST]` writes a "
        "copy to edit.",
    )
    actions = p.add_subparsers(
        dest="action",
        metavar="ACTION",
        title="actions",
        help="list (without an action too), show NAME, copy NAME [DEST]",
    )
    actions.add_parser(
        "list",
        help="one line per shipped file: name, kind, description (the default)",
        description="One line per shipped scenario and sweep: name, kind, description.",
    )
    show = actions.add_parser(
        "show",
        help="print a shipped file as shipped",
        description="Print a shipped scenario or sweep file, byte for byte.",
    )
    show.add_argument("name", metavar="NAME", help="a name that `illusion scenarios` lists")
    copy = actions.add_parser(
        "copy",
        help="write a copy of a shipped file to edit",
        description="Write a copy of a shipped scenario or sweep to edit. DEST is a file, or "
        "a folder (an existing one, one ending in /, or a new name without .toml) that "
        "receives NAME.toml. A sweep's copy finds its base scenario BASE.toml beside it if "
        "there is one, else the shipped one.",
    )
    copy.add_argument("name", metavar="NAME", help="a name that `illusion scenarios` lists")
    copy.add_argument(
        "dest", metavar="DEST", nargs="?", default=None, help="file or folder (default: .)"
    )
    copy.add_argument("--force", action="store_true", help="overwrite a file that exists")
    copy.add_argument(
        "--with-base",
        action="store_true",
        help="a sweep: copy its base scenario beside it too, to edit both",
    )
    p.set_defaults(func=cmd_scenarios)


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Run the action ``args.action`` (``list`` when none); returns 0, or raises for exit 2."""
    if args.action == "show":
        return _show(args.name)
    if args.action == "copy":
        return _copy(args.name, args.dest, force=args.force, with_base=args.with_base)
    return _list()


def _find(name: str):
    """The shipped file; an unknown name is a usage error (one line, exit 2)."""
    from illusion.config.shipped import closest_names, find_shipped
    from illusion.errors import InputError, UsageError

    try:
        return find_shipped(name)
    except InputError as exc:
        hint = " (`illusion scenarios` lists them all)" if closest_names(name) else ""
        raise UsageError(exc.message + hint) from None


def _list() -> int:
    """``NAME  KIND  DESCRIPTION``, one line per shipped file, columns aligned; on a terminal
    each line is cut to its width (``...``), into a pipe or a file it is whole."""
    from illusion.config.shipped import shipped_files

    items = shipped_files()
    width = max((len(item.name) for item in items), default=0)
    columns = shutil.get_terminal_size().columns if sys.stdout.isatty() else None
    for item in items:
        line = one_line(f"{item.name:<{width}}  {item.kind:<8}  {item.description}")
        if columns is not None and len(line) > columns:
            line = line[: max(columns - 3, width + 12)].rstrip() + "..."
        print(line)
    return 0


def _show(name: str) -> int:
    """Write the file's bytes to stdout unchanged."""
    data = _find(name).read_bytes()
    sys.stdout.flush()
    buffer = getattr(sys.stdout, "buffer", None)
    if buffer is None:  # a text-only stream (a caller's StringIO)
        sys.stdout.write(data.decode("utf-8"))
    else:
        buffer.write(data)
        buffer.flush()
    return 0


def _copy(name: str, dest: str | None, *, force: bool, with_base: bool) -> int:
    """Write the copy (and its base with ``--with-base``); say what was written and how to
    run it."""
    from illusion.config.shipped import copy_shipped, sweep_base

    item = _find(name)
    written = copy_shipped(item.name, dest, force=force, with_base=with_base)
    target = written[0]
    if item.kind == "sweep":
        base = sweep_base(item)
        where = (
            f"{base.file_name} beside it"
            if with_base
            else f"{base.file_name} beside it if there is one, else the shipped {base.name}"
        )
        print(one_line(f"wrote {target} (sweep {item.name}; its base scenario: {where})"))
        if with_base:
            print(one_line(f"wrote {written[1]} (scenario {base.name})"))
        command = f"illusion sweep {shlex.quote(str(target))} --out out/{item.path.stem}"
    else:
        print(one_line(f"wrote {target} (scenario {item.name})"))
        command = f"illusion run {shlex.quote(str(target))} --out out/{item.path.stem}"
    print(one_line(f"edit it, then: {command}"))
    return 0
