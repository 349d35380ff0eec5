"""One error family for the whole package, three kinds.

* :class:`InputError` -- bad input. Carries the dotted path of the field, as the caller knows
  it: a Python user constructing ``Receiver(gain=nan)`` is told ``gain``, the scenario loader
  (which builds the same receiver from ``[receiver]``) re-raises it as ``receiver.gain``
  (:meth:`InputError.within`), and with the file when there is one, so the CLI can print
  ``error: FILE: field.path: what is wrong``. :class:`ScenarioError` is the input error of a
  scenario or sweep file; :class:`DamagedOutputError` that of an output folder read back.
* :class:`UsageError` -- a command was used wrongly: a flag, an option combination, an output
  folder held by another command. The CLI exits 2 with one line, as for bad input.
* :class:`NumericalError` -- what the mathematics cannot do (a Riccati equation with no
  stabilising solution, a QP solver failure); :class:`InfeasibleError` is its case where the
  producer's C-OPT(k, N) has no feasible point. The simulator turns both into a recorded
  ``outcome`` and ``reason`` of the run, never a silent wrong action.
"""

from __future__ import annotations

#: Longest quoted text in a message; longer user text is cut with ``...``.
QUOTE_MAX_CHARS = 60


def quote(text: str, limit: int = QUOTE_MAX_CHARS) -> str:
    """``text`` as a double-quoted TOML basic string, safe to print on one line.

    Backslash, ``"`` and every non-printable character (newlines, other control characters,
    Unicode line separators and format characters) are escaped (``\\n``, ``\\u2028``), so
    what the user wrote can be shown but never forge a second line. Text longer than
    ``limit`` characters is cut and ends with ``...``.
    """
    cut = len(text) > limit
    out = []
    for ch in text[:limit] if cut else text:
        if ch in ('"', "\\"):
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif ch.isprintable():
            out.append(ch)
        elif ord(ch) <= 0xFFFF:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(f"\\U{ord(ch):08x}")
    return '"' + "".join(out) + ('..."' if cut else '"')


def one_line(text: str) -> str:
    """``text`` with every non-printable character escaped (``\\n``, ``\\u2028``): one line."""
    if text.isprintable():
        return text
    return quote(text, limit=len(text))[1:-1].replace('\\"', '"').replace("\\\\", "\\")


class _FieldMessage(Exception):
    """What a field-level error and warning share: ``(path, message, file)`` and one line."""

    def __init__(self, path: str, message: str, file: str | None = None) -> None:
        self.path = path
        self.message = message
        self.file = file
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line form ``FILE: field.path: message`` (without ``error:``/``warning:``).

        Never contains a newline: any non-printable character is escaped (:func:`one_line`).
        """
        parts = [p for p in (self.file, self.path) if p]
        return one_line(": ".join([*parts, self.message]))

    def __reduce__(self):
        # Rebuilt from its fields, so it crosses process boundaries (pool and Dask workers).
        return (type(self), (self.path, self.message, self.file))


class IllusionError(Exception):
    """Base class of every error raised on purpose by :mod:`illusion`."""


class InputError(_FieldMessage, IllusionError, ValueError):
    """Bad input: a field (or an argument standing for one) is invalid.

    Parameters
    ----------
    path : str
        Dotted field path as the caller knows it, e.g. ``"gain"`` for a Python argument,
        ``"receiver.gain"`` or ``"towers.positions.2"`` for a scenario field.
    message : str
        What is wrong, in one line.
    file : str, optional
        The file the field came from, when there is one.
    """

    def with_file(self, file: str) -> InputError:
        """The same error, attributed to ``file``."""
        return type(self)(self.path, self.message, file)

    def within(self, prefix: str) -> InputError:
        """The same error with ``prefix`` put before its path (``gain`` -> ``receiver.gain``).

        Used where a component built from a section of a file reports a field of its own.
        """
        path = f"{prefix}.{self.path}" if self.path else prefix
        return type(self)(path, self.message, self.file)


class ScenarioError(InputError):
    """Bad input in a scenario or sweep: the path is the field's dotted path in the file."""


class DamagedOutputError(InputError):
    """A file in an output folder read back (a sweep's ``results.csv``, ``sweep.json``) is
    damaged or was edited: the path names the line or the key, the file is set."""


class UsageError(IllusionError, ValueError):
    """A command used wrongly: a flag, an option combination, an output folder held by another
    command or written by another one. One line, no field path.

    Parameters
    ----------
    message : str
        What is wrong and how to do it instead.
    option : str, optional
        The flag concerned (``"--out"``), printed before the message.
    """

    def __init__(self, message: str, option: str | None = None) -> None:
        self.message = message
        self.option = option
        super().__init__(self.line())

    def line(self) -> str:
        """``--option: message`` (or the message alone), on one line."""
        return one_line(f"{self.option}: {self.message}" if self.option else self.message)

    def __reduce__(self):
        return (type(self), (self.message, self.option))


class ScenarioWarning(_FieldMessage, UserWarning):
    """A scenario field that is valid but does not apply (e.g. ``horizon`` with LQR).

    Raised through :func:`warnings.warn` at load, so one base scenario can serve sweeps over
    the model; the CLI prints ``warning: FILE: field.path: what does not apply``.

    Parameters
    ----------
    path : str
        Dotted field path, e.g. ``"producer.horizon"``.
    message : str
        Why it does not apply, in one line.
    file : str, optional
        The file the field came from, when there is one.
    """


class NumericalError(IllusionError, ArithmeticError):
    """A numerical method failed (no stabilising DARE solution, a QP solver error)."""


class InfeasibleError(NumericalError):
    """The producer's optimisation problem has no feasible point at this stage."""
