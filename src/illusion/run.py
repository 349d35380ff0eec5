"""The record of one closed-loop run, as in INTERFACE.md's ``run.json``."""

from __future__ import annotations

import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from illusion.errors import ScenarioError
from illusion.plausibility import is_illusion, is_plausible

#: The keys :meth:`Run.summary` writes itself; any other key of a run.json is kept in ``extra``.
SUMMARY_KEYS = (
    "name",
    "scenario",
    "stages",
    "terminated",
    "reason",
    "final_position",
    "final_istate",
    "producer_goal_error",
    "belief_error",
    "illusion",
    "all_plausible",
    "gain",
    "max_abs_action",
)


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

    def plot(self) -> dict[str, Any]:
        """Every figure of the run, ``{name: Figure}`` (see :func:`illusion.plots.figures`).

        Names: ``"trajectory"`` (paths, actions, intensities), ``"scene"`` (the circles of the
        trilateration at the first, a middle and the last stage), ``"signals"`` (actions and
        intensities alone), ``"sensor-model"`` (Fig. 1b with this run's most shifted reading).
        """
        from illusion.plots import figures

        return figures(self)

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
        goal = f"{self.producer_goal_error:.3g}"
        belief = "empty" if self.belief_error is None else f"{self.belief_error:.3g}"
        end = "terminated" if self.terminated else f"ended: {self.reason}"
        return (
            f"<Run {self.name!r}: {self.stages} stages, {end}; producer goal error {goal}, "
            f"belief error {belief}, illusion={self.illusion}, all_plausible={self.all_plausible}>"
        )


def _istate(row: np.ndarray) -> np.ndarray | None:
    return row if np.all(np.isfinite(row)) else None


def _array(doc: dict[str, Any], key: str, file: str | None, *, cols: int | None, rows: int | None):
    path = f"trajectory.{key}"
    if key not in doc:
        raise ScenarioError(path, "missing required key", file)
    try:
        a = np.array(doc[key], dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(path, "expected a list of rows of numbers", file) from None
    if a.size == 0 and rows == 0:
        return a.reshape(0, cols if cols is not None else 0)
    if a.ndim != 2 or (cols is not None and a.shape[1] != cols):
        want = f"(n, {cols})" if cols is not None else "(n, m)"
        raise ScenarioError(path, f"expected rows of shape {want}, got shape {a.shape}", file)
    if rows is not None and a.shape[0] != rows:
        raise ScenarioError(path, f"expected {rows} rows, got {a.shape[0]}", file)
    return a


def _run_from_json(cls: type[Run], doc: Any, file: str | None) -> Run:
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
    positions = _array(trajectory, "position", file, cols=2, rows=None)
    n = positions.shape[0]
    if n == 0:
        raise ScenarioError("trajectory.position", "expected at least one row", file)
    raw_istates = trajectory.get("istate")
    if not isinstance(raw_istates, list):
        raise ScenarioError("trajectory.istate", "missing or not a list", file)
    nan_row = [float("nan")] * 2
    istates = _array(
        {"istate": [nan_row if r is None else r for r in raw_istates]},
        "istate",
        file,
        cols=2,
        rows=n,
    )
    actions = _array(trajectory, "action", file, cols=2, rows=n - 1)
    intensities = _array(trajectory, "intensity", file, cols=None, rows=n)
    try:
        towers = scenario["towers"]["positions"]
        receiver_goal = np.array(scenario["receiver"]["goal"], dtype=float)
        producer_goal = np.array(scenario.get("producer", {}).get("goal", [0.0, 0.0]), dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ScenarioError(
            "scenario", "expected towers.positions and receiver.goal", file
        ) from None
    if intensities.shape[1] != len(towers):
        raise ScenarioError(
            "trajectory.intensity",
            f"expected {len(towers)} columns (one per tower), got {intensities.shape[1]}",
            file,
        )
    gain = doc.get("gain")
    try:
        gain = None if gain is None else np.array(gain, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError("gain", "expected a matrix of numbers or null", file) from None
    extra = {k: v for k, v in doc.items() if k not in SUMMARY_KEYS and k != "trajectory"}
    return cls(
        name=str(doc.get("name", scenario.get("name", "run"))),
        scenario=scenario,
        positions=positions,
        istates=istates,
        actions=actions,
        intensities=intensities,
        terminated=bool(doc["terminated"]),
        reason=doc.get("reason"),
        receiver_goal=receiver_goal,
        producer_goal=producer_goal,
        gain=gain,
        extra=extra,
    )
