"""What a producer observes, ``h-bar^p`` of Definition (Producer).

The paper's producer is omniscient: it reads the universe state ``omega = (omega^r, omega^t)``
and, knowing the receiver, the receiver's internal state (its I-state and its action). A
producer that is not omniscient (one that sees the robot through its own noisy sensor) is
another :class:`ObservationModel` returning what it sees, with the same
:class:`Observation` fields it cannot see left ``None``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from illusion.errors import InputError
from illusion.istate import IState

__all__ = ["OMNISCIENT", "NoisyObservation", "Observation", "ObservationModel", "Omniscient"]


@dataclass(frozen=True)
class Observation:
    """One stage's observation by the producer (plain data).

    Attributes
    ----------
    stage : int
        ``k``, from 1.
    position : (2,) array or None
        ``omega^r_k`` as observed.
    intensity : (n_towers,) array or None
        ``omega^t_k``, the intensities the towers transmit now.
    istate : IState or None
        The receiver's I-state ``iota_k`` (an omniscient producer reads it).
    action : (2,) array or None
        The receiver's action ``u^r_k`` (an omniscient producer reads it).
    """

    stage: int
    position: np.ndarray | None
    intensity: np.ndarray | None
    istate: IState | None
    action: np.ndarray | None


class ObservationModel:
    """``h-bar^p``: from the universe and the receiver's state to an :class:`Observation`."""

    #: Whether the producer sees everything (the paper's assumption).
    omniscient: bool = False

    def observe(
        self,
        stage: int,
        position: np.ndarray,
        intensity: np.ndarray,
        istate: IState,
        action: np.ndarray,
    ) -> Observation:
        raise NotImplementedError


class Omniscient(ObservationModel):
    """The paper's producer: ``h-bar^p`` is the identity on the universe and the receiver."""

    omniscient = True

    def observe(self, stage, position, intensity, istate, action) -> Observation:
        return Observation(stage, position, intensity, istate, action)


#: The omniscient observation model (it holds no state).
OMNISCIENT = Omniscient()


@dataclass
class NoisyObservation(ObservationModel):
    """A producer that sees the robot through its own sensor: ``omega^r_k + n_k``, ``n_k ~
    N(0, sigma^2 I)``, and the intensities it set itself; nothing of the receiver's state.

    Parameters
    ----------
    sigma : float
        ``> 0``, the standard deviation per axis of its sight (metres of the scene).
    rng : numpy.random.Generator
        The run's ``observation`` stream (:func:`illusion.config.build.seed_streams`).
    """

    sigma: float
    rng: np.random.Generator = field(repr=False)
    omniscient = False

    def __post_init__(self) -> None:
        s = self.sigma
        if isinstance(s, bool) or not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
            raise InputError("sigma", f"must be a finite number > 0, got {s!r}")
        if not isinstance(self.rng, np.random.Generator):
            raise InputError("rng", "must be a numpy.random.Generator")

    def observe(self, stage, position, intensity, istate, action) -> Observation:
        seen = np.asarray(position, dtype=float) + self.sigma * self.rng.standard_normal(2)
        return Observation(stage, seen, np.array(intensity, dtype=float), None, None)
