"""Definitions (Correspondence), (Plausibility), (Reality) and (Illusion) of the paper.

With ``X^r = Omega^r = R^2`` and I-states that are points or empty (``None``), the paper's
relations are ``M = {(iota, x) | x in iota}`` and ``C = {(x, omega) | x = omega^r}``.
Equality of points is tested to a tolerance ``atol`` because they are floats: by default
:data:`CORRESPONDENCE_ATOL`; a run passes :func:`correspondence_atol` of its scenario, relative
to the run's own termination tolerance (the resolution its user asked for), so a change of
unit of the whole scene changes no verdict.
"""

from __future__ import annotations

import numpy as np

#: Two positions closer than this (in the scene's length unit) are the same point, when no
#: scale is given.
CORRESPONDENCE_ATOL = 1e-6

#: Two positions of a run closer than this fraction of its termination tolerance are the same
#: point: twice the precision the simulator guarantees for a fix
#: (:data:`illusion.loop.PRECISION_FRACTION`, 1e-3 of the tolerance), so round-off never
#: reads as an illusion (at the paper's tolerance 0.005 it is 1e-5).
CORRESPONDENCE_RTOL = 2e-3


def correspondence_atol(tolerance: float) -> float:
    """The correspondence tolerance of a run whose termination tolerance is ``tolerance``."""
    return CORRESPONDENCE_RTOL * float(tolerance)


def in_model_relation(
    istate: np.ndarray | None, x: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """``(iota, x) in M`` iff ``x in iota`` (the model relation of Sec. problem_desc)."""
    return istate is not None and bool(np.linalg.norm(istate - x) <= atol)


def is_plausible(istate: np.ndarray | None) -> bool:
    """Definition (Plausibility): some ``x`` has ``(iota, x) in M``; for points, ``iota != {}``."""
    return istate is not None and bool(np.all(np.isfinite(istate)))


def corresponds(x: np.ndarray, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL) -> bool:
    """Definition (Correspondence) with ``C = {(x, omega) | x = omega^r}``."""
    return bool(np.linalg.norm(np.asarray(x) - np.asarray(omega_r)) <= atol)


def in_reality(
    istate: np.ndarray | None, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """Definition (Reality): some ``x`` with ``(iota, x) in M`` and ``(x, omega) in C``.

    For a singleton I-state the only such ``x`` is the point itself.
    """
    return is_plausible(istate) and corresponds(istate, omega_r, atol)


def is_illusion(
    istate: np.ndarray | None, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """Definition (Illusion): ``iota`` is plausible and ``(iota, omega) not in R``."""
    return is_plausible(istate) and not in_reality(istate, omega_r, atol)
