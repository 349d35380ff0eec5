"""Tracking a reference path: the references satisfy the model, a circle is tracked under the
motion-aware gate, and each stage's action is the solution of an independently written QP."""

from __future__ import annotations

import numpy as np
import pytest

from illusion import load_scenario, simulate
from illusion.config.build import build_producer, build_receiver
from illusion.config.scenario import scenario_from_dict
from illusion.errors import ScenarioError
from illusion.producers.model import producer_model
from illusion.producers.tracking import references


def circle(start=(20.0, 30.0), radius=5.0, points=60, laps=2):
    """A circle through ``start`` (its leftmost point), clockwise, ``laps`` times."""
    c = np.add(start, [radius, 0.0])
    t = np.linspace(0.0, 2 * np.pi, points + 1)[1:]
    lap = np.column_stack([c[0] - radius * np.cos(t), c[1] + radius * np.sin(t)])
    return np.vstack([[start], *([lap] * laps)])


def scene(policy="mpc", model="motion-aware", **producer):
    d = load_scenario("paper-mpc-motion-aware").to_dict()
    d["receiver"]["model"] = model
    if model == "simple":
        d["receiver"].pop("disturbance")
    d["producer"] = {"policy": policy, "reference": circle().tolist(), **producer}
    if policy == "lqr":
        d["producer"].pop("horizon", None)
    d["run"]["max_stages"] = 200
    return d


def test_references_satisfy_the_model_exactly():
    """z_ref_(j+1) = A z_ref_j + B u_ref_j: on the path the producer stays on it."""
    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(size=(30, 2)), axis=0)
    for gain in (0.3, -0.7, 1.6):
        A, B = producer_model(gain)
        Z, U = references(ref, gain, ref[-1], 1, 40)
        np.testing.assert_allclose(Z[1:], Z[:-1] @ A.T + U[:-1] @ B.T, atol=1e-12)
        # omega follows the path: z's position part is r_j - x_G^p
        np.testing.assert_allclose(Z[:29, :2] + ref[-1], ref[:29], atol=1e-12)
        # past the end the belief error is zero (the receiver believes it arrived)
        np.testing.assert_allclose(Z[31:, 2:], 0.0, atol=1e-12)


def test_a_circle_is_tracked_under_the_motion_aware_gate():
    run = simulate(scenario_from_dict(scene(), warn=False))
    ref = circle()
    index = np.minimum(np.arange(len(run.positions)), len(ref) - 1)
    err = np.linalg.norm(run.positions - ref[index], axis=1)
    assert run.all_plausible and run.outcome == "terminated"
    assert err[0] == 0.0 and err[1] > 5  # stage 1's own motion leaves the path
    assert np.sqrt(np.mean(err[30:] ** 2)) < 0.05  # "well under a metre" after the transient
    assert run.tracking_rms == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-12)
    assert run.to_json()["tracking_rms"] == run.tracking_rms
    np.testing.assert_allclose(run.positions[-1], ref[-1], atol=0.01)  # it ends at the goal


