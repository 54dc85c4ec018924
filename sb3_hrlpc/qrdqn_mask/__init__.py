"""MaskableQRDQN: sb3-contrib's QR-DQN with action masks from the env or from a policy constraint.

The replay buffer that stores the masks and the policy classes are in :mod:`.qrdqn_mask` and :mod:`.policies`.
"""

from sb3_hrlpc.qrdqn_mask.policies import CnnPolicy, MlpPolicy
from sb3_hrlpc.qrdqn_mask.qrdqn_mask import ActionMaskInInfo, MaskableQRDQN

__all__ = ["ActionMaskInInfo", "CnnPolicy", "MaskableQRDQN", "MlpPolicy"]
