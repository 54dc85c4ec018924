"""sb3_hrlpc: human-in-the-loop reinforcement learning with policy constraints for shared autonomy."""

from gymnasium.envs.registration import register

from sb3_hrlpc.hrlpc import HRLPC
from sb3_hrlpc.qrdqn_mask import MaskableQRDQN
from sb3_hrlpc.shared_control.policy import SharedControlPolicy
from sb3_hrlpc.version import __version__

register(
    id="sb3_hrlpc/LunarLanderTarget-v0",
    entry_point="sb3_hrlpc.envs.lunar_lander_target:LunarLanderTarget",
    max_episode_steps=1000,
)

__all__ = ["HRLPC", "MaskableQRDQN", "SharedControlPolicy", "__version__"]
