"""MaskableQRDQN: sb3-contrib's QR-DQN with action masks (``True`` = allowed), and its replay buffer."""

from __future__ import annotations

import io
import pathlib
import warnings
from typing import Any, ClassVar, NamedTuple, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import QRDQN
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecNormalize

from sb3_hrlpc.common.loading import check_model_file, explain_missing_module
from sb3_hrlpc.common.masking import as_mask_batch, masked_argmax, sample_allowed
from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.qrdqn_mask.mask_sources import (
    ACTION_MASK_INFO_KEY,
    ConstraintMasks,
    EnvActionMasks,
    MaskSource,
    check_env_mask_settings,
)
from sb3_hrlpc.qrdqn_mask.policies import CnnPolicy, MaskableQRDQNPolicy, MlpPolicy

SelfMaskableQRDQN = TypeVar("SelfMaskableQRDQN", bound="MaskableQRDQN")


class ActionMaskInInfo(gym.Wrapper):
    """Puts the env's ``action_masks()`` of each step's observation into ``info["action_mask"]``.

    It keeps a terminal observation's mask past the VecEnv's reset; wrap the whole env, ``TimeLimit`` included.

    :param env: the env that provides ``action_masks()``
    """

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        mask = np.asarray(self.env.get_wrapper_attr("action_masks")(), dtype=bool)
        return obs, reward, terminated, truncated, {**info, ACTION_MASK_INFO_KEY: mask}


class MaskableReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields plus ``next_action_masks`` ``(B, A)`` bool of the next states."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    next_action_masks: th.Tensor
    discounts: th.Tensor | None = None


class MaskableReplayBuffer(ReplayBuffer):
    """SB3's ``ReplayBuffer`` that also stores ``next_action_masks[pos, env]``, the mask of ``next_observations``.

    :meth:`add` takes it as ``next_action_masks=`` or from :meth:`stage_next_action_masks` called just before.
    The parameters are ReplayBuffer's (``Discrete`` actions, no ``Dict`` observations).
    """

    next_action_masks: np.ndarray

    def __init__(
        self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space, *args: Any, **kwargs: Any
    ) -> None:
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"MaskableReplayBuffer needs a Discrete action space, got {action_space}.")
        if isinstance(observation_space, spaces.Dict):
            raise ValueError("MaskableReplayBuffer does not support Dict observation spaces.")
        super().__init__(buffer_size, observation_space, action_space, *args, **kwargs)
        self.n_actions = int(action_space.n)
        self.next_action_masks = np.ones((self.buffer_size, self.n_envs, self.n_actions), dtype=bool)
        self._staged_next_action_masks: np.ndarray | None = None

    def stage_next_action_masks(self, next_action_masks: np.ndarray) -> None:
        """Give the next-state masks ``(n_envs, A)`` that the following :meth:`add` call stores."""
        self._staged_next_action_masks = as_mask_batch(next_action_masks, self.n_envs, self.n_actions).copy()

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        next_action_masks: np.ndarray | None = None,
    ) -> None:
        """ReplayBuffer's ``add`` plus the ``(n_envs, A)`` mask of ``next_obs`` (``None``: the staged one).

        :raises ValueError: when no mask is given and none was staged
        """
        if next_action_masks is None:
            next_action_masks = self._staged_next_action_masks
        if next_action_masks is None:
            raise ValueError(
                "MaskableReplayBuffer.add() needs the next state's action masks: pass next_action_masks="
                f"(n_envs={self.n_envs}, {self.n_actions}) or call stage_next_action_masks() before add()."
            )
        self.next_action_masks[self.pos] = as_mask_batch(next_action_masks, self.n_envs, self.n_actions)
        self._staged_next_action_masks = None
        super().add(obs, next_obs, action, reward, done, infos)

    def extend(self, *args: Any, next_action_masks: np.ndarray | None = None) -> None:
        """ReplayBuffer's ``extend`` with ``(n_adds, n_envs, A)`` next masks (``None``: all-true, with a warning)."""
        n_adds = len(args[0])
        if next_action_masks is None:
            warnings.warn(
                "MaskableReplayBuffer.extend() got no next_action_masks: the transitions are stored with every "
                "action allowed in their next state. Pass next_action_masks=(n, n_envs, A) to keep the masks."
            )
            next_action_masks = np.ones((n_adds, self.n_envs, self.n_actions), dtype=bool)
        for data, masks in zip(zip(*args, strict=True), next_action_masks, strict=True):
            self.add(*data, next_action_masks=masks)

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> MaskableReplayBufferSamples:
        # ReplayBuffer._get_samples restated (same draws from SB3's global generator) to fetch the matching masks
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            # dones that come from time limits do not cut the bootstrap (handle_timeout_termination)
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
            self.next_action_masks[batch_inds, env_indices],
        )
        return MaskableReplayBufferSamples(*tuple(map(self.to_torch, data)))


