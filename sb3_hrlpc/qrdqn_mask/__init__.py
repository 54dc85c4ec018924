"""MaskableQRDQN: sb3-contrib's QR-DQN with action masks from the env or from a policy constraint."""

from sb3_hrlpc.qrdqn_mask.policies import CnnPolicy, MlpPolicy
from sb3_hrlpc.qrdqn_mask.qrdqn_mask import ActionMaskInInfo, MaskableQRDQN

__all__ = ["ActionMaskInInfo", "CnnPolicy", "MaskableQRDQN", "MlpPolicy"]
