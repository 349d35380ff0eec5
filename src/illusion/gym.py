"""A Gymnasium environment in which the agent is the producer: ``"illusion/Producer-v0"``.

``gymnasium.make("illusion/Producer-v0", scenario="paper-mpc")`` (optional extra ``gym``).
Each episode is one run of the scenario's closed loop (:mod:`illusion.loop`) in which the
agent chooses the producer's action:

* **observation**: the producer's state ``z_k = (omega^r_k - x_G^p, x_G^r - iota_k)`` of eq.
  (lin_model), ``(4,)`` float64, after the receiver has formed its I-state at stage ``k``;
* **action**: ``u^p_k``, ``(2,)`` float64, the change of the receiver's I-state it asks for,
  realised by the towers' intensities (eq. Istate_to_intensity, or the receiver's own inverse);
* **reward**: minus the stage cost of eq. (cost_func), ``-(z_(k+1)' Q z_(k+1) + u' R u)``,
  with the scenario's ``Q`` and ``R``; an implausible I-state, an infeasible or numerical
  failure, or an alarm (with ``[run] stop_on_alarm``) ends the episode with an extra
  ``-penalty``;
* **terminated**: the paper's test ``||x_G^r - iota_k|| < tolerance``, or one of the ends
  above; **truncated**: ``max_stages`` actions applied;
* ``info["expert_action"]``: the scenario's own producer's action on the same stage (so a
  learned producer can be compared on the same episodes);
* ``info`` of the step that ends the episode (terminated or truncated, and of ``reset`` when
  the first stage already ends it): ``outcome`` (a :class:`~illusion.run.Outcome` value),
  ``reason`` (a sentence: the run's reason, or the paper's test met at which stage),
  ``illusion`` (Definition (Illusion) of the final pair), ``alarms`` (the detectors' alarms
  over the episode) and ``producer_goal_error`` (``||omega^r - x_G^p||``, metres);
* seeded by ``reset(seed=...)``: the run's seed (``[run] seed``), so the world's noise is
  the same for the same seed.

Every argument is checked, and bad input is an :class:`~illusion.errors.InputError` naming
the argument (``scenario``, ``penalty``, ``render_mode``, ``seed``, ``options``,
``action``), never a raw
NumPy or Gymnasium error: the scenario is built as ``illusion check`` builds it when the
environment is made; an action is 2 finite numbers of a dtype that casts safely to float64
(Gymnasium's ``Box.contains`` rule, booleans excepted), so a NaN or infinite action is bad
input on every scenario, not an episode that ends ``numerical`` on one and ``infeasible`` on
another. A finite action of that shape is always a step (a far jump ends the episode as the
run would: ``implausible``, ``infeasible``, ``numerical``).

The spaces are in the scene's own units (positions and I-state shifts, bounded by the
coordinate bound of :data:`~illusion.world.sensing.MAX_COORDINATE`), not normalised. To learn
in it, wrap it (:mod:`illusion.gym_wrappers`, importable from here):
``NormalizeByScene(ProjectToGate(env))`` divides observations, actions and rewards by the
scene's scales and projects every action onto the receiver's gate (:meth:`ProducerEnv.gate`),
so the gate never catches the agent.

:meth:`ProducerEnv.run` returns the episode as a :class:`~illusion.run.Run`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from illusion.config.build import (
    build_detectors,
    build_parts,
    build_producer,
    build_receiver,
    build_world,
)
from illusion.config.scenario import Scenario, load_scenario
from illusion.errors import IllusionError, InputError, quote
from illusion.gym_wrappers import ActionGate, NormalizeByScene, ProjectToGate, SceneScale
from illusion.loop import _Loop, prepare, revalidate
from illusion.producers.model import StageConstraint, stage_constraint, weight_pair
from illusion.producers.producer import Producer
from illusion.run import Outcome, Run, budget_reason
from illusion.world.sensing import MAX_COORDINATE

__all__ = [
    "ENV_ID",
    "ActionGate",
    "NormalizeByScene",
    "ProducerEnv",
    "ProjectToGate",
    "SceneScale",
]

#: The registered id.
ENV_ID = "illusion/Producer-v0"

#: ``reset(seed=...)`` is ``[run] seed``: an integer in ``[0, SEED_END)``.
SEED_END = 2**63


def _describe(value: Any) -> str:
    """What ``value`` is, for a message (``a string "x"``, ``an array of shape (3,) ...``)."""
    if value is None:
        return "None"
    if isinstance(value, (bool, np.bool_)):
        return f"a boolean {bool(value)!r}"
    if isinstance(value, str):
        return f"a string {quote(value)}"
    if isinstance(value, (int, np.integer)):
        return f"the number {int(value)}"
    if isinstance(value, (float, np.floating)):
        return f"the number {float(value)!r}"
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} and dtype {value.dtype}"
    if isinstance(value, (list, tuple)):
        return f"a {type(value).__name__} of {len(value)} item(s)"
    return f"a {type(value).__name__}"


def _is_real(value: Any) -> bool:
    """A real number, not a boolean (Python or NumPy)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _action(action: Any) -> np.ndarray:
    """``u^p`` from the agent's ``action``: a fresh ``(2,)`` float64 array.

    Accepted: an array-like of shape ``(2,)`` whose dtype casts safely to float64 (what
    ``spaces.Box.contains`` accepts: floats, integers), not booleans, both entries finite.

    Raises
    ------
    InputError
        At ``action``, saying what it was.
    """
    expected = "expected u^p, 2 finite numbers (an array of shape (2,))"
    try:
        u = np.asarray(action)
    except (ValueError, TypeError):  # a ragged list
        raise InputError("action", f"{expected}, got {_describe(action)}") from None
    as_array = isinstance(action, (list, tuple, np.ndarray))  # described with its dtype
    what = _describe(u if as_array else action)
    if u.dtype == np.bool_ or not np.can_cast(u.dtype, np.float64, "safe"):
        note = "not numbers" if as_array else f"dtype {u.dtype}: not numbers"
        raise InputError("action", f"{expected}, got {what} ({note})")
    if u.shape != (2,):
        raise InputError("action", f"{expected}, got {what}")
    u = u.astype(np.float64)  # a copy: the caller's array may change after the step
    if not np.all(np.isfinite(u)):
        raise InputError(
            "action", f"{expected}, got {u.tolist()}: a non-finite action changes no I-state"
        )
    return u


