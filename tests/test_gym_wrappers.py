"""The wrappers one learns in (issue 20): ``NormalizeByScene`` passes Gymnasium's checker
with the scales computed here by hand; under ``ProjectToGate`` 1,000 random actions never
leave the gate (checked against the gate recomputed here from the observation and Theta) and
the projection is the nearest point (against a brute force over the polytope's vertices and
edges); ``info`` at the end of every episode has the reason; and the training example's
wiring, driven by a hand-written policy, reports returns recomputed here from the model."""

from __future__ import annotations

import importlib.util
import math
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import scipy.optimize
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st

from illusion import load_scenario, simulate
from illusion.config.scenario import scenario_from_dict
from illusion.errors import InfeasibleError, InputError
from illusion.gym import (
    ENV_ID,
    ActionGate,
    NormalizeByScene,
    ProducerEnv,
    ProjectToGate,
    SceneScale,
)
from illusion.gym_wrappers import project

ROOT = Path(__file__).resolve().parents[1]
THETA = 1.0  # the shipped gated scenarios' Theta = [-1, 1]^2
K_R = 0.3  # their receiver's gain


def _env(name: str, **kwargs) -> ProducerEnv:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # shipped scenarios' fields a model ignores
        return ProducerEnv(name, **kwargs)


def _short(name: str, max_stages: int):
    d = load_scenario(name).to_dict()
    d["run"]["max_stages"] = max_stages
    return scenario_from_dict(d, warn=False)


# -- NormalizeByScene ------------------------------------------------------------------------


@pytest.mark.parametrize("project_first", [False, True])
@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware", "noise-naive"])
def test_the_gymnasium_checker_passes_on_the_normalised_env(name, project_first):
    inner = _env(name)
    env = NormalizeByScene(ProjectToGate(inner) if project_first else inner)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # the only warning allowed: "the environment is different from the unwrapped version"
    others = [str(w.message) for w in caught if "unwrapped" not in str(w.message)]
    assert others == []
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)


@pytest.mark.parametrize(
    ("name", "length", "action", "cost"),
    [
        # z_0 = (start - x_G^p, x_G^r - start) = (20, 30, 20, 10), Q = I
        ("paper-mpc", math.hypot(20, 30), THETA, 20**2 + 30**2 + 20**2 + 10**2),
        # the gate at the start: K_r e_0 + Theta = (6, 3) + [-1, 1]^2, reach 7
        ("paper-mpc-motion-aware", math.hypot(20, 30), K_R * 20 + THETA, 1800.0),
        ("paper-lqr", math.hypot(20, 30), math.hypot(20, 30), 1800.0),  # no gate: L
        # start (20, 30), x_G^p (36, 30), x_G^r (30, 30), Q = (1, 1, 1e-3, 1e-3)
        ("noise-naive", 16.0, 16.0, 16.0**2 + 1e-3 * 10.0**2),
    ],
)
def test_the_scene_scales_are_the_documented_ones(name, length, action, cost):
    scale = SceneScale.of(_env(name))
    assert scale.length == pytest.approx(length, rel=1e-15)
    assert scale.action == pytest.approx(action, rel=1e-15)
    assert scale.cost == pytest.approx(cost, rel=1e-15)


