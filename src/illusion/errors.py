"""One error family for the whole package.

* :class:`ScenarioError` -- bad input. Carries the file and the dotted field path
  (``receiver.gain``) so the CLI can print ``error: FILE: field.path: what is wrong``.
* :class:`NumericalError` -- what the mathematics cannot do (a Riccati equation with no
  stabilising solution, a QP solver failure).
* :class:`InfeasibleError` -- the producer's C-OPT(k, N) has no feasible point. The simulator
  turns it into a recorded ``reason`` of the run, never a silent wrong action.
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


class ScenarioError(_FieldMessage, IllusionError, ValueError):
    """Bad input: a scenario field (or an argument standing for one) is invalid.

    Parameters
    ----------
    path : str
        Dotted field path, e.g. ``"receiver.gain"`` or ``"towers.positions.2"``.
    message : str
        What is wrong, in one line.
    file : str, optional
        The file the field came from, when there is one.
    """

    def with_file(self, file: str) -> ScenarioError:
        """The same error, attributed to ``file``."""
        return ScenarioError(self.path, self.message, file)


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
