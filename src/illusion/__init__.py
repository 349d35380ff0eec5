"""illusion: sensor-induced illusions on robotic agents (Medici, LaValle, Sakcak).

The loop of the paper, one package per role (the README's "Architecture")::

    world/ (the truth: towers, law, omega) --y = h-bar^r(omega)--> receivers/ (sensor model,
        ^                                                           ITF -> I-state, gate)
        |  omega^t_{k+1} (eq. Istate_to_intensity)                      | u^r = pi^r(iota)
    producers/ (observation, estimate, policy; solvers/) <--observation--+

``simulate`` (:mod:`illusion.loop`) runs it and hands each stage's record to detectors and
observers; ``load_scenario`` reads a TOML scenario (:mod:`illusion.config`); the parts are
declared in one registry (:mod:`illusion.registry`); ``plausibility`` holds the paper's
definitions on the I-state family (:mod:`illusion.istate`). Figures, reports, the CLI and the
sweeps are layers above (``illusion.viz``, ``illusion.cli``, ``illusion.sweeps``) and are not
imported here.
"""

from illusion import registry
from illusion.config.build import build_detectors, build_world
from illusion.config.scenario import Scenario, load_scenario, scenario_from_dict, shipped_scenarios
from illusion.errors import (
    IllusionError,
    InfeasibleError,
    InputError,
    NumericalError,
    ScenarioError,
    ScenarioWarning,
    UsageError,
)
from illusion.istate import Empty, Gaussian, IState, Point, Region
from illusion.loop import Detector, Observer, StageRecord, build_producer, build_receiver, simulate
from illusion.plausibility import corresponds, in_reality, is_illusion, is_plausible
from illusion.producers import paper as _paper_producers  # registers "lqr" and "mpc"
from illusion.producers.lqr import LQRPolicy, solve_dare
from illusion.producers.model import StageConstraint, check_controllable, producer_model
from illusion.producers.observation import Observation, ObservationModel, Omniscient
from illusion.producers.producer import Producer
from illusion.receivers import (
    AdvancedReceiver,
    BoxGate,
    Gate,
    GateForm,
    IntersectionGate,
    MotionAwareReceiver,
    NoGate,
    Receiver,
)
from illusion.registry import register
from illusion.run import OUTCOMES, Outcome, Run
from illusion.world.laws import CALIBRATED, CalibratedLaw, SignalLaw
from illusion.world.sensing import CalibratedSensor, Fix, received_intensity
from illusion.world.universe import Universe

del _paper_producers

__version__ = "0.1.0"

__all__ = [
    "CALIBRATED",
    "OUTCOMES",
    "AdvancedReceiver",
    "BoxGate",
    "CalibratedLaw",
    "CalibratedSensor",
    "Detector",
    "Empty",
    "Fix",
    "Gate",
    "GateForm",
    "Gaussian",
    "IState",
    "IllusionError",
    "InfeasibleError",
    "InputError",
    "IntersectionGate",
    "LQRPolicy",
    "MotionAwareReceiver",
    "NoGate",
    "NumericalError",
    "Observation",
    "ObservationModel",
    "Observer",
    "Omniscient",
    "Outcome",
    "Point",
    "Producer",
    "Receiver",
    "Region",
    "Run",
    "Scenario",
    "ScenarioError",
    "ScenarioWarning",
    "SignalLaw",
    "StageConstraint",
    "StageRecord",
    "Universe",
    "UsageError",
    "build_detectors",
    "build_producer",
    "build_receiver",
    "build_world",
    "check_controllable",
    "corresponds",
    "in_reality",
    "is_illusion",
    "is_plausible",
    "load_scenario",
    "producer_model",
    "received_intensity",
    "register",
    "registry",
    "scenario_from_dict",
    "shipped_scenarios",
    "simulate",
    "solve_dare",
]
