"""Definitions (Correspondence), (Plausibility), (Reality) and (Illusion) of the paper.

With ``X^r = Omega^r = R^2`` the paper's relations are ``M = {(iota, x) | x in iota}`` and
``C = {(x, omega) | x = omega^r}``. The definitions take any member of the I-state family
(:mod:`illusion.istate`): a point, a set, a Gaussian belief (read on its credible ellipse) or
the empty set; a ``(2,)`` array or ``None`` are read as the point or the empty set, as the
paper's receivers write them. Equality of points is tested to a tolerance ``atol`` because
they are floats: by default :data:`CORRESPONDENCE_ATOL`; a run passes
:func:`correspondence_atol` of its scenario, relative to the run's own termination tolerance
(the resolution its user asked for), so a change of unit of the whole scene changes no
verdict.
"""

from __future__ import annotations

import numpy as np

from illusion.istate import IState, as_istate

#: Two positions closer than this (in the scene's length unit) are the same point, when no
#: scale is given.
CORRESPONDENCE_ATOL = 1e-6

#: Two positions of a run closer than this fraction of its termination tolerance are the same
#: point: twice the precision the simulator guarantees for a fix
#: (:data:`~illusion.world.sensing.PRECISION_FRACTION`, 1e-3 of the tolerance), so round-off never
#: reads as an illusion (at the paper's tolerance 0.005 it is 1e-5).
CORRESPONDENCE_RTOL = 2e-3


def correspondence_atol(tolerance: float) -> float:
    """The correspondence tolerance of a run whose termination tolerance is ``tolerance``."""
    return CORRESPONDENCE_RTOL * float(tolerance)


def in_model_relation(
    istate: IState | np.ndarray | None, x: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """``(iota, x) in M`` iff ``x in iota`` (the model relation of Sec. problem_desc)."""
    return as_istate(istate).contains(x, atol)


def is_plausible(istate: IState | np.ndarray | None) -> bool:
    """Definition (Plausibility): some ``x`` has ``(iota, x) in M``, i.e. ``iota != {}``."""
    return not as_istate(istate).is_empty


def corresponds(x: np.ndarray, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL) -> bool:
    """Definition (Correspondence) with ``C = {(x, omega) | x = omega^r}``."""
    return bool(np.linalg.norm(np.asarray(x) - np.asarray(omega_r)) <= atol)


def in_reality(
    istate: IState | np.ndarray | None, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """Definition (Reality): some ``x`` with ``(iota, x) in M`` and ``(x, omega) in C``.

    With ``C`` the identity on positions that ``x`` is ``omega^r`` itself: ``omega^r in iota``
    (for a singleton, the point is ``omega^r``).
    """
    return in_model_relation(istate, omega_r, atol)


def is_illusion(
    istate: IState | np.ndarray | None, omega_r: np.ndarray, atol: float = CORRESPONDENCE_ATOL
) -> bool:
    """Definition (Illusion): ``iota`` is plausible and ``(iota, omega) not in R``."""
    return is_plausible(istate) and not in_reality(istate, omega_r, atol)
