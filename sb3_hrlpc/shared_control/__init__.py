"""Shared control at test time: arbitration between the human's action and the agent's Q-values."""

from sb3_hrlpc.shared_control.arbitration import (
    ARBITRATION_RULES,
    arbitrate,
    get_arbitration_rule,
    reddy_arbitrate,
)
from sb3_hrlpc.shared_control.similarity import lunar_lander_similarity

__all__ = [
    "ARBITRATION_RULES",
    "arbitrate",
    "get_arbitration_rule",
    "lunar_lander_similarity",
    "reddy_arbitrate",
]