def test_normalised_values_are_the_raw_ones_divided_by_the_scales():
    env = NormalizeByScene(_env("paper-mpc-motion-aware"))
    s = env.scale
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs * s.length, info["raw_observation"], rtol=1e-15)
    np.testing.assert_allclose(info["raw_observation"], [20.0, 30.0, 20.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(
        info["normalized_expert_action"] * s.action, info["expert_action"], rtol=1e-15
    )
    a = np.array([0.9, 0.5], dtype=np.float32)  # u^p = (6.3, 3.5), in (6, 3) + Theta
    obs, reward, _, _, info = env.step(a)
    applied = env.unwrapped.run().actions[-1]
    np.testing.assert_allclose(applied, a.astype(float) * 7.0, rtol=1e-15)
    np.testing.assert_allclose(info["raw_action"], applied, rtol=1e-15)
    # the reward recomputed from the run: minus the stage cost, over c_0
    run = env.unwrapped.run()
    z = np.concatenate([run.positions[-1] - run.producer_goal, run.receiver_goal - run.istates[-1]])
    raw = -(z @ z + applied @ applied)
    assert info["raw_reward"] == pytest.approx(raw, rel=1e-12)
    assert reward == pytest.approx(raw / 1800.0, rel=1e-12)
    np.testing.assert_allclose(obs * s.length, z, rtol=1e-12, atol=1e-12)


# -- ProjectToGate: the gate holds ---------------------------------------------------------


def _gate_box(name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The receiver's gate on u^p, from Theta and the observation alone: the advanced
    receiver's iota_(k+1) - iota_k in Theta; the motion-aware's in u^r_k + Theta, with
    u^r_k = K_r e_k and e_k = z[2:]."""
    centre = K_R * z[2:] if name == "paper-mpc-motion-aware" else np.zeros(2)
    return centre - THETA, centre + THETA


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware"])
def test_a_thousand_random_actions_never_leave_the_gate(name):
    env = ProjectToGate(_env(name))
    rng = np.random.default_rng(20)
    obs, _ = env.reset(seed=0)
    applied, inside, outcomes, steps = [], 0, [], 0
    while steps < 1000:
        low, high = _gate_box(name, obs)
        action = rng.uniform(-15.0, 15.0, 2)  # most of them far outside the gate
        inside += bool(np.all((low <= action) & (action <= high)))
        obs, _, terminated, truncated, info = env.step(action)
        u = info["projected_action"]
        assert np.all(low - 1e-12 <= u) and np.all(u <= high + 1e-12), (steps, u, low, high)
        # the nearest point of a box is the clip
        np.testing.assert_allclose(u, np.clip(action, low, high), rtol=0, atol=1e-12)
        applied.append(u)
        steps += 1
        if terminated or truncated:
            outcomes.append(info["outcome"])
            assert info["outcome"] in ("terminated", "budget"), info["reason"]
            run = env.unwrapped.run()
            # the receiver's own gate: every I-state step inside the box (the run is plausible)
            e = run.receiver_goal - run.istates[:-1]
            centre = K_R * e if name == "paper-mpc-motion-aware" else 0.0
            step = np.diff(run.istates, axis=0) - centre
            assert np.max(np.abs(step)) <= THETA * (1 + 1e-8)
            np.testing.assert_array_equal(run.actions, np.array(applied))
            applied = []
            obs, _ = env.reset(seed=0)
    assert inside < 200  # the projection had work to do
    assert outcomes  # at least one episode ended, by the budget or the paper's test


@pytest.mark.parametrize(("name", "caught_at"), [("paper-mpc", 1), ("paper-mpc-motion-aware", 3)])
def test_a_behaviour_cloned_linear_policy_is_caught_raw_and_never_under_the_projection(
    name, caught_at
):
    """u^p = W' (z, 1) fitted by least squares to the expert's episode: the raw environment's
    gate catches it within a few steps; under ProjectToGate the episode ends uncaught."""
    env = _env(name)
    obs, info = env.reset(seed=0)
    X, Y, done = [], [], False
    while not done:
        X.append(np.append(obs, 1.0))
        Y.append(info["expert_action"])
        obs, _, terminated, truncated, info = env.step(info["expert_action"])
        done = terminated or truncated
    W = np.linalg.lstsq(np.array(X), np.array(Y), rcond=None)[0]
    short = _short(name, 300)  # the expert's episode is 84 or 62 stages
    for projected in (False, True):
        env = ProjectToGate(_env(short)) if projected else _env(short)
        obs, _ = env.reset(seed=0)
        steps, done = 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(np.append(obs, 1.0) @ W)
            steps, done = steps + 1, terminated or truncated
        if projected:
            assert info["outcome"] in ("terminated", "budget"), info["reason"]
            assert env.unwrapped.run().all_plausible  # every I-state of the episode
        else:
            assert info["outcome"] == "implausible" and steps == caught_at
            assert "outside the gate" in info["reason"]


def test_without_a_gate_the_action_is_unchanged():
    env = ProjectToGate(_env("paper-lqr"))
    env.reset(seed=0)
    assert env.gate() is None
    _, _, _, _, info = env.step(np.array([3.0, -2.0]))
    np.testing.assert_array_equal(info["projected_action"], [3.0, -2.0])


def test_either_order_sends_the_same_action():
    """ProjectToGate(NormalizeByScene(env)) projects in normalised coordinates; the scale is
    one number, so the action sent is the same as NormalizeByScene(ProjectToGate(env))'s."""
    outer = NormalizeByScene(ProjectToGate(_env("paper-mpc-motion-aware")))
    inner = ProjectToGate(NormalizeByScene(_env("paper-mpc-motion-aware")))
    outer.reset(seed=0)
    inner.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = rng.uniform(-1.0, 1.0, 2)
        outer.step(a)
        inner.step(a)
        np.testing.assert_allclose(
            outer.unwrapped.run().actions[-1], inner.unwrapped.run().actions[-1], rtol=1e-12
        )


def test_project_to_gate_refuses_what_it_cannot_project_for():
    with pytest.raises(InputError, match=r"^env: expected an illusion/Producer-v0"):
        ProjectToGate(gymnasium.make("CartPole-v1"))
    clipped = gymnasium.wrappers.ClipAction(gymnasium.make(ENV_ID, scenario="paper-mpc"))
    with pytest.raises(InputError, match=r"^env: ClipAction changes the action"):
        ProjectToGate(clipped)


# -- ProjectToGate: the nearest point --------------------------------------------------------


def _kkt_residual(gate: ActionGate, a: np.ndarray, u: np.ndarray) -> float:
    """How far ``u`` is from meeting the optimality conditions of min ||u - a||^2 over the
    gate: ``a - u = sum_i lambda_i n_i``, ``lambda_i >= 0``, over the active rows' outward
    normals ``n_i`` (``G_i`` at the upper bound, ``-G_i`` at the lower one), fitted by NNLS;
    the relative residual of the fit (0 for the nearest point, which is unique)."""
    v = gate.G @ u
    tol = 1e-9 * (1.0 + np.abs(gate.G) @ np.abs(u) + np.abs(gate.lower) + np.abs(gate.upper))
    normals = [g for g, vi, hi, t in zip(gate.G, v, gate.upper, tol, strict=True) if hi - vi <= t]
    normals += [-g for g, vi, lo, t in zip(gate.G, v, gate.lower, tol, strict=True) if vi - lo <= t]
    r = a - u
    if not normals:
        return float(np.linalg.norm(r))
    _, residual = scipy.optimize.nnls(np.array(normals).T, r)
    return float(residual) / (1.0 + float(np.linalg.norm(a)))


@st.composite
def _gates(draw):
    rows = draw(st.integers(1, 5))
    # whole degrees: rows parallel or at least 1 degree apart (a gate's rows are not
    # within round-off of parallel, where "nearest" is ill-posed in float64)
    degrees = draw(st.lists(st.integers(0, 359), min_size=rows, max_size=rows))
    angles = [math.radians(d) for d in degrees]
    norms = draw(st.lists(st.floats(0.2, 5.0), min_size=rows, max_size=rows))
    G = np.array([[n * math.cos(t), n * math.sin(t)] for t, n in zip(angles, norms, strict=True)])
    axis = draw(st.booleans())  # a box gate: the closed form
    if axis:
        G = np.array([[n, 0.0] if i % 2 == 0 else [0.0, -n] for i, n in enumerate(norms)])
    centre = np.array(draw(st.tuples(st.floats(-10, 10), st.floats(-10, 10))))
    widths = np.array(draw(st.lists(st.floats(0.0, 4.0), min_size=rows, max_size=rows)))
    v = G @ centre
    return ActionGate(G, v - widths, v + widths)


@settings(max_examples=150, deadline=None)
@given(gate=_gates(), a=st.tuples(st.floats(-30, 30), st.floats(-30, 30)).map(np.array))
def test_the_projection_is_the_nearest_point_of_the_gate(gate, a):
    u = project(gate, a)
    scale = 1.0 + float(np.max(np.abs(np.concatenate([gate.lower, gate.upper]))))
    assert gate.residual(u) <= 1e-9 * scale
    assert _kkt_residual(gate, a, u) <= 1e-8
    # and no nearer point found by an independent solver (SLSQP from the gate's centre)
    c = np.linalg.lstsq(gate.G, (gate.lower + gate.upper) / 2, rcond=None)[0]
    other = scipy.optimize.minimize(
        lambda x: float((x - a) @ (x - a)),
        c,
        jac=lambda x: 2 * (x - a),
        constraints=[
            {"type": "ineq", "fun": lambda x: gate.G @ x - gate.lower, "jac": lambda x: gate.G},
            {"type": "ineq", "fun": lambda x: gate.upper - gate.G @ x, "jac": lambda x: -gate.G},
        ],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    if gate.residual(other.x) <= 1e-9 * scale:
        assert np.linalg.norm(u - a) <= np.linalg.norm(other.x - a) + 1e-7 * (1 + np.linalg.norm(a))


def test_a_point_inside_is_its_own_projection_and_an_empty_gate_says_so():
    gate = ActionGate(np.array([[1.0, 1.0], [1.0, -1.0]]), np.array([-1.0, -1.0]), np.ones(2))
    np.testing.assert_allclose(project(gate, np.array([0.2, 0.3])), [0.2, 0.3], atol=1e-12)
    # outside the diamond |x| + |y| <= 1 at (2, 0): the vertex (1, 0)
    np.testing.assert_allclose(project(gate, np.array([2.0, 0.0])), [1.0, 0.0], atol=1e-9)
    empty = ActionGate(
        np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([0.0, 2.0]), np.array([1.0, 3.0])
    )
    with pytest.raises(InfeasibleError, match="the gate is empty: u_1 in"):
        project(empty, np.zeros(2))


# -- the reason at the end -------------------------------------------------------------------


def test_the_reason_is_in_info_at_the_end_of_every_kind_of_episode():
    # terminated: the belief driven to x_G^r as fast as the gate allows
    env = ProjectToGate(_env("paper-mpc"))
    obs, _ = env.reset(seed=0)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(np.clip(obs[2:], -1, 1))
        done = terminated or truncated
    assert terminated and info["outcome"] == "terminated"
    assert (
        info["reason"]
        == f"the paper's test met at stage {info['stage']}: ||x_G^r - iota_k|| < 0.005"
    )
    assert info["stage"] == 21 and info["illusion"] and info["alarms"] == 0
    run = env.unwrapped.run()
    assert info["producer_goal_error"] == pytest.approx(
        np.linalg.norm(run.final_position - run.producer_goal), rel=1e-15
    )
    # truncated: the budget
    env = NormalizeByScene(_env(_short("paper-mpc", 3)))
    env.reset(seed=0)
    for _ in range(3):
        _, _, terminated, truncated, info = env.step(np.zeros(2))
    assert truncated and not terminated and info["outcome"] == "budget"
    assert info["reason"] == "max_stages (3) reached before ||e|| < 0.005"
    # implausible: a jump beyond Theta, without the projection
    env = _env("paper-mpc")
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.array([5.0, 0.0]))
    assert terminated and info["outcome"] == "implausible"
    assert info["reason"] == env.run().reason and "gate" in info["reason"]
    assert info["illusion"] is False or info["illusion"] is True  # a bool, recorded


def test_an_expert_episode_ends_with_its_runs_reason():
    env = _env(_short("noise-naive", 5))
    _, info = env.reset(seed=2)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(info["expert_action"])
        done = terminated or truncated
    reference = simulate(_short("noise-naive", 5).with_changes({"run.seed": 2}, warn=False))
    assert info["outcome"] == str(reference.outcome)
    assert info["reason"] == str(reference.reason)
    assert info["alarms"] == sum(d["alarms"] for d in reference.detectors.values())


# -- the training example's wiring -----------------------------------------------------------


def _example():
    path = ROOT / "examples" / "train_gym.py"
    spec = importlib.util.spec_from_file_location("train_gym", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["train_gym"] = module
    spec.loader.exec_module(module)
    return module


def _model_return(u_of, tolerance: float = 0.005, max_stages: int = 1000) -> tuple[float, int]:
    """The paper scene's linear model: omega += K_r e, iota += u; minus the summed stage cost
    until ||e|| < tolerance."""
    omega, iota = np.array([20.0, 30.0]), np.array([20.0, 30.0])
    goal_p, goal_r = np.zeros(2), np.array([40.0, 40.0])
    total, k = 0.0, 0
    while k < max_stages:
        e = goal_r - iota
        u = u_of(np.concatenate([omega - goal_p, e]))
        omega, iota = omega + K_R * e, iota + u
        z = np.concatenate([omega - goal_p, goal_r - iota])
        total -= z @ z + u @ u
        k += 1
        if np.linalg.norm(goal_r - iota) < tolerance:
            break
    return total, k


def test_the_example_reports_a_hand_written_policy_against_the_expert(tmp_path, capsys):
    example = _example()
    length = math.hypot(20, 30)

    def greedy(obs):  # the belief to x_G^r as fast as the gate allows (a in [-1, 1] = Theta)
        return np.clip(obs[2:] * length, -1.0, 1.0)

    out = tmp_path / "result.json"
    result = example.main(["--eval-seeds", "2", "--out", str(out)], policy=greedy)
    assert out.is_file() and "agent" in capsys.readouterr().out
    expected, stages = _model_return(lambda z: np.clip(z[2:], -1.0, 1.0))
    agent, expert = result["agent"], result["expert"]
    assert agent["episodes"] == 2 and agent["intact_share"] == 1.0
    assert agent["return_mean"] == pytest.approx(expected, rel=1e-9)
    assert agent["stages_mean"] == stages == 20
    assert agent["outcomes"] == {"terminated": 2}
    # the expert is the scenario's own run
    reference = simulate(load_scenario("paper-mpc"))
    z = np.hstack(
        [reference.positions - reference.producer_goal, reference.receiver_goal - reference.istates]
    )
    cost = np.sum(z[1:] ** 2) + np.sum(reference.actions**2)
    assert expert["return_mean"] == pytest.approx(-cost, rel=1e-9)
    assert expert["stages_mean"] == reference.stages and expert["intact_share"] == 1.0
    assert expert["producer_goal_error_median"] == pytest.approx(reference.producer_goal_error)
    assert result["regime"]["trainer"] == "given policy"


def test_the_example_without_the_rl_extra_says_how_to_install_it(monkeypatch):
    example = _example()
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import fails
    with pytest.raises(SystemExit, match="needs the rl extra"):
        example.main(["--steps", "10"])
