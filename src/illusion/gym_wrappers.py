"""Wrappers that make ``"illusion/Producer-v0"`` an environment one can learn in.

The environment (:class:`illusion.gym.ProducerEnv`) speaks the scene's own units: the
observation ``z_k`` is in metres (tens of them in the paper's scene), the action ``u^p_k`` is
a shift of the receiver's I-state in metres, the reward is minus the stage cost of eq.
(cost_func) (about ``-1,800`` at the paper's first stage), and its spaces are bounded only by
the coordinate bound (``Box(+-4e9)`` and ``Box(+-1e9)``). Two wrappers do the rest:

* :class:`ProjectToGate`: the agent's action is projected onto the receiver's plausibility
  gate of the current stage (the linear form the producer already has,
  :class:`~illusion.producers.model.StageConstraint`), the nearest point of the polytope
  ``lower - F z_k <= G u <= upper - F z_k``, so the receiver's gate never catches it;
* :class:`NormalizeByScene`: observations, actions and rewards divided by the scene's scales
  (:class:`SceneScale`), the raw values in ``info``.

Use them in that order, ``NormalizeByScene(ProjectToGate(env))``: the agent's action in
``[-1, 1]^2`` is scaled to metres, then projected. The other order works too (the projection
is then done in the normalised action's coordinates, the same point: the scale is one number).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from illusion.errors import InfeasibleError, InputError

__all__ = ["ActionGate", "NormalizeByScene", "ProjectToGate", "SceneScale", "project"]

#: Relative round-off of a box gate's bounds: two rows bounding one coordinate whose
#: intervals miss each other by at most this fraction of their size meet at their midpoint.
BOX_RTOL = 1e-12


@dataclass(frozen=True)
class ActionGate:
    """The receiver's gate on one stage's action: ``lower <= G u^p_k <= upper``.

    It is the producer's :class:`~illusion.producers.model.StageConstraint`
    ``lower_c <= F z_k + G u + ... <= upper_c`` at the current state ``z_k``:
    ``lower = lower_c - F z_k``, ``upper = upper_c - F z_k``. For the paper's advanced
    receiver ``G = I`` and ``[lower, upper] = Theta``; for the motion-aware one
    ``[lower, upper] = K_r e_k + Theta``.

    Attributes
    ----------
    G : (m, 2) array
    lower, upper : (m,) arrays
        ``lower <= upper``; entries may be infinite.
    """

    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    def residual(self, u: np.ndarray) -> float:
        """The largest violation ``max(lower - G u, G u - upper, 0)`` of ``u : (2,)``."""
        v = self.G @ np.asarray(u, dtype=float)
        return float(max(np.max(self.lower - v, initial=0.0), np.max(v - self.upper, initial=0.0)))

    def scaled(self, factor: float) -> ActionGate:
        """The same gate on ``a`` where ``u = factor * a`` (``factor > 0``)."""
        return ActionGate(self.G * factor, self.lower.copy(), self.upper.copy())


def _box_of(gate: ActionGate) -> tuple[np.ndarray, np.ndarray] | None:
    """The gate as a box ``(low, high)`` on ``u`` when every row of ``G`` bounds one
    coordinate (both gates of the paper, their intersections); ``None`` otherwise.

    Raises
    ------
    InfeasibleError
        When the box is empty.
    """
    low, high = np.full(2, -np.inf), np.full(2, np.inf)
    for row, lo, hi in zip(gate.G, gate.lower, gate.upper, strict=True):
        support = np.flatnonzero(row)  # exactly one nonzero entry: a bound on one coordinate
        if len(support) == 0:  # 0 in [lo, hi] or nothing is
            if lo > 0 or hi < 0:
                raise InfeasibleError(f"the gate's row 0 u in [{lo}, {hi}] holds for no u")
            continue
        if len(support) > 1:
            return None
        j = int(support[0])
        g = float(row[j])
        a, b = (lo / g, hi / g) if g > 0 else (hi / g, lo / g)
        low[j], high[j] = max(low[j], a), min(high[j], b)
    for j in range(2):
        if low[j] > high[j]:
            size = max(abs(low[j]), abs(high[j]))
            if low[j] - high[j] > BOX_RTOL * size:
                raise InfeasibleError(
                    f"the gate is empty: u_{j + 1} in [{low[j]!r}, {high[j]!r}] holds for no u"
                )
            low[j] = high[j] = (low[j] + high[j]) / 2
    return low, high


#: Feasibility slack of a candidate point in :func:`project`, relative to the row's size
#: ``||G_i|| max(||u||, ||action||) + |bound|`` (max-norms): the round-off of a line's
#: crossing, never a step of the gate.
FEASIBILITY_RTOL = 1e-12


#: Two rows whose normals' sine is below this are parallel in float64: no vertex between
#: them (a candidate more would be harmless: every candidate is tested for feasibility).
PARALLEL_RTOL = 1e-14


def _within(gate: ActionGate, u: np.ndarray, reach: float) -> bool:
    """``u`` in the gate to :data:`FEASIBILITY_RTOL`, a candidate computed from points of
    norm up to ``reach`` (its round-off is relative to them)."""
    v = gate.G @ u
    size = np.max(np.abs(gate.G), axis=1) * max(float(np.max(np.abs(u))), reach)
    slack_lo = FEASIBILITY_RTOL * (size + np.where(np.isfinite(gate.lower), np.abs(gate.lower), 0))
    slack_hi = FEASIBILITY_RTOL * (size + np.where(np.isfinite(gate.upper), np.abs(gate.upper), 0))
    return bool(np.all(v >= gate.lower - slack_lo) and np.all(v <= gate.upper + slack_hi))


def project(gate: ActionGate, action: np.ndarray) -> np.ndarray:
    """The nearest point of the gate to ``action``: ``argmin ||u - action||`` over
    ``lower <= G u <= upper``, in closed form.

    A box gate (every row of ``G`` bounding one coordinate: both gates of the paper and
    their intersections) is a clip. Any other gate is a polygon of the plane, and the nearest
    point lies in the relative interior of one of its faces: it is ``action`` itself (inside),
    ``action``'s projection onto one row's boundary line ``G_i u = b``, or a vertex where two
    lines cross; of these candidates the nearest that lies in the gate (to
    :data:`FEASIBILITY_RTOL`) is the answer (``O(m^2)`` for ``m`` rows, a few here).

    Parameters
    ----------
    gate : ActionGate
    action : (2,) array

    Returns
    -------
    (2,) array

    Raises
    ------
    InfeasibleError
        When the gate is empty.
    """
    a = np.asarray(action, dtype=float)
    box = _box_of(gate)
    if box is not None:
        return np.clip(a, box[0], box[1])
    reach = float(np.max(np.abs(a)))  # max-norms: no underflow of squares
    if _within(gate, a, reach):
        return a.copy()
    lines = [
        (np.asarray(g, dtype=float), float(b))
        for g, lo, hi in zip(gate.G, gate.lower, gate.upper, strict=True)
        if np.any(g != 0)
        for b in {float(lo), float(hi)}
        if math.isfinite(b)
    ]
    candidates = [a - (g @ a - b) / (g @ g) * g for g, b in lines]
    for i, (g1, b1) in enumerate(lines):
        for g2, b2 in lines[i + 1 :]:
            det = float(g1[0] * g2[1] - g1[1] * g2[0])  # Cramer's rule on the 2 x 2 system
            if abs(det) > PARALLEL_RTOL * float(np.linalg.norm(g1) * np.linalg.norm(g2)):
                x = (b1 * g2[1] - b2 * g1[1]) / det
                y = (g1[0] * b2 - g2[0] * b1) / det
                candidates.append(np.array([x, y]))
    inside = [c for c in candidates if _within(gate, c, reach)]
    if not inside:
        raise InfeasibleError("the gate is empty: no action meets lower <= G u <= upper")
    return min(inside, key=lambda c: float((c - a) @ (c - a)))


#: What the wrappers ask of the environment they wrap (:class:`illusion.gym.ProducerEnv`;
#: read by name, so that this module does not import :mod:`illusion.gym`, which imports it).
_PRODUCER_ENV_API = ("scenario", "Q", "gate", "gate_at", "check_action")


def _producer_env(env: gymnasium.Env) -> Any:
    """``env.unwrapped``, an ``illusion/Producer-v0`` (:class:`illusion.gym.ProducerEnv`)."""
    base = env.unwrapped
    if not all(hasattr(base, name) for name in _PRODUCER_ENV_API):
        raise InputError(
            "env",
            f"expected an illusion/Producer-v0 environment (or a wrapper of one), got "
            f"{type(base).__name__}",
        )
    return base


@dataclass(frozen=True)
class SceneScale:
    """The scene's scales that :class:`NormalizeByScene` divides by.

    With ``z_0 = (omega^r_0 - x_G^p, x_G^r - omega^r_0)`` the producer state at the
    receiver's start (its first, honest I-state is its start):

    Attributes
    ----------
    length : float
        ``L = max(||omega^r_0 - x_G^p||, ||x_G^r - omega^r_0||)`` in metres (1 m if both are
        0): the observation is ``z / L``. Paper scene: ``L = ||(20, 30)|| = 36.06``.
    action : float
        ``s_u``, metres: the action is ``u^p = s_u a``. With a gate, its reach at the start:
        the largest ``max(|lower_i|, |upper_i|) / max_j |G_ij|`` of :class:`ActionGate` at
        ``z_0`` (paper's advanced receiver: ``1``, Theta's half-width; motion-aware: ``7 =
        K_r ||e_0||_inf + 1``); without one (or an unbounded one), ``L``.
    cost : float
        ``c_0 = z_0' Q z_0``, the stage cost of the start (1 if 0): the reward is
        ``r / c_0``. Paper scene: ``1,800``.
    """

    length: float
    action: float
    cost: float

    @classmethod
    def of(cls, env: gymnasium.Env) -> SceneScale:
        """The scales of ``env``'s scenario (``env`` an ``illusion/Producer-v0``, wrapped or
        not)."""
        base = _producer_env(env)
        sc = base.scenario
        start = np.asarray(sc.receiver.start, dtype=float)
        goal_p = np.asarray(sc.producer.goal, dtype=float)
        goal_r = np.asarray(sc.receiver.goal, dtype=float)
        z0 = np.concatenate([start - goal_p, goal_r - start])
        length = max(float(np.linalg.norm(z0[:2])), float(np.linalg.norm(z0[2:])))
        length = length if length > 0 else 1.0
        cost = float(z0 @ base.Q @ z0)
        cost = cost if cost > 0 else 1.0
        action = length
        gate = base.gate_at(z0)
        if gate is not None:
            reach = [
                max(abs(lo), abs(hi)) / float(np.max(np.abs(row)))
                for row, lo, hi in zip(gate.G, gate.lower, gate.upper, strict=True)
                if np.max(np.abs(row)) > 0 and math.isfinite(lo) and math.isfinite(hi)
            ]
            if reach and max(reach) > 0:
                action = max(reach)
        return cls(length=float(length), action=float(action), cost=float(cost))


class NormalizeByScene(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Observations, actions and rewards divided by the scene's scales (:class:`SceneScale`).

    * observation ``z_k / L`` (``(4,)`` float64; its space the raw one divided by ``L``);
    * action ``a`` in ``Box(-1, 1, (2,), float32)``: the environment gets ``u^p = s_u a``
      (an action outside the box is scaled too, not clipped);
    * reward ``r / c_0`` (the penalty of an early end divided too).

    ``info`` keeps the raw values: ``raw_observation`` (``z_k``), ``raw_action`` (``s_u a``,
    metres, as handed to the wrapped environment: before a :class:`ProjectToGate` inside,
    whose ``projected_action`` is what was applied), ``raw_reward``; and ``expert_action`` is
    joined by
    ``normalized_expert_action = expert_action / s_u``. ``scale`` holds the
    :class:`SceneScale`.

    Parameters
    ----------
    env : gymnasium.Env
        ``illusion/Producer-v0``, wrapped or not (e.g. by :class:`ProjectToGate`).
    """

    def __init__(self, env: gymnasium.Env) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(self)
        gymnasium.Wrapper.__init__(self, env)
        self._base = _producer_env(env)
        self.scale = SceneScale.of(env)
        raw = env.observation_space
        self.observation_space = spaces.Box(
            raw.low / self.scale.length, raw.high / self.scale.length, (4,), np.float64
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _info(self, info: dict[str, Any], obs: np.ndarray) -> dict[str, Any]:
        info = dict(info)
        info["raw_observation"] = obs
        if "expert_action" in info:
            info["normalized_expert_action"] = np.asarray(info["expert_action"]) / self.scale.action
        return info

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return obs / self.scale.length, self._info(info, obs)

    def step(self, action: Any):
        u = self._base.check_action(action) * self.scale.action
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = self._info(info, obs)
        info["raw_action"], info["raw_reward"] = u, reward
        return obs / self.scale.length, reward / self.scale.cost, terminated, truncated, info


class ProjectToGate(gymnasium.ActionWrapper, gymnasium.utils.RecordConstructorArgs):
    """The agent's action projected onto the receiver's gate of the current stage.

    On every step the gate is read from the environment (:meth:`ProducerEnv.gate
    <illusion.gym.ProducerEnv.gate>`: the producer's
    :class:`~illusion.producers.model.StageConstraint` at ``z_k``) and the action replaced by
    its nearest point in it (:func:`project`), so the receiver's plausibility gate never
    empties the I-state. A receiver without a gate (the simple one, the filters) leaves the
    action as it is. What it does not keep: the transmitters' limits (an action they cannot
    realise still ends the episode ``infeasible``), the detectors (a gate-plausible action
    can still raise an alarm), and a noisy world's reading (the gate holds for the I-state
    the producer's model predicts, ``iota_k + u^p_k``, which is the receiver's in a noise-free
    world, every shipped gated scenario; with measurement noise the realised I-state moves
    by the noise and may still leave it).

    ``info`` gains ``agent_action`` (as asked) and ``projected_action`` (as sent), in the
    action's coordinates. A gate that holds for no action (an intersection of gates with no
    common point) sends the action unchanged and says why in ``info["projection_error"]``.

    Parameters
    ----------
    env : gymnasium.Env
        ``illusion/Producer-v0``, wrapped or not; between it and this wrapper an action
        wrapper may only be :class:`NormalizeByScene` (the gate is then scaled by ``s_u``).

    Raises
    ------
    InputError
        At ``env``: not an ``illusion/Producer-v0``, or another action wrapper in between.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(self)
        gymnasium.ActionWrapper.__init__(self, env)
        self._base = _producer_env(env)
        self._factor = 1.0
        inner = env
        while isinstance(inner, gymnasium.Wrapper):
            if isinstance(inner, NormalizeByScene):
                self._factor *= inner.scale.action
            elif isinstance(inner, (gymnasium.ActionWrapper, ProjectToGate)):
                raise InputError(
                    "env",
                    f"{type(inner).__name__} changes the action before the environment: "
                    "ProjectToGate cannot know the gate in its coordinates",
                )
            inner = inner.env
        self._error: str | None = None

    def gate(self) -> ActionGate | None:
        """The gate of the current stage in this wrapper's action coordinates, or ``None``."""
        gate = self._base.gate()
        if gate is None or self._factor == 1.0:
            return gate
        return gate.scaled(self._factor)

    def action(self, action: Any) -> np.ndarray:
        """``action`` projected onto :meth:`gate` (checked first as the environment does)."""
        a = self._base.check_action(action)
        self._error = None
        gate = self.gate()
        if gate is None:
            return a
        try:
            return project(gate, a)
        except InfeasibleError as exc:
            self._error = str(exc)
            return a

    def step(self, action: Any):
        sent = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(sent)
        info = dict(info)
        info["agent_action"] = np.array(action, dtype=float)
        info["projected_action"] = sent
        if self._error is not None:
            info["projection_error"] = self._error
        return obs, reward, terminated, truncated, info
