"""The receiver's I-state: a value of a small family (Sec. problem_desc, ``I^r``).

The paper's receivers know their position exactly or not at all: the I-state is a singleton
``{x}`` (:class:`Point`) or the empty set (:class:`Empty`). The work beyond the paper needs
beliefs that are sets (:class:`Region`, bounded noise) and probability distributions
(:class:`Gaussian`, a Kalman filter). Every member answers the same questions, so the
definitions of :mod:`illusion.plausibility`, the loop, the run and the figures work on any of
them:

* :attr:`IState.is_empty`: the empty I-state (Definition Plausibility fails);
* :meth:`IState.contains`: the model relation ``M = {(iota, x) | x in iota}``;
* :attr:`IState.estimate`: the point the receiver acts on (the singleton's point, the mean,
  the set's centre) -- what ``trajectory.istate`` records, a ``(2,)`` array.

A :class:`Gaussian` belief is read on its ``1 - alpha`` credible ellipse (see
``docs/paper-notes.md``, "I-states beyond points").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["EMPTY", "Empty", "Gaussian", "IState", "Point", "Region", "as_istate"]


class IState:
    """Base of the I-state family. Subclasses are frozen dataclasses (plain data)."""

    @property
    def is_empty(self) -> bool:
        """``iota = {}``."""
        raise NotImplementedError

    @property
    def estimate(self) -> np.ndarray | None:
        """``(2,)`` array: the point the receiver's policy acts on; ``None`` when empty."""
        raise NotImplementedError

    def contains(self, x: np.ndarray, atol: float) -> bool:
        """``(iota, x) in M``: ``x`` belongs to the I-state (to ``atol`` in the plane)."""
        raise NotImplementedError

    def row(self) -> np.ndarray:
        """The ``trajectory.istate`` row: :attr:`estimate`, or ``(nan, nan)`` when empty."""
        x = self.estimate
        return np.full(2, np.nan) if x is None else np.asarray(x, dtype=float)


@dataclass(frozen=True)
class Point(IState):
    """The singleton ``{x}`` of the paper's receivers.

    Parameters
    ----------
    x : (2,) array
    error_bound : float
        Round-off bound of ``x`` (the trilateration's, :class:`illusion.world.sensing.Fix`).
    """

    x: np.ndarray
    error_bound: float = 0.0

    @property
    def is_empty(self) -> bool:
        return False

    @property
    def estimate(self) -> np.ndarray:
        return self.x

    def contains(self, x: np.ndarray, atol: float) -> bool:
        return bool(np.linalg.norm(np.asarray(x, dtype=float) - self.x) <= atol)


@dataclass(frozen=True)
class Empty(IState):
    """The empty I-state ``{}``: nothing the receiver measured is consistent with its model.

    Parameters
    ----------
    why : str
        Which condition emptied it (the circles do not meet, the preimage is outside the gate).
    """

    why: str = ""

    @property
    def is_empty(self) -> bool:
        return True

    @property
    def estimate(self) -> None:
        return None

    def contains(self, x: np.ndarray, atol: float) -> bool:
        return False


#: The empty I-state when no reason is known.
EMPTY = Empty()


@dataclass(frozen=True)
class Gaussian(IState):
    """A Gaussian belief ``N(mean, cov)``, read on its ``1 - alpha`` credible ellipse.

    ``x`` is in the I-state when ``(x - mean)^T cov^{-1} (x - mean) <= chi2_2(1 - alpha)``
    (``= -2 ln alpha`` for two degrees of freedom), widened by ``atol``.

    Parameters
    ----------
    mean : (2,) array
    cov : (2, 2) array, symmetric positive definite
    alpha : float
        ``0 < alpha < 1``.
    """

    mean: np.ndarray
    cov: np.ndarray
    alpha: float = 0.05

    @property
    def is_empty(self) -> bool:
        return False

    @property
    def estimate(self) -> np.ndarray:
        return self.mean

    @property
    def radius2(self) -> float:
        """``chi2_2(1 - alpha) = -2 ln alpha``: the ellipse's squared Mahalanobis radius."""
        return -2.0 * math.log(self.alpha)

    def contains(self, x: np.ndarray, atol: float) -> bool:
        d = np.asarray(x, dtype=float) - self.mean
        # The nearest point of the ellipse to x is within atol of x iff x is in the ellipse
        # grown by atol; bounded conservatively by shrinking d by atol along itself.
        norm = float(np.linalg.norm(d))
        if norm <= atol:
            return True
        d = d * (1.0 - atol / norm)
        return bool(d @ np.linalg.solve(self.cov, d) <= self.radius2)


@dataclass(frozen=True)
class Region(IState):
    """A convex polygon of the plane (bounded-noise beliefs), counter-clockwise vertices.

    Parameters
    ----------
    vertices : (n, 2) array
        ``n >= 3`` counter-clockwise; empty (``(0, 2)``) for the empty set.
    """

    vertices: np.ndarray

    @property
    def is_empty(self) -> bool:
        return len(self.vertices) == 0

    @property
    def estimate(self) -> np.ndarray | None:
        """The vertices' mean (a point inside a convex polygon)."""
        if self.is_empty:
            return None
        return np.asarray(self.vertices, dtype=float).mean(axis=0)

    def contains(self, x: np.ndarray, atol: float) -> bool:
        if self.is_empty:
            return False
        v = np.asarray(self.vertices, dtype=float)
        edges = np.roll(v, -1, axis=0) - v
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])  # outward for CCW order
        lengths = np.linalg.norm(normals, axis=1)
        offsets = ((np.asarray(x, dtype=float) - v) * normals).sum(axis=1)
        return bool(np.all(offsets <= atol * lengths))


def as_istate(value: IState | np.ndarray | None, error_bound: float = 0.0) -> IState:
    """An :class:`IState` from a member, a ``(2,)`` point or ``None`` (the empty set).

    The paper's code wrote I-states as points or ``None``; this reads either.
    """
    if isinstance(value, IState):
        return value
    if value is None:
        return EMPTY
    x = np.asarray(value, dtype=float)
    if x.shape != (2,) or not np.all(np.isfinite(x)):
        return Empty(f"not a point of the plane: {x.tolist()}")
    return Point(x, error_bound)
