"""Receiver agents: their sensor models, ITFs, I-states, policies and plausibility gates.

Receivers never import producers: a gate describes itself in the receiver's own terms
(:class:`~illusion.receivers.gates.GateForm`) and the producer translates it.
"""

from illusion.receivers.gates import (
    GATE_RTOL,
    BoxGate,
    Gate,
    GateForm,
    IntersectionGate,
    NoGate,
    gate_slack,
)
from illusion.receivers.paper import (
    AdvancedReceiver,
    MotionAwareReceiver,
    Receiver,
    outside_gate,
    previous_point,
)

__all__ = [
    "GATE_RTOL",
    "AdvancedReceiver",
    "BoxGate",
    "Gate",
    "GateForm",
    "IntersectionGate",
    "MotionAwareReceiver",
    "NoGate",
    "Receiver",
    "gate_slack",
    "outside_gate",
    "previous_point",
]
