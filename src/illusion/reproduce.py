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
        "note": "K_p reported to 2 decimals",
    },
    "paper-mpc": {"stages": 64, "note": "advanced receiver, N = 10, Theta = [-1, 1]^2"},
    "paper-mpc-motion-aware": {
        "stages": 64,
        "note": "the paper's one MPC example; this receiver is our motion-aware reading",
    },
    "paper-lqr-vs-advanced": {
        "stages": None,
        "note": "not in the paper: the LQR producer of Sec. prop_soln must be caught "
        "implausible by the advanced receiver",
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


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table(runs: dict[str, Run]) -> str:
    """The paper-beside-ours table printed by ``illusion reproduce``."""
    header = ["scenario", "quantity", "paper", "ours"]
    rows: list[list[str]] = []
    for name, run in runs.items():
        paper = PAPER[name]
        rows.append([name, "stages", _fmt(paper["stages"]), _fmt(run.stages)])
        if run.gain is not None and "gain" in paper:
            ours = [[round(float(v), 2) + 0.0 for v in row] for row in run.gain]
            rows.append(["", "K_p (2 dp)", str(paper["gain"]), str(ours)])
        rows.append(["", "terminated", "", _fmt(run.terminated)])
        rows.append(["", "||omega - x_G^p||", "", _fmt(run.producer_goal_error)])
        rows.append(["", "||x_G^r - iota||", "", _fmt(run.belief_error)])
        rows.append(["", "illusion", "", _fmt(run.illusion)])
        rows.append(["", "all_plausible", "", _fmt(run.all_plausible)])
        rows.append(
            ["", "max |u^p| per axis", "", str([round(float(v), 6) for v in run.max_abs_action])]
        )
        if run.reason:
            rows.append(["", "reason", "", run.reason])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(3)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header[:3], widths, strict=True)) + "  ours"]
    lines.append("-" * (sum(widths) + 6 + 30))
    for r in rows:
        lines.append(
            "  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3]
        )
    return "\n".join(lines)
