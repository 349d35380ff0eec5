"""The `illusion` command line: the parser, the error boundary, :func:`main`.

Exit codes: 0 success (a run that ends early is a result); 2 bad input or usage, with one line
`error: FILE: field.path: what is wrong` or `error: --out PATH: what is wrong` (an output path
that cannot be written is usage, found before anything runs); 1 what goes wrong while running
(a numerical failure, a disk that fills), with one line; 130 interrupted (Ctrl-C). Never a
traceback: every failure is one line on stderr, and what the user wrote is quoted so that it
cannot add lines.

Each command is a module with ``register(subparsers)`` whose own imports are the standard
library: what a command needs (the core, matplotlib, tqdm) it imports when it runs, so
``illusion check`` loads no figure library. Commands of other parts of the package
(:data:`PLUGIN_COMMANDS`) are imported only when named, or to list every command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import signal
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from illusion import __version__
from illusion.cli.console import Parser, error, one_line
from illusion.errors import (
    IllusionError,
    InputError,
    NumericalError,
    ScenarioWarning,
    UsageError,
)

EXAMPLES = """\
examples:
  illusion reproduce --out out/paper       the paper's examples, paper beside ours
  illusion check scenarios/paper-lqr.toml  validate a scenario file
  illusion run scenarios/paper-lqr.toml --out out/lqr
  illusion report out/lqr                  an HTML report of that run

