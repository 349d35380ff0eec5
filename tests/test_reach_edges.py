"""``illusion reach`` at its edges (issue 19): a set beyond the coordinate bound is an explicit
``numerical`` answer, never "empty" or vertices beyond it; the honest sequence's end point lies
in every set reported; every vertex's certificate replays through the simulator; the polygon
agrees with an LP in another formulation.

The reference values are computed here by hand: the model's recursion ``omega_(k+1) = omega_k
+ K_r e_k``, ``e_(k+1) = e_k - u_k`` run stage by stage, and per axis the exact extent of the
paper's gates (``u_k = m K_r e_k + theta_k``, ``theta_k`` in ``Theta``: a scalar system per
axis, linear in the ``theta_k``, whose coefficients are tracked stage by stage).
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from illusion import load_scenario, simulate
from illusion.cli import main
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InfeasibleError, NumericalError
from illusion.producers.producer import Producer
from illusion.receivers import AdvancedReceiver, IntersectionGate, MotionAwareReceiver, Receiver
from illusion.studies.reach import reachable_set
from illusion.world.sensing import MAX_COORDINATE, CalibratedSensor

from .conftest import SCENARIOS
from .tomlwrite import dumps

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])
SENSOR = CalibratedSensor(TOWERS, np.ones(3))
START, GOAL = np.array([20.0, 30.0]), np.array([40.0, 40.0])

#: A vertex equals the simulated end point of its certificate to this fraction of the set's
#: size: the simulator's trilateration adds a round-off of about eps D^2 / spread per stage
#: (README "Numerical safeguards"), amplified by at most |1 - K_r|^K over the run (measured:
#: at most 7.7e-14 of the set's size over the cases below).
REPLAY_RTOL = 1e-10


def _receiver(motion: float, gain: float, goal, theta):
    kind = MotionAwareReceiver if motion else AdvancedReceiver
    return kind(SENSOR, gain, np.asarray(goal, float), disturbance=np.asarray(theta, float))


def _honest_end(gain: float, start, goal, K: int) -> np.ndarray:
    """``u^p_k = K_r e_k`` (the I-state moves with the robot), by hand."""
    omega, e = np.array(start, float), np.asarray(goal, float) - np.asarray(start, float)
    for _ in range(K):
        u = gain * e
        omega, e = omega + gain * e, e - u
    return omega


def _extents(motion: float, gain: float, start, goal, theta, K: int):
    """Per stage the largest coordinate any admissible sequence gives an I-state or a
    position, and the exact interval of ``omega_(K+1)`` per axis.

    Per axis: ``e_(k+1) = (1 - m K_r) e_k - theta_k``, ``omega_(k+1) = omega_k + K_r e_k``
    with ``theta_k = mid + half xi_k``, ``xi_k`` in [-1, 1]: both are a constant plus
    ``sum_j a_j xi_j``; the extreme is the constant plus ``sum_j |a_j| half``.
    """
    theta = np.asarray(theta, float)
    mid, half = theta.mean(axis=1), 0.5 * (theta[:, 1] - theta[:, 0])
    a = 1.0 - motion * gain
    far = np.zeros(K + 1)
    end = np.zeros((2, 2))
    for i in range(2):
        ce, cw = goal[i] - start[i], float(start[i])
        ae, aw = np.zeros(K), np.zeros(K)
        for k in range(K):
            cw, aw = cw + gain * ce, aw + gain * ae
            ce, ae = a * ce - mid[i], a * ae
            ae[k] -= half[i]
            iota = abs(goal[i] - ce) + np.abs(ae).sum()
            omega = abs(cw) + np.abs(aw).sum()
            far[k + 1] = max(far[k + 1], iota, omega)
        r = np.abs(aw).sum()
        end[i] = cw - r, cw + r
    return far, end


def _inside(p, vertices, rtol=1e-9) -> bool:
    """``p`` in the counter-clockwise polygon (or on its segment, or its point)."""
    scale = 1.0 + float(np.max(np.abs(vertices - vertices.mean(axis=0))))
    tol = rtol * (scale + float(np.max(np.abs(p))))
    if len(vertices) == 1:
        return float(np.max(np.abs(p - vertices[0]))) <= tol
    if len(vertices) == 2:
        a, b = vertices
        t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
        return float(np.linalg.norm(a + t * (b - a) - p)) <= tol
    edges = np.roll(vertices, -1, axis=0) - vertices
    cross = edges[:, 0] * (p[1] - vertices[:, 1]) - edges[:, 1] * (p[0] - vertices[:, 0])
    return bool(np.all(cross >= -tol * np.linalg.norm(edges, axis=1)))


# ---------------------------------------------------------------------------------------------
# The honest sequence's end point lies in every set reported; beyond the bound: numerical

#: |K_r| up to 3 (|1 - K_r| up to 4, either side of 1) three times in four, else up to
#: 1e6 (the scenario's limit, MAX_GAIN): beyond the bound within a few stages.
_gains = st.one_of(*[st.floats(0.05, 3.0)] * 3, st.floats(3.0, 1e6)).flatmap(
    lambda g: st.sampled_from([g, -g])
)
_point = st.tuples(st.floats(-60, 60), st.floats(-60, 60))
#: An axis of Theta: its width and the share of it below the honest actions (0 or 1: the
#: honest sequence on the box's edge).
_axis = st.tuples(st.floats(0.05, 3.0), st.floats(0.0, 1.0))


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    motion=st.sampled_from([0.0, 1.0]),
    gain=_gains,
    K=st.integers(1, 90),
    start=_point,
    goal=_point,
    axes=st.tuples(_axis, _axis),
)
def test_the_honest_end_point_lies_in_every_set_and_beyond_the_bound_is_numerical(
    motion, gain, K, start, goal, axes
):
    """The honest sequence passes a motion-aware gate iff 0 is in Theta (its ``theta_k`` are
    0), an advanced gate iff every ``K_r e_k = K_r (1 - K_r)^(k-1) e_1`` is in Theta: the boxes
    drawn hold those (asymmetric, and for the advanced gate not holding 0 when the honest
    actions do not). Before: "empty" (exact) or vertices beyond 1e9 for |1 - K_r| > 1."""
    with np.errstate(over="ignore", invalid="ignore"):  # |1 - K_r|^K may leave float64
        _honest_in_every_set(motion, gain, K, np.array(start), np.array(goal), axes)


def _honest_in_every_set(motion, gain, K, start, goal, axes):
    (w1, f1), (w2, f2) = axes
    a1, b1, a2, b2 = f1 * w1, (1 - f1) * w1, f2 * w2, (1 - f2) * w2
    if motion:
        lo, hi = np.zeros(2), np.zeros(2)
    else:  # the honest actions K_r e_k, k = 1 .. K
        e, acts = goal - start, []
        for _ in range(K):
            acts.append(gain * e)
            e = e - gain * e
        lo, hi = np.min(acts, axis=0), np.max(acts, axis=0)
        assume(np.all(np.isfinite(lo)) and np.max(np.abs([lo, hi])) < 1e300)
    theta = np.array([[lo[0] - a1, hi[0] + b1], [lo[1] - a2, hi[1] + b2]])
    far, end = _extents(motion, gain, start, goal, theta, K)
    largest = float(np.max(far))
    assume(abs(largest - MAX_COORDINATE) > 1e-6 * MAX_COORDINATE)  # no tie with the bound
    rx = _receiver(motion, gain, goal, theta)
    event("beyond the bound" if largest > MAX_COORDINATE else "answered")
    if largest > MAX_COORDINATE:
        with pytest.raises(NumericalError, match="outside the model") as caught:
            reachable_set(rx, start, K)
        first = int(np.argmax(far > MAX_COORDINATE))  # after this many actions
        assert f"after {first} actions" in str(caught.value)
        return
    reach = reachable_set(rx, start, K)
    assert reach.exact and len(reach.vertices) == (1 if K == 1 else 4)
    assert np.max(np.abs(reach.vertices)) <= MAX_COORDINATE
    honest = _honest_end(gain, start, goal, K)
    assert _inside(honest, reach.vertices), (honest, reach.vertices)
    # the set is the rectangle of the per-axis extents
    scale = 1.0 + float(np.max(np.abs(end)))
    np.testing.assert_allclose(reach.vertices.min(axis=0), end[:, 0], atol=1e-9 * scale)
    np.testing.assert_allclose(reach.vertices.max(axis=0), end[:, 1], atol=1e-9 * scale)


def _scenario_file(tmp_path, name: str, **receiver) -> str:
    data = tomllib.loads((SCENARIOS / "paper-mpc.toml").read_text())
    data["name"] = name
    data["receiver"].update(receiver)
    path = tmp_path / f"{name}.toml"
    path.write_text(dumps(data))
    return str(path)


@pytest.mark.parametrize(("gain", "K"), [(-0.3, 200), (-0.3, 70), (2.5, 100), (2.5, 80)])
def test_a_set_beyond_the_bound_is_an_explicit_numerical_answer(tmp_path, capsys, gain, K):
    """The issue's reproducers: motion-aware, gain -0.3, K = 200 and gain 2.5, K = 100 said
    "empty" (exact, exit 0); gain -0.3, K = 70 gave vertices at 2.2e9 as exact; gain 2.5,
    K = 80 exited 1 with "support LP failed (HiGHS Status 4)"."""
    path = _scenario_file(tmp_path, "ma", model="motion-aware", gain=gain)
    far, _ = _extents(1.0, gain, START, GOAL, [[-1, 1], [-1, 1]], K)
    first = int(np.argmax(far > MAX_COORDINATE))
    assert first in ((67, 68) if gain == -0.3 else (44, 45))  # the issue's ~67 and 44
    out = tmp_path / "out"
    assert main(["reach", path, "--stages", str(K), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err
    assert err.count("\n") == 1
    assert err.startswith(f"error: ma: the question is outside the model: after {first} actions")
    assert f"at most {first - 1} stages can be answered" in err
    assert not out.exists()  # no answer, no files
    # one stage fewer is answered, within the bound, the honest end point inside
    assert main(["reach", path, "--stages", str(first - 1), "--out", str(out)]) == 0
    rx = _receiver(1.0, gain, GOAL, [[-1, 1], [-1, 1]])
    reach = reachable_set(rx, START, first - 1)
    assert np.max(np.abs(reach.vertices)) <= MAX_COORDINATE
    assert _inside(_honest_end(gain, START, GOAL, first - 1), reach.vertices)


def test_the_vertices_issue_19_found_beyond_the_bound_are_numerical():
    """Motion-aware, gain -0.5, K = 57 and a random Theta: a vertex's certificate broke the
    gate by 3.5e-6 relative, at positions near 1e11; those positions are outside the model."""
    rng = np.random.default_rng(156)
    lo = rng.uniform(-3, 12, 2)
    theta = np.column_stack([lo, lo + rng.uniform(0.1, 4, 2)])
    with pytest.raises(NumericalError, match=r"outside the model: after 4[0-9] actions"):
        reachable_set(_receiver(1.0, -0.5, GOAL, theta), START, 57)


def test_believed_arrived_needs_only_the_sequences_that_come_back():
    """Motion-aware, |1 - K_r| = 1.3: forward the belief errors can grow past the bound within
    K = 200 stages, but those that end at e = 0 stay within |Theta| / |K_r| of it: the set is
    answered (an LP), and a start too far to come back is infeasible, not numerical."""
    rx = _receiver(1.0, -0.3, [21.0, 30.5], [[-1, 1], [-1, 1]])
    reach = reachable_set(rx, START, 200, believed_arrived=True)
    assert reach.exact and len(reach.vertices) >= 3
    for U in reach.sequences:
        e = rx.goal - START - U.sum(axis=0)
        assert np.max(np.abs(e)) <= 1e-9 * np.max(np.abs(U))
    with pytest.raises(InfeasibleError, match="cannot reach the receiver's goal"):
        reachable_set(
            _receiver(1.0, -0.3, GOAL, [[-1, 1], [-1, 1]]), START, 200, believed_arrived=True
        )


# ---------------------------------------------------------------------------------------------
# Every vertex's certificate replays through the simulator


def _replay(rx, U, tolerance=1e-4):
    """The scenario of ``rx`` run with a producer replaying ``U`` (``(K, 2)``): the whole
    loop, through the physics and the receiver's own gate with its own tolerance."""
    model = "motion-aware" if getattr(rx.gate, "motion", 0.0) else "advanced"
    data = load_scenario("paper-mpc").to_dict()
    data["receiver"].update(model=model, gain=rx.gain, goal=rx.goal.tolist())
    data["run"].update(max_stages=len(U), tolerance=tolerance)
    producer = Producer(rx, lambda z: np.zeros(2), np.array(data["producer"]["goal"]))
    producer.decide = lambda z, stage: U[stage - 1]
    return simulate(scenario_from_dict(data, warn=False), receiver=rx, producer=producer)


