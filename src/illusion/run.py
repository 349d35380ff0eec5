"""The record of one closed-loop run, as ``run.json`` holds it (README "What a run reports")."""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import ScenarioError
from illusion.plausibility import (
    CORRESPONDENCE_ATOL,
    correspondence_atol,
    is_illusion,
    is_plausible,
)

#: The keys :meth:`Run.summary` writes itself; any other key of a run.json is kept in ``extra``.
SUMMARY_KEYS = (
    "name",
    "scenario",
    "stages",
    "terminated",
    "reason",
    "outcome",
    "seed",
    "producer_goal_reached",
    "tracking_rms",
    "tracking_lag",
    "limits_respected",
    "final_position",
    "final_istate",
    "producer_goal_error",
    "belief_error",
    "illusion",
    "all_plausible",
    "gain",
    "max_abs_action",
    "detectors",
)


class Outcome(StrEnum):
    """How a run ends: the paper's test met, the receiver's I-state empty, the producer's
    problem infeasible, a detector's alarm (with ``[run] stop_on_alarm``), the stage budget
    spent, or a numerical failure (non-finite values, precision lost, a solver error).

    A ``str``: ``Outcome.TERMINATED == "terminated"``, and it is written as its value.
    """

    TERMINATED = "terminated"
    IMPLAUSIBLE = "implausible"
    INFEASIBLE = "infeasible"
    DETECTED = "detected"
    BUDGET = "budget"
    NUMERICAL = "numerical"


def budget_reason(max_stages: int, tolerance: float) -> str:
    """The reason of a run that spent its stage budget (outcome ``budget``)."""
    return f"max_stages ({max_stages}) reached before ||e|| < {float(tolerance)!r}"


#: The outcomes' names, in :class:`Outcome`'s order.
OUTCOMES = tuple(o.value for o in Outcome)

#: ``run.goal_radius`` when the scenario does not say (README "What a run reports").
DEFAULT_GOAL_RADIUS = 0.01


def _outcome_from_reason(terminated: bool, reason: str | None) -> str:
    """The outcome of a run recorded before ``outcome`` existed, read off its reason."""
    if terminated:
        return "terminated"
    text = reason or ""
    if "(implausible)" in text:
        return "implausible"
    if "infeasible" in text:
        return "infeasible"
    if text.startswith("max_stages"):
        return "budget"
    return "numerical"


