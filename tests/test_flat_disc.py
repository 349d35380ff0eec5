"""The log-distance law's flat disc (issue 19 follow-up).

Under ``r_dB = s_dB - 10 n log10(max(d, d0) / d0)`` a reading of the source itself says only
"within ``d0``": that tower's preimage is the disc ``d <= d0``, not a circle. The preimage of
the readings is the set of points on every other tower's circle and inside every flat
tower's disc. Tested here:

* the calibration's counting law is the law it wraps (``flat`` included) but for its count;
* the trilateration's preimage against root-finding and a minimisation written here, on
  random scenes (honest readings within d0 of a tower, spoofed ones, a producer's belief
  within d0), each outcome met: one point, empty, two points, an arc, a region;
* runs: an honest start whose mirror shares the disc ends ``numerical`` saying why (both
  engines, the CLI's exit 1); honest starts on and next to each of the paper's towers are
  the runs under the paper's law; Welzl's enclosing circle against every candidate circle.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools

import numpy as np
import pytest
from scipy.optimize import brentq, minimize

from illusion import NumericalError, load_scenario, scenario_from_dict, simulate
from illusion.cli import main
from illusion.config.build import build_receiver
from illusion.detectors import calibration
from illusion.errors import InputError
from illusion.world import sensing
from illusion.world.laws import CALIBRATED, FREE_SPACE, LogDistanceLaw, SignalLaw
from illusion.world.sensing import CalibratedSensor, received_intensity

from .conftest import PAPER_LQR, PAPER_TOWERS
from .tomlwrite import dumps


@dataclasses.dataclass(frozen=True)
class _EdgedLaw(LogDistanceLaw):
    """A law of another package: log-distance with a method :class:`SignalLaw` lacks."""

    name: str = "edged"

    def extra(self) -> float:
        return 7.0 * self.exponent


def test_the_counting_law_is_the_law_it_wraps_but_for_its_count():
    """Was: ``flat`` (added to SignalLaw after the wrapper) fell back to SignalLaw's "never
    flat" inside calibration runs, and a method a law adds was missing. Every public name of
    the law is the wrapped law's; only ``intensity`` and ``squared_distance`` count."""
    law = _EdgedLaw(3.0, 2.0)
    meter = calibration._Meter(1.0)
    counting = calibration._CountingLaw(law, meter)
    assert isinstance(counting, SignalLaw)
    names = {n for n in dir(law) if not n.startswith("_")} | {"_attenuation"}
    counted = {"intensity", "squared_distance"}
    for name in sorted(names - counted):
        got, want = getattr(counting, name), getattr(law, name)
        if callable(want):
            assert got.__self__ is law and got.__func__ is want.__func__, name
        else:
            assert got == want, name
    assert counting.extra() == 21.0
    source = np.array([1.0, 1.0, 1.0])
    r = np.array([1.0, 1.0 - 1e-13, 0.5])
    assert counting.flat(source, r).tolist() == [True, True, False]
    assert meter.total == 0.0
    d2 = np.array([0.5, 4.0, 9.0])
    np.testing.assert_array_equal(counting.intensity(source, d2), law.intensity(source, d2))
    np.testing.assert_array_equal(
        counting.squared_distance(source, r), law.squared_distance(source, r)
    )
    assert meter.total == 2 * (1.0 + 3 / calibration.ELEMENTS_PER_EVALUATION)


# --- the preimage against an independent computation ----------------------------------------

#: Below this (relative to the scene) a brute-force margin is a knife edge: the scene is
#: skipped, since either answer is right to the trilateration's tolerance (1e-6).
EDGE = 1e-5


def _roots_on_circle(centre, radius, other, other_radius) -> np.ndarray:
    """Where the circle ``(centre, radius)`` meets ``(other, other_radius)``, by root-finding
    on its angle (a grid of 20,000 angles, then Brent's method on each sign change): ``(k,
    2)`` points."""
    theta = np.linspace(0.0, 2 * np.pi, 20_001)

    def f(t):
        point = centre[:, None] + radius * np.array([np.cos(t), np.sin(t)]).reshape(2, -1)
        gap = np.linalg.norm(point - other[:, None], axis=0) - other_radius
        return gap if np.ndim(t) else float(gap[0])

    values = f(theta)
    change = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)
    roots = [brentq(f, theta[k], theta[k + 1], xtol=1e-14) for k in change]
    return np.array([centre + radius * np.array([np.cos(t), np.sin(t)]) for t in roots])


