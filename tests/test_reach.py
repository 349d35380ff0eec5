"""``illusion reach``: the exact reachable set, against closed forms, a Monte Carlo of
admissible sequences and a replay of each vertex's certificate through the simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from illusion import load_scenario, simulate
from illusion.cli import main
from illusion.config.build import build_receiver
from illusion.config.scenario import scenario_from_dict
from illusion.producers.producer import Producer
from illusion.receivers import AdvancedReceiver, IntersectionGate, MotionAwareReceiver, Receiver
from illusion.studies.reach import reachable_set
from illusion.world.sensing import CalibratedSensor

TOWERS = np.array([[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]])


def _advanced_box(gain, K, start, goal, theta):
    """Closed form, advanced gate (u_j in Theta): omega_(K+1) = start + K K_r e_1 -
    K_r sum_j (K - j) u_j, each axis an interval."""
    e1 = goal - start
    base = start + K * gain * e1
    w = -gain * np.arange(K - 1, -1, -1.0)  # coefficient of u_j, j = 1 .. K
    lo = base + np.array([np.sum(np.minimum(w * a, w * b)) for a, b in theta])
    hi = base + np.array([np.sum(np.maximum(w * a, w * b)) for a, b in theta])
    return lo, hi


def _greedy(w, total, a, b, maximise):
    """max (or min) sum w_j u_j s.t. sum u_j = total, a <= u_j <= b: fill the best first."""
    u = np.full(len(w), float(a))
    left = total - a * len(w)
    for j in np.argsort(-w if maximise else w):
        step = min(b - a, max(left, 0.0))
        u[j] += step
        left -= step
    return float(w @ u)


def _box_of(vertices):
    return vertices.min(axis=0), vertices.max(axis=0)


@pytest.mark.parametrize("case", range(12))
def test_advanced_gate_is_the_closed_form_rectangle(case):
    rng = np.random.default_rng(case)
    gain = float(rng.choice([-1, 1]) * rng.uniform(0.05, 1.9))
    K = int(rng.integers(1, 25))
    start, goal = rng.uniform(-30, 30, 2), rng.uniform(-30, 30, 2)
    lo_t = rng.uniform(-2, 0.5, 2)
    theta = np.column_stack([lo_t, lo_t + rng.uniform(0.1, 3, 2)])
    rx = AdvancedReceiver(CalibratedSensor(TOWERS, np.ones(3)), gain, goal, disturbance=theta)
    reach = reachable_set(rx, start, K)
    lo, hi = _advanced_box(gain, K, start, goal, theta)
    assert len(reach.vertices) == (4 if K > 1 else 1)
    got_lo, got_hi = _box_of(reach.vertices)
    scale = 1 + np.abs(np.concatenate([lo, hi])).max()
    np.testing.assert_allclose(got_lo, lo, atol=1e-7 * scale)
    np.testing.assert_allclose(got_hi, hi, atol=1e-7 * scale)
    assert reach.area == pytest.approx(float(np.prod(hi - lo)), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("case", range(8))
def test_believed_arrived_is_the_closed_form_of_the_knapsack(case):
    rng = np.random.default_rng(100 + case)
    gain = float(rng.uniform(0.1, 1.5))
    K = int(rng.integers(3, 20))
    start = rng.uniform(-5, 5, 2)
    goal = start + rng.uniform(-0.8, 0.8, 2) * K  # reachable: |e_1| < K max|Theta|
    theta = np.array([[-1.0, 1.0], [-1.0, 1.0]])
    rx = AdvancedReceiver(CalibratedSensor(TOWERS, np.ones(3)), gain, goal, disturbance=theta)
    reach = reachable_set(rx, start, K, believed_arrived=True)
    e1 = goal - start
    base = start + K * gain * e1
    w = -gain * np.arange(K - 1, -1, -1.0)
    lo = base + np.array([_greedy(w, e1[i], -1, 1, False) for i in range(2)])
    hi = base + np.array([_greedy(w, e1[i], -1, 1, True) for i in range(2)])
    got_lo, got_hi = _box_of(reach.vertices)
    np.testing.assert_allclose(got_lo, lo, atol=1e-6)
    np.testing.assert_allclose(got_hi, hi, atol=1e-6)


def test_believed_arrived_needs_enough_stages():
    """paper-mpc: e_1 = (20, 10) and |u| <= 1, so the belief reaches the goal from K = 20 on,
    and at K = 20 only with u_x = 1 every stage: the set is a vertical segment."""
    sc = load_scenario("paper-mpc")
    rx, start = build_receiver(sc), np.array(sc.receiver.start)
    with pytest.raises(Exception, match="cannot reach the receiver's goal"):
        reachable_set(rx, start, 19, believed_arrived=True)
    reach = reachable_set(rx, start, 20, believed_arrived=True)
    assert len(reach.vertices) == 2 and reach.area == 0.0
    assert np.ptp(reach.vertices[:, 0]) < 1e-6 and np.ptp(reach.vertices[:, 1]) > 1


def _replay(sc, U):
    """Run the scenario with a producer replaying ``U`` (``(K, 2)``): the whole loop,
    through the physics and the receiver's own gate."""
    rx = build_receiver(sc)
    producer = Producer(rx, lambda z: np.zeros(2), np.array(sc.producer.goal))
    producer.decide = lambda z, stage: U[stage - 1]
    d = sc.to_dict()
    d["run"]["max_stages"] = len(U)
    d["run"]["tolerance"] = 1e-4  # the run must not end early; precision allows this
    return simulate(scenario_from_dict(d, warn=False), receiver=rx, producer=producer)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_vertices_are_reached_through_the_simulator_and_sampled_ends_are_inside(name):
    sc = load_scenario(name)
    rx, start, K = build_receiver(sc), np.array(sc.receiver.start), 15
    reach = reachable_set(rx, start, K)
    for vertex, U in zip(reach.vertices, reach.sequences, strict=True):
        run = _replay(sc, U)  # the certificate as it is: on the gate's edges
        assert run.outcome == "budget" and run.all_plausible
        np.testing.assert_allclose(run.positions[-1], vertex, atol=1e-4)
    # 4,000 random admissible sequences (theta_k uniform in Theta), ends by the model
    rng = np.random.default_rng(0)
    theta = rx.gate.disturbance
    ends = np.empty((4000, 2))
    for n in range(len(ends)):
        omega, e = start.copy(), rx.goal - start
        for _ in range(K):
            u = rx.gate.motion * rx.gain * e + rng.uniform(theta[:, 0], theta[:, 1])
            omega, e = omega + rx.gain * e, e - u
        ends[n] = omega
    lo, hi = _box_of(reach.vertices)
    assert np.all(ends >= lo - 1e-9) and np.all(ends <= hi + 1e-9)
    # and the sampled ends spread over most of it (the set is not larger than needed)
    assert np.all(ends.max(axis=0) - ends.min(axis=0) > 0.3 * (hi - lo))


