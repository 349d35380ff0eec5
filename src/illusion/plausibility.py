"""Definitions (Correspondence), (Plausibility), (Reality) and (Illusion) of the paper.

With ``X^r = Omega^r = R^2`` and I-states that are points or empty (``None``), the paper's
relations are ``M = {(iota, x) | x in iota}`` and ``C = {(x, omega) | x = omega^r}``.
Equality of points is tested to :data:`CORRESPONDENCE_ATOL` because they are floats.
"""

from __future__ import annotations

import numpy as np

#: Two positions closer than this (in the scene's length unit) are the same point.
CORRESPONDENCE_ATOL = 1e-6


def in_model_relation(istate: np.ndarray | None, x: np.ndarray) -> bool:
    """``(iota, x) in M`` iff ``x in iota`` (the model relation of Sec. problem_desc)."""
    return istate is not None and bool(np.linalg.norm(istate - x) <= CORRESPONDENCE_ATOL)


def is_plausible(istate: np.ndarray | None) -> bool:
    """Definition (Plausibility): some ``x`` has ``(iota, x) in M``; for points, ``iota != {}``."""
    return istate is not None and bool(np.all(np.isfinite(istate)))


def corresponds(x: np.ndarray, omega_r: np.ndarray) -> bool:
    """Definition (Correspondence) with ``C = {(x, omega) | x = omega^r}``."""
    return bool(np.linalg.norm(np.asarray(x) - np.asarray(omega_r)) <= CORRESPONDENCE_ATOL)


def in_reality(istate: np.ndarray | None, omega_r: np.ndarray) -> bool:
    """Definition (Reality): some ``x`` with ``(iota, x) in M`` and ``(x, omega) in C``.

    For a singleton I-state the only such ``x`` is the point itself.
    """
    return is_plausible(istate) and corresponds(istate, omega_r)


def is_illusion(istate: np.ndarray | None, omega_r: np.ndarray) -> bool:
    """Definition (Illusion): ``iota`` is plausible and ``(iota, omega) not in R``."""
    return is_plausible(istate) and not in_reality(istate, omega_r)
