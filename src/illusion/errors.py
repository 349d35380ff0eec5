"""One error family for the whole package.

* :class:`ScenarioError` -- bad input. Carries the file and the dotted field path
  (``receiver.gain``) so the CLI can print ``error: FILE: field.path: what is wrong``.
* :class:`NumericalError` -- what the mathematics cannot do (a Riccati equation with no
  stabilising solution, a QP solver failure).
* :class:`InfeasibleError` -- the producer's C-OPT(k, N) has no feasible point. The simulator
  turns it into a recorded ``reason`` of the run, never a silent wrong action.
"""

from __future__ import annotations


class IllusionError(Exception):
    """Base class of every error raised on purpose by :mod:`illusion`."""


class ScenarioError(IllusionError, ValueError):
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

    def __init__(self, path: str, message: str, file: str | None = None) -> None:
        self.path = path
        self.message = message
        self.file = file
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line form ``FILE: field.path: what is wrong`` (without ``error:``)."""
        parts = [p for p in (self.file, self.path) if p]
        return ": ".join([*parts, self.message])

    def with_file(self, file: str) -> ScenarioError:
        """The same error, attributed to ``file``."""
        return ScenarioError(self.path, self.message, file)


class ScenarioWarning(UserWarning):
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

    def __init__(self, path: str, message: str, file: str | None = None) -> None:
        self.path = path
        self.message = message
        self.file = file
        super().__init__(self.line())

    def line(self) -> str:
        """The one-line form ``FILE: field.path: what does not apply`` (without ``warning:``)."""
        parts = [p for p in (self.file, self.path) if p]
        return ": ".join([*parts, self.message])


class NumericalError(IllusionError, ArithmeticError):
    """A numerical method failed (no stabilising DARE solution, a QP solver error)."""


class InfeasibleError(NumericalError):
    """The producer's optimisation problem has no feasible point at this stage."""
