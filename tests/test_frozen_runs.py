"""The shipped scenarios' runs, frozen: the reference a redesign of the core is held to.

``tests/frozen/NAME.run.json`` is the run.json of each shipped scenario, written by the code
after the edge fixes of issue 9 (before the core's redesign). Every later version must give
the same stage counts, outcomes, verdicts and reasons exactly, and every number to 1e-12
relative to its own size (round-off of a reordered sum, not a changed method). A deliberate
change of behaviour regenerates them with ``python -m tests.test_frozen_runs`` and says so in
its commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from illusion import load_scenario, shipped_scenarios, simulate

FROZEN = Path(__file__).parent / "frozen"

#: Keys compared exactly (integers, booleans, strings, None).
EXACT = (
    "name",
    "stages",
    "outcome",
    "terminated",
    "reason",
    "illusion",
    "all_plausible",
    "producer_goal_reached",
)

#: Keys compared as numbers, to :data:`RTOL` of their size.
NUMERIC = ("final_position", "final_istate", "producer_goal_error", "belief_error", "gain")

RTOL = 1e-12

#: Fields the redesign added to every scenario (issue 10), with the defaults that mean
#: exactly what the frozen scenarios meant: ``(path, default)``. The frozen files predate
#: them; every other field must be as frozen.
NEW_DEFAULTS = (
    (
        ("world",),
        {
            "law": "calibrated",
            "exponent": None,
            "reference_distance": None,
            "calibration": None,
            "noise": None,
            "motion_noise": 0.0,
        },
    ),
    (("detectors",), []),
    (("run", "seed"), 0),
    (("run", "stop_on_alarm"), False),
    (("receiver", "law"), None),
    (("receiver", "exponent"), None),
    (("receiver", "reference_distance"), None),
    (("receiver", "noise"), None),
    (("producer", "reference"), None),
    (("producer", "limits"), None),
    (("producer", "observation"), None),
)


def _without_new_defaults(scenario: dict) -> dict:
    """``scenario`` with :data:`NEW_DEFAULTS` checked and removed."""
    out = json.loads(json.dumps(scenario))
    for path, default in NEW_DEFAULTS:
        parent = out
        for key in path[:-1]:
            parent = parent[key]
        assert parent.pop(path[-1]) == default, path
    return out


def _close(ours, frozen, where: str, scale: float | None = None) -> None:
    if frozen is None or ours is None:
        assert ours is frozen, where
        return
    a = np.asarray(ours, dtype=float)
    b = np.asarray(frozen, dtype=float)
    assert a.shape == b.shape, where
    # Relative to the size of the whole quantity (a trajectory's scale), so a component that
    # is round-off-small next to the others is not held to digits it never had.
    if scale is None:
        scale = float(np.max(np.abs(b))) if b.size else 0.0
    assert np.all(np.abs(a - b) <= RTOL * scale), f"{where}: max diff {np.max(np.abs(a - b))}"


#: The paper's scenarios (frozen before the redesign); those beyond the paper have their own tests.
PAPER = tuple(name for name in shipped_scenarios() if name.startswith("paper-"))


def test_every_paper_scenario_is_frozen():
    assert PAPER == tuple(sorted(p.name[: -len(".run.json")] for p in FROZEN.glob("*.run.json")))


@pytest.mark.parametrize("engine", ["reference", "auto"])
@pytest.mark.parametrize("name", PAPER)
def test_shipped_scenario_runs_as_frozen(name, engine):
    """The reference loop and the default engine (the compiled loop where it applies) both
    give the frozen runs. The compiled loop sums in another order, so its end point may differ
    by round-off of the trajectory's size; it is held to 1e-12 of that size."""
    frozen = json.loads((FROZEN / f"{name}.run.json").read_text(encoding="utf-8"))
    ours = simulate(load_scenario(name), engine=engine).to_json()
    for key in EXACT:
        assert ours[key] == frozen[key], key
    path = np.asarray(frozen["trajectory"]["position"], dtype=float)
    for key in NUMERIC:
        end_point = key in ("final_position", "final_istate", "producer_goal_error", "belief_error")
        size = float(np.max(np.abs(path))) if end_point and engine == "auto" else None
        _close(ours[key], frozen[key], key, size)
    assert _without_new_defaults(ours["scenario"]) == frozen["scenario"]
    assert ours["seed"] == 0 and ours["outcome"] == frozen["outcome"]
    assert ours["detectors"] == {} and ours["trajectory"]["detector"] == {}
    for key, column in frozen["trajectory"].items():
        if key == "istate":  # rows may be null (an empty I-state ends the run)
            assert [r is None for r in ours["trajectory"][key]] == [r is None for r in column]
            rows = [
                (a, b)
                for a, b in zip(ours["trajectory"][key], column, strict=True)
                if b is not None
            ]
            _close([a for a, _ in rows], [b for _, b in rows], f"trajectory.{key}")
        else:
            _close(ours["trajectory"][key], column, f"trajectory.{key}")


def test_the_paper_numbers_are_in_the_frozen_files():
    """The frozen files themselves hold the paper's stage counts (an independent source)."""
    stages = {
        name: json.loads((FROZEN / f"{name}.run.json").read_text(encoding="utf-8"))["stages"]
        for name in PAPER
    }
    assert stages == {
        "paper-lqr": 31,  # the paper's 31 stages
        "paper-mpc": 84,  # the README's reading table (the paper reports 64)
        "paper-mpc-motion-aware": 62,
        "paper-lqr-vs-advanced": 1,  # caught after its first action
    }


def _write() -> None:
    FROZEN.mkdir(exist_ok=True)
    for name in PAPER:
        doc = simulate(load_scenario(name)).to_json()
        text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
        (FROZEN / f"{name}.run.json").write_text(text, encoding="utf-8")
        print(f"wrote {FROZEN / name}.run.json", file=sys.stderr)


if __name__ == "__main__":
    _write()
