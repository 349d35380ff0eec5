"""A reference the robot cannot follow is said (where it falls behind), the summary line
prints ``tracking_rms``, and the shipped ``tracking`` scenario is one the robot follows.

The lag is recounted by code written here (stretches by :func:`itertools.groupby`, errors by
a loop over the stages), never by calling the function under test twice.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from illusion import load_scenario, simulate
from illusion.cli import main
from illusion.config.scenario import scenario_from_dict
from illusion.producers.tracking import Lag, lag
from illusion.run import Run

from .tomlwrite import dumps


def _errors(positions, reference) -> list[float]:
    """``||omega_k - r_k||`` for ``k = 1 .. min(m, n)``, one stage at a time."""
    out = []
    for k in range(1, min(len(positions), len(reference)) + 1):
        dx = positions[k - 1][0] - reference[k - 1][0]
        dy = positions[k - 1][1] - reference[k - 1][1]
        out.append(math.hypot(dx, dy))
    return out


def _expected(positions, reference, goal_radius) -> Lag | None:
    """The rule of :func:`illusion.producers.tracking.lag`, written again."""
    error = _errors(positions, reference)
    judged = len(error)
    if judged < 2:
        return None
    steps = sorted(math.dist(a, b) for a, b in itertools.pairwise(reference) if math.dist(a, b) > 0)
    median = 0.0
    if steps:
        h = len(steps) // 2
        median = steps[h] if len(steps) % 2 else (steps[h - 1] + steps[h]) / 2
    tol = max(median, goal_radius)
    off = [not d <= tol for d in error[1:]]
    if not (off[-1] or sum(off) > len(off) / 2):
        return None
    stretches, k = [], 2
    for is_off, group in itertools.groupby(off):
        n = len(list(group))
        if is_off:
            stretches.append((n, k))
        k += n
    longest = max(n for n, _ in stretches)
    n, first = [s for s in stretches if s[0] == longest][-1]
    worst = max(
        range(1, judged), key=lambda i: (math.inf if math.isnan(error[i]) else error[i], -i)
    )
    return Lag(first, first + n - 1, error[worst], worst + 1, sum(off), judged, off[-1], tol)


# --- the rule, on hand-made paths --------------------------------------------------------------


def test_a_robot_on_the_path_is_no_lag():
    ref = np.column_stack([np.arange(10.0), np.zeros(10)])
    assert lag(ref, ref, 0.01) is None
    assert lag(ref + 0.5, ref, 0.01) is None  # within one stage (1 m) of it


def test_a_robot_left_at_the_start_falls_behind_at_stage_2():
    """The path moves 1 m a stage along x; the robot stays at the start: at stage k it is
    k - 1 m behind, off the path (1 m) from stage 3 on; at stage 2 it is exactly 1 m away,
    which is on it (at most one stage)."""
    n = 12
    ref = np.column_stack([np.arange(float(n)), np.zeros(n)])
    still = np.zeros((n + 5, 2))
    got = lag(still, ref, 0.01)
    assert got == Lag(3, n, n - 1.0, n, n - 2, n, True, 1.0)
    assert got.describe() == (
        "the robot falls behind the reference at stage 3 and is up to 11 m from it (stage "
        "12): more than 1 m (one stage of the path) at 10 of its stages 2 to 12, and still "
        "at the path's end (stage 12)"
    )


def test_a_robot_that_catches_up_late_is_said_and_one_that_catches_up_soon_is_not():
    n = 21
    ref = np.column_stack([np.arange(float(n)), np.zeros(n)])
    late = ref.copy()
    late[1:15, 1] = 5.0  # off by 5 m at stages 2..15 (14 of the 20 judged), then on it
    assert lag(late, ref, 0.01) == Lag(2, 15, 5.0, 2, 14, n, False, 1.0)
    soon = ref.copy()
    soon[1:8, 1] = 5.0  # 7 of 20: a transient
    assert lag(soon, ref, 0.01) is None


def test_one_long_step_does_not_loosen_the_tolerance():
    """A jump of 30 m from the start, then 0.5 m a stage: one stage is 0.5 m (the median)."""
    ref = np.vstack([[0.0, 0.0], np.column_stack([30 + 0.5 * np.arange(20.0), np.zeros(20)])])
    pos = ref + np.array([0.0, 2.0])  # 2 m off everywhere: more than 0.5, less than 30
    got = lag(pos, ref, 0.01)
    assert got is not None and got.tolerance == 0.5 and got.stage == 2 and got.at_end


def test_a_path_that_stands_still_is_judged_at_the_goal_radius():
    ref = np.array([[0.0, 0.0]] * 5)
    assert lag(np.array([[0.0, 0.0]] * 6) + 0.005, ref, 0.01) is None
    got = lag(np.array([[0.0, 0.0]] + [[0.0, 0.02]] * 5), ref, 0.01)
    assert got is not None and got.tolerance == 0.01 and got.at_end


def test_a_single_point_or_a_single_stage_is_not_judged():
    assert lag(np.zeros((1, 2)), np.ones((8, 2)), 0.01) is None
    assert lag(np.zeros((8, 2)), np.ones((1, 2)), 0.01) is None


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(2, 40),
    m=st.integers(1, 50),
    seed=st.integers(0, 2**32 - 1),
    spread=st.sampled_from([0.0, 0.1, 1.0, 10.0]),
    radius=st.sampled_from([1e-3, 0.01, 1.0]),
    holes=st.booleans(),
)
def test_the_lag_is_the_rule_written_again(n, m, seed, spread, radius, holes):
    rng = np.random.default_rng(seed)
    ref = np.cumsum(rng.normal(size=(n, 2)) * rng.choice([0.0, 1.0], size=(n, 1)), axis=0)
    pos = ref[np.minimum(np.arange(m), n - 1)] + spread * rng.normal(size=(m, 2))
    if holes and m > 2:
        pos[rng.integers(1, m)] = np.nan  # a position that is not finite: off the path
    want = _expected(pos.tolist(), ref.tolist(), radius)
    got = lag(pos, ref, radius)
    _same(got, want)


def _same(got: Lag | None, want: Lag | None) -> None:
    if want is None:
        assert got is None
        return
    assert got is not None
    for field in ("stage", "until", "largest_at", "behind", "judged", "at_end"):
        assert getattr(got, field) == getattr(want, field), field
    assert got.tolerance == pytest.approx(want.tolerance, rel=1e-12)
    assert got.largest == pytest.approx(want.largest, rel=1e-12, nan_ok=True)


# --- runs ----------------------------------------------------------------------------------------


def _line_scene(metres_per_stage: float = 0.7071, points: int = 40) -> dict:
    """The motion-aware scene of the paper, the producer tracking a straight line from the
    start towards the towers' corner: ``metres_per_stage`` a stage (per axis)."""
    d = load_scenario("paper-mpc-motion-aware").to_dict()
    d["name"] = "line"
    d["producer"].pop("goal")
    k = np.arange(points, dtype=float)[:, None]
    d["producer"]["reference"] = (np.array([20.0, 30.0]) - metres_per_stage * k).tolist()
    return d


