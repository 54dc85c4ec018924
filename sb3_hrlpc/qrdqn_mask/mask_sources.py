"""Where :class:`~sb3_hrlpc.qrdqn_mask.MaskableQRDQN` gets its masks: the env's ``action_masks()`` or a constraint."""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv

from sb3_hrlpc.common.masking import as_mask_batch
from sb3_hrlpc.constraints.base import PolicyConstraint

#: ``info`` key holding the action mask of the observation a step returned (see ``ActionMaskInInfo``).
ACTION_MASK_INFO_KEY = "action_mask"


class MaskSource(ABC):
    """The masks (``True`` = allowed, ``(B, A)`` bool) of one MaskableQRDQN model.

    :param n_actions: ``A``, the size of the discrete action space
    """

    def __init__(self, n_actions: int) -> None:
        self.n_actions = int(n_actions)

    @abstractmethod
    def check_env(self, env: VecEnv | None) -> None:
        """Raise when masks cannot be had with ``env``."""

    @abstractmethod
    def rollout_masks(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        """Masks ``(n_envs, A)`` of the observations the env just returned (the model's ``_last_obs``)."""

    @abstractmethod
    def predict_masks(self, observations: np.ndarray, n_batch: int) -> np.ndarray | None:
        """Masks ``(n_batch, A)`` for ``predict`` when none are given; ``None`` = every action allowed."""

    @abstractmethod
    def next_masks_to_store(self, env: VecEnv, dones: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        """Masks ``(n_envs, A)`` of the next observations of a step, for a ``MaskableReplayBuffer``."""

    @abstractmethod
    def bootstrap_masks(self, replay_data: ReplayBufferSamples, device: th.device) -> th.Tensor:
        """The masks ``C(s')`` ``(B, A)`` of a sampled batch's next states, for the bootstrap max."""


class EnvActionMasks(MaskSource):
    """Masks from the env's ``action_masks()``, stored with each transition (a terminal state's from
    ``info["action_mask"]``, else all-true, with one warning for truncations)."""

    def __init__(self, n_actions: int) -> None:
        super().__init__(n_actions)
        self.warned_missing_terminal_mask = False

    def check_env(self, env: VecEnv | None) -> None:
        if env is not None and not is_masking_supported(env):
            raise ValueError(
                "MaskableQRDQN needs action masks: the env has no action_masks() method and no constraint "
                "was given. Wrap the env with sb3_contrib.common.wrappers.ActionMasker (or "
                "sb3_hrlpc.envs.wrappers.ConstraintActionMask), or pass constraint=PolicyConstraint(...)."
            )

    def rollout_masks(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        return self.env_masks(env)

    def env_masks(self, env: VecEnv) -> np.ndarray:
        """The env's ``action_masks()`` ``(n_envs, A)``, checked."""
        return as_mask_batch(get_action_masks(env), env.num_envs, self.n_actions)

    def predict_masks(self, observations: np.ndarray, n_batch: int) -> np.ndarray | None:
        return None  # env masks reach predict only through action_masks=

    def next_masks_to_store(self, env: VecEnv, dones: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        masks = self.env_masks(env).copy()
        for i in np.flatnonzero(dones):
            terminal_mask = infos[i].get(ACTION_MASK_INFO_KEY)
            if terminal_mask is not None:
                masks[i] = as_mask_batch(terminal_mask, 1, self.n_actions)[0]
                continue
            masks[i] = True
            if infos[i].get("TimeLimit.truncated", False) and not self.warned_missing_terminal_mask:
                self.warned_missing_terminal_mask = True
                warnings.warn(
                    "An episode was truncated by a time limit and the env gave no action mask for its final "
                    "observation, so its bootstrap maximises over all actions. Wrap the env with "
                    "sb3_hrlpc.qrdqn_mask.ActionMaskInInfo (outermost) to keep the final state's mask."
                )
        return masks

    def bootstrap_masks(self, replay_data: ReplayBufferSamples, device: th.device) -> th.Tensor:
        return replay_data.next_action_masks  # type: ignore[attr-defined]  # a MaskableReplayBuffer's samples


class ConstraintMasks(MaskSource):
    """Masks ``C(s)`` of the observations the network reads, when acting and of the sampled next observations.

    :param constraint: the constraint ``C``
    :param n_actions: ``A``
    """

    def __init__(self, constraint: PolicyConstraint, n_actions: int) -> None:
        super().__init__(n_actions)
        self.constraint = constraint

    @staticmethod
    def check_observation_space(observation_space: spaces.Space) -> None:
        """Raise unless the observations are what constraints take: 1-D ``Box`` or ``Discrete``."""
        flat_box = isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1
        if not (flat_box or isinstance(observation_space, spaces.Discrete)):
            raise ValueError(
                f"A constraint takes (B, obs_dim) observations, so it needs a 1-D Box or Discrete observation "
                f"space, got {observation_space}. Give the env action_masks() instead (constraint=None), or "
                "flatten the observations (gymnasium.wrappers.FlattenObservation)."
            )

    def check_env(self, env: VecEnv | None) -> None:
        pass  # the constraint gives every mask

    def masks(self, observations: np.ndarray, n_batch: int) -> np.ndarray:
        """``C(s)`` ``(n_batch, A)`` of ``n_batch`` observations (a Discrete state as one column)."""
        batch = np.asarray(observations).reshape(n_batch, -1)
        return as_mask_batch(self.constraint.mask(batch), n_batch, self.n_actions)

    def rollout_masks(self, env: VecEnv, observations: np.ndarray) -> np.ndarray:
        return self.masks(observations, env.num_envs)

    def predict_masks(self, observations: np.ndarray, n_batch: int) -> np.ndarray | None:
        return self.masks(observations, n_batch)

    def next_masks_to_store(self, env: VecEnv, dones: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        return np.ones((env.num_envs, self.n_actions), dtype=bool)  # computed from next_observations at train time

    def bootstrap_masks(self, replay_data: ReplayBufferSamples, device: th.device) -> th.Tensor:
        """``C(s')`` of the non-terminal transitions; all-true for terminal ones (their bootstrap is zeroed)."""
        live = replay_data.dones.cpu().numpy().reshape(-1) == 0
        masks = np.ones((len(live), self.n_actions), dtype=bool)
        if live.any():
            next_obs = replay_data.next_observations.cpu().numpy()  # type: ignore[union-attr]
            masks[live] = self.masks(next_obs[live], int(live.sum()))
        return th.as_tensor(masks, device=device)


def check_env_mask_settings(n_steps: int, replay_buffer_class: type[ReplayBuffer] | None, buffer_type: type) -> None:
    """Raise when the settings cannot work with env masks, stored in a ``buffer_type`` (``MaskableReplayBuffer``)."""
    if n_steps > 1:
        raise ValueError(
            f"n_steps={n_steps} needs the mask of the state n steps ahead, which env masks do "
            "not give: use n_steps=1, or pass constraint= (masks then come from observations)."
        )
    if replay_buffer_class is not None and not issubclass(replay_buffer_class, buffer_type):
        raise TypeError(
            "With env masks the replay buffer must store next-state masks: replay_buffer_class must "
            f"be a MaskableReplayBuffer, got {replay_buffer_class.__name__}."
        )
