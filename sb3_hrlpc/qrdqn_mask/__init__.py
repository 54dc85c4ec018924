"""MaskableQRDQN: sb3-contrib's QR-DQN with action masks from the env or from a policy constraint."""

from sb3_hrlpc.qrdqn_mask.policies import CnnPolicy, MaskableCnnPolicy, MaskableQRDQNPolicy, MlpPolicy
from sb3_hrlpc.qrdqn_mask.qrdqn_mask import (
    ACTION_MASK_INFO_KEY,
    ActionMaskInInfo,
    MaskableQRDQN,
    MaskableReplayBuffer,
    MaskableReplayBufferSamples,
)

__all__ = [
    "ACTION_MASK_INFO_KEY",
    "ActionMaskInInfo",
    "CnnPolicy",
    "MaskableCnnPolicy",
    "MaskableQRDQN",
    "MaskableQRDQNPolicy",
    "MaskableReplayBuffer",
    "MaskableReplayBufferSamples",
    "MlpPolicy",
]