def _plain(value):
    """A dictionary for TOML (no nulls)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def test_a_line_the_gate_cannot_keep_up_with_is_said_and_kept_in_run_json(tmp_path, capsys):
    """The issue's reproducer: a 1 m-a-stage line under the motion-aware gate. The robot
    never gets onto it (it is off it at every stage 2..40); the command line warns once,
    the summary prints tracking_rms, run.json keeps the lag."""
    d = _line_scene()
    path = tmp_path / "line.toml"
    path.write_text(dumps(_plain(d)))
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    doc = json.loads((tmp_path / "out" / "run.json").read_text())
    ref = d["producer"]["reference"]
    pos = doc["trajectory"]["position"]
    error = _errors(pos, ref)
    assert all(e > 1.0 for e in error[1:])  # off the path at every judged stage
    worst = max(range(1, len(error)), key=lambda i: error[i])
    rms = math.sqrt(
        sum(math.dist(p, ref[min(k, len(ref) - 1)]) ** 2 for k, p in enumerate(pos)) / len(pos)
    )
    assert doc["tracking_rms"] == pytest.approx(rms, rel=1e-12)
    assert doc["tracking_lag"] == {
        "stage": 2,
        "until": 40,
        "largest": pytest.approx(error[worst], rel=1e-12),
        "largest_at": worst + 1,
        "behind": 39,
        "judged": 40,
        "at_end": True,
        "tolerance": pytest.approx(0.7071 * math.sqrt(2), rel=1e-12),
    }
    warned = [line for line in err.splitlines() if line.startswith("warning:")]
    assert warned == [
        f"warning: {path}: producer.reference: not followed: the robot falls behind the "
        f"reference at stage 2 and is up to {error[worst]:.4g} m from it (stage {worst + 1}): "
        "more than 1 m (one stage of the path) at 39 of its stages 2 to 40, and still at the "
        "path's end (stage 40)"
    ]
    summary = out.splitlines()[0]
    assert summary.endswith(
        f"; tracking_rms {rms:.6g} (reference not followed: behind from stage 2)>"
    )
    # read back: the lag is recomputed from the trajectory, the same
    assert Run.load(tmp_path / "out" / "run.json").tracking_lag.to_json() == doc["tracking_lag"]


def test_a_run_without_a_reference_has_no_tracking_fields():
    run = simulate(load_scenario("paper-lqr"))
    doc = run.to_json()
    assert doc["tracking_rms"] is None and doc["tracking_lag"] is None
    assert "tracking_rms" not in repr(run)


# --- the shipped scenario -------------------------------------------------------------------------


def test_the_shipped_tracking_scenario_is_checked_run_and_followed(tmp_path, capsys):
    assert main(["check", "tracking"]) == 0
    assert capsys.readouterr().out.strip() == "tracking: ok (motion-aware receiver, mpc producer)"
    assert main(["run", "tracking", "--out", str(tmp_path / "out"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "warning" not in err
    doc = json.loads((tmp_path / "out" / "run.json").read_text())
    ref = doc["scenario"]["producer"]["reference"]
    pos = doc["trajectory"]["position"]
    error = _errors(pos, ref)
    steps = sorted(math.dist(a, b) for a, b in itertools.pairwise(ref))
    one_stage = steps[len(steps) // 2]
    assert one_stage == pytest.approx(2 * math.pi * 5 / 60, rel=1e-3)  # the circle's step
    # on the path at stage 2 (the receiver's own first move), and from stage 19 to its end
    assert error[1] < 1e-9 and all(e <= one_stage for e in error[18:])
    assert max(error) == pytest.approx(8.08, abs=0.01) and error.index(max(error)) + 1 == 6
    assert doc["outcome"] == "terminated" and doc["all_plausible"] and doc["illusion"]
    assert doc["producer_goal_reached"] and doc["tracking_lag"] is None
    # the robot stops where the lap began; the receiver believes it is at its goal
    assert math.dist(pos[-1], ref[-1]) < 0.01 and ref[-1] == [26.0, 33.0]
    rms = math.sqrt(
        sum(math.dist(p, ref[min(k, len(ref) - 1)]) ** 2 for k, p in enumerate(pos)) / len(pos)
    )
    assert out.splitlines()[0] == (
        f"<Run 'tracking': {doc['stages']} stages, terminated; producer goal error "
        f"{doc['producer_goal_error']:.6g} (reached: < goal radius 0.01); belief error "
        f"{doc['belief_error']:.6g}; illusion; tracking_rms {rms:.6g}>"
    )
    assert f"tracking_rms {rms:.6g}" == "tracking_rms 2.47818"  # as its comment says


def test_the_same_circle_under_the_advanced_gate_is_not_followed():
    """The advanced receiver's gate is about its last fix, not its own motion: the belief
    may move 1 m a stage in all, and the robot falls far behind (its comment's example)."""
    d = load_scenario("tracking").to_dict()
    d["receiver"]["model"] = "advanced"
    run = simulate(scenario_from_dict(d, warn=False))
    got = run.tracking_lag
    want = _expected(run.positions.tolist(), d["producer"]["reference"], 0.01)
    _same(got, want)
    assert got.stage == 3 and got.largest > 40 and got.behind > (got.judged - 1) / 2