def _brute(towers, d, flat, scale):
    """The preimage of circles ``d_i`` (not flat) and discs ``d_j`` (flat) found without the
    package: ``("points", (k, 2))``, ``("region", None)``, ``("empty", None)``, or
    ``("edge", None)`` when a margin is within :data:`EDGE` of the scene."""
    circles, discs = np.flatnonzero(~flat), np.flatnonzero(flat)
    tol = EDGE * scale
    if circles.size >= 2:
        p, q = circles[:2]
        L = np.linalg.norm(towers[p] - towers[q])
        meet = min(L - abs(d[p] - d[q]), d[p] + d[q] - L)
        if abs(meet) < tol:
            return "edge", None
        roots = _roots_on_circle(towers[p], d[p], towers[q], d[q]) if meet > 0 else np.empty((0, 2))
        kept = []
        for x in roots:
            gap = np.linalg.norm(towers - x, axis=1) - d
            worst = max([*np.abs(gap[circles]), *gap[discs]])
            if tol * 1e-4 < worst < tol:
                return "edge", None
            if worst <= tol * 1e-4:
                kept.append(x)
        return ("points", np.array(kept)) if kept else ("empty", None)
    if circles.size == 1:
        i = circles[0]
        theta = np.linspace(0.0, 2 * np.pi, 20_001)
        on = towers[i][:, None] + d[i] * np.array([np.cos(theta), np.sin(theta)])
        margin = np.min(
            d[discs, None] - np.linalg.norm(on[None] - towers[discs, :, None], axis=1), 0
        )
        best = float(margin.max())
    else:
        worst = lambda x: float(np.max(np.linalg.norm(towers[discs] - x, axis=1) - d[discs]))  # noqa: E731
        found = minimize(worst, towers[discs].mean(axis=0), method="Nelder-Mead",
                         options={"xatol": 1e-12, "fatol": 1e-12, "maxiter": 4000})  # fmt: skip
        best = -float(found.fun)
    if abs(best) < tol:
        return "edge", None
    return ("region", None) if best > 0 else ("empty", None)


def _scene(rng):
    """Random towers (3..6 in a square of side 20), a log-distance law (n 1..4, d0 0.3..13)
    and calibrations 1e-2..1e2; a quarter of the time three towers, the third within d0 of
    the line through the other two (where a point near it and its mirror share the disc):
    ``(sensor, the tower to put points near, or None)``, the sensor None for a layout it
    refuses."""
    exponent = float(rng.uniform(1, 4))
    if rng.random() < 0.25:
        d0 = float(rng.uniform(1, 4))
        t1, t2 = rng.uniform(-10, 10, (2, 2))
        along = (t2 - t1) / np.linalg.norm(t2 - t1)
        t3 = (
            t1
            + rng.uniform(0.2, 0.8) * (t2 - t1)
            + rng.uniform(0.05, 0.5) * d0 * along[::-1] * [1, -1]
        )
        towers, near = np.array([t1, t2, t3]), 2
    else:
        d0 = float(10 ** rng.uniform(-0.5, 1.1))
        towers, near = rng.uniform(-10, 10, (int(rng.integers(3, 7)), 2)), None
    try:
        sensor = CalibratedSensor(
            towers, 10 ** rng.uniform(-2, 2, len(towers)), law=LogDistanceLaw(exponent, d0)
        )
    except InputError:
        return None, None
    return sensor, near


def _near(rng, sensor, d0, tower=None):
    """A point uniform in the disc of radius ``d0`` about ``tower`` (a random one when
    ``None``; a third of the time a point anywhere in the scene)."""
    if tower is None and rng.random() < 1 / 3:
        return rng.uniform(-12, 12, 2)
    t = sensor.towers[rng.integers(sensor.n_towers) if tower is None else tower]
    angle, r = rng.uniform(0, 2 * np.pi), d0 * np.sqrt(rng.random())
    return t + r * np.array([np.cos(angle), np.sin(angle)])


