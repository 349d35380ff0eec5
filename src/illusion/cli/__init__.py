"""The `illusion` command line.

Exit codes: 0 success (a run that ends early is a result); 2 bad input or usage, with one line
`error: FILE: field.path: what is wrong` (an output path that cannot be written is usage,
found before anything runs); 1 what goes wrong while running (a numerical failure, a disk
that fills), with one line; 130 interrupted (Ctrl-C). Never a traceback: every failure is one
line on stderr, and what the user wrote is quoted so that it cannot add lines.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from illusion import __version__, errors
from illusion.errors import IllusionError, NumericalError, ScenarioError

EXAMPLES = """\
examples:
  illusion reproduce --out out/paper       the paper's examples, paper beside ours
  illusion check scenarios/paper-lqr.toml  validate a scenario file
  illusion run scenarios/paper-lqr.toml --out out/lqr
  illusion report out/lqr                  an HTML report of that run

`illusion COMMAND --help` describes a command and its options."""

# ---------------------------------------------------------------------------------------------
# One line per message


def one_line(text: object) -> str:
    """``text`` on one line: newlines and other non-printable characters shown escaped."""
    return errors.one_line(str(text))


def _error(message: object) -> None:
    print(f"error: {one_line(message)}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------
# The parser: one-line usage errors, plain-text help with the defaults


_RST = (
    (re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`]+)`"), r"\1"),  # :class:`Run` -> Run
    (re.compile(r"``([^`]+)``"), r"\1"),  # ``x`` -> x
)


def plain(text: str) -> str:
    """Help text without reStructuredText markup (``x`` and :class:`x` become x)."""
    for pattern, repl in _RST:
        text = pattern.sub(repl, text)
    return text


class HelpFormatter(argparse.HelpFormatter):
    """Wraps one-paragraph descriptions, keeps laid-out ones (the examples) as written, and
    adds ``(default: X)`` where a help text does not say its default."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:  # laid out by hand
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            default not in (None, False, True, (), [], "", argparse.SUPPRESS)
            and not action.required
            and action.option_strings
            and "default" not in text.lower()
            and str(default) not in text
        ):
            text += " (default: %(default)s)"
        return text


class UsageError(Exception):
    """A command line that argparse refused."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and whose help carries no markup."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, message)

    def format_help(self) -> str:
        return plain(super().format_help())

    def format_usage(self) -> str:
        return plain(super().format_usage())


# ---------------------------------------------------------------------------------------------
# Progress and output


def status(message: str, quiet: bool) -> None:
    """A progress line on stderr (nothing with ``--quiet``)."""
    if not quiet:
        print(one_line(message), file=sys.stderr, flush=True)


@contextmanager
def _stage_progress(name: str, quiet: bool):
    """A progress bar of stages on stderr, shown only for runs that take more than a second."""
    if quiet:
        yield None
        return
    from tqdm import tqdm

    with tqdm(desc=name, unit=" stages", delay=1.0, leave=False, file=sys.stderr) as bar:
        yield lambda k: bar.update(1)


def wrote(paths: list[Path]) -> str:
    """``wrote DIR/: a, b, c`` for files of one folder, else every path."""
    folders = {p.parent for p in paths}
    if len(folders) == 1:
        (folder,) = folders
        return one_line(f"wrote {folder}/: " + ", ".join(p.name for p in paths))
    return one_line("wrote " + ", ".join(str(p) for p in paths))


def write_run(run, out: Path, *, animate: bool = False) -> list[Path]:
    """``run.json``, ``trajectory.csv`` and ``trajectory.png`` of INTERFACE.md, as one set.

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


# ---------------------------------------------------------------------------------------------
# The commands


def _load(path: str, solver: str | None = None):
    """Load a scenario; ``--solver`` replaces ``producer.solver`` (validated like the file)."""
    from illusion.config.scenario import load_scenario

    scenario = load_scenario(path)
    if solver is not None:  # warns only if the solver does not apply (an LQR producer)
        scenario = scenario.with_changes({"producer.solver": solver}, file=f"{path} (--solver)")
    return scenario