def _intersection(gain, e1, advanced=((-1, 1), (-1, 1)), motion=((-1, 1), (-1, 1))):
    """Both gates at once, the goal ``START + e1``."""
    goal = START + np.asarray(e1, float)
    a = _receiver(0.0, gain, goal, advanced)
    m = _receiver(1.0, gain, goal, motion)
    return Receiver(SENSOR, gain, np.asarray(goal, float), gate=IntersectionGate((a.gate, m.gate)))


REPLAYS = {
    "paper motion-aware K=15": (lambda: _receiver(1.0, 0.3, GOAL, [[-1, 1], [-1, 1]]), 15, False),
    "motion-aware -0.5 K=20": (
        lambda: _receiver(1.0, -0.5, GOAL, [[9.0, 11.5], [3.5, 6.0]]),
        20,
        False,
    ),
    "motion-aware 2.5 K=12": (
        lambda: _receiver(1.0, 2.5, GOAL, [[-0.5, 2.0], [-1.0, 0.2]]),
        12,
        False,
    ),
    "advanced -0.4 K=10": (
        lambda: _receiver(0.0, -0.4, GOAL, [[-0.3, 2.0], [-1.5, 1.0]]),
        10,
        False,
    ),
    "intersection K=8 (LP)": (lambda: _intersection(0.3, [2.0, 1.0]), 8, False),
    "believed arrived K=25 (LP)": (lambda: _receiver(0.0, 0.3, GOAL, [[-1, 1], [-1, 1]]), 25, True),
}


