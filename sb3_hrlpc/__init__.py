"""sb3_hrlpc: human-in-the-loop reinforcement learning with policy constraints for shared autonomy."""

from gymnasium.envs.registration import register

from sb3_hrlpc.common.layout import MAX_EPISODE_STEPS
from sb3_hrlpc.hrlpc import HRLPC
from sb3_hrlpc.qrdqn_mask import MaskableQRDQN
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.version import __version__

register(
    id="sb3_hrlpc/LunarLanderTarget-v0",
    entry_point="sb3_hrlpc.envs.lunar_lander_target:LunarLanderTarget",
    # the env counts the same limit itself, to report the outcome "timeout"; the spec shows it to Gymnasium and SB3
    max_episode_steps=MAX_EPISODE_STEPS,
)

__all__ = ["HRLPC", "MaskableQRDQN", "SharedControlPolicy", "__version__"]
