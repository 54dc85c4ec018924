"""Environments and wrappers: the target-landing LunarLander, human feedback and the shared-autonomy world."""

from sb3_hrlpc.envs.lunar_lander_target import OUTCOMES, LunarLanderTarget
from sb3_hrlpc.envs.wrappers import ConstraintActionMask, HumanFeedback, SharedAutonomyEnv

__all__ = ["OUTCOMES", "ConstraintActionMask", "HumanFeedback", "LunarLanderTarget", "SharedAutonomyEnv"]
