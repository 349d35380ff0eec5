"""The closed loop: universe -> sensor map -> receiver ITF -> receiver policy -> UTF.

Each part does only what it can (the loop of Fig. int-ext):

1. the universe's sensor map ``h-bar^r`` gives what the receiver measures at its true position
   from the *actual* intensities (eq. extr_sensor_map);
2. the receiver computes its own I-state with its own ITF; if it is empty the run ends;
3. if ``||x_G^r - iota_k|| < tolerance`` the run has terminated (the paper's predicate);
4. the receiver moves by its policy (eq. receiver_policy); the omniscient producer observes the
   universe and sets the intensities of the next stage (Algorithm 1 / ``pi^p = -K_p w'``);
5. the universe advances (eq. UTF).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from illusion.errors import InfeasibleError
from illusion.producers.lqr import LQRPolicy
from illusion.producers.model import producer_model
from illusion.producers.producer import Producer
from illusion.receivers import RECEIVER_MODELS, Receiver
from illusion.run import Run
from illusion.scenario import Scenario
from illusion.sensing import CalibratedSensor
from illusion.universe import Universe


def build_receiver(scenario: Scenario) -> Receiver:
    """The receiver agent the scenario describes (its model, sensor, gain and goal)."""
    rx = scenario.receiver
    sensor = CalibratedSensor(
        np.array(scenario.towers.positions), np.array(scenario.towers.calibration)
    )
    cls = RECEIVER_MODELS[rx.model]
    kwargs = {} if rx.model == "simple" else {"disturbance": np.array(rx.disturbance)}
    return cls(sensor=sensor, gain=rx.gain, goal=np.array(rx.goal), **kwargs)


def build_producer(scenario: Scenario, receiver: Receiver) -> Producer:
    """The omniscient producer: LQR, or MPC with the constraints the receiver's ITF implies."""
    px = scenario.producer
    A, B = producer_model(receiver.gain)
    if px.policy == "lqr":
        policy = LQRPolicy(A, B, px.Q, px.R)
    else:
        from illusion.producers.mpc import make_mpc_policy

        policy = make_mpc_policy(
            A, B, px.Q, px.R, px.horizon, receiver.stage_constraint(), px.solver
        )
    return Producer(receiver, policy, np.array(px.goal))


def simulate(
    scenario: Scenario,
    *,
    receiver: Receiver | None = None,
    producer: Producer | None = None,
    on_stage: Callable[[int], None] | None = None,
) -> Run:
    """Run the closed loop of a scenario until termination, an empty I-state or the budget.

    Parameters
    ----------
    scenario : Scenario
    receiver, producer : optional
        Replace the parts the scenario describes (to study other receivers or producers).
    on_stage : callable, optional
        Called with the stage index after each stage (for progress bars).

    Returns
    -------
    Run
    """
    receiver = receiver if receiver is not None else build_receiver(scenario)
    producer = producer if producer is not None else build_producer(scenario, receiver)
    start = np.array(scenario.receiver.start, dtype=float)
    # omega^r_1 = iota^r_1: at stage 1 the towers transmit their calibrated intensities.
    universe = Universe(receiver.sensor.towers, start, receiver.sensor.calibration.copy())
    tolerance, max_stages = scenario.run.tolerance, scenario.run.max_stages

    positions, istates, actions, intensities = [], [], [], []
    istate_prev = u_r_prev = None
    terminated, reason = False, None
    k = 1
    while True:
        y = universe.sensor_map()
        istate = receiver.itf(istate_prev, u_r_prev, y)
        positions.append(universe.position)
        intensities.append(universe.intensity)
        istates.append(np.full(2, np.nan) if istate is None else istate)
        if istate is None:
            why = receiver.why_empty(istate_prev, u_r_prev, y)
            reason = f"the receiver's I-state became empty (implausible) at stage {k}: {why}"
            break
        if np.linalg.norm(receiver.goal - istate) < tolerance:
            terminated = True
            break
        if len(actions) >= max_stages:
            reason = f"max_stages ({max_stages}) reached before ||e|| < {tolerance:g}"
            break
        u_r = receiver.policy(istate)
        try:
            u_p, intensity_next = producer.act(universe.position, universe.intensity)
        except InfeasibleError as exc:
            reason = f"the producer's problem is infeasible at stage {k}: {exc}"
            break
        actions.append(u_p)
        universe.transition(u_r, intensity_next - universe.intensity)
        istate_prev, u_r_prev = istate, u_r
        if on_stage is not None:
            on_stage(k)
        k += 1

    gain = getattr(producer.policy, "gain", None)
    return Run(
        name=scenario.name,
        scenario=scenario.to_dict(),
        positions=np.array(positions),
        istates=np.array(istates),
        actions=np.array(actions).reshape(-1, 2),
        intensities=np.array(intensities),
        terminated=terminated,
        reason=reason,
        receiver_goal=receiver.goal,
        producer_goal=producer.goal,
        gain=None if gain is None else np.array(gain),
    )
