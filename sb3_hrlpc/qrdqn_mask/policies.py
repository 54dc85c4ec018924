"""QR-DQN policies whose greedy action is the argmax of the mean quantile over the allowed actions only."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.qrdqn.policies import CnnPolicy as QRDQNCnnPolicy
from sb3_contrib.qrdqn.policies import QRDQNPolicy
from stable_baselines3.common.type_aliases import PyTorchObs

from sb3_hrlpc.common.masking import as_mask_batch, masked_argmax

__all__ = ["CnnPolicy", "MaskableCnnPolicy", "MaskableQRDQNPolicy", "MlpPolicy", "as_mask_batch"]


class MaskableQRDQNPolicy(QRDQNPolicy):
    """sb3-contrib's ``QRDQNPolicy`` whose greedy action, given ``action_masks``, is
    ``argmax_{a allowed} mean_i theta_i(s, a)``."""

    def _predict(self, obs: PyTorchObs, deterministic: bool = True, action_masks: th.Tensor | None = None) -> th.Tensor:
        """Greedy actions, among the allowed ones when ``action_masks`` ``(B, A)`` bool is given."""
        if action_masks is None:
            return super()._predict(obs, deterministic=deterministic)
        q_values = self.quantile_net(obs).mean(dim=1)
        return masked_argmax(q_values, action_masks).reshape(-1)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Greedy action for one observation or a batch, among ``action_masks`` ``(A,)`` or ``(B, A)`` (True = allowed;
        ``None`` = all); ``state`` is returned as is, ``episode_start`` and ``deterministic`` are unused."""
        if action_masks is None:
            return super().predict(observation, state, episode_start, deterministic)
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        assert isinstance(self.action_space, spaces.Discrete)
        n_batch = len(next(iter(obs_tensor.values()))) if isinstance(obs_tensor, dict) else len(obs_tensor)
        masks = th.as_tensor(as_mask_batch(action_masks, n_batch, int(self.action_space.n)), device=self.device)
        with th.no_grad():
            actions = self._predict(obs_tensor, deterministic=deterministic, action_masks=masks)
        actions_np = actions.cpu().numpy().reshape((-1, *self.action_space.shape))
        return (actions_np if vectorized_env else actions_np.squeeze(axis=0)), state


MlpPolicy = MaskableQRDQNPolicy


class MaskableCnnPolicy(MaskableQRDQNPolicy, QRDQNCnnPolicy):
    """:class:`MaskableQRDQNPolicy` with sb3-contrib's QR-DQN ``CnnPolicy`` defaults (NatureCNN features)."""


CnnPolicy = MaskableCnnPolicy