def _sparse_tracking_qp(z0, stage, N, gain, Q, R, theta, ref, goal):
    """The same C-OPT written another way: variables (u_0..u_N, z_1..z_(N+1)), dynamics as
    equality constraints, the motion-aware gate on (u_i - K_r e_i), solved by cvxopt."""
    import cvxopt

    A, B = producer_model(gain)
    Z, U = references(ref, gain, goal, stage, N + 2)
    n_u, n_z = 2 * (N + 1), 4 * (N + 1)
    P = np.zeros((n_u + n_z, n_u + n_z))
    q = np.zeros(n_u + n_z)
    for i in range(N + 1):
        P[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = R
        q[2 * i : 2 * i + 2] = -R @ U[i]
        s = n_u + 4 * i
        P[s : s + 4, s : s + 4] = Q
        q[s : s + 4] = -Q @ Z[i + 1]
    Aeq = np.zeros((n_z, n_u + n_z))
    beq = np.zeros(n_z)
    for i in range(N + 1):  # z_(i+1) - A z_i - B u_i = 0
        Aeq[4 * i : 4 * i + 4, n_u + 4 * i : n_u + 4 * i + 4] = np.eye(4)
        Aeq[4 * i : 4 * i + 4, 2 * i : 2 * i + 2] = -B
        if i == 0:
            beq[:4] = A @ z0
        else:
            Aeq[4 * i : 4 * i + 4, n_u + 4 * (i - 1) : n_u + 4 * i] = -A
    G, h = [], []
    for i in range(N + 1):  # theta_min <= u_i - K_r e_i <= theta_max, e_0 = z0[2:]
        row = np.zeros((2, n_u + n_z))
        row[:, 2 * i : 2 * i + 2] = np.eye(2)
        const = np.zeros(2)
        if i == 0:
            const = -gain * z0[2:]
        else:
            row[:, n_u + 4 * (i - 1) + 2 : n_u + 4 * (i - 1) + 4] = -gain * np.eye(2)
        G += [row, -row]
        h += [theta[:, 1] - const, -(theta[:, 0] - const)]
    cvxopt.solvers.options.update(show_progress=False, abstol=1e-12, reltol=1e-12, feastol=1e-12)
    m = cvxopt.matrix
    sol = cvxopt.solvers.qp(m(P), m(q), m(np.vstack(G)), m(np.concatenate(h)), m(Aeq), m(beq))
    return np.array(sol["x"]).ravel()[:2]


def test_each_action_is_the_solution_of_an_independent_tracking_qp():
    d = scene(horizon=6)
    d["run"]["max_stages"] = 40
    scenario = scenario_from_dict(d, warn=False)
    seen = []
    run = simulate(scenario, observers=[seen.append])
    producer = build_producer(scenario, build_receiver(scenario))
    Q, R = np.diag(scenario.producer.Q), np.diag(scenario.producer.R)
    theta = np.array(scenario.receiver.disturbance)
    goal = np.array(scenario.producer.goal)
    goal_r = np.array(scenario.receiver.goal)
    for k in (1, 2, 5, 17, 33):
        z0 = np.concatenate([run.positions[k - 1] - goal, goal_r - run.istates[k - 1]])
        expected = _sparse_tracking_qp(z0, k, 6, 0.3, Q, R, theta, circle(), goal)
        np.testing.assert_allclose(run.actions[k - 1], expected, atol=1e-6)
    assert producer.goal.tolist() == circle()[-1].tolist()


def test_lqr_tracking_with_feed_forward_converges_on_a_simple_receiver():
    run = simulate(scenario_from_dict(scene("lqr", "simple"), warn=False))
    ref = circle()
    index = np.minimum(np.arange(len(run.positions)), len(ref) - 1)
    err = np.linalg.norm(run.positions - ref[index], axis=1)
    assert np.max(err[60:]) < 1e-6  # (z - z_ref) decays by (A - B K_p)


def test_the_lqr_ignores_the_gate_and_is_caught():
    run = simulate(scenario_from_dict(scene("lqr"), warn=False))
    assert run.outcome == "implausible" and run.stages == 1


@pytest.mark.parametrize(
    ("change", "path", "message"),
    [
        ({"reference": [[0.0, 0.0], [1.0, 1.0]]}, "producer.reference.0", "the path starts"),
        ({"goal": [1.0, 2.0]}, "producer.goal", "its last point"),
        ({"solver": "riccati"}, "producer.solver", "condensed QP"),
    ],
)
def test_bad_references_are_refused_at_their_field(change, path, message):
    d = scene()
    d["producer"].update(change)
    with pytest.raises(ScenarioError, match=message) as info:
        simulate(scenario_from_dict(d, warn=False))
    assert info.value.path == path


def test_a_policy_that_does_not_track_warns_about_the_reference():
    d = load_scenario("noise-stealth").to_dict()
    d["producer"]["reference"] = [d["receiver"]["start"], [36.0, 30.0]]
    with pytest.warns(Warning, match="producer.reference: ignored"):
        scenario_from_dict(d)


def test_the_trajectory_figure_draws_the_reference():
    from illusion.viz.plots import figure_run

    run = simulate(scenario_from_dict(scene(), warn=False))
    fig = figure_run(run)
    lines = [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_gid() == "reference"]
    assert len(lines) == 1
    np.testing.assert_array_equal(np.column_stack(lines[0].get_data()), circle())
    plain = figure_run(simulate(load_scenario("paper-mpc-motion-aware")))
    assert not [ln for ax in plain.axes for ln in ax.get_lines() if ln.get_gid() == "reference"]


@pytest.mark.parametrize("policy", ["mpc", "lqr"])
def test_tracking_is_the_same_at_every_scale_of_the_scene(policy):
    """Scaled by s (1e-3 .. 1e6; below that the paper's law cannot resolve the tolerance and
    the scenario is refused), the run scales by s: same stages, errors over s the same."""

    def run(s):
        ref = circle(start=(20 * s, 30 * s), radius=5 * s)
        rx = {"gain": 0.3, "goal": [40 * s, 40 * s], "start": [20 * s, 30 * s]}
        if policy == "mpc":
            rx.update(model="motion-aware", disturbance=[[-s, s], [-s, s]])
        d = {
            "towers": {"positions": (np.array(TOWERS_SCENE) * s).tolist()},
            "receiver": rx,
            "producer": {"policy": policy, "reference": ref.tolist()},
            "run": {"tolerance": 0.005 * s, "max_stages": 200},
        }
        r = simulate(scenario_from_dict(d, warn=False))
        index = np.minimum(np.arange(len(r.positions)), len(ref) - 1)
        return r.stages, np.linalg.norm(r.positions - ref[index], axis=1) / s

    stages, unit = run(1.0)
    for s in (1e-3, 1e3, 1e6):
        k, err = run(s)
        assert k == stages
        np.testing.assert_allclose(err, unit, rtol=1e-6, atol=1e-9)


TOWERS_SCENE = [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]
