"""Receiver agents: their sensor models, ITFs, I-states, policies and plausibility gates."""

from illusion.receivers.paper import (
    GATE_RTOL,
    RECEIVER_MODELS,
    AdvancedReceiver,
    MotionAwareReceiver,
    Receiver,
    gate_slack,
)

__all__ = [
    "GATE_RTOL",
    "RECEIVER_MODELS",
    "AdvancedReceiver",
    "MotionAwareReceiver",
    "Receiver",
    "gate_slack",
]