def _expected(sensor, x, flat_at, d0):
    """The brute force's answer for readings that are ``h(x)`` but at ``flat_at`` (read as
    the source itself): circles of ``x``'s distances, discs of ``d0``."""
    dist = np.linalg.norm(sensor.towers - x, axis=1)
    if np.any(np.abs(dist / d0 - 1) < 1e-9):  # on a disc's edge: flat or not by round-off
        return None, None
    flat = (dist <= d0) | flat_at
    scale = max(float(np.max(np.linalg.norm(sensor.towers - sensor.towers.mean(0), axis=1))),
                float(np.max(np.where(flat, d0, dist))))  # fmt: skip
    return _brute(sensor.towers, np.where(flat, d0, dist), flat, scale), scale


def _check(fix, kind, points, scale, x=None):
    """The fix is the brute force's answer: one point, empty (caught) or more than one
    point (undetermined, the run's ``numerical``); the outcome it tells."""
    if kind == "points" and len(points) == 1:
        assert fix.point is not None, fix.why
        assert np.linalg.norm(fix.point - points[0]) <= 1e-6 * scale
        if x is not None:  # the readings are exactly x's: its round-off bound holds
            assert np.linalg.norm(fix.point - x) <= fix.error_bound
        return "one point"
    if kind == "empty":
        assert fix.point is None and fix.lost is None and fix.undetermined is None
        assert fix.why.endswith("no preimage")
        return "empty"
    assert fix.point is None and fix.undetermined is not None and fix.lost == fix.undetermined
    assert fix.why.startswith("the readings do not determine one point")
    if kind == "points":
        assert len(points) == 2 and "the two points" in fix.why
        return "two points"
    assert "an arc of the circle" in fix.why or "the region common" in fix.why
    return "an arc" if "an arc" in fix.why else "a region"


def test_the_flat_preimage_is_the_brute_forces():
    """400 random scenes: honest readings at a point within d0 of a tower (or anywhere), and
    readings spoofed to the source itself at random towers. The trilateration's answer is
    the preimage that root-finding on each circle (Brent's method) and a direct minimisation
    over the discs (Nelder-Mead) find: its one point (with the honest point to its stated
    round-off bound), empty with a reason, or an explicit "not one point"."""
    rng = np.random.default_rng(19)
    seen: dict[str, int] = {}
    for _ in range(400):
        sensor, near = _scene(rng)
        if sensor is None:
            continue
        d0 = sensor.law.reference_distance
        x = _near(rng, sensor, d0, near)
        flat_at = np.zeros(sensor.n_towers, dtype=bool)
        y = sensor.h(x)
        spoofed = rng.random() < 0.4
        if spoofed:
            flat_at = rng.random(sensor.n_towers) < 0.4
            y[flat_at] = sensor.calibration[flat_at]
        answer, scale = _expected(sensor, x, flat_at, d0)
        if answer is None or answer[0] == "edge":
            continue
        fix = sensor.trilaterate(y)
        got = _check(fix, *answer, scale, None if spoofed else x)
        seen[got] = seen.get(got, 0) + 1
    # every answer met often enough to mean something
    assert min(seen.get(k, 0) for k in ("one point", "empty", "two points", "an arc")) >= 10, seen
    assert seen.get("a region", 0) >= 5, seen


def test_a_producer_steering_a_belief_within_d0_is_read_back_or_explicit():
    """Eq. (Istate_to_intensity) under log-distance for a belief within d0 of a tower (its
    reading is s: the disc) and a robot anywhere, within d0 of a tower too: the receiver
    reads back the belief to its round-off bound, or says explicitly that the preimage is
    more than one point, where the brute force finds more; never empty (caught)."""
    rng = np.random.default_rng(5)
    seen = {"one point": 0, "not one point": 0}
    for _ in range(300):
        sensor, near = _scene(rng)
        if sensor is None:
            continue
        d0 = sensor.law.reference_distance
        belief = _near(rng, sensor, d0, near)
        omega = _near(rng, sensor, d0)
        source = sensor.intensity_for_istate(belief, omega)
        y = received_intensity(sensor.towers, source, omega, sensor.law)
        answer, scale = _expected(sensor, belief, np.zeros(sensor.n_towers, dtype=bool), d0)
        if answer is None or answer[0] == "edge":
            continue
        fix = sensor.trilaterate(y)
        assert answer[0] != "empty"
        got = _check(fix, *answer, scale, belief)
        seen["one point" if got == "one point" else "not one point"] += 1
    assert min(seen.values()) >= 20, seen


