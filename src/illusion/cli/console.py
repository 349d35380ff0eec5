"""What the command line prints: one line per message, help without markup, progress lines.

Standard library only (and :mod:`illusion.errors`): every command imports this, ``check`` too.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any, NoReturn

from illusion import errors


def one_line(text: object) -> str:
    """``text`` on one line: newlines and other non-printable characters shown escaped."""
    return errors.one_line(str(text))


def error(message: object) -> None:
    """``error: MESSAGE`` on stderr, on one line."""
    print(f"error: {one_line(message)}", file=sys.stderr)


def status(message: str, quiet: bool) -> None:
    """A progress line on stderr (nothing with ``--quiet``)."""
    if not quiet:
        print(one_line(message), file=sys.stderr, flush=True)


def wrote(paths: list[Path]) -> str:
    """``wrote DIR/: a, b, c`` for files of one folder, else every path."""
    folders = {p.parent for p in paths}
    if len(folders) == 1:
        (folder,) = folders
        return one_line(f"wrote {folder}/: " + ", ".join(p.name for p in paths))
    return one_line("wrote " + ", ".join(str(p) for p in paths))


# ---------------------------------------------------------------------------------------------
# The parser: one-line usage errors, plain-text help with the defaults


_RST = (
    (re.compile(r":[a-z]+(?::[a-z]+)?:`~?([^`]+)`"), r"\1"),  # :class:`Run` -> Run
    (re.compile(r"``([^`]+)``"), r"\1"),  # ``x`` -> x
)


def plain(text: str) -> str:
    """Help text without reStructuredText markup (roles such as ``:class:`x``` and literals become
    their text)."""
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


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one :class:`~illusion.errors.UsageError` line and
    whose help carries no markup."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """``PROG: what argparse refused (see `PROG --help`)``, as a usage error (exit 2)."""
        raise errors.UsageError(f"{self.prog}: {message} (see `{self.prog} --help`)")

    def format_help(self) -> str:
        return plain(super().format_help())

    def format_usage(self) -> str:
        return plain(super().format_usage())
