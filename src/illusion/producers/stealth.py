"""Producers beyond the paper: ``none`` (honest towers) and ``stealth``.

``none`` (:class:`HonestProducer`) leaves the towers alone: they transmit their true
calibration every stage, so the receiver sees only the world's own noise. It is what the
detectors' false-alarm rates are measured and calibrated against (``illusion roc``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from illusion.producers.observation import Observation
from illusion.producers.producer import Producer
from illusion.registry import register

__all__ = ["HonestProducer"]


class HonestProducer(Producer):
    """No producer: the towers keep transmitting what they transmit at stage 1 (their true
    calibration, :func:`illusion.config.build.build_world`).

    Its recorded action ``u^p_k`` is the receiver's own motion ``u^r_k`` (an honest world
    moves the belief as the robot moves, up to noise); it has no policy on ``z``.
    """

    def __init__(self, receiver: Any, goal: np.ndarray) -> None:
        super().__init__(receiver, _no_policy, goal)

    def act(self, observation: Observation, stage: int) -> tuple[np.ndarray, np.ndarray]:
        """``(u^r_k, omega^t_k)``: nothing is changed."""
        action = observation.action
        if action is None:
            action = np.zeros(2)
        return np.asarray(action, dtype=float), np.array(observation.intensity, dtype=float)


def _no_policy(z: np.ndarray) -> np.ndarray:
    """The honest producer decides nothing (its :meth:`HonestProducer.act` never calls this)."""
    return np.zeros(2)


def build_none(section: Any, receiver: Any) -> HonestProducer:
    """``policy = "none"``: the honest towers."""
    return HonestProducer(receiver, np.array(section.goal))


register("producer", "none", build_none, summary="honest towers: their true calibration")
