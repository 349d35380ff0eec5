"""What a producer observes, ``h-bar^p`` of Definition (Producer).

The paper's producer is omniscient: it reads the universe state ``omega = (omega^r, omega^t)``
and, knowing the receiver, the receiver's internal state (its I-state and its action). A
producer that is not omniscient (one that sees the robot through its own noisy sensor) is
another :class:`ObservationModel` returning what it sees, with the same
:class:`Observation` fields it cannot see left ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from illusion.istate import IState

__all__ = ["OMNISCIENT", "Observation", "ObservationModel", "Omniscient"]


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
