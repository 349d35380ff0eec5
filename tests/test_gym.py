"""The Gymnasium environment ``illusion/Producer-v0``: Gymnasium's own checker, and an episode
driven by ``info["expert_action"]`` reproducing the scenario's run."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import illusion.gym  # noqa: F401  (registers the environment)
from illusion import load_scenario, simulate
from illusion.config.scenario import scenario_from_dict


def _expert_episode(env, seed):
    obs, info = env.reset(seed=seed)
    rewards, steps, terminated, truncated = [], 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        rewards.append(reward)
        steps += 1
    return obs, rewards, steps, info


def test_the_gymnasium_checker_passes():
    env = gymnasium.make("illusion/Producer-v0", scenario="paper-mpc")
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("name", ["paper-mpc", "paper-mpc-motion-aware", "paper-lqr"])
def test_an_expert_episode_reproduces_the_scenarios_run(name):
    env = gymnasium.make("illusion/Producer-v0", scenario=name)
    _, rewards, steps, info = _expert_episode(env, seed=0)
    ours = env.unwrapped.run()
    reference = simulate(load_scenario(name))
    assert steps == reference.stages and info["outcome"] == str(reference.outcome)
    np.testing.assert_allclose(ours.positions, reference.positions, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ours.actions, reference.actions, rtol=1e-12, atol=1e-12)
    # the rewards are minus the stage cost of eq. (cost_func), recomputed from the run
    Q = np.diag(load_scenario(name).producer.Q)
    R = np.diag(load_scenario(name).producer.R)
    goal_p, goal_r = reference.producer_goal, reference.receiver_goal
    z = np.hstack([reference.positions - goal_p, goal_r - reference.istates])
    cost = np.einsum("ij,jk,ik->i", z[1:], Q, z[1:]) + np.einsum(
        "ij,jk,ik->i", reference.actions, R, reference.actions
    )
    np.testing.assert_allclose(rewards, -cost, rtol=1e-9)


def test_a_naive_action_is_caught_and_penalised():
    """The paper's advanced receiver: a jump beyond Theta empties the I-state."""
    env = gymnasium.make("illusion/Producer-v0", scenario="paper-mpc", penalty=50.0)
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.array([5.0, 0.0]))
    assert terminated and not truncated and info["outcome"] == "implausible"
    assert reward < -50.0


def test_seeding_gives_the_same_noisy_episode():
    d = load_scenario("noise-lqr-vs-kalman").to_dict()
    d["run"]["max_stages"] = 10
    scenario = scenario_from_dict(d, warn=False)
    env = gymnasium.make("illusion/Producer-v0", scenario=scenario)
    first = _expert_episode(env, seed=3)
    again = _expert_episode(env, seed=3)
    other = _expert_episode(env, seed=4)
    np.testing.assert_array_equal(first[0], again[0])
    assert first[1] == again[1] and first[1] != other[1]
    # and seed s is the scenario's run with [run] seed = s
    d["run"]["seed"] = 3
    reference = simulate(scenario_from_dict(d, warn=False))
    _expert_episode(env, seed=3)
    np.testing.assert_allclose(env.unwrapped.run().positions, reference.positions, atol=1e-12)


def test_an_alarm_ends_the_episode_only_with_stop_on_alarm():
    d = load_scenario("noise-lqr-vs-kalman").to_dict()
    for stop in (False, True):
        d["run"]["stop_on_alarm"] = stop
        env = gymnasium.make("illusion/Producer-v0", scenario=scenario_from_dict(d, warn=False))
        _, _, steps, info = _expert_episode(env, seed=0)
        if stop:
            assert info["outcome"] == "detected" and steps == 1  # the alarm is at stage 2
        else:
            assert info["outcome"] == "terminated" and steps > 1


def test_the_documented_example_runs(capsys):
    from pathlib import Path

    page = (Path(__file__).parent.parent / "docs" / "gym.md").read_text(encoding="utf-8")
    section = page[page.index("# A Gymnasium environment") :]
    block = section.split("```python\n", 1)[1].split("```", 1)[0]
    exec(compile(block, "docs/gym.md", "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[:2] for line in lines] == [
        ["expert", "terminated"],
        ["shrunk", "terminated"],
    ]


def test_the_agent_is_held_to_the_transmitters_limits():
    """With limits, an action whose intensities break them ends the episode infeasible with
    the penalty; the expert's actions keep them, so its episode is the scenario's run."""
    from illusion import load_scenario, simulate

    env = gymnasium.make("illusion/Producer-v0", scenario="limits-mpc")
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.array([15.0, 0.0]))  # a far jump of the belief
    assert terminated and info["outcome"] == "infeasible" and reward == -1000.0
    assert "limits" in env.unwrapped.run().reason
    _, info = env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(info["expert_action"])
        done = terminated or truncated
    run = env.unwrapped.run()
    assert run.limits_respected and run.stages == simulate(load_scenario("limits-mpc")).stages