@pytest.mark.parametrize("case", list(REPLAYS))
def test_every_vertex_certificate_replays_through_the_simulator(case):
    """Before: the LP's certificates lay on the gate's edge to HiGHS's tolerance only, and the
    replay had to pull them inside by 1e-6 of Theta's width first."""
    make, K, arrived = REPLAYS[case]
    rx = make()
    reach = reachable_set(rx, START, K, believed_arrived=arrived)
    assert reach.exact and len(reach.vertices) >= 2
    size = float(np.max(np.ptp(reach.vertices, axis=0)))
    for vertex, U in zip(reach.vertices, reach.sequences, strict=True):
        run = _replay(rx, U)
        assert run.all_plausible, run.reason
        # the receiver believes it arrived after the last action: terminated there
        assert run.outcome == ("terminated" if arrived else "budget")
        assert len(run.positions) == K + 1
        np.testing.assert_allclose(run.positions[-1], vertex, rtol=0, atol=REPLAY_RTOL * size)


# ---------------------------------------------------------------------------------------------
# The polygon against an LP in another formulation (the actions U as variables)


def _support_by_actions(rx, start, K, direction, arrived):
    """``max d . omega_(K+1)`` over ``U = (u_1 .. u_K)`` by scipy's linprog: ``omega_(K+1) =
    omega_1 + K K_r e_1 - K_r sum_j (K - j) u_j``, the gate ``lower <= S u_k + K_r M (e_1 -
    sum_(j<k) u_j) <= upper`` as dense rows, ``sum_j u_j = e_1`` when arrived."""
    from scipy.optimize import linprog

    form = rx.gate.linear_form()
    S, M, gain = np.asarray(form.step_map), np.asarray(form.action_map), rx.gain
    e1 = rx.goal - start
    rows, rhs = [], []
    for k in range(K):
        V = np.zeros((len(S), 2 * K))
        V[:, 2 * k : 2 * k + 2] = S
        for j in range(k):
            V[:, 2 * j : 2 * j + 2] -= gain * M
        c = gain * M @ e1
        rows += [V, -V]
        rhs += [form.upper - c, c - form.lower]
    L = np.hstack([-gain * (K - j) * np.eye(2) for j in range(1, K + 1)])
    A_eq = np.hstack([np.eye(2)] * K) if arrived else None
    res = linprog(
        -(direction @ L),
        A_ub=np.vstack(rows),
        b_ub=np.concatenate(rhs),
        A_eq=A_eq,
        b_eq=e1 if arrived else None,
        bounds=(None, None),
        method="highs",
    )
    assert res.status == 0, res.message
    return float(direction @ (start + K * gain * e1 + L @ res.x))


