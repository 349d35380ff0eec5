"""``illusion reproduce``: the paper's examples, and what the paper reports beside ours."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from illusion.run import Run
from illusion.scenario import load_scenario
from illusion.simulate import simulate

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


def reproduce_runs(names: list[str] | None = None) -> dict[str, Run]:
    """Run the paper's scenarios that are shipped (all of :data:`PAPER` by default)."""
    folder = scenario_dir()
    runs = {}
    for name in names or list(PAPER):
        path = folder / f"{name}.toml"
        if path.exists():
            runs[name] = simulate(load_scenario(path))
    return runs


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
    rows = [[name, "stages", fmt_cell(paper.get("stages")), fmt_cell(ours.get("stages"))]]
    if ours.get("gain") is not None and "gain" in paper:
        gain = [[round(float(v), 2) + 0.0 for v in row] for row in ours["gain"]]
        rows.append(["", "K_p (2 dp)", str(paper["gain"]), str(gain)])
    for key, label in (
        ("terminated", "terminated"),
        ("producer_goal_error", "||omega - x_G^p||"),
        ("belief_error", "||x_G^r - iota||"),
        ("illusion", "illusion"),
        ("all_plausible", "all_plausible"),
    ):
        rows.append(["", label, fmt_cell(paper.get(key)), fmt_cell(ours.get(key))])
    if ours.get("max_abs_action") is not None:
        ours_max = str([round(float(v), 6) for v in ours["max_abs_action"]])
        rows.append(["", "max |u^p| per axis", fmt_cell(paper.get("max_abs_action")), ours_max])
    if ours.get("reason"):
        rows.append(["", "reason", "-", str(ours["reason"])])
    return rows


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