def cmd_run(args: argparse.Namespace) -> int:
    from illusion.io import check_output_folder
    from illusion.loop import simulate

    scenario = _load(args.scenario, args.solver)
    out = check_output_folder(args.out)  # before the simulation: a usage error, exit 2
    with _stage_progress(scenario.name, args.quiet) as on_stage:
        try:
            run = simulate(scenario, on_stage=on_stage)
        except ScenarioError as exc:  # raised while building the parts: this file's fault
            raise exc if exc.file else exc.with_file(args.scenario) from None
    written = write_run(run, out, animate=args.animate)
    print(repr(run))
    print(wrote(written))
    if getattr(run, "outcome", None) == "numerical":
        _error(f"{scenario.name}: {run.reason}")  # the reason names what failed
        return 1
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    scenario = _load(args.scenario)
    kinds = f"{scenario.receiver.model} receiver, {scenario.producer.policy} producer"
    print(f"{one_line(args.scenario)}: ok ({kinds})")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from illusion.cli.outputs import refuse_foreign, reproduce_files
    from illusion.io import FileSet, check_output_folder, write_json
    from illusion.reproduce import PAPER, reproduce_runs, summary, table
    from illusion.viz.plots import (
        figure_run,
        figure_scene,
        figure_sensor_model,
        save_all,
        sensor_example,
    )
    from illusion.viz.report import reproduce_report, write_report

    out = check_output_folder(args.out)
    members = reproduce_files(PAPER)
    refuse_foreign(out, members, ("reproduce",), force=args.force)
    total = len(PAPER)

    def progress(i: int, name: str) -> None:
        status(f"[{i}/{total}] {name}: running", args.quiet)

    runs = reproduce_runs(on_run=progress)
    with FileSet(out, members=members, marker="summary.json") as files:
        stage = files.stage
        for i, (name, run) in enumerate(runs.items(), 1):
            status(f"[{i}/{len(runs)}] {name}: figures", args.quiet)
            write_json(stage / f"{name}.run.json", run.to_json())
            save_all(figure_run(run), stage / name)  # NAME.png, NAME.svg, NAME.pdf
            save_all(figure_scene(run), stage / f"{name}-scene")
        example = sensor_example(next(iter(runs.values()))) if runs else None
        save_all(figure_sensor_model(example), stage / "sensor-model")
        write_json(stage / "summary.json", summary(runs))
        status("report.html", args.quiet)
        write_report(stage / "report.html", reproduce_report(stage))
    print(table(runs))
    print()
    print(
        one_line(
            f"wrote {out / 'summary.json'}, {out / 'report.html'}, and per run NAME.run.json "
            f"and the figures NAME and NAME-scene (png, svg, pdf) in {out}/"
        )
    )
    return 0