def _penalty(penalty: Any) -> float:
    if not _is_real(penalty) or not (math.isfinite(float(penalty)) and float(penalty) >= 0):
        raise InputError("penalty", f"must be a finite number >= 0, got {_describe(penalty)}")
    return float(penalty)


def _scenario(scenario: Any) -> Scenario:
    """The scenario ``scenario`` names (a shipped name, a file, a mapping of its tables) or is
    (validated again), its parts built as ``illusion check`` builds them (no calibration)."""
    if isinstance(scenario, Scenario):
        loaded = revalidate(scenario)
    elif isinstance(scenario, (str, os.PathLike, Mapping)):
        loaded = load_scenario(scenario)
    else:
        raise InputError(
            "scenario",
            "expected a shipped scenario's name, a scenario file (str or os.PathLike), a "
            f"Scenario or a mapping of its tables, got {_describe(scenario)}",
        )
    build_parts(loaded, calibrate=False)
    return loaded


def _seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if not (_is_real(seed) and isinstance(seed, (int, np.integer)) and 0 <= seed < SEED_END):
        raise InputError(
            "seed",
            f"must be None or an integer in [0, 2^63) (the run's [run] seed), got "
            f"{_describe(seed)}",
        )
    return int(seed)


def _options(options: Any) -> None:
    if options is None:
        return
    if not isinstance(options, Mapping):
        raise InputError("options", f"must be None or a dict, got {_describe(options)}")
    if options:
        keys = ", ".join(quote(str(k)) for k in options)
        raise InputError("options", f"this environment takes no options, got {keys}")


class _Agent(Producer):
    """The producer whose decision is the agent's action of the current step."""

    def __init__(self, receiver: Any, goal: np.ndarray, limits: Any = None) -> None:
        super().__init__(receiver, lambda z: np.zeros(2), goal)
        self.pending = np.zeros(2)
        #: The transmitters' limits (:class:`~illusion.producers.limits.TransmitterLimits`)
        #: the agent is held to, as the scenario's own producer is.
        self.limits = limits

    def decide(self, z: np.ndarray, stage: int) -> np.ndarray:
        return np.asarray(self.pending, dtype=float)

    def act(self, observation, stage: int):
        """The agent's action and its intensities; an action whose intensities break the
        transmitters' limits ends the episode ``infeasible`` (never sent)."""
        u_p, s_next = super().act(observation, stage)
        if self.limits is not None and self.limits.violation(observation.intensity, s_next) > 0:
            from illusion.errors import InfeasibleError

            raise InfeasibleError(
                "the agent's action needs intensities beyond the transmitters' limits: "
                + self.limits.why(observation.intensity, s_next)
            )
        return u_p, s_next


