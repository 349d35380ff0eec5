"""``illusion reproduce``: the paper's examples, and what the paper reports beside ours."""

from __future__ import annotations

from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from illusion.config.scenario import load_scenario
from illusion.loop import simulate
from illusion.run import Run

#: What the paper reports for each shipped scenario (Sec. Numerical Results).
PAPER: dict[str, dict[str, Any]] = {
    "paper-lqr": {
        "stages": 31,
        "gain": [[-0.54, 0.0, -0.87, 0.0], [0.0, -0.54, 0.0, -0.87]],
        "terminated": True,
        "illusion": True,
        "all_plausible": True,
        "note": "K_p reported to 2 decimals; 'any I-state along the trajectory is plausible'",
    },
    "paper-mpc": {
        "stages": 64,
        "terminated": True,
        "illusion": True,
        "all_plausible": True,
        "max_abs_action": "<= 1 (u^p in Theta)",
        "note": "advanced receiver, N = 10, Theta read as [-1, 1]^2; see the README for "
        "which reading of the text gives which count",
    },
    "paper-mpc-motion-aware": {
        "stages": 64,
        "terminated": True,
        "illusion": True,
        "all_plausible": True,
        "note": "the paper's one MPC example with the gate centred on iota + u^r "
        "(our motion-aware reading of XTF_advanced)",
    },
    "paper-lqr-vs-advanced": {
        "stages": None,
        "terminated": False,
        "all_plausible": False,
        "note": "not in the paper: the unconstrained LQR producer facing the advanced "
        "receiver must be caught implausible at once",
    },
}


def scenario_dir() -> Path:
    """The ``scenarios/`` folder shipped with the package."""
    return Path(str(resources.files("illusion") / "scenarios"))


def reproduce_runs(
    names: list[str] | None = None, on_run: Callable[[int, str], None] | None = None
) -> dict[str, Run]:
    """Run the paper's scenarios that are shipped (all of :data:`PAPER` by default).

    ``on_run(i, name)`` is called before the ``i``-th run (from 1), for progress.
    """
    folder = scenario_dir()
    runs = {}
    for i, name in enumerate(names or list(PAPER), 1):
        path = folder / f"{name}.toml"
        if path.exists():
            if on_run is not None:
                on_run(i, name)
            runs[name] = simulate(load_scenario(path))
    return runs


def plural(count: int, word: str) -> str:
    """``1 stage``, ``2 stages``, ``0 stages``."""
    return f"{count} {word}" if count == 1 else f"{count} {word}s"


#: The quantities of the tables of ``illusion reproduce`` and ``illusion report``, in one
#: style of symbols: plain ASCII, as the paper's names are typed (``||x||`` a norm, ``|x|``
#: an absolute value, ``x_G^p`` a subscript and superscript).
LABELS = {
    "stages": "stages",
    "outcome": "outcome",
    "terminated": "terminated (||e|| < tolerance)",
    "producer_goal_reached": "producer goal reached",
    "reason": "reason",
    "final_position": "final position omega^r",
    "final_istate": "final I-state iota^r",
    "producer_goal_error": "||omega^r - x_G^p||",
    "belief_error": "||x_G^r - iota^r||",
    "illusion": "illusion",
    "all_plausible": "all plausible",
    "gain": "K_p",
    "gain_2dp": "K_p (2 dp)",
    "max_abs_action": "max |u^p| per axis",
}


def summary(runs: dict[str, Run]) -> dict[str, Any]:
    """``summary.json``: our runs without trajectories, and the paper's numbers."""
    return {
        "runs": {name: run.summary() for name, run in runs.items()},
        "paper": {name: PAPER[name] for name in runs},
    }


def fmt_cell(value: Any) -> str:
    """A table cell: ``-`` for nothing, floats to 4 significant digits, lists element-wise."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(fmt_cell(v) for v in value) + "]"
    return str(value)


def paper_rows(name: str, ours: dict[str, Any], paper: dict[str, Any]) -> list[list[str]]:
    """The rows of the table for one scenario: ``[scenario, quantity, paper, ours]``.

    ``ours`` is a run's summary (run.json without the trajectory), ``paper`` its entry of
    :data:`PAPER`; quantities the paper does not report show ``-``.
    """
    rows = [[name, LABELS["stages"], fmt_cell(paper.get("stages")), fmt_cell(ours.get("stages"))]]
    gain = _gain_2dp(ours.get("gain"))
    if gain is not None and "gain" in paper:
        rows.append(["", LABELS["gain_2dp"], fmt_cell(paper["gain"]), gain])
    for key in ("outcome", "terminated", "producer_goal_reached"):
        if key in ours or key in paper:
            rows.append(["", LABELS[key], fmt_cell(paper.get(key)), fmt_cell(ours.get(key))])
    for key in ("producer_goal_error", "belief_error", "illusion", "all_plausible"):
        rows.append(["", LABELS[key], fmt_cell(paper.get(key)), fmt_cell(ours.get(key))])
    if ours.get("max_abs_action") is not None:
        rows.append(
            [
                "",
                LABELS["max_abs_action"],
                fmt_cell(paper.get("max_abs_action")),
                fmt_cell(ours["max_abs_action"]),
            ]
        )
    if ours.get("reason"):
        rows.append(["", LABELS["reason"], "-", fmt_cell(ours["reason"])])
    return rows


def _gain_2dp(gain: Any) -> str | None:
    """``K_p`` rounded to the paper's 2 decimals, or ``None`` if it is not a matrix of numbers."""
    if not isinstance(gain, list):
        return None
    try:
        return fmt_cell([[round(float(v), 2) + 0.0 for v in row] for row in gain])
    except (TypeError, ValueError):
        return None


def table(runs: dict[str, Run]) -> str:
    """The paper-beside-ours table printed by ``illusion reproduce``."""
    rows = [["scenario", "quantity", "paper", "ours"]]
    for name, run in runs.items():
        rows += paper_rows(name, run.summary(), PAPER[name])
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = []
    for i, r in enumerate(rows):
        lines.append(
            "  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
        )
        if i == 0:
            lines.append("-" * len(lines[0]))
    notes = [f"  {name}: {PAPER[name]['note']}" for name in runs if PAPER[name].get("note")]
    return "\n".join([*lines, "", "notes:", *notes])