POLYGONS = {
    "intersection K=8": (lambda: _intersection(0.3, [2.0, 1.0]), 8, False),
    "intersection -0.6 K=12": (lambda: _intersection(-0.6, [1.0, 0.5]), 12, False),
    "motion-aware 2.5 K=20, arrived": (
        lambda: _receiver(1.0, 2.5, [20.3, 30.2], [[-1, 1], [-1, 1]]),
        20,
        True,
    ),
    "advanced K=25, arrived": (lambda: _receiver(0.0, 0.3, GOAL, [[-1, 1], [-1, 1]]), 25, True),
    # HiGHS's simplex ends its degenerate margin LP with model status "unknown" here: retried
    # without presolve (before: "the reach LP failed ... HiGHS status 4", exit 1)
    "motion-aware 1.28 K=40, arrived": (
        lambda: _receiver(
            1.0,
            1.2787632090348067,
            START + np.array([-0.24872, -0.07827753]),
            [[-0.71293921, 1.98046985], [-0.62075441, 1.8001091]],
        ),
        40,
        True,
    ),
    "motion-aware -0.3 K=20": (
        lambda: _receiver(1.0, -0.3, GOAL, [[-0.2, 1.5], [-2.0, 0.4]]),
        20,
        False,
    ),
}


@pytest.mark.parametrize("case", list(POLYGONS))
def test_the_polygon_has_the_support_of_an_lp_in_the_actions(case):
    make, K, arrived = POLYGONS[case]
    rx = make()
    reach = reachable_set(rx, START, K, believed_arrived=arrived)
    v = reach.vertices
    scale = 1.0 + float(np.max(np.abs(v - v.mean(axis=0))))
    for angle in np.random.default_rng(3).uniform(0, 2 * np.pi, 12):
        d = np.array([np.cos(angle), np.sin(angle)])
        expected = _support_by_actions(rx, START, K, d, arrived)
        assert float(np.max(v @ d)) == pytest.approx(expected, abs=1e-7 * scale)