`illusion COMMAND --help` describes a command and its options."""

#: The commands of the command line, in the order of its help: modules of this package.
COMMANDS = (
    "illusion.cli.run",
    "illusion.cli.check",
    "illusion.cli.reproduce",
    "illusion.cli.report",
    "illusion.cli.roc",
    "illusion.cli.reach",
    "illusion.cli.scenarios",
    "illusion.cli.summary",
)
#: Commands of other parts of the package, by name: module with ``register(subparsers)``.
PLUGIN_COMMANDS = {"sweep": "illusion.sweeps.command"}


# ---------------------------------------------------------------------------------------------
# The parser


def _register_plugins(sub: argparse._SubParsersAction) -> None:
    for module in PLUGIN_COMMANDS.values():
        try:
            register = importlib.import_module(module).register
        except ModuleNotFoundError as exc:
            if exc.name != module:  # a missing dependency inside the module is a real error
                raise
            continue
        register(sub)


def parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``illusion`` parser; for ``command`` (one of :data:`COMMANDS`') only what it needs.

    Without ``command``, or for another word (a plugin's, or a mistyped one, which the error
    then lists every command for), the plugins are registered too.
    """
    p = Parser(
        prog="illusion",
        description="Simulate sensor-induced illusions on robots (Medici, LaValle, Sakcak).",
        epilog=EXAMPLES,
    )
    p.add_argument("--version", action="version", version=f"illusion {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for module in COMMANDS:
        importlib.import_module(module).register(sub)
    if command is None or command not in sub.choices:
        _register_plugins(sub)
    return p


def command_word(argv: Sequence[str]) -> str | None:
    """The command ``argv`` names: its first word that is not an option (``illusion`` itself
    takes no option with a value), or None."""
    return next((a for a in argv if not a.startswith("-")), None)


# ---------------------------------------------------------------------------------------------
# The error boundary


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Our warnings (:class:`ScenarioWarning`) as one line ``warning: ...`` on stderr.

    A library's warning (numpy's ``RuntimeWarning: overflow ...``, matplotlib's font notes) is
    not the user's business: it is dropped, or shown as ``warning: (Category) ...`` with
    ``ILLUSION_TRACEBACK=1``.
    """
    if issubclass(category, ScenarioWarning):
        text = message.line() if hasattr(message, "line") else str(message)
        print(f"warning: {one_line(text)}", file=sys.stderr)
    elif os.environ.get("ILLUSION_TRACEBACK"):
        print(f"warning: ({category.__name__}) {one_line(message)}", file=sys.stderr)


def _usable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return os.access(folder, os.W_OK) and folder.is_dir()
    except OSError:
        return False


def private_mplconfigdir() -> str | None:
    """Point ``MPLCONFIGDIR`` at a private temporary folder when matplotlib's cannot be written.

    Matplotlib otherwise makes one itself and logs two lines about it on every command. Its
    folders are ``$MPLCONFIGDIR``, else ``$XDG_CONFIG_HOME/matplotlib`` (``~/.config``) and
    ``$XDG_CACHE_HOME/matplotlib`` (``~/.cache``). Call before matplotlib is imported; returns
    the folder made, or None when the configured ones are usable.
    """
    if "matplotlib" in sys.modules:
        return None
    configured = os.environ.get("MPLCONFIGDIR")
    if configured:
        candidates = [Path(configured)]
    else:
        home = Path(os.path.expanduser("~"))
        candidates = [
            Path(os.environ.get("XDG_CONFIG_HOME") or home / ".config") / "matplotlib",
            Path(os.environ.get("XDG_CACHE_HOME") or home / ".cache") / "matplotlib",
        ]
    if all(_usable(folder) for folder in candidates):
        return None
    import atexit
    import shutil
    import tempfile

    private = tempfile.mkdtemp(prefix="illusion-matplotlib-")
    atexit.register(shutil.rmtree, private, ignore_errors=True)
    os.environ["MPLCONFIGDIR"] = private
    return private


def empty_option(args: argparse.Namespace, option: str = "out") -> None:
    """Refuse an empty ``--out ""``: never read as the current folder.

    Raises
    ------
    UsageError
        ``--out: is empty; name a folder (--out . for the current one)``.
    """
    from illusion.io import refuse_empty

    refuse_empty(getattr(args, option, None), f"--{option}")


def _os_error(exc: OSError) -> str:
    """``FILE: reason``; a file in a staging folder is named where it was going."""
    from illusion.io import STAGING_PREFIX

    reason = exc.strerror or exc.__class__.__name__
    where = exc.filename
    if where is None:
        return reason
    where = re.sub(rf"[/\\]{re.escape(STAGING_PREFIX)}[^/\\]+", "", str(where))
    return f"{where}: {reason}"


def _dispatch(argv: list[str]) -> int:
    """Parse ``argv`` and run its command (help without one)."""
    p = parser(command_word(argv))
    args = p.parse_args(argv)
    if args.command is None:
        p.print_help()
        return 0
    empty_option(args)
    from illusion.cli.notices import console

    # Every command says a compilation or a calibration before it starts (nothing with
    # --quiet); a command's own console block inside adds nothing.
    with console(getattr(args, "quiet", False)):
        return args.func(args)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (every failure is one line on stderr)."""
    private_mplconfigdir()
    argv = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return _dispatch(argv)
        except (UsageError, InputError) as exc:
            error(exc.line())
            return 2
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
        except NumericalError as exc:
            error(exc)
            return 1
        except OSError as exc:  # a disk that fills, a folder removed while running
            error(_os_error(exc))
            return 1
        except IllusionError as exc:
            error(exc)
            return 1
        except RecursionError:
            error("input nested too deeply")
            return 2
        except MemoryError:
            error("out of memory")
            return 1
        except Exception as exc:  # the boundary: a bug must still be one line
            if os.environ.get("ILLUSION_TRACEBACK"):
                raise
            error(
                f"internal error: {exc.__class__.__name__}: {exc} "
                "(rerun with ILLUSION_TRACEBACK=1 for the traceback, and please report it)"
            )
            return 1


def entry() -> NoReturn:
    """The process's entry point (the ``illusion`` script and ``python -m illusion.cli``).

    :func:`main` and then the exit. Once :func:`main` has returned, its work is done (the
    exit code and the line saying so are out): a Ctrl-C from then on, while Python shuts down
    (a pool's threads joined, files closed), is ignored rather than killing the process by
    SIGINT, so that every Ctrl-C ends in exit 130 with at most one line, or in the code of the
    work it came too late for.
    """
    code = 130
    try:
        code = main()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except KeyboardInterrupt:  # in the instants between main's own boundary and the line above
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise SystemExit(code)


if __name__ == "__main__":
    entry()