#: Modules that add their own subcommands: each has ``register(subparsers)``.
PLUGIN_COMMANDS = ("illusion.viz.report", "illusion.sweeps.command", "illusion.bench")
#: Plugin commands whose ``--out`` is a folder, checked here before they run (``sweep``
#: checks its own, with its own message).
PLUGIN_OUTPUT_FOLDERS = ("bench",)


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="illusion",
        description="Simulate sensor-induced illusions on robots (Medici, LaValle, Sakcak).",
        epilog=EXAMPLES,
    )
    p.add_argument("--version", action="version", version=f"illusion {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    r = sub.add_parser(
        "run",
        help="one closed-loop run of a scenario",
        description="One closed-loop run of a scenario; writes run.json, trajectory.csv and "
        "trajectory.png into --out.",
    )
    r.add_argument(
        "scenario", help="a scenario file (TOML), or the name of a shipped one (paper-lqr)"
    )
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
    c = sub.add_parser(
        "check",
        help="validate a scenario file only",
        description="Validate a scenario file; prints one line, writes nothing.",
    )
    c.add_argument(
        "scenario", help="a scenario file (TOML), or the name of a shipped one (paper-lqr)"
    )
    c.set_defaults(func=cmd_check)
    rp = sub.add_parser(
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
    for module in PLUGIN_COMMANDS:
        try:
            register = importlib.import_module(module).register
        except ModuleNotFoundError as exc:
            if exc.name != module:  # a missing dependency inside the module is a real error
                raise
            continue
        register(sub)
    return p


# ---------------------------------------------------------------------------------------------
# The error boundary


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Our warnings (:class:`ScenarioWarning`) as one line ``warning: ...`` on stderr.

    A library's warning (numpy's ``RuntimeWarning: overflow ...``, matplotlib's font notes) is
    not the user's business: it is dropped, or shown as ``warning: (Category) ...`` with
    ``ILLUSION_TRACEBACK=1``.
    """
    from illusion.errors import ScenarioWarning

    if issubclass(category, ScenarioWarning):
        text = message.line() if hasattr(message, "line") else str(message)
        print(f"warning: {one_line(text)}", file=sys.stderr)
    elif os.environ.get("ILLUSION_TRACEBACK"):
        print(f"warning: ({category.__name__}) {one_line(message)}", file=sys.stderr)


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
    for folder in candidates:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            usable = os.access(folder, os.W_OK) and folder.is_dir()
        except OSError:
            usable = False
        if not usable:
            break
    else:
        return None
    import atexit
    import shutil
    import tempfile

    private = tempfile.mkdtemp(prefix="illusion-matplotlib-")
    atexit.register(shutil.rmtree, private, ignore_errors=True)
    os.environ["MPLCONFIGDIR"] = private
    return private


def empty_option(args: argparse.Namespace, option: str = "out") -> str | None:
    """The one-line error for an empty ``--out ""`` (else None): never the current folder."""
    value = getattr(args, option, None)
    if isinstance(value, str) and not value.strip():
        return f"--{option}: is empty; name a folder (--{option} . for the current one)"
    return None


def _os_error(exc: OSError) -> str:
    """``FILE: reason``; a file in a staging folder is named where it was going."""
    from illusion.io import STAGING_PREFIX

    reason = exc.strerror or exc.__class__.__name__
    where = exc.filename
    if where is None:
        return reason
    where = re.sub(rf"[/\\]{re.escape(STAGING_PREFIX)}[^/\\]+", "", str(where))
    return f"{where}: {reason}"


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (every failure is one line on stderr)."""
    private_mplconfigdir()
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            p = parser()
            args = p.parse_args(argv)
            if args.command is None:
                p.print_help()
                return 0
            empty = empty_option(args)
            if empty is not None:
                _error(empty)
                return 2
            if args.command in PLUGIN_OUTPUT_FOLDERS and getattr(args, "out", None):
                from illusion.io import check_output_folder

                check_output_folder(args.out)  # before the command runs: exit 2
            return args.func(args)
        except UsageError as exc:
            _error(f"{exc.prog}: {exc} (see `{exc.prog} --help`)")
            return 2
        except ScenarioError as exc:
            _error(exc.line())
            return 2
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return 130
        except NumericalError as exc:
            _error(exc)
            return 1
        except OSError as exc:  # a disk that fills, a folder removed while running
            _error(_os_error(exc))
            return 1
        except IllusionError as exc:
            _error(exc)
            return 1
        except RecursionError:
            _error("input nested too deeply")
            return 2
        except MemoryError:
            _error("out of memory")
            return 1
        except Exception as exc:  # the boundary: a bug must still be one line
            if os.environ.get("ILLUSION_TRACEBACK"):
                raise
            _error(
                f"internal error: {exc.__class__.__name__}: {exc} "
                "(rerun with ILLUSION_TRACEBACK=1 for the traceback, and please report it)"
            )
            return 1


if __name__ == "__main__":
    sys.exit(main())