class ProducerEnv(gymnasium.Env):
    """The producer as a Gymnasium agent (see the module's docstring).

    Parameters
    ----------
    scenario : str, os.PathLike, Scenario or mapping
        A shipped scenario's name, a file, a loaded scenario or a mapping of its tables.
    penalty : float
        Subtracted from the reward of a step that ends the episode other than by the
        paper's test or the budget (implausible, detected, infeasible, numerical); a finite
        number >= 0.
    render_mode : None
        Gymnasium's argument (``gymnasium.make(..., render_mode=None)``): the environment
        renders nothing (``metadata["render_modes"]`` is empty), so only ``None``.

    Raises
    ------
    InputError
        At ``scenario`` (or its field, a :class:`~illusion.errors.ScenarioError`),
        ``penalty`` or ``render_mode``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        scenario: str | Scenario = "paper-mpc",
        penalty: float = 1000.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise InputError(
                "render_mode",
                f"this environment renders nothing (no render modes), got {_describe(render_mode)}",
            )
        self.render_mode = None
        self.penalty = _penalty(penalty)
        self.scenario = _scenario(scenario)
        px = self.scenario.producer
        self.Q, self.R = weight_pair(px.Q, px.R)
        bound = np.float64(MAX_COORDINATE)
        self.observation_space = spaces.Box(-4 * bound, 4 * bound, (4,), np.float64)
        self.action_space = spaces.Box(-bound, bound, (2,), np.float64)
        receiver = build_receiver(self.scenario)
        gate = getattr(receiver, "gate", None)
        form = None if gate is None else gate.linear_form()
        #: The receiver's gate in the producer's coordinates (``None``: no gate), the
        #: constraint the scenario's MPC producer is built with.
        self.constraint: StageConstraint | None = stage_constraint(form, receiver.gain)
        self._loop: _Loop | None = None
        self._ended: tuple[Any, Any] | None = None

    # -- the episode ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode; ``seed`` (``[run] seed``, an integer in ``[0, 2^63)``) or one
        drawn from the environment's generator. No options are taken (``None`` or ``{}``).

        Raises
        ------
        InputError
            At ``seed`` or ``options``.
        """
        seed = _seed(seed)
        _options(options)
        super().reset(seed=seed)
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(2**63 - 1))
        sc = self.scenario.with_changes({"run.seed": run_seed}, warn=False)
        receiver = build_receiver(sc)
        world = build_world(sc, receiver)
        detectors = build_detectors(sc, receiver)
        self._expert = build_producer(sc, receiver)
        limits = None
        if sc.producer.limits is not None:
            from illusion.producers.limits import TransmitterLimits

            limits = TransmitterLimits.from_table(sc.producer.limits, world.calibration)
        self._agent = _Agent(receiver, np.array(sc.producer.goal), limits)
        for producer in (self._expert, self._agent):
            prepare(producer, detectors, world)
        self._loop = _Loop(sc, receiver, self._agent, world, detectors, (), None)
        self._k, self._istate_prev, self._u_r_prev = 1, None, None
        self._ended = None
        obs, info = self._receive()
        if self._ended is not None:  # ended before any action (stage 1 implausible, ...)
            info.update(self._end_info())
        return obs, info

    def step(self, action):
        """Stage ``k``'s producer action ``u^p_k = action`` (checked: ``_action``), the
        receiver's half of stage ``k + 1``: ``(z_(k+1), reward, terminated, truncated, info)``.

        Raises
        ------
        InputError
            At ``action``: not 2 finite numbers.
        """
        if self._loop is None:
            raise RuntimeError("call reset() before step()")
        if self._ended is not None:
            raise RuntimeError("the episode has ended: call reset()")
        u = _action(action)
        self._agent.pending = u
        k = self._k
        ended = self._loop.produce(k, self._record, self._istate, self._u_r)
        if ended is not None:
            self._ended = (ended[0], ended[1])
            info = {"stage": k, **self._end_info()}
            return np.array(self._z, dtype=np.float64), -self.penalty, True, False, info
        self._istate_prev, self._u_r_prev = self._istate, self._u_r
        self._k = k + 1
        obs, info = self._receive()
        reward = -float(obs @ self.Q @ obs + u @ self.R @ u)
        terminated = truncated = False
        if self._ended is not None:
            outcome = self._ended[0]
            info.update(self._end_info())
            truncated = outcome is Outcome.BUDGET
            terminated = not truncated
            if outcome not in (Outcome.TERMINATED, Outcome.BUDGET):
                reward -= self.penalty
        return obs, reward, terminated, truncated, info

    def _receive(self):
        """The receiver's half of stage ``k``; the observation ``z_k`` and the expert's action."""
        ended, record, istate, u_r = self._loop.receive(self._k, self._istate_prev, self._u_r_prev)
        world = self._loop.world
        self._record, self._istate, self._u_r = record, istate, u_r
        if ended is not None:
            self._ended = (ended[0], ended[1])
        if istate is not None and not istate.is_empty:
            self._z = self._agent.state(world.position, istate.estimate)
        elif not hasattr(self, "_z") or self._k == 1:
            self._z = np.zeros(4)
        info: dict[str, Any] = {"stage": self._k}
        if self._ended is None:
            observation = self._expert.observation.observe(
                self._k, world.position, world.intensity, istate, u_r
            )
            try:
                info["expert_action"] = np.asarray(self._expert.act(observation, self._k)[0])
            except (IllusionError, np.linalg.LinAlgError) as exc:  # information, not our failure
                info["expert_error"] = f"{exc.__class__.__name__}: {exc}"
        return np.array(self._z, dtype=np.float64), info

    @staticmethod
    def check_action(action: Any) -> np.ndarray:
        """``u^p`` from ``action`` as :meth:`step` takes it: a fresh ``(2,)`` float64 array
        (``_action``; the wrappers check their actions with it).

        Raises
        ------
        InputError
            At ``action``: not 2 finite numbers.
        """
        return _action(action)

    def _end_info(self) -> dict[str, Any]:
        """What ``info`` holds at the end of the episode (the module's docstring)."""
        outcome, reason = self._ended
        run = self.run()
        if reason is None and outcome is Outcome.TERMINATED:
            tolerance = float(self.scenario.run.tolerance)
            reason = f"the paper's test met at stage {self._k}: ||x_G^r - iota_k|| < {tolerance!r}"
        elif reason is None and outcome is Outcome.BUDGET:
            reason = budget_reason(self.scenario.run.max_stages, self.scenario.run.tolerance)
        alarms = sum(int(d.get("alarms") or 0) for d in run.detectors.values())
        return {
            "outcome": str(outcome),
            "reason": str(reason),
            "illusion": bool(run.illusion),
            "alarms": alarms,
            "producer_goal_error": float(run.producer_goal_error),
        }

    def gate_at(self, z: np.ndarray) -> ActionGate | None:
        """The receiver's gate on the action ``u^p`` taken in the state ``z : (4,)``:
        :attr:`constraint` ``lower <= F z + G u <= upper`` as ``lower - F z <= G u <=
        upper - F z``; ``None`` for a receiver without a gate."""
        c = self.constraint
        if c is None:
            return None
        shift = c.F @ np.asarray(z, dtype=float)
        return ActionGate(c.G.copy(), c.lower - shift, c.upper - shift)

    def gate(self) -> ActionGate | None:
        """The gate on this stage's action, :meth:`gate_at` the current observation ``z_k``
        (``None`` without a gate, before :meth:`reset` or once the episode has ended)."""
        if self._loop is None or self._ended is not None:
            return None
        return self.gate_at(self._z)

    def run(self) -> Run:
        """The episode so far as a :class:`~illusion.run.Run` (its outcome when it ended)."""
        if self._loop is None:
            raise RuntimeError("call reset() first")
        outcome, reason = self._ended if self._ended is not None else (Outcome.BUDGET, None)
        return self._loop.record(outcome, reason)


gymnasium.register(id=ENV_ID, entry_point="illusion.gym:ProducerEnv")