def _finite_or_null(entry: dict[str, Any]) -> dict[str, Any]:
    """A detector's summary for JSON: a threshold that is not finite (a detector that only
    records, ``inf``) is written ``null``."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in entry.items()
    }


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
    outcome : str
        One of :data:`OUTCOMES`; ``terminated`` iff ``outcome == "terminated"``. Left out, it
        is read off ``terminated`` and ``reason`` (runs recorded before it existed).
    receiver_goal, producer_goal : (2,) arrays
        ``x_G^r`` and ``x_G^p``.
    gain : (2, 4) array or None
        ``K_p`` of an LQR producer.
    detectors : dict
        ``{name: {"kind", "threshold", "false_alarm", "first_alarm", "alarms"}}``, and
        ``"calibration"`` (how the threshold was set) for the package's detectors.
    statistics : dict of (stages + 1,) arrays
        Each detector's statistic per stage, aligned with ``istates``.
    receiver, producer : optional
        The parts the run was made with (not written to run.json; ``None`` when loaded or
        unpickled: they hold solver handles, and a run's record is its data).
    istate_values : tuple of IState, optional
        The receiver's I-states as it had them, aligned with ``istates`` (a set or a Gaussian
        belief, whose rows in ``istates`` are only their estimates). The Definitions are read
        on them when present; run.json keeps the estimates.
    engine : str or None
        Which engine of :func:`~illusion.loop.simulate` made the run: ``"compiled"`` (a
        kernel of :mod:`illusion.fastloop` or :mod:`illusion.fastnoise`), ``"reference"``
        (the reference loop), ``"handed-back"`` (the reference loop, from the start, after
        the compiled kernel handed the run back); ``None`` for a run loaded or made
        otherwise. Not written to run.json (both engines make the same run).
    """

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["receiver"] = state["producer"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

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
    outcome: Outcome | str | None = None
    detectors: dict[str, dict[str, Any]] = field(default_factory=dict)
    statistics: dict[str, np.ndarray] = field(default_factory=dict)
    receiver: Any = field(default=None, repr=False, compare=False)
    producer: Any = field(default=None, repr=False, compare=False)
    istate_values: tuple[Any, ...] | None = field(default=None, repr=False, compare=False)
    engine: str | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.outcome is None:
            object.__setattr__(
                self, "outcome", Outcome(_outcome_from_reason(bool(self.terminated), self.reason))
            )
        elif self.outcome not in OUTCOMES:
            raise ValueError(f"outcome must be one of {', '.join(OUTCOMES)}, got {self.outcome!r}")
        else:
            object.__setattr__(self, "outcome", Outcome(self.outcome))

    @property
    def seed(self) -> int:
        """``run.seed`` of the scenario (0 when the scenario predates it)."""
        section = self.scenario.get("run") if isinstance(self.scenario, dict) else None
        value = section.get("seed") if isinstance(section, dict) else None
        return 0 if value is None else int(value)

    @property
    def goal_radius(self) -> float:
        """``run.goal_radius`` of the scenario (``producer_goal_reached``'s radius)."""
        section = self.scenario.get("run") if isinstance(self.scenario, dict) else None
        value = section.get("goal_radius") if isinstance(section, dict) else None
        return DEFAULT_GOAL_RADIUS if value is None else float(value)

    @property
    def correspondence_atol(self) -> float:
        """Positions closer than this are the same point (relative to ``run.tolerance``)."""
        section = self.scenario.get("run") if isinstance(self.scenario, dict) else None
        value = section.get("tolerance") if isinstance(section, dict) else None
        if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
            return correspondence_atol(value)
        return CORRESPONDENCE_ATOL

    @property
    def tracking_rms(self) -> float | None:
        """RMS of ``||omega^r_k - reference[k-1]||`` over the recorded positions, ``None``
        without a ``producer.reference``."""
        section = self.scenario.get("producer") if isinstance(self.scenario, dict) else None
        reference = section.get("reference") if isinstance(section, dict) else None
        if not reference:
            return None
        ref = np.asarray(reference, dtype=float)
        index = np.minimum(np.arange(len(self.positions)), len(ref) - 1)  # the last repeats
        return float(np.sqrt(np.mean(np.sum((self.positions - ref[index]) ** 2, axis=1))))

    @property
    def tracking_lag(self) -> Any:
        """Where the robot fell behind a ``producer.reference`` it did not follow (a
        :class:`~illusion.producers.tracking.Lag`: the robot off the path at the path's end,
        or at more than half its stages), ``None`` when it followed it or there is none
        (:func:`illusion.producers.tracking.lag`)."""
        section = self.scenario.get("producer") if isinstance(self.scenario, dict) else None
        reference = section.get("reference") if isinstance(section, dict) else None
        if not reference:
            return None
        from illusion.producers.tracking import lag

        return lag(self.positions, np.asarray(reference, dtype=float), self.goal_radius)

    @property
    def limits_respected(self) -> bool | None:
        """Whether every recorded intensity keeps ``producer.limits`` (scaled by the towers'
        true calibration, ``[world] calibration`` else ``[towers] calibration``), by the one
        check of :meth:`illusion.producers.limits.TransmitterLimits.violation`; ``None``
        without limits."""
        scenario = self.scenario if isinstance(self.scenario, dict) else {}
        section = scenario.get("producer")
        limits = section.get("limits") if isinstance(section, dict) else None
        if not limits:
            return None
        from illusion.producers.limits import TransmitterLimits

        world = scenario.get("world")
        calibration = world.get("calibration") if isinstance(world, dict) else None
        if calibration is None:
            calibration = scenario["towers"]["calibration"]
        return TransmitterLimits.from_table(limits, calibration).respected(self.intensities)

    @property
    def producer_goal_reached(self) -> bool:
        """``||omega^r - x_G^p|| < goal_radius`` at the end: the producer's success."""
        return bool(self.producer_goal_error < self.goal_radius)

    @property
    def stages(self) -> int:
        """Producer actions applied (docs/paper-notes.md item 8: the paper's "31 stages")."""
        return int(self.actions.shape[0])

    def _istates_judged(self) -> list[Any]:
        """The I-states the Definitions are read on: the values the receiver had (a set, a
        Gaussian belief) when the run carries them, else the recorded points."""
        if self.istate_values is not None and len(self.istate_values) == len(self.istates):
            return list(self.istate_values)
        return [_istate(row) for row in self.istates]

    @property
    def plausible(self) -> np.ndarray:
        """``(stages + 1,)`` bools: Definition (Plausibility) for each I-state."""
        if self.istate_values is None or len(self.istate_values) != len(self.istates):
            # Point rows (NaN for an empty I-state): a point is plausible, NaN is not; the
            # same answer as is_plausible on each row, without a Python call per stage.
            return np.all(np.isfinite(self.istates), axis=1)
        return np.array([is_plausible(i) for i in self._istates_judged()])

    @property
    def illusions(self) -> np.ndarray:
        """``(stages + 1,)`` bools: Definition (Illusion) for each pair ``(iota_k, omega_k)``."""
        return np.array(
            [
                is_illusion(i, p, self.correspondence_atol)
                for i, p in zip(self._istates_judged(), self.positions, strict=True)
            ]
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
        final = self._istates_judged()[-1]
        return is_illusion(final, self.final_position, self.correspondence_atol)

    @property
    def producer_goal_error(self) -> float:
        """``||omega^r - x_G^p||`` at the end (docs/paper-notes.md item 10: beside the belief)."""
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
            "outcome": self.outcome.value,
            "seed": self.seed,
            "producer_goal_reached": self.producer_goal_reached,
            "tracking_rms": self.tracking_rms,
            "tracking_lag": None if self.tracking_lag is None else self.tracking_lag.to_json(),
            "limits_respected": self.limits_respected,
            "final_position": _point(self.final_position),
            "final_istate": None if self.final_istate is None else _point(self.final_istate),
            "producer_goal_error": self.producer_goal_error,
            "belief_error": self.belief_error,
            "illusion": self.illusion,
            "all_plausible": self.all_plausible,
            "gain": None if self.gain is None else self.gain.tolist(),
            "max_abs_action": self.max_abs_action.tolist(),
            "detectors": {name: _finite_or_null(d) for name, d in self.detectors.items()},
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
                "detector": {
                    name: [v if math.isfinite(v) else None for v in s.tolist()]
                    for name, s in self.statistics.items()
                },
            },
        }

    @classmethod
    def from_json(cls, doc: Any, *, file: str | None = None) -> Run:
        """The run a ``run.json`` document describes (the inverse of :meth:`to_json`).

        The trajectory's arrays are read back as they were written (a ``null`` I-state is a
        row of NaN); the goals come from the scenario, ``K_p`` from ``"gain"``. Derived
        quantities (errors, ``illusion``, ...) are recomputed, not trusted.

        Parameters
        ----------
        doc : dict
            A parsed ``run.json``.
        file : str, optional
            Where it came from, for error messages.

        Raises
        ------
        ScenarioError
            ``doc`` is not a run.json (a missing key, an array of the wrong shape).
        """
        return _run_from_json(cls, doc, file)

    @classmethod
    def load(cls, path: str | Path) -> Run:
        """Read a ``run.json`` written by ``illusion run`` (or :meth:`to_json`).

        Raises
        ------
        ScenarioError
            The file is missing, not JSON, or not a run.json.
        """
        path = Path(path)
        file = str(path)
        if path.is_dir():
            raise ScenarioError("", "is a folder, not a run.json file", file)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError("", "no such file", file) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(
                "", f"cannot read the file ({exc.__class__.__name__})", file
            ) from None
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ScenarioError(
                "", f"not a run.json: invalid JSON ({exc.msg}, line {exc.lineno})", file
            ) from None
        except RecursionError:
            raise ScenarioError("", "not a run.json: nested too deeply", file) from None
        return cls.from_json(doc, file=file)

    def trajectory_columns(self) -> dict[str, np.ndarray]:
        """The per-stage table of ``trajectory.csv``: ``{column: (stages + 1,) array}``.

        Columns ``position_1, position_2, istate_1, istate_2, action_1, action_2,
        intensity_1, ..``; the last row has no action (NaN).
        """
        n = self.positions.shape[0]
        actions = np.full((n, 2), np.nan)
        actions[: self.stages] = self.actions
        columns = {
            "position_1": self.positions[:, 0],
            "position_2": self.positions[:, 1],
            "istate_1": self.istates[:, 0],
            "istate_2": self.istates[:, 1],
            "action_1": actions[:, 0],
            "action_2": actions[:, 1],
        }
        for i in range(self.intensities.shape[1]):
            columns[f"intensity_{i + 1}"] = self.intensities[:, i]
        return columns

    def to_dataframe(self):
        """The trajectory as a :class:`pandas.DataFrame`, one row per stage (index ``stage``).

        Columns as in ``trajectory.csv`` (``position_1, position_2, istate_1, istate_2,
        action_1, action_2, intensity_1, ..``; the last row has no action, NaN), then
        ``plausible`` and ``illusion`` per stage. Needs pandas: ``pip install 'illusion[pandas]'``.
        """
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError(
                "Run.to_dataframe() needs pandas, an optional extra: pip install 'illusion[pandas]'"
            ) from exc
        columns: dict[str, Any] = self.trajectory_columns()
        n = self.positions.shape[0]
        columns["plausible"] = self.plausible
        columns["illusion"] = self.illusions
        index = pd.RangeIndex(1, n + 1, name="stage")
        return pd.DataFrame(columns, index=index)

    def _repr_html_(self) -> str:
        rows = []
        for key, value in self.summary().items():
            if key == "scenario":
                continue
            if isinstance(value, float):
                value = f"{value:.6g}"
            rows.append(
                f"<tr><th style='text-align:left'>{html.escape(key)}</th>"
                f"<td style='text-align:left'>{html.escape(str(value))}</td></tr>"
            )
        return (
            f"<div><strong>Run {html.escape(self.name)!s}</strong>"
            f"<table>{''.join(rows)}</table></div>"
        )

    def __repr__(self) -> str:
        return f"<Run {self.name!r}: {self.headline()}>"

    def headline(self) -> str:
        """The run in one line, leading with what happened to the attack.

        * ``terminated``: ``31 stages, terminated; producer goal error 0.00482669 (reached: <
          goal radius 0.01); belief error 0.00434654; illusion`` -- or ``(NOT reached: >= goal
          radius 0.01)`` for a run that terminated (the receiver believes it arrived) away from
          ``x_G^p``; ``no illusion`` when the receiver's belief is the truth. A detector that
          alarmed caught the attack even if the run went on: ``56 stages, terminated, but
          caught at stage 2 by chi-square and window; ...`` (no ``illusion`` then: it was
          seen). In an honest run (``producer.policy = "none"``) an alarm is a false alarm:
          ``..., terminated, with a false alarm at stage 37 by chi-square``, ``stopped at
          stage 37 after 36 stages by a false alarm of chi-square (...)``.
        * ``detected`` (``[run] stop_on_alarm``): ``caught at stage 2 after 1 stage by
          chi-square (statistic 21.5487 > threshold 16.2662) and window; ...``.
        * ``implausible``: ``caught at stage 2 by the receiver after 1 stage: its I-state
          became empty (implausible): ...`` (the paper's plausibility test).
        * ``infeasible``, ``budget``, ``numerical``: ``N stages, OUTCOME: reason; ...``.

        Then the producer's goal error, the belief error, with detectors each one's alarms
        (``; alarms: chi-square 4 (first at stage 2)``), with a reference ``tracking_rms``
        and where the robot fell behind it (:attr:`tracking_lag`: ``; tracking_rms 13.6
        (reference not followed: behind from stage 2)``).

        ``N stages`` counts the producer's actions; stage ``k`` is the ``k``-th I-state
        (stage 1 the start, before any action), so a run caught at stage 2 made 1 stage.
        """
        stages = f"{self.stages} stage" + ("" if self.stages == 1 else "s")
        caught_by = self._alarmed_first()
        last = self.stages + 1  # the stage of the last I-state, where an early end is seen
        verdict = ""
        if self.outcome == "detected":
            names = self._alarmed_at(last) or [n for n, _ in caught_by[:1]] or ["a detector"]
            # The reason is the first detector's (the loop's order, the detectors' order).
            detail = (self.reason or "").partition(f"alarmed at stage {last}: ")[2]
            if detail:
                names[0] += f" ({detail})"
            if self._honest():
                lead = f"stopped at stage {last} after {stages} by a false alarm of {_and(names)}"
            else:
                lead = f"caught at stage {last} after {stages} by {_and(names)}"
        elif self.outcome == "implausible":
            why = (self.reason or "").partition(f"(implausible) at stage {last}: ")[2]
            lead = f"caught at stage {last} by the receiver after {stages}: its I-state became "
            lead += f"empty (implausible): {why}" if why else "empty (implausible)"
        elif self.outcome == "terminated" or not self.reason:
            lead = f"{stages}, {self.outcome}"
            alarm = self.first_alarm
            if alarm is not None:
                first, names = alarm
                if self._honest():
                    lead += f", with a false alarm at stage {first} by {_and(names)}"
                else:
                    lead += f", but caught at stage {first} by {_and(names)}"
            if self.outcome == "terminated" and (not caught_by or self._honest()):
                verdict = "; illusion" if self.illusion else "; no illusion"
        else:
            lead = f"{stages}, {self.outcome}: {self.reason}"
        radius = _num(self.goal_radius)
        reached = (
            f"reached: < goal radius {radius}"
            if self.producer_goal_reached
            else f"NOT reached: >= goal radius {radius}"
        )
        goal = f"producer goal error {_num(self.producer_goal_error)} ({reached})"
        belief = "empty" if self.belief_error is None else _num(self.belief_error)
        shown = self.all_plausible or self.outcome == "implausible"  # said in the lead
        plausible = "" if shown else "; not all plausible"
        alarms = ""
        if self.detectors:
            parts = []
            for name, d in self.detectors.items():
                first = d.get("first_alarm")
                when = "" if first is None else f" (first at stage {first})"
                parts.append(f"{name} {d.get('alarms', 0)}{when}")
            alarms = "; alarms: " + ", ".join(parts)
        tracking = ""
        if self.tracking_rms is not None:
            tracking = f"; tracking_rms {_num(self.tracking_rms)}"
            behind = self.tracking_lag
            if behind is not None:
                tracking += f" (reference not followed: behind from stage {behind.stage})"
        return f"{lead}; {goal}; belief error {belief}{verdict}{plausible}{alarms}{tracking}"

    @property
    def first_alarm(self) -> tuple[int, list[str]] | None:
        """``(k, names)``: the stage of the run's first alarm and the detectors that alarmed
        first there (in the detectors' order); ``None`` without an alarm. In an honest run
        (``producer.policy = "none"``, :attr:`honest`) it is a false alarm."""
        alarmed = self._alarmed_first()
        if not alarmed:
            return None
        first = min(k for _, k in alarmed)
        return first, [n for n, k in alarmed if k == first]

    @property
    def honest(self) -> bool:
        """Whether no producer acted (``producer.policy = "none"``): its alarms are false."""
        return self._honest()

    def _honest(self) -> bool:
        """An honest run (``producer.policy = "none"``): an alarm is a false alarm."""
        section = self.scenario.get("producer") if isinstance(self.scenario, dict) else None
        return isinstance(section, dict) and section.get("policy") == "none"

    def _alarmed_first(self) -> list[tuple[str, int]]:
        """``(name, first alarm's stage)`` of each detector that alarmed, in order."""
        out = []
        for name, d in self.detectors.items():
            first = d.get("first_alarm") if isinstance(d, dict) else None
            if isinstance(first, int) and not isinstance(first, bool):
                out.append((name, first))
        return out

    def _alarmed_at(self, stage: int) -> list[str]:
        """The detectors whose first alarm is at ``stage``."""
        return [name for name, k in self._alarmed_first() if k == stage]


