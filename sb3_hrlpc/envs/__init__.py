"""Environments and wrappers: the target-landing LunarLander, human feedback and the shared-autonomy world."""

from sb3_hrlpc.envs.lunar_lander_target import (
    OUTCOMES,
    PAD_HALF_WIDTH,
    LunarLanderTarget,
    obs_to_world_x,
    world_to_obs_x,
)
from sb3_hrlpc.envs.wrappers import ConstraintActionMask, HumanFeedback, SharedAutonomyEnv

__all__ = [
    "OUTCOMES",
    "PAD_HALF_WIDTH",
    "ConstraintActionMask",
    "HumanFeedback",
    "LunarLanderTarget",
    "SharedAutonomyEnv",
    "obs_to_world_x",
    "world_to_obs_x",
]
