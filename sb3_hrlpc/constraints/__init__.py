"""Policy constraints ``C_k(s)`` built from human prior knowledge (True = allowed, as in sb3-contrib); each
describes itself as JSON with ``get_config()`` and is rebuilt with :func:`constraint_from_config`.
"""

from sb3_hrlpc.constraints.base import (
    EmptyMaskError,
    PolicyConstraint,
    RuleConstraint,
    Unconstrained,
)
from sb3_hrlpc.constraints.combine import UnionConstraint
from sb3_hrlpc.constraints.demonstration import DemonstrationConstraint, demonstration_constraints
from sb3_hrlpc.constraints.family import calibrated_tolerance, graded_constraint_family
from sb3_hrlpc.constraints.pilot import PilotConstraint, PilotSetConstraint, pilot_constraint_family
from sb3_hrlpc.constraints.registry import constraint_from_config, register_constraint, register_rule
from sb3_hrlpc.constraints.rules import DEFAULT_SAFETY_RULES, SafetyConstraint

__all__ = [
    "DEFAULT_SAFETY_RULES",
    "DemonstrationConstraint",
    "EmptyMaskError",
    "PilotConstraint",
    "PilotSetConstraint",
    "PolicyConstraint",
    "RuleConstraint",
    "SafetyConstraint",
    "Unconstrained",
    "UnionConstraint",
    "constraint_from_config",
    "demonstration_constraints",
    "calibrated_tolerance",
    "graded_constraint_family",
    "pilot_constraint_family",
    "register_constraint",
    "register_rule",
]
