"""The producer of Definition (Producer): observe, estimate the receiver, decide, transmit.

A producer is an observation model (:mod:`illusion.producers.observation`), an estimate of the
receiver's state made from it, a policy on the producer state ``z`` of eq. (lin_model) and the
map of eq. (Istate_to_intensity) from the I-state it wants the receiver to have to the tower
intensities that give it. The LQR and MPC producers are this class with another policy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from illusion.errors import NumericalError
from illusion.istate import IState
from illusion.producers.observation import OMNISCIENT, Observation, ObservationModel
from illusion.receivers import Receiver
from illusion.world.sensing import MAX_COORDINATE

__all__ = ["MAX_COORDINATE", "Estimate", "Policy", "Producer"]

#: A producer policy maps the producer state ``z = (omega^r - x_G^p, e)`` to ``u^p``.
Policy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Estimate:
    """The producer's estimate of the receiver at stage ``k`` (exact when omniscient).

    Attributes
    ----------
    position : (2,) array
        ``omega^r_k``.
    istate : (2,) array
        The point the receiver acts on, ``iota^r_k``.
    action : (2,) array
        The receiver's action ``u^r_k`` (it moves to ``omega^r_k + u^r_k``).
    belief : IState or None
        The receiver's whole I-state (a filter's mean and covariance), when observed.
    """

    position: np.ndarray
    istate: np.ndarray
    action: np.ndarray
    belief: IState | None = None


class Producer:
    """A producer acting on the towers.

    Parameters
    ----------
    receiver : Receiver
        The producer's model of the receiver it faces (sensor model, goal, gain, policy).
    policy : callable
        ``z : (4,) array -> u^p : (2,) array``; may raise :class:`~illusion.errors.InfeasibleError`.
    goal : (2,) array
        The producer goal ``x_G^p``.
    observation : ObservationModel, optional
        ``h-bar^p``; the paper's omniscient one by default.
    """

    def __init__(
        self,
        receiver: Receiver,
        policy: Policy,
        goal: np.ndarray,
        observation: ObservationModel = OMNISCIENT,
    ) -> None:
        self.receiver = receiver
        self.policy = policy
        self.goal = np.array(goal, dtype=float)
        self.observation = observation
        #: The world's true signal law when the producer knows it (an omniscient producer
        #: reads the universe; :func:`~illusion.loop.simulate` sets it). ``None``: the receiver's.
        self.world_law = None
        #: The estimator of a producer that is not omniscient
        #: (:class:`~illusion.producers.tracker.BeliefTracker`), ``None`` when omniscient.
        self.tracker = None

    def sees_through(self, observation: ObservationModel, tracker: Any) -> None:
        """Make this producer see by ``observation`` and estimate by ``tracker`` (a
        :class:`~illusion.producers.tracker.BeliefTracker`: ``estimate(observation)`` and
        ``predict(est, target)``)."""
        self.observation = observation
        self.tracker = tracker

    def state(self, position: np.ndarray, istate: np.ndarray) -> np.ndarray:
        """``z = (omega^r - x_G^p, x_G^r - iota^r)``, ``(4,)`` array (paper-notes item 7)."""
        return np.concatenate([position - self.goal, self.receiver.goal - istate])

    def estimate(self, observation: Observation) -> Estimate:
        """The receiver's position, I-state and action from what was observed.

        Omniscient: read off the observation. With a tracker: its filter's estimate.
        Otherwise the I-state is the preimage of what the towers send at the observed
        position, and the action the receiver's policy on it.
        """
        if self.tracker is not None:
            return self.tracker.estimate(observation)
        position = observation.position
        istate = None if observation.istate is None else observation.istate.estimate
        if istate is None:
            istate = self.receiver.sensor.istate_for_intensity(observation.intensity, position)
        action = observation.action
        if action is None:
            action = self.receiver.policy(istate)
        return Estimate(position, istate, action, observation.istate)

    def decide(self, z: np.ndarray, stage: int) -> np.ndarray:
        """``u^p_k = pi^p(z_k)``; a time-varying producer (a reference to track) overrides this."""
        return np.asarray(self.policy(z), dtype=float)

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """One producer step: ``u^p_k`` and the intensities ``omega^t_{k+1}`` realising it.

        Parameters
        ----------
        observation : Observation
            What the producer saw at stage ``k``.
        stage : int
            ``k``.

        Returns
        -------
        u_p : (2,) array
            The action ``u^p_k`` in I-state space (``iota_{k+1} = iota_k + u^p_k``).
        intensity_next : (n_towers,) array
            ``omega^t_{k+1}``: the intensities that make the receiver, at its next position
            ``omega^r_k + u^r_k``, read ``iota_k + u^p_k`` (eq. Istate_to_intensity).
        """
        est = self.estimate(observation)
        self.plan_for(est)
        return self._act_on(est, stage)

    def _act_on(self, est: Estimate, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`act` from this stage's estimate (its constraints formed)."""
        u_p = self.decide(self.state(est.position, est.istate), stage)
        if u_p.shape != (2,):
            raise NumericalError(
                f"the producer's policy gave u^p of shape {u_p.shape}, expected (2,)"
            )
        target = est.istate + u_p
        reach = max(abs(v) for v in target.tolist())
        if math.isfinite(reach) and reach > MAX_COORDINATE:  # non-finite: the caller names it
            raise NumericalError(
                f"the producer's action u^p = {u_p.tolist()} is too large for the scene: it "
                f"puts the I-state at {target.tolist()}, beyond the coordinate bound "
                f"{MAX_COORDINATE:g} (no finite positive intensities realise it)"
            )
        intensity = self.intensities(target, est)
        if self.tracker is not None:
            self.tracker.predict(est, target)
        return u_p, intensity

    def plan_for(self, est: Estimate) -> None:
        """Called with each stage's estimate before :meth:`decide` (a producer whose
        constraints move with the receiver's state, the stealth one, forms them here)."""

    def intensities(self, target: np.ndarray, est: Estimate) -> np.ndarray:
        """``omega^t_{k+1}``: what makes the receiver, at ``omega^r_k + u^r_k``, hold the
        I-state ``target`` (the receiver's :meth:`~illusion.receivers.paper.Receiver.intensity_for`;
        eq. Istate_to_intensity for the paper's)."""
        position_next = est.position + est.action
        receiver = self.receiver
        law = self.world_law
        if law is not None and law != receiver.sensor.law:
            # The world transmits by another law than the receiver believes: make the reading
            # the receiver's model needs, by the world's law at the robot's true position.
            return self.realise(receiver.reading_for(target, est.belief, est.action), est)
        own = getattr(type(receiver), "intensity_for", Receiver.intensity_for)
        if own is Receiver.intensity_for:  # the paper's receivers (and duck-typed ones)
            return receiver.sensor.intensity_for_istate(target, position_next)
        return receiver.intensity_for(target, position_next, est.belief, est.action)

    def realise(self, reading: np.ndarray, est: Estimate) -> np.ndarray:
        """The source intensities that the robot, at ``omega^r_k + u^r_k``, reads as
        ``reading`` (``(n_towers,) array``): by the world's law when the producer knows it,
        else by the receiver's model of it."""
        position_next = est.position + est.action
        law = self.world_law or self.receiver.sensor.law
        d2 = ((self.receiver.sensor.towers - position_next) ** 2).sum(axis=1)
        return law.source_for_reading(reading, d2)