class MaskableQRDQN(QRDQN):
    """sb3-contrib's Quantile Regression DQN with action masks (``True`` = allowed).

    Masks are honoured in warm-up sampling, epsilon-greedy exploration, the greedy action and the bootstrap's
    ``argmax_{a' in C(s')}``; the rest is QRDQN's (all actions allowed: QRDQN's actions and updates). Masks come
    from the env's ``action_masks()`` (``constraint=None``; next-state masks stored in a :class:`MaskableReplayBuffer`,
    a terminal one via :class:`ActionMaskInInfo`; ``predict`` gets them only as ``action_masks=``; no n-step
    returns) or from a constraint ``C(s)`` of the observations the network reads (1-D ``Box`` or ``Discrete``;
    applied by ``predict`` too, saved with the model).

    :param policy: ``"MlpPolicy"``, ``"CnnPolicy"`` or a :class:`MaskableQRDQNPolicy` subclass
    :param env: the environment (or a registered id); ``Dict`` observations are refused
    :param learning_rate: the learning rate, or a schedule of the remaining progress
    :param buffer_size: size of the replay buffer
    :param learning_starts: steps of uniform allowed actions before learning starts
    :param batch_size: minibatch size
    :param tau: the soft update coefficient in [0, 1] (1 = hard update)
    :param gamma: the discount factor
    :param train_freq: update every ``train_freq`` steps, or a tuple like ``(5, "step")``
    :param gradient_steps: gradient steps after each rollout (-1: as many as env steps)
    :param replay_buffer_class: replay buffer class (with env masks a :class:`MaskableReplayBuffer`, the default)
    :param replay_buffer_kwargs: keyword arguments for the replay buffer
    :param optimize_memory_usage: ReplayBuffer's memory-efficient variant
    :param n_steps: n-step returns (only with a constraint)
    :param target_update_interval: env steps between target-network updates
    :param exploration_fraction: fraction of training over which epsilon decays
    :param exploration_initial_eps: initial probability of a random allowed action
    :param exploration_final_eps: final probability of a random allowed action
    :param max_grad_norm: the maximum gradient norm (``None``: no clipping)
    :param stats_window_size: window of the rollout logging (episodes)
    :param tensorboard_log: TensorBoard log folder (``None``: off)
    :param policy_kwargs: keyword arguments of the policy (``n_quantiles``, ``net_arch``, ...)
    :param verbose: 0 no output, 1 info, 2 debug
    :param seed: random seed
    :param device: torch device
    :param constraint: the policy constraint ``C(s)`` that gives the masks; ``None`` = the env's ``action_masks()``
    :param _init_setup_model: whether to build the network now
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy, "CnnPolicy": CnnPolicy}
    policy: MaskableQRDQNPolicy

    def __init__(
        self,
        policy: str | type[MaskableQRDQNPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 5e-5,
        buffer_size: int = 1000000,
        learning_starts: int = 100,
        batch_size: int = 32,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 4,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int = 10000,
        exploration_fraction: float = 0.005,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.01,
        max_grad_norm: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        constraint: PolicyConstraint | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        if constraint is not None and not isinstance(constraint, PolicyConstraint):
            raise TypeError(f"constraint must be a PolicyConstraint or None, got {type(constraint).__name__}.")
        if env is not None:
            env = maybe_make_env(env, verbose)
            if isinstance(env.observation_space, spaces.Dict):
                raise ValueError(
                    "MaskableQRDQN does not support Dict observation spaces (it has no MultiInputPolicy): flatten "
                    "them with gymnasium.wrappers.FlattenObservation, or use sb3_contrib.QRDQN without masks."
                )
            if constraint is not None:
                ConstraintMasks.check_observation_space(env.observation_space)
                constraint.check_observation_space(env.observation_space)
        # set before QRDQN.__init__, which may call _setup_model()
        self.constraint = constraint
        self._uses_constraint = constraint is not None
        kwargs = dict(learning_rate=learning_rate, buffer_size=buffer_size, learning_starts=learning_starts)
        kwargs.update(batch_size=batch_size, tau=tau, gamma=gamma, train_freq=train_freq, gradient_steps=gradient_steps)
        kwargs.update(replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs)
        kwargs.update(optimize_memory_usage=optimize_memory_usage, n_steps=n_steps)
        kwargs.update(target_update_interval=target_update_interval, exploration_fraction=exploration_fraction)
        kwargs.update(exploration_initial_eps=exploration_initial_eps, exploration_final_eps=exploration_final_eps)
        kwargs.update(max_grad_norm=max_grad_norm, stats_window_size=stats_window_size, tensorboard_log=tensorboard_log)
        kwargs.update(policy_kwargs=policy_kwargs, verbose=verbose, seed=seed, device=device)
        super().__init__(policy, env, **kwargs, _init_setup_model=_init_setup_model)
        if _init_setup_model:
            self.mask_source.check_env(self.env)

    @property
    def n_actions(self) -> int:
        """The size ``A`` of the discrete action space."""
        assert isinstance(self.action_space, spaces.Discrete)
        return int(self.action_space.n)

    def _setup_model(self) -> None:
        if self._uses_constraint and self.constraint is None:
            raise RuntimeError(
                "This model was saved with a constraint that could not be restored (see the warning above). "
                "Pass it again: MaskableQRDQN.load(path, custom_objects={'constraint': constraint})."
            )
        if self.constraint is not None and self.constraint.n_actions != self.n_actions:
            raise ValueError(
                f"Constraint '{self.constraint.name}' has n_actions={self.constraint.n_actions} but the "
                f"action space is {self.action_space}: build the constraint with n_actions={self.n_actions}."
            )
        self.mask_source: MaskSource
        if self.constraint is not None:
            self.mask_source = ConstraintMasks(self.constraint, self.n_actions)
        else:
            self.mask_source = EnvActionMasks(self.n_actions)
            check_env_mask_settings(self.n_steps, self.replay_buffer_class, MaskableReplayBuffer)
            if self.replay_buffer_class is None:
                self.replay_buffer_class = MaskableReplayBuffer
        super()._setup_model()
        if not isinstance(self.policy, MaskableQRDQNPolicy):
            raise TypeError(
                f"MaskableQRDQN needs a MaskableQRDQNPolicy (or 'MlpPolicy'/'CnnPolicy'), got "
                f"{type(self.policy).__name__}."
            )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "mask_source"]  # rebuilt from the constraint by _setup_model

    def _n_batch(self, observation: np.ndarray | dict[str, np.ndarray]) -> int:
        return len(observation) if self.policy.is_vectorized_observation(observation) else 1

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Uniform among the allowed actions before ``learning_starts``, else :meth:`predict`."""
        masks = self.mask_source.rollout_masks(self.env, self._last_obs)  # type: ignore[arg-type]
        if self.num_timesteps < learning_starts:
            action = sample_allowed(masks, space=self.action_space)  # type: ignore[arg-type]
        else:
            action, _ = self.predict(self._last_obs, deterministic=False, action_masks=masks)  # type: ignore[arg-type]
        return action, action

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if isinstance(replay_buffer, MaskableReplayBuffer):
            replay_buffer.stage_next_action_masks(self.mask_source.next_masks_to_store(self.env, dones, infos))  # type: ignore[arg-type]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The greedy allowed action for one observation or a batch (epsilon-greedy unless ``deterministic``).

        :param observation: one observation or a batch
        :param state: unused, returned as is
        :param episode_start: unused
        :param deterministic: whether to skip epsilon-greedy exploration
        :param action_masks: ``(A,)`` or ``(B, A)``, True = allowed; ``None`` = the constraint's masks, or all
        :return: the actions and ``state``
        :raises ValueError: when the mask's shape does not match the observations and the action space
        """
        n_batch = self._n_batch(observation)
        if action_masks is not None:
            masks = as_mask_batch(action_masks, n_batch, self.n_actions)
        else:
            masks = self.mask_source.predict_masks(observation, n_batch)  # type: ignore[arg-type]
        # SB3's global numpy generator, as in QRDQN.predict, so that the draws are QRDQN's
        if not deterministic and np.random.rand() < self.exploration_rate:  # noqa: NPY002
            if masks is None:
                masks = np.ones((n_batch, self.n_actions), dtype=bool)
            actions = sample_allowed(masks, space=self.action_space)  # type: ignore[arg-type]
            if not self.policy.is_vectorized_observation(observation):
                actions = actions[0]
            return np.asarray(actions), state
        return self.policy.predict(observation, state, episode_start, deterministic, action_masks=masks)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """QRDQN's update restated (it has no hook) with the bootstrap action ``argmax_{a' in C(s')}``."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with th.no_grad():
                next_quantiles = self.quantile_net_target(replay_data.next_observations)
                # greedy next action among the allowed ones only: (B,) -> (B, n_quantiles, 1)
                next_masks = self.mask_source.bootstrap_masks(replay_data, self.device)
                next_greedy_actions = masked_argmax(next_quantiles.mean(dim=1), next_masks)
                next_greedy_actions = next_greedy_actions.view(-1, 1, 1).expand(batch_size, self.n_quantiles, 1)
                next_quantiles = next_quantiles.gather(dim=2, index=next_greedy_actions).squeeze(dim=2)
                target_quantiles = replay_data.rewards + (1 - replay_data.dones) * discounts * next_quantiles
            current_quantiles = self.quantile_net(replay_data.observations)
            actions = replay_data.actions[..., None].long().expand(batch_size, self.n_quantiles, 1)
            current_quantiles = th.gather(current_quantiles, dim=2, index=actions).squeeze(dim=2)
            loss = quantile_huber_loss(current_quantiles, target_quantiles, sum_over_quantiles=True)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            if self.max_grad_norm is not None:
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMaskableQRDQN], path: str | pathlib.Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfMaskableQRDQN:
        """Load a model saved with ``save`` (SB3's ``load`` arguments).

        :raises ValueError: for a missing, damaged or other algorithm's file (nothing is loaded)
        """
        check_model_file(path, cls.__name__, ("_uses_constraint",), hint="e.g. QRDQN.load or HRLPC.load")
        with explain_missing_module(path):
            return super().load(path, *args, **kwargs)

    def learn(
        self: SelfMaskableQRDQN,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "MaskableQRDQN",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMaskableQRDQN:
        """QRDQN's ``learn``; raises first when no masks can be had from the env."""
        self.mask_source.check_env(self.env)
        return super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
