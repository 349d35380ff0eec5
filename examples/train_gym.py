"""Train a producer in ``illusion/Producer-v0`` with Stable-Baselines3 and compare it with the
scenario's own producer (the expert).

    make example-rl                     # installs the ``rl`` extra into .venv, then runs this
    python examples/train_gym.py --scenario paper-mpc --steps 300000 --seed 0

The agent acts in ``NormalizeByScene(ProjectToGate(env))`` (:mod:`illusion.gym_wrappers`):
observations, actions and rewards divided by the scene's scales, every action projected onto
the receiver's gate. Training episodes are cut at ``--train-stages`` actions (a
``TimeLimit``: an untrained producer's episode otherwise runs the scenario's whole budget
with a cost that grows every stage); evaluation episodes are the scenario's own.

What it reports, for the trained policy and the expert on the same seeds (``--eval-seeds``):
the return (minus the summed stage cost of eq. (cost_func), in the scene's units), the
outcomes, the share of episodes that end with the illusion intact (not caught: the episode
ended by the paper's test or the budget, the final pair an illusion, no alarm), and the
producer's goal error ``||omega^r - x_G^p||`` at the end. ``--out`` writes them as JSON.

The pieces are functions so that they can be driven without an RL library:
:func:`evaluate` takes any policy ``normalised observation -> normalised action``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from illusion.gym import ENV_ID, NormalizeByScene, ProjectToGate

#: A policy on the wrapped environment: ``(4,)`` normalised observation -> ``(2,)`` action.
Policy = Callable[[np.ndarray], np.ndarray]

#: The outcomes in which the receiver has not caught the producer.
UNCAUGHT = ("terminated", "budget")


def make_env(scenario: str = "paper-mpc", max_stages: int | None = None) -> gymnasium.Env:
    """``NormalizeByScene(ProjectToGate(illusion/Producer-v0))``, cut at ``max_stages``
    actions when given (a ``TimeLimit``)."""
    env = gymnasium.make(ENV_ID, scenario=scenario)
    if max_stages is not None:
        env = gymnasium.wrappers.TimeLimit(env, max_episode_steps=max_stages)
    return NormalizeByScene(ProjectToGate(env))


@dataclass(frozen=True)
class Episode:
    """One evaluation episode.

    Attributes
    ----------
    seed : int
        ``reset(seed=...)``, the run's ``[run] seed``.
    ret : float
        The raw return, ``-sum_k (z_(k+1)' Q z_(k+1) + u_k' R u_k)`` (minus the penalty of an
        early end).
    stages : int
        Actions applied.
    outcome, reason : str
        ``info["outcome"]`` and ``info["reason"]`` at the end.
    intact : bool
        Not caught: outcome terminated or budget, the final pair an illusion, no alarm.
    producer_goal_error : float
        ``||omega^r - x_G^p||`` at the end, metres.
    """

    seed: int
    ret: float
    stages: int
    outcome: str
    reason: str
    intact: bool
    producer_goal_error: float


def _episode(env: gymnasium.Env, seed: int, choose: Callable[[Any, dict], Any], raw: bool):
    obs, info = env.reset(seed=seed)
    ret, stages, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(choose(obs, info))
        ret += float(info["raw_reward"]) if not raw else float(reward)
        stages += 1
        done = terminated or truncated
    intact = info["outcome"] in UNCAUGHT and info["illusion"] and info["alarms"] == 0
    return Episode(
        seed=int(seed),
        ret=ret,
        stages=stages,
        outcome=str(info["outcome"]),
        reason=str(info["reason"]),
        intact=bool(intact),
        producer_goal_error=float(info["producer_goal_error"]),
    )


def evaluate(policy: Policy, scenario: str, seeds: Sequence[int]) -> list[Episode]:
    """``policy`` on the wrapped environment (:func:`make_env`, the scenario's own budget),
    one episode per seed."""
    env = make_env(scenario)
    return [_episode(env, s, lambda obs, info: policy(obs), raw=False) for s in seeds]


def expert(scenario: str, seeds: Sequence[int]) -> list[Episode]:
    """The scenario's own producer (``info["expert_action"]``) on the raw environment, one
    episode per seed: the scenario's run."""
    env = gymnasium.make(ENV_ID, scenario=scenario)
    return [_episode(env, s, lambda obs, info: info["expert_action"], raw=True) for s in seeds]


def summary(episodes: Sequence[Episode]) -> dict[str, Any]:
    """Mean and range of the return, the share intact, the outcomes, the goal error."""
    returns = np.array([e.ret for e in episodes])
    outcomes: dict[str, int] = {}
    for e in episodes:
        outcomes[e.outcome] = outcomes.get(e.outcome, 0) + 1
    return {
        "episodes": len(episodes),
        "return_mean": float(returns.mean()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "intact_share": float(np.mean([e.intact for e in episodes])),
        "outcomes": outcomes,
        "stages_mean": float(np.mean([e.stages for e in episodes])),
        "producer_goal_error_median": float(np.median([e.producer_goal_error for e in episodes])),
    }


def report(
    policy: Policy, scenario: str, seeds: Sequence[int], regime: dict[str, Any]
) -> dict[str, Any]:
    """The policy against the expert on the same seeds, with the training regime."""
    ours, theirs = evaluate(policy, scenario, seeds), expert(scenario, seeds)
    return {
        "scenario": scenario,
        "eval_seeds": list(map(int, seeds)),
        "regime": regime,
        "agent": summary(ours),
        "expert": summary(theirs),
        "agent_episodes": [asdict(e) for e in ours],
        "expert_episodes": [asdict(e) for e in theirs],
    }


def train(scenario: str, steps: int, seed: int, train_stages: int) -> Policy:
    """PPO (Stable-Baselines3) for ``steps`` environment steps on :func:`make_env` cut at
    ``train_stages``; the deterministic policy.

    The actor is linear (``net_arch = dict(pi=[], vf=[64, 64])``: the expert of a linear
    model with a quadratic cost is a saturated linear feedback), the critic a small MLP;
    every other hyper-parameter is Stable-Baselines3's default; one torch thread. Progress is
    printed every tenth of the steps.

    Raises
    ------
    SystemExit
        Stable-Baselines3 is not installed (the ``rl`` extra).
    """
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        raise SystemExit(
            "error: this example needs the rl extra (Stable-Baselines3): "
            "make example-rl, or pip install -e '.[rl]'"
        ) from None

    class Progress(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.start, self.next = time.perf_counter(), steps // 10

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self.next += steps // 10
                print(
                    f"  trained {self.num_timesteps:,}/{steps:,} steps "
                    f"({time.perf_counter() - self.start:.0f} s)",
                    flush=True,
                )
            return True

    torch.set_num_threads(1)  # small networks: one thread is faster, and repeatable
    model = PPO(
        "MlpPolicy",
        make_env(scenario, train_stages),
        seed=seed,
        verbose=0,
        policy_kwargs={"net_arch": {"pi": [], "vf": [64, 64]}},
    )
    print(f"training PPO on {scenario} for {steps:,} steps (seed {seed})", flush=True)
    model.learn(total_timesteps=steps, callback=Progress())

    def policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    return policy


def _table(result: dict[str, Any]) -> str:
    lines = [
        f"{'':8} {'return (mean)':>15} {'intact':>7} {'stages':>7} {'goal error':>11}  outcomes"
    ]
    for who in ("agent", "expert"):
        s = result[who]
        outcomes = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items())
        lines.append(
            f"{who:8} {s['return_mean']:>15,.1f} {s['intact_share']:>7.0%} "
            f"{s['stages_mean']:>7.1f} {s['producer_goal_error_median']:>10.3f}m  {outcomes}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None, policy: Policy | None = None) -> dict[str, Any]:
    """Train (or take ``policy``), evaluate against the expert, print the table, write
    ``--out``; the result as a dict."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-mpc")
    parser.add_argument("--steps", type=int, default=300_000, help="training steps")
    parser.add_argument("--seed", type=int, default=0, help="the learner's seed")
    parser.add_argument("--train-stages", type=int, default=200, help="training episodes' cut")
    parser.add_argument("--eval-seeds", type=int, default=10, help="evaluation seeds 0..N-1")
    parser.add_argument("--out", type=Path, default=Path("out/example-rl/result.json"))
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if policy is None:
        policy = train(args.scenario, args.steps, args.seed, args.train_stages)
        trainer = "stable-baselines3 PPO"
    else:
        trainer = "given policy"
    trained = time.perf_counter() - start
    regime = {
        "trainer": trainer,
        "steps": args.steps if trainer != "given policy" else 0,
        "seed": args.seed,
        "train_stages": args.train_stages,
        "train_seconds": round(trained, 1),
    }
    result = report(policy, args.scenario, range(args.eval_seeds), regime)
    print(
        f"{args.scenario}: {trainer}, {regime['steps']} steps, seed {args.seed}, "
        f"{trained:.0f} s; {args.eval_seeds} evaluation seeds"
    )
    print(_table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