def test_an_intersection_of_gates_gives_a_polygon_holding_every_admissible_end():
    """Both gates at once (|u| <= 1 and |u - K_r e| <= 1): a goal near the start, so that
    both can be kept (with e_1 = (20, 10) they cannot at stage 1)."""
    sensor = CalibratedSensor(TOWERS, np.ones(3))
    goal, theta = np.array([22.0, 31.0]), [[-1, 1], [-1, 1]]
    a = AdvancedReceiver(sensor, 0.3, goal, disturbance=theta)
    m = MotionAwareReceiver(sensor, 0.3, goal, disturbance=theta)
    rx = Receiver(sensor, 0.3, goal, gate=IntersectionGate((a.gate, m.gate)))
    start, K = np.array([20.0, 30.0]), 8
    reach = reachable_set(rx, start, K)
    v = reach.vertices
    assert len(v) >= 4
    # every vertex's certificate satisfies both gates, stage by stage (to the LP's tolerance)
    for U in reach.sequences:
        e = rx.goal - start
        for u in U:
            assert np.all(np.abs(u) <= 1 + 1e-7) and np.all(np.abs(u - 0.3 * e) <= 1 + 1e-7)
            e = e - u
    # rejection-sampled admissible sequences end inside the polygon's half-planes
    rng = np.random.default_rng(1)
    edges = np.roll(v, -1, axis=0) - v
    normals = np.column_stack([edges[:, 1], -edges[:, 0]])
    kept = 0
    for _ in range(3000):
        omega, e, ok = start.copy(), rx.goal - start, True
        for _ in range(K):
            u = rng.uniform(-1, 1, 2)
            if np.any(np.abs(u - 0.3 * e) > 1):
                ok = False
                break
            omega, e = omega + 0.3 * e, e - u
        if ok:
            kept += 1
            assert np.all(((omega - v) * normals).sum(axis=1) <= 1e-7 * np.linalg.norm(normals))
    assert kept > 50


def test_cli_writes_reach_json_and_figures(tmp_path, capsys):
    out = tmp_path / "reach"
    assert main(["reach", "paper-mpc-motion-aware", "--stages", "15", "--out", str(out)]) == 0
    doc = json.loads((out / "reach.json").read_text())
    assert doc["stages"] == 15 and doc["exact"] is True and len(doc["vertices"]) == 4
    v = np.array(doc["vertices"])
    assert doc["area"] == pytest.approx(float(np.prod(np.ptp(v, axis=0))), rel=1e-9)
    assert (out / "reach.png").exists() and (out / "reach.svg").exists()
    assert "4 vertices, area 545.922" in capsys.readouterr().out


def test_cli_refuses_a_receiver_without_a_gate_and_bad_stages(tmp_path, capsys):
    assert main(["reach", "paper-lqr", "--stages", "5", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: paper-lqr: receiver.model: the 'simple' receiver has no gate")
    assert err.count("\n") == 1
    assert main(["reach", "paper-mpc", "--stages", "0", "--out", str(tmp_path / "b")]) == 2
    assert "--stages" in capsys.readouterr().err


@pytest.mark.parametrize("receiver_class", [AdvancedReceiver, MotionAwareReceiver])
def test_the_set_scales_and_translates_with_the_scene(receiver_class):
    """The model is linear: scaling the scene by s (1e-9 .. 1e6, the largest whose positions
    stay within the coordinate bound 1e9) scales the polygon by s, and a translation moves it;
    nothing depends on an absolute tolerance, so each scale gets the same digits."""

    def reach(scale, offset=0.0):
        rx = receiver_class(
            CalibratedSensor(TOWERS * scale + offset, np.ones(3)),
            0.3,
            np.array([40.0, 40.0]) * scale + offset,
            disturbance=np.array([[-1.0, 1.0], [-0.5, 2.0]]) * scale,
        )
        return reachable_set(rx, np.array([20.0, 30.0]) * scale + offset, 15).vertices

    unit = reach(1.0)
    for scale in (1e-9, 1e-6, 1e-3, 1e3, 1e6):
        np.testing.assert_allclose(reach(scale) / scale, unit, rtol=1e-9, atol=1e-9)
    far = reach(1.0, offset=1e6)
    np.testing.assert_allclose(far - 1e6, unit, atol=1e-8)
