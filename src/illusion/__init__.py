"""illusion: sensor-induced illusions on robotic agents (Medici, LaValle, Sakcak).

The loop of the paper, one module per role::

    Universe (universe.py) --h-bar^r--> Receiver ITF (receivers.py, sensing.py)
        ^                                   | pi^r
        |  omega^t via eq. Istate_to_intensity v
    Producer (producers/) <--omega-- UTF: omega^r += u^r

``simulate`` runs it; ``load_scenario`` reads a TOML scenario; ``plausibility`` holds the
definitions checked on every stage.
"""

from illusion.config.scenario import Scenario, load_scenario, scenario_from_dict, shipped_scenarios
from illusion.errors import (
    IllusionError,
    InfeasibleError,
    NumericalError,
    ScenarioError,
    ScenarioWarning,
)
from illusion.loop import build_producer, build_receiver, simulate
from illusion.plausibility import corresponds, in_reality, is_illusion, is_plausible
from illusion.producers.lqr import LQRPolicy, solve_dare
from illusion.producers.model import StageConstraint, check_controllable, producer_model
from illusion.producers.producer import Producer
from illusion.receivers import AdvancedReceiver, MotionAwareReceiver, Receiver
from illusion.run import OUTCOMES, Run
from illusion.world.sensing import CalibratedSensor, Fix, received_intensity
from illusion.world.universe import Universe

__version__ = "0.1.0"

__all__ = [
    "OUTCOMES",
    "AdvancedReceiver",
    "CalibratedSensor",
    "Fix",
    "IllusionError",
    "InfeasibleError",
    "LQRPolicy",
    "MotionAwareReceiver",
    "NumericalError",
    "Producer",
    "Receiver",
    "Run",
    "Scenario",
    "ScenarioError",
    "ScenarioWarning",
    "StageConstraint",
    "Universe",
    "build_producer",
    "build_receiver",
    "check_controllable",
    "corresponds",
    "in_reality",
    "is_illusion",
    "is_plausible",
    "load_scenario",
    "producer_model",
    "received_intensity",
    "scenario_from_dict",
    "shipped_scenarios",
    "simulate",
    "solve_dare",
]
