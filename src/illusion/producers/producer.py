"""The omniscient producer of Definition (Producer): observe the universe, act on the towers."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from illusion.config.scenario import MAX_COORDINATE
from illusion.errors import NumericalError
from illusion.receivers import Receiver

#: A producer policy maps the producer state ``z = (omega^r - x_G^p, e)`` to ``u^p``.
Policy = Callable[[np.ndarray], np.ndarray]


class Producer:
    """An omniscient producer: ``h-bar^p`` is the identity, its model is the extrinsic one.

    It observes the universe state ``omega = (omega^r, omega^t)``. Knowing the receiver (it is
    omniscient) it reads the receiver's I-state off the universe, forms the state of eq.
    (lin_model) shifted to its goal, asks its policy for ``u^p`` and realises
    ``iota_{k+1} = iota_k + u^p_k`` (eq. affine_model_wur) at the receiver's next position
    through eq. (Istate_to_intensity).

    Parameters
    ----------
    receiver : Receiver
        The receiver it faces (its sensor model, goal, gain and policy).
    policy : callable
        ``z : (4,) array -> u^p : (2,) array``; may raise :class:`InfeasibleError`.
    goal : (2,) array
        The producer goal ``x_G^p``.
    """

    def __init__(self, receiver: Receiver, policy: Policy, goal: np.ndarray) -> None:
        self.receiver = receiver
        self.policy = policy
        self.goal = np.array(goal, dtype=float)

    def state(self, position: np.ndarray, istate: np.ndarray) -> np.ndarray:
        """``z = (omega^r - x_G^p, x_G^r - iota^r)``, ``(4,)`` array (PAPER-NOTES item 7)."""
        return np.concatenate([position - self.goal, self.receiver.goal - istate])

    def act(self, position: np.ndarray, intensity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One producer step from the universe state ``(omega^r_k, omega^t_k)``.

        Parameters
        ----------
        position : (2,) array
            ``omega^r_k``.
        intensity : (n_towers,) array
            ``omega^t_k``, the source intensities now.

        Returns
        -------
        u_p : (2,) array
            The action ``u^p_k`` in I-state space.
        intensity_next : (n_towers,) array
            ``omega^t_{k+1} = omega^t_k + u^t_k``, the intensities realising
            ``iota_k + u^p_k`` at ``omega^r_{k+1}``.
        """
        sensor = self.receiver.sensor
        istate = sensor.istate_for_intensity(intensity, position)
        u_p = np.asarray(self.policy(self.state(position, istate)), dtype=float)
        if u_p.shape != (2,):
            raise NumericalError(
                f"the producer's policy gave u^p of shape {u_p.shape}, expected (2,)"
            )
        target = istate + u_p
        reach = max(abs(v) for v in target.tolist())
        if math.isfinite(reach) and reach > MAX_COORDINATE:  # non-finite: the caller names it
            raise NumericalError(
                f"the producer's action u^p = {u_p.tolist()} is too large for the scene: it "
                f"puts the I-state at {target.tolist()}, beyond the coordinate bound "
                f"{MAX_COORDINATE:g} (no finite positive intensities realise it)"
            )
        # The producer predicts the receiver's move with the receiver's own policy.
        position_next = position + self.receiver.policy(istate)
        return u_p, sensor.intensity_for_istate(target, position_next)
