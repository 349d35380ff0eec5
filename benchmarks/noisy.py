"""The noisy closed loop: a 20,000-stage run of a Kalman receiver under log-normal shadowing.

Timed against the same loop written the obvious way (numpy, one stage after another: the
world's reading with its noise, the filter's prediction and update, the receiver's policy, the
robot's noisy step), measured in the same run; the ratio is that loop's time over ours.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from illusion.config.build import seed_streams
from illusion.config.scenario import Scenario, scenario_from_dict
from illusion.loop import simulate

#: The honest scene: the paper's towers and receiver, a Kalman filter matched to the world's
#: 1 dB shadowing and 0.05 m motion noise; the tolerance is so small that it never terminates.
SCENE: dict[str, Any] = {
    "name": "bench-noisy",
    "towers": {"positions": [[-5.0, -5.0], [50.0, 10.0], [20.0, 60.0]]},
    "world": {"noise": {"kind": "log-normal", "sigma_db": 1.0}, "motion_noise": 0.05},
    "receiver": {
        "model": "kalman",
        "gain": 0.3,
        "goal": [40.0, 40.0],
        "start": [20.0, 30.0],
        "process_noise": 0.05,
    },
    "producer": {"policy": "none"},
    "detectors": [{"kind": "chi-square", "false_alarm": 0.01}],
    "run": {"tolerance": 1e-9, "seed": 0},
}


def scenario(stages: int) -> Scenario:
    data = {**SCENE, "run": {**SCENE["run"], "max_stages": stages}}
    return scenario_from_dict(data, warn=False)


def obvious_loop(stages: int, seed: int = 0) -> np.ndarray:
    """The same run written plainly; returns the true positions, ``(stages, 2)`` array."""
    rx = SCENE["receiver"]
    towers = np.array(SCENE["towers"]["positions"])
    sigma, q = 1.0, rx["process_noise"]
    gain, goal = rx["gain"], np.array(rx["goal"])
    streams = seed_streams(seed)
    noise, motion = streams["world"], streams["motion"]
    omega = np.array(rx["start"], dtype=float)
    x, P = None, None
    out = np.empty((stages, 2))
    db = 10.0 / math.log(10.0)
    for k in range(stages):
        d2 = ((towers - omega) ** 2).sum(axis=1)
        y = 10.0 * np.log10(1.0 / (1.0 + d2)) + sigma * noise.standard_normal(3)
        if x is None:  # start where it is (the package starts from the ML fix)
            x, P = omega.copy(), np.eye(2)
        else:
            P = P + q * q * np.eye(2)
        diff = x - towers
        d2x = (diff**2).sum(axis=1)
        H = (-2.0 * db / (1.0 + d2x))[:, None] * diff
        S = H @ P @ H.T + sigma**2 * np.eye(3)
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (y - 10.0 * np.log10(1.0 / (1.0 + d2x)))
        P = (np.eye(2) - K @ H) @ P
        out[k] = omega
        u = gain * (goal - x)
        omega = omega + u + 0.05 * motion.standard_normal(2)
        x = x + u
    return out


def noisy_loop(stages: int, repeats: int) -> dict[str, Any]:
    """Median wall time of ours (``simulate``, with a chi-square detector) and of the obvious
    loop over ``repeats`` interleaved runs of ``stages`` stages each."""
    sc = scenario(stages)
    ours, plain = [], []
    run = simulate(sc)
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = simulate(sc)
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        obvious_loop(stages)
        plain.append(time.perf_counter() - t0)
    o, p = float(np.median(ours)), float(np.median(plain))
    return {
        "stages": run.stages,
        "outcome": str(run.outcome),
        "ours_s": round(o, 3),
        "ours_us_per_stage": round(1e6 * o / max(run.stages, 1), 1),
        "obvious_loop_s": round(p, 3),
        "ratio": round(p / o, 3),
        "alarm_rate": round(run.detectors["chi-square"]["alarms"] / max(run.stages, 1), 5),
    }
