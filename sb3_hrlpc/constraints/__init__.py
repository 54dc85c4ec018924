"""Policy constraints C_k(s) built from human prior knowledge (True = allowed, as in sb3-contrib)."""

from sb3_hrlpc.constraints.base import EmptyMaskError, PolicyConstraint, RuleConstraint, Unconstrained
from sb3_hrlpc.constraints.pilot import PilotConstraint, pilot_constraint_family

__all__ = [
    "EmptyMaskError",
    "PilotConstraint",
    "PolicyConstraint",
    "RuleConstraint",
    "Unconstrained",
    "pilot_constraint_family",
]
