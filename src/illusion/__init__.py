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

The names below load their module on first use (PEP 562): ``import illusion`` is light
(no NumPy, SciPy or pydantic until a part is used), so the command line starts at once and a
Ctrl-C during start-up is handled like any other.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    "AdvancedReceiver": "illusion.receivers",
    "BoxGate": "illusion.receivers",
    "CALIBRATED": "illusion.world.laws",
    "CalibratedLaw": "illusion.world.laws",
    "CalibratedSensor": "illusion.world.sensing",
    "Detector": "illusion.loop",
    "EMPTY": "illusion.istate",
    "Empty": "illusion.istate",
    "Fix": "illusion.world.sensing",
    "Gate": "illusion.receivers",
    "GateForm": "illusion.receivers",
    "Gaussian": "illusion.istate",
    "IState": "illusion.istate",
    "IllusionError": "illusion.errors",
    "InfeasibleError": "illusion.errors",
    "InputError": "illusion.errors",
    "IntersectionGate": "illusion.receivers",
    "LQRPolicy": "illusion.producers.lqr",
    "MotionAwareReceiver": "illusion.receivers",
    "NoGate": "illusion.receivers",
    "NumericalError": "illusion.errors",
    "OUTCOMES": "illusion.run",
    "Observation": "illusion.producers.observation",
    "ObservationModel": "illusion.producers.observation",
    "Observer": "illusion.loop",
    "Omniscient": "illusion.producers.observation",
    "Outcome": "illusion.run",
    "Point": "illusion.istate",
    "Producer": "illusion.producers.producer",
    "Receiver": "illusion.receivers",
    "Region": "illusion.istate",
    "Run": "illusion.run",
    "Scenario": "illusion.config.scenario",
    "ScenarioError": "illusion.errors",
    "ScenarioWarning": "illusion.errors",
    "SignalLaw": "illusion.world.laws",
    "StageConstraint": "illusion.producers.model",
    "StageRecord": "illusion.loop",
    "Universe": "illusion.world.universe",
    "UsageError": "illusion.errors",
    "build_detectors": "illusion.config.build",
    "build_producer": "illusion.config.build",
    "build_receiver": "illusion.config.build",
    "build_world": "illusion.config.build",
    "check_controllable": "illusion.producers.model",
    "copy_shipped": "illusion.config.shipped",
    "corresponds": "illusion.plausibility",
    "find_shipped": "illusion.config.shipped",
    "in_reality": "illusion.plausibility",
    "is_illusion": "illusion.plausibility",
    "is_plausible": "illusion.plausibility",
    "load_scenario": "illusion.config.scenario",
    "producer_model": "illusion.producers.model",
    "received_intensity": "illusion.world.sensing",
    "register": "illusion.registry",
    "scenario_from_dict": "illusion.config.scenario",
    "shipped_files": "illusion.config.shipped",
    "shipped_scenarios": "illusion.config.scenario",
    "simulate": "illusion.loop",
    "solve_dare": "illusion.producers.lqr",
}

__all__ = sorted([*_EXPORTS, "registry"])


def __getattr__(name: str) -> Any:
    if name == "registry":
        return importlib.import_module("illusion.registry")
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'illusion' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS, "registry"])