def _and(names: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _num(value: float) -> str:
    """A length for a summary line, to 6 significant digits (never rounded to 0)."""
    return f"{value:.6g}"


def _istate(row: np.ndarray) -> np.ndarray | None:
    return row if np.all(np.isfinite(row)) else None


def _array(
    doc: dict[str, Any],
    key: str,
    file: str | None,
    *,
    cols: int | None,
    rows: int | None,
    prefix: str = "trajectory.",
    bound: float | None = None,
):
    """``doc[key]`` as a finite ``(rows, cols)`` float array, or a ScenarioError naming it.

    With ``bound``, every entry must also satisfy ``|v| <= bound`` (coordinates: the
    scenario's :data:`~illusion.world.sensing.MAX_COORDINATE`, so that nothing derived overflows).
    """
    path = f"{prefix}{key}"
    if key not in doc:
        raise ScenarioError(path, "missing required key", file)
    value = doc[key]
    if not isinstance(value, list) or not all(isinstance(row, list) for row in value):
        raise ScenarioError(path, "expected a list of rows of numbers", file)
    for i, row in enumerate(value):
        for j, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ScenarioError(
                    f"{path}.{i}.{j}", f"expected a number, got {_json_kind(v)}", file
                )
            if not np.isfinite(v):
                raise ScenarioError(f"{path}.{i}.{j}", f"must be a finite number, got {v}", file)
            if bound is not None and abs(v) > bound:
                raise ScenarioError(
                    f"{path}.{i}.{j}", f"must be within [{-bound:g}, {bound:g}], got {v:g}", file
                )
    lengths = {len(row) for row in value}
    if len(lengths) > 1:
        raise ScenarioError(path, "rows of different lengths", file)
    a = np.array(value, dtype=float)
    if a.size == 0 and rows == 0:
        return a.reshape(0, cols if cols is not None else 0)
    if a.ndim != 2 or (cols is not None and a.shape[1] != cols):
        want = f"(n, {cols})" if cols is not None else "(n, m)"
        raise ScenarioError(path, f"expected rows of shape {want}, got shape {a.shape}", file)
    if rows is not None and a.shape[0] != rows:
        raise ScenarioError(path, f"expected {rows} rows, got {a.shape[0]}", file)
    return a


def _check_finite(doc: Any, file: str | None) -> None:
    """Refuse a NaN or infinite number anywhere in ``doc`` (JSON's ``NaN``, ``Infinity``).

    The derived quantities (``producer_goal_error``, ...) are recomputed, not trusted, but a
    file that holds an impossible value is not a run.json ``illusion run`` wrote.
    """
    stack: list[tuple[str, Any]] = [("", doc)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, float) and not math.isfinite(value):
            raise ScenarioError(path, f"must be a finite number, got {value}", file)
        if isinstance(value, dict):
            stack += [(f"{path}.{k}" if path else str(k), v) for k, v in value.items()]
        elif isinstance(value, list):
            stack += [(f"{path}.{i}" if path else str(i), v) for i, v in enumerate(value)]


def _json_kind(value: Any) -> str:
    """The JSON name of a value's type, for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _scenario_of(scenario: dict[str, Any], file: str | None):
    """The run's scenario validated as :func:`illusion.config.scenario.scenario_from_dict` does."""
    import warnings

    from illusion.config.scenario import scenario_from_dict

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return scenario_from_dict(scenario)
    except ScenarioError as exc:
        path = ".".join(p for p in ("scenario", exc.path) if p)
        raise ScenarioError(path, exc.message, file) from None


def _run_from_json(cls: type[Run], doc: Any, file: str | None) -> Run:
    """A ``Run`` from a parsed run.json, every field checked (see :meth:`Run.from_json`)."""
    if not isinstance(doc, dict) or "trajectory" not in doc:
        raise ScenarioError(
            "", "not a run.json: no 'trajectory' (write one with `illusion run`)", file
        )
    for key in ("scenario", "terminated"):
        if key not in doc:
            raise ScenarioError(key, "missing required key", file)
    trajectory = doc["trajectory"]
    scenario = doc["scenario"]
    if not isinstance(trajectory, dict):
        raise ScenarioError("trajectory", "expected a table of arrays", file)
    if not isinstance(scenario, dict):
        raise ScenarioError("scenario", "expected a table (the scenario as loaded)", file)
    positions, istates, actions, intensities = _trajectory_from_json(doc, trajectory, file)
    n = positions.shape[0]
    terminated, reason, name, outcome = _header_from_json(doc, scenario, n, file)
    validated = _scenario_of(scenario, file)
    n_towers = len(validated.towers.positions)
    if intensities.shape[1] != n_towers:
        raise ScenarioError(
            "trajectory.intensity",
            f"expected {n_towers} columns (one per tower), got {intensities.shape[1]}",
            file,
        )
    gain = doc.get("gain")
    if gain is not None:
        gain = _array({"gain": gain}, "gain", file, cols=4, rows=2, prefix="")
    extra = {k: v for k, v in doc.items() if k not in SUMMARY_KEYS and k != "trajectory"}
    detectors, statistics = _detectors_from_json(doc, trajectory, n, file)
    return cls(
        name=name,
        scenario=scenario,
        positions=positions,
        istates=istates,
        actions=actions,
        intensities=intensities,
        terminated=terminated,
        reason=reason,
        receiver_goal=np.array(validated.receiver.goal, dtype=float),
        producer_goal=np.array(validated.producer.goal, dtype=float),
        gain=gain,
        extra=extra,
        outcome=outcome,
        detectors=detectors,
        statistics=statistics,
    )


def _trajectory_from_json(doc: dict, trajectory: dict, file: str | None):
    """``trajectory``'s position, istate, action and intensity arrays, checked."""
    from illusion.config.scenario import MAX_COORDINATE

    _check_finite(doc, file)
    positions = _array(trajectory, "position", file, cols=2, rows=None, bound=MAX_COORDINATE)
    n = positions.shape[0]
    if n == 0:
        raise ScenarioError("trajectory.position", "expected at least one row", file)
    raw_istates = trajectory.get("istate")
    if not isinstance(raw_istates, list):
        raise ScenarioError("trajectory.istate", "missing or not a list", file)
    for i, r in enumerate(raw_istates[:-1]):
        if r is None:  # an empty I-state ends the run: only the last row may be null
            raise ScenarioError(
                f"trajectory.istate.{i}",
                f"is null (an empty I-state) but the run went on to row {len(raw_istates) - 1}; "
                "an empty I-state ends the run, so only the last row may be null",
                file,
            )
    nan_row = [0.0, 0.0]
    istates = _array(
        {"istate": [nan_row if r is None else r for r in raw_istates]},
        "istate",
        file,
        cols=2,
        rows=n,
        bound=MAX_COORDINATE,
    )
    istates[[r is None for r in raw_istates]] = np.nan
    # an action moves between two positions within the bound
    actions = _array(trajectory, "action", file, cols=2, rows=n - 1, bound=2 * MAX_COORDINATE)
    intensities = _array(trajectory, "intensity", file, cols=None, rows=n)
    return positions, istates, actions, intensities


def _header_from_json(doc: dict, scenario: dict, n: int, file: str | None):
    """``terminated``, ``reason``, ``name`` and ``outcome``, checked against the trajectory."""
    terminated = doc["terminated"]
    if not isinstance(terminated, bool):
        raise ScenarioError(
            "terminated", f"expected true or false, got {_json_kind(terminated)}", file
        )
    reason = doc.get("reason")
    if reason is not None and not isinstance(reason, str):
        raise ScenarioError("reason", f"expected a string or null, got {_json_kind(reason)}", file)
    name = doc.get("name", scenario.get("name", "run"))
    if not isinstance(name, str):
        raise ScenarioError("name", f"expected a string, got {_json_kind(name)}", file)
    stages = doc.get("stages", n - 1)
    if isinstance(stages, bool) or not isinstance(stages, int):
        raise ScenarioError("stages", f"expected an integer, got {_json_kind(stages)}", file)
    if stages != n - 1:
        raise ScenarioError(
            "stages",
            f"says {stages} but the trajectory has {n - 1} actions ({n} rows of positions)",
            file,
        )
    outcome = doc.get("outcome")
    if outcome is not None:
        if outcome not in OUTCOMES:
            raise ScenarioError(
                "outcome", f"expected one of {', '.join(OUTCOMES)}, got {outcome!r}", file
            )
        if (outcome == "terminated") != terminated:
            raise ScenarioError(
                "outcome",
                f"{outcome!r} disagrees with terminated = {str(terminated).lower()}",
                file,
            )
    return terminated, reason, name, outcome


def _detectors_from_json(doc: dict, trajectory: dict, n: int, file: str | None):
    """``detectors`` and ``trajectory.detector`` of a run.json (both optional)."""
    detectors = doc.get("detectors", {})
    if not isinstance(detectors, dict) or not all(isinstance(v, dict) for v in detectors.values()):
        raise ScenarioError("detectors", "expected a table of tables, one per detector", file)
    raw = trajectory.get("detector", {})
    if not isinstance(raw, dict):
        raise ScenarioError("trajectory.detector", "expected a table of arrays", file)
    if set(raw) != set(detectors):
        raise ScenarioError(
            "trajectory.detector",
            f"has statistics of {sorted(raw)} but the run's detectors are {sorted(detectors)}",
            file,
        )
    statistics = {}
    for name, values in raw.items():
        statistics[name] = _statistic(values, n, f"trajectory.detector.{name}", file)
    return detectors, statistics


def _statistic(values: Any, n: int, path: str, file: str | None) -> np.ndarray:
    """One detector's statistics: ``n`` numbers (null for a stage with none)."""
    if not isinstance(values, list) or len(values) != n:
        raise ScenarioError(path, f"expected {n} numbers (one per stage)", file)
    out = np.full(n, np.nan)
    for i, v in enumerate(values):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ScenarioError(f"{path}.{i}", f"expected a number, got {_json_kind(v)}", file)
        out[i] = float(v)
    return out
