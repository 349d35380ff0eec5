"""The record of one closed-loop run, as in INTERFACE.md's ``run.json``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from illusion.plausibility import is_illusion, is_plausible


def _point(row: np.ndarray) -> list[float] | None:
    return None if not np.all(np.isfinite(row)) else [float(v) for v in row]


@dataclass(frozen=True)
class Run:
    """One closed loop, stage by stage.

    Attributes
    ----------
    name : str
    scenario : dict
        The scenario as loaded, defaults filled in.
    positions : (stages + 1, 2) array
        ``omega^r_1 ..``.
    istates : (stages + 1, 2) array
        ``iota^r_1 ..`` as the receiver computed them; a row of NaN is the empty I-state.
    actions : (stages, 2) array
        ``u^p_k``.
    intensities : (stages + 1, n_towers) array
        Source intensities at the stage of each row.
    terminated : bool
        ``||e|| < tolerance`` was reached.
    reason : str or None
        Why the run ended otherwise.
    receiver_goal, producer_goal : (2,) arrays
        ``x_G^r`` and ``x_G^p``.
    gain : (2, 4) array or None
        ``K_p`` of an LQR producer.
    """

    name: str
    scenario: dict[str, Any]
    positions: np.ndarray
    istates: np.ndarray
    actions: np.ndarray
    intensities: np.ndarray
    terminated: bool
    reason: str | None
    receiver_goal: np.ndarray
    producer_goal: np.ndarray
    gain: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def stages(self) -> int:
        """Producer actions applied (PAPER-NOTES item 8: the paper's "31 stages")."""
        return int(self.actions.shape[0])

    @property
    def plausible(self) -> np.ndarray:
        """``(stages + 1,)`` bools: Definition (Plausibility) for each I-state."""
        return np.array([is_plausible(_istate(row)) for row in self.istates])

    @property
    def illusions(self) -> np.ndarray:
        """``(stages + 1,)`` bools: Definition (Illusion) for each pair ``(iota_k, omega_k)``."""
        return np.array(
            [is_illusion(_istate(i), p) for i, p in zip(self.istates, self.positions, strict=True)]
        )

    @property
    def all_plausible(self) -> bool:
        return bool(np.all(self.plausible))

    @property
    def final_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def final_istate(self) -> np.ndarray | None:
        return _istate(self.istates[-1])

    @property
    def illusion(self) -> bool:
        """Definition (Illusion) for the final pair ``(iota^r, omega)``."""
        return is_illusion(self.final_istate, self.final_position)

    @property
    def producer_goal_error(self) -> float:
        """``||omega^r - x_G^p||`` at the end (PAPER-NOTES item 10: reported beside belief)."""
        return float(np.linalg.norm(self.final_position - self.producer_goal))

    @property
    def belief_error(self) -> float | None:
        """``||x_G^r - iota^r||`` at the end, ``None`` if the last I-state is empty."""
        final = self.final_istate
        return None if final is None else float(np.linalg.norm(self.receiver_goal - final))

    @property
    def max_abs_action(self) -> np.ndarray:
        """``(2,)`` array: ``max_k |u^p_k|`` per axis (zeros when no action was applied)."""
        if self.stages == 0:
            return np.zeros(2)
        return np.max(np.abs(self.actions), axis=0)

    def summary(self) -> dict[str, Any]:
        """``run.json`` without the trajectory."""
        return {
            "name": self.name,
            "scenario": self.scenario,
            "stages": self.stages,
            "terminated": self.terminated,
            "reason": self.reason,
            "final_position": _point(self.final_position),
            "final_istate": None if self.final_istate is None else _point(self.final_istate),
            "producer_goal_error": self.producer_goal_error,
            "belief_error": self.belief_error,
            "illusion": self.illusion,
            "all_plausible": self.all_plausible,
            "gain": None if self.gain is None else self.gain.tolist(),
            "max_abs_action": self.max_abs_action.tolist(),
            **self.extra,
        }

    def to_json(self) -> dict[str, Any]:
        """The whole ``run.json`` document."""
        return {
            **self.summary(),
            "trajectory": {
                "position": self.positions.tolist(),
                "istate": [_point(row) for row in self.istates],
                "action": self.actions.tolist(),
                "intensity": self.intensities.tolist(),
            },
        }

    def __repr__(self) -> str:
        goal = f"{self.producer_goal_error:.3g}"
        belief = "empty" if self.belief_error is None else f"{self.belief_error:.3g}"
        end = "terminated" if self.terminated else f"ended: {self.reason}"
        return (
            f"<Run {self.name!r}: {self.stages} stages, {end}; producer goal error {goal}, "
            f"belief error {belief}, illusion={self.illusion}, all_plausible={self.all_plausible}>"
        )


def _istate(row: np.ndarray) -> np.ndarray | None:
    return row if np.all(np.isfinite(row)) else None