# --- runs -------------------------------------------------------------------------------------

MIRRORED = {
    "name": "mirrored",
    "towers": {"positions": [[0.0, 0.0], [10.0, 0.0], [5.0, 0.5]], "calibration": [1.0] * 3},
    "receiver": {"model": "simple", "gain": 0.3, "goal": [5.0, 8.0], "start": [5.0, 0.2]},
    "producer": {"policy": "none", "goal": [0.0, 0.0]},
    "world": {"law": "log-distance"},
    "run": {"tolerance": 0.005, "max_stages": 100},
}


def test_an_honest_start_whose_mirror_shares_the_disc_is_numerical_saying_why(tmp_path, capsys):
    """Tower 3 lies 0.5 off the line through towers 1 and 2; a robot 0.2 above that line is
    within d0 = 1 of tower 3, and so is its mirror 0.2 below: the readings' preimage is those
    two points (the brute force finds them). Before: ``implausible`` at stage 1, as if a
    producer were caught. Now ``numerical`` with the two points, exit 1, in both engines."""
    sensor = CalibratedSensor(MIRRORED["towers"]["positions"], np.ones(3), law=LogDistanceLaw())
    kind, points = _expected(sensor, np.array([5.0, 0.2]), np.zeros(3, dtype=bool), 1.0)[0]
    assert kind == "points"
    np.testing.assert_allclose(sorted(points.tolist()), [[5.0, -0.2], [5.0, 0.2]], atol=1e-12)
    run = simulate(scenario_from_dict(MIRRORED))
    assert (run.outcome, run.stages) == ("numerical", 0)
    assert run.reason.startswith(
        "no point I-state at stage 1: the readings do not determine one point: their preimage "
        "is the two points [5, 0.2] and [5, -0.2] (where the circles of towers 1 and 2 meet, "
        "both inside every flat tower's disc; r^(3) = s_c^(3) says only that the receiver is "
        "within 1 of tower 3, where the log-distance law is flat)"
    )
    attacked = {**MIRRORED, "producer": {"policy": "lqr", "goal": [0.0, 0.0]}}
    ref = simulate(scenario_from_dict(attacked), engine="reference")
    ours = simulate(scenario_from_dict(attacked), engine="compiled")
    assert (ours.outcome, ours.reason, ours.engine) == (ref.outcome, ref.reason, "handed-back")
    assert ref.outcome == "numerical"
    file = tmp_path / "mirrored.toml"
    file.write_text(dumps(MIRRORED))
    assert main(["run", str(file), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the readings do not determine one point" in err


@pytest.mark.parametrize("tower", [0, 1, 2])
def test_honest_runs_from_on_and_next_to_a_tower_are_the_papers_laws(tower):
    """The honest towers (``policy = "none"``) under log-distance (d0 = 1), the robot on a
    tower, 1e-9 and 0.5 from it: the run is the one under the paper's law from that start
    (the receiver locates itself wherever it is; before, it ended ``implausible``)."""
    rng = np.random.default_rng(tower)
    for away in (0.0, 1e-9, 0.5):
        angle = rng.uniform(0, 2 * np.pi)
        start = np.array(PAPER_TOWERS[tower]) + away * np.array([np.cos(angle), np.sin(angle)])
        data = copy.deepcopy(PAPER_LQR)
        data["receiver"]["start"] = start.tolist()
        data["producer"] = {"policy": "none", "goal": [0.0, 0.0]}
        base = simulate(scenario_from_dict(data))
        data["world"] = {"law": "log-distance"}
        run = simulate(scenario_from_dict(data))
        assert (
            (run.outcome, run.stages) == (base.outcome, base.stages) == ("terminated", run.stages)
        )
        np.testing.assert_allclose(run.istates, base.istates, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(run.istates, run.positions, rtol=0, atol=1e-9)  # honest


def _enclosing_by_hand(points: np.ndarray) -> float:
    """The smallest circle holding ``points``: the smallest of the circles on two of them as
    diameter or through three of them that holds all."""
    best = np.inf
    k = len(points)
    if k == 1:
        return 0.0
    for i, j in itertools.combinations(range(k), 2):
        c, r = (points[i] + points[j]) / 2, np.linalg.norm(points[i] - points[j]) / 2
        if np.all(np.linalg.norm(points - c, axis=1) <= r * (1 + 1e-12)):
            best = min(best, r)
    for i, j, m in itertools.combinations(range(k), 3):
        a, b, c = points[i], points[j], points[m]
        M = 2 * np.array([b - a, c - a])
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        centre = a + np.linalg.solve(M, [np.dot(b - a, b - a), np.dot(c - a, c - a)])
        r = np.linalg.norm(centre - a)
        if np.all(np.linalg.norm(points - centre, axis=1) <= r * (1 + 1e-12)):
            best = min(best, r)
    return float(best)


def test_the_enclosing_circle_is_the_smallest_by_hand():
    """Welzl's algorithm (``sensing._enclosing_radius``: do every tower's discs meet) against
    every circle on two or three of the points, on 200 random sets of 1..9 points."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        points = rng.normal(size=(int(rng.integers(1, 10)), 2)) * 10 ** rng.uniform(-3, 3)
        expected = _enclosing_by_hand(points)
        assert sensing._enclosing_radius(points) == pytest.approx(expected, rel=1e-9)


def test_a_law_that_is_never_flat_keeps_the_papers_path():
    """The per-fix flat test runs only for a law with a flat region (the wrapped law's,
    through the calibration's counting law)."""
    towers = PAPER_TOWERS
    for law, flat in [(CALIBRATED, False), (FREE_SPACE, False), (LogDistanceLaw(), True)]:
        assert CalibratedSensor(towers, np.ones(3), law=law)._may_be_flat is flat
        counting = calibration._CountingLaw(law, calibration._Meter(1.0))
        assert CalibratedSensor(towers, np.ones(3), law=counting)._may_be_flat is flat


@pytest.mark.parametrize(
    ("fourth", "expected"),
    [([5.0, 0.5], "two points"), ([5.0, 1.0], "one point"), ([5.0, -0.5], "two points")],
)
def test_collinear_towers_that_give_distances_meet_at_two_mirror_points(fourth, expected):
    """Four towers in general position, three of them on a line: a robot within d0 of the
    fourth reads distances from the three collinear ones, whose circles meet at the robot
    and its mirror in the line (their least squares has no unique point); the fourth's disc
    keeps one or both, as the brute force says."""
    towers = [[0.0, 0.0], [4.0, 0.0], [10.0, 0.0], fourth]
    sensor = CalibratedSensor(towers, np.ones(4), law=LogDistanceLaw(3.0, 1.0))
    x = np.array([5.0, 0.2 if fourth[1] > 0 else -0.2])
    answer, scale = _expected(sensor, x, np.zeros(4, dtype=bool), 1.0)
    fix = sensor.trilaterate(sensor.h(x))
    assert sensor.law.flat(sensor.calibration, sensor.h(x)).tolist() == [False] * 3 + [True]
    assert _check(fix, *answer, scale, x) == expected


def test_outside_the_loop_a_preimage_that_is_not_one_point_is_no_empty_set():
    """The receiver's ITF and the sensor's preimage, called directly (the Python API), say
    what the loop says: readings whose preimage is an arc are a NumericalError, never the
    empty I-state (which reads as an illusion caught). At the midpoint (35, 35) of towers 2
    and 3 (each 29.2 away) both are flat under d0 = 35, and tower 1's circle (radius 56.6)
    crosses their discs in an arc."""
    scenario = load_scenario("paper-lqr").with_changes(
        {"world.law": "log-distance", "world.reference_distance": 35.0}, warn=False
    )
    rx = build_receiver(scenario)
    mid = (np.array([50.0, 10.0]) + np.array([20.0, 60.0])) / 2
    assert np.linalg.norm(mid - [50.0, 10.0]) < 35.0 and np.linalg.norm(mid - [20.0, 60.0]) < 35.0
    y = rx.sensor.h(mid)
    for call in (lambda: rx.itf(None, None, y), lambda: rx.sensor.preimage(y)):
        with pytest.raises(NumericalError, match="do not determine one point"):
            call()