def test_an_lp_whose_data_span_many_orders_is_numerical():
    """An intersection whose gate is 2e-9 wide on one axis and 2 on the other, over 10
    stages: the LP would have to resolve 1e-10 of the beliefs' range; the answer is an
    explicit numerical one naming the span, never "empty" or a polygon HiGHS's tolerance
    (1e-7 of its data) cannot vouch for."""
    a = _receiver(0.0, 0.3, GOAL, [[-1.0, 1.0], [-1e-9, 1e-9]])
    m = _receiver(1.0, 0.3, GOAL, [[-1.0, 1.0], [-1.0, 1.0]])
    rx = Receiver(SENSOR, 0.3, GOAL, gate=IntersectionGate((a.gate, m.gate)))
    with pytest.raises(NumericalError, match=r"cannot resolve the gate: its data span \d"):
        reachable_set(rx, GOAL - np.array([0.5, 0.0]), 10)


@pytest.mark.parametrize("arrived", [False, True])
def test_an_lp_set_scales_and_translates_with_the_scene(arrived):
    """The LP's sets (an intersection of gates; with e_(K+1) = 0) scale with the scene from
    1e-6 to 1e3 and move with a translation of 1e5: every tolerance is relative to the set.
    Before: the hull judged collinearity against the coordinates' size, so a set small
    against its distance from the origin (found by the red team: 2.4e-3 x 6.7e-4 at 57 from
    it) lost its vertices to a segment."""

    def reach(scale, offset=0.0):
        start = START * scale + offset
        goal = start + np.array([2.0, 1.0]) * scale
        theta = np.array([[-1.0, 1.0], [-0.5, 2.0]]) * scale
        sensor = CalibratedSensor(TOWERS * scale + offset, np.ones(3))
        a = AdvancedReceiver(sensor, 0.3, goal, disturbance=theta)
        m = MotionAwareReceiver(sensor, 0.3, goal, disturbance=theta)
        rx = Receiver(sensor, 0.3, goal, gate=IntersectionGate((a.gate, m.gate)))
        return reachable_set(rx, start, 8, believed_arrived=arrived).vertices

    unit = reach(1.0)
    assert len(unit) >= 4
    for scale in (1e-6, 1e-3, 1e3):
        np.testing.assert_allclose(reach(scale) / scale, unit, rtol=0, atol=1e-7 * 30)
    np.testing.assert_allclose(reach(1.0, 1e5) - 1e5, unit, rtol=0, atol=1e-7 * 30)
