"""HRLPC: human-in-the-loop RL with policy constraints, as a Stable-Baselines3 off-policy algorithm."""

from __future__ import annotations

import io
import logging
import pathlib
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, ReplayBufferSamples, Schedule
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update

from sb3_hrlpc.common.loading import check_model_file, explain_missing_module
from sb3_hrlpc.common.masking import as_mask_batch
from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.hrlpc import checks, loss
from sb3_hrlpc.hrlpc.base import EpisodicEnsembleAlgorithm
from sb3_hrlpc.hrlpc.elimination import RULE_SETTINGS, EliminationRule, EliminationSettings, eliminate_members
from sb3_hrlpc.hrlpc.loss import LossMixin
from sb3_hrlpc.hrlpc.members import MemberRecord, learning_members
from sb3_hrlpc.hrlpc.policies import EnsembleLinear, HRLPCPolicy, MlpPolicy, QuantileEnsemble
from sb3_hrlpc.hrlpc.scheduler import BANDIT_SETTINGS, BanditSettings, UCBScheduler

SelfHRLPC = TypeVar("SelfHRLPC", bound="HRLPC")
logger = logging.getLogger(__name__)
__all__ = ["HRLPC"]


class HRLPC(BanditSettings, EliminationSettings, LossMixin, EpisodicEnsembleAlgorithm):
    """Human-in-the-loop RL with policy constraints (Li, Kang, Zhao, Zhu, You).

    One member per policy constraint ``C_k``: a QR-DQN quantile network (and target) that takes, and bootstraps
    over, only the actions ``C_k`` allows; the members share one replay buffer (:mod:`sb3_hrlpc.hrlpc`).

    :param policy: ``"MlpPolicy"`` or a :class:`~sb3_hrlpc.hrlpc.policies.HRLPCPolicy` subclass
    :param env: the environment (env, id or VecEnv): 1-D ``Box`` observations, ``Discrete`` actions
    :param constraints: ``C_1..C_K``, one member each (unique names)
    :param learning_rate: learning rate (paper: 1e-4), or a schedule
    :param buffer_size: size of the shared replay buffer
    :param learning_starts: env steps of random allowed actions before learning starts
    :param batch_size: minibatch size (paper: 64)
    :param tau: soft update coefficient of the target networks (1 = hard copy)
    :param gamma: discount factor
    :param train_freq: update every ``train_freq`` steps or ``(n, "episode")`` (default: after each episode)
    :param gradient_steps: gradient steps per update, ``-1`` = as many as env steps collected
    :param replay_buffer_class: buffer class (default ``ReplayBuffer``; ``NStepReplayBuffer`` when ``n_steps > 1``)
    :param replay_buffer_kwargs: its keyword arguments
    :param n_steps: n-step returns for the bootstrap (Rainbow part); 1 = off
    :param target_update_interval: env steps between target-network updates (paper: 4)
    :param exploration_fraction: fraction of training over which epsilon decays
    :param exploration_initial_eps: initial epsilon
    :param exploration_final_eps: final epsilon
    :param max_grad_norm: gradient clipping per member; ``None`` = off
    :param n_quantiles: ``N``, quantiles per action
    :param ucb_c: ``c`` >= 0, the UCB coefficient on normalised returns
    :param return_range: ``(low, high)`` return normalisation; ``None`` = running min/max of the returns
    :param stable_episodes: ``T_n``, episodes over which the TD error must stay below ``T_l`` (paper: 40)
    :param stability_threshold: ``T_l`` in (0, 1], threshold of the normalised TD error (paper: 0.0125)
    :param elimination_margin: ``z`` >= 0, standard errors a looser member's mean return must win by (0 = paper)
    :param td_error_scale: the divisor of ``delta_tau^k``: ``"reward"`` or ``"return"`` range, or ``"value"`` scale
    :param min_explore_share: the bandit's exploration floor in [0, 1] (0 = pure UCB, the paper's)
    :param bootstrap: ``"constraint"`` (over ``C_k(s')``, the paper's) or ``"supported"`` (:mod:`.loss`)
    :param conservative_weight: ``w`` >= 0 of a conservative-Q term in each member's loss (0 = off)
    :param update_members: ``"active"`` (all active members learn) or ``"explorer"`` (those that explored)
    :param double_q: double-Q targets (Rainbow part)
    :param dueling: dueling heads (Rainbow part)
    :param looser_check_observations: replay observations the looser-than relation is checked on, if not declared
    :param compile_loss: run the loss through ``torch.compile`` (eager fallback, same values)
    :param stats_window_size: window of SB3's rollout statistics
    :param tensorboard_log: TensorBoard log folder (``None`` = off)
    :param policy_kwargs: keyword arguments of the policy (``net_arch`` defaults to ``[128, 128]``)
    :param verbose: 0 silent, 1 info (eliminations), 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: whether to build the networks now (``False`` when loading)

    ``ucb_c``, ``min_explore_share``, ``stable_episodes``, ``stability_threshold`` and ``elimination_margin`` can
    also be set on the model or given to :meth:`load` (effective from the next episode or check).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    STEPS_PER_DRAW: ClassVar[int] = 4
    """Gradient steps whose batches :meth:`train` draws, masks and bootstraps together."""
    policy: HRLPCPolicy
    quantile_net: QuantileEnsemble
    quantile_net_target: QuantileEnsemble
    exploration_schedule: Schedule

    def __init__(
        self,
        policy: str | type[HRLPCPolicy],
        env: GymEnv | str | None,
        constraints: Sequence[PolicyConstraint] | None = None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 1000,
        batch_size: int = 64,
        tau: float = 1.0,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = (1, "episode"),
        gradient_steps: int = -1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        n_steps: int = 1,
        target_update_interval: int = 4,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        max_grad_norm: float | None = None,
        n_quantiles: int = 25,
        ucb_c: float = 1.0,
        return_range: tuple[float, float] | None = None,
        stable_episodes: int = 40,
        stability_threshold: float = 0.0125,
        elimination_margin: float = 0.0,
        td_error_scale: str = "reward",
        min_explore_share: float = 0.0,
        bootstrap: str = "constraint",
        conservative_weight: float = 0.0,
        update_members: str = "active",
        double_q: bool = False,
        dueling: bool = False,
        looser_check_observations: int = 1024,
        compile_loss: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        env = maybe_make_env(env, verbose)  # as SB3 makes a gym id, but here: its spaces are checked first
        checks.check_action_space(env)
        exploration = (exploration_fraction, exploration_initial_eps, exploration_final_eps)
        checks.check_training_numbers(
            *(buffer_size, learning_starts, batch_size, gradient_steps, tau, gamma, exploration, max_grad_norm),
            *(stats_window_size, looser_check_observations, seed),
        )
        self.update_members = checks.check_choice("update_members", update_members, checks.UPDATE_MEMBERS)
        self._init_bandit_settings(ucb_c, return_range, min_explore_share)  # held until the bandit exists
        self.n_quantiles = checks.check_positive_int("n_quantiles", n_quantiles)
        checks.check_positive_int("n_steps", n_steps)
        self.target_update_interval = checks.check_positive_int("target_update_interval", target_update_interval)
        self.elimination_rule = EliminationRule(stable_episodes, stability_threshold, elimination_margin)
        self.td_error_scale = checks.check_choice("td_error_scale", td_error_scale, checks.TD_ERROR_SCALES)
        self.bootstrap = checks.check_choice("bootstrap", bootstrap, checks.BOOTSTRAPS)
        self.conservative_weight = checks.check_conservative_weight(conservative_weight)
        args = (policy, env, learning_rate, buffer_size, learning_starts, batch_size, tau, gamma, train_freq)
        sb3 = dict(replay_buffer_class=replay_buffer_class, replay_buffer_kwargs=replay_buffer_kwargs, n_steps=n_steps)
        sb3.update(policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs))  # HRLPC adds keys: copy
        sb3.update(stats_window_size=stats_window_size, tensorboard_log=tensorboard_log, verbose=verbose)
        sb3.update(device=device, seed=seed, sde_support=False, supported_action_spaces=(spaces.Discrete,))
        sb3.update(action_noise=None, optimize_memory_usage=False, support_multi_env=True)
        super().__init__(*args, gradient_steps, **sb3)  # type: ignore[arg-type,misc]
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.max_grad_norm = max_grad_norm
        self.double_q = bool(double_q)
        self.dueling = bool(dueling)
        self.looser_check_observations = int(looser_check_observations)
        self.compile_loss = bool(compile_loss)
        self.exploration_rate = 0.0
        self._n_calls = 0
        self.constraints: list[PolicyConstraint] = checks.constraint_list(constraints)
        self._init_episode_state()  # members, bandit, episodes, counters: filled by _setup_model, restored by load
        if _init_setup_model:
            checks.check_observation_space(self.observation_space)
            checks.check_constraints(self.constraints, self.action_space, self.observation_space)  # type: ignore[arg-type]
            self.policy_kwargs = checks.hrlpc_policy_kwargs(
                self.policy_kwargs, len(self.constraints), self.n_quantiles, self.dueling, batch_size, self.device
            )
            self._setup_model()
            checks.check_train_freq(self.train_freq, self.n_envs)  # type: ignore[arg-type]

    def _setup_model(self) -> None:
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.quantile_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.quantile_net_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        checks.warn_target_update_interval(self.n_envs, self.target_update_interval)
        if not self.members:  # a fresh model (a loaded one brings its members)
            self.members = [MemberRecord(index=k, constraint=c) for k, c in enumerate(self.constraints)]
            self.scheduler = UCBScheduler(
                self.n_members, self._ucb_c, self._return_range, min_share=self._min_explore_share
            )
            self._last_ucb = np.full(self.n_members, np.inf)

    def _create_aliases(self) -> None:
        self.quantile_net = self.policy.quantile_net
        self.quantile_net_target = self.policy.quantile_net_target
        self._ensemble_params = [
            p for m in self.quantile_net.modules() if isinstance(m, EnsembleLinear) for p in m.parameters()
        ]

    # acting
    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        member: int | str | None = None,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The member's greedy action among those its constraint allows (epsilon-greedy unless deterministic).

        :param observation: ``(obs_dim,)`` or ``(B, obs_dim)``, as the network sees it (VecNormalize applied)
        :param state: unused (SB3's interface)
        :param episode_start: unused (SB3's interface)
        :param deterministic: greedy; else a random allowed action with probability ``exploration_rate``
        :param member: index or name of the member; ``None`` = the best active member
        :param action_masks: ``(B, A)`` masks (True = allowed) instead of the member's constraint
        :return: the actions (``()`` for one observation, ``(B,)`` for a batch) and ``state``
        """
        k = self.member_index(member)
        obs, single = checks.check_observation(observation, self.observation_space, "predict")  # type: ignore[arg-type]
        if action_masks is None:  # the constraint reads raw observations: VecNormalize undone, as in the rollouts
            masks = self.members[k].constraint.mask(self._raw(obs))
        else:
            masks = as_mask_batch(action_masks, len(obs), self.action_space.n)  # type: ignore[attr-defined]
        explore = np.zeros(len(obs), dtype=bool)
        if not deterministic and self.exploration_rate > 0:
            explore = self._np_rng.random(len(obs)) < self.exploration_rate  # type: ignore[union-attr]
        actions = self.policy.allowed_actions(obs, np.full(len(obs), k), masks, explore, self._np_rng)  # type: ignore[arg-type]
        return (np.asarray(actions[0]) if single else actions), state

    def _on_step(self) -> None:
        """Target-network update every ``target_update_interval`` env steps and the epsilon schedule (QR-DQN's)."""
        self._n_calls += 1
        # each call to step() corresponds to n_envs transitions
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.quantile_net.parameters(), self.quantile_net_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)  # BatchNorm running stats
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    # training
    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """Gradient steps on the learning members, all on the same batches; the targets of up to ``STEPS_PER_DRAW``
        steps come from one draw (step by step with ``double_q``)."""
        assert self.replay_buffer is not None
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        learners = learning_members(self.active_mask(), self._explorers_since_update, self.update_members)
        # rows: learners as a tensor (None = all); frozen: the others, whose weights optimizer_step restores
        rows = None if len(learners) == self.n_members else th.as_tensor(learners, device=self.device)
        frozen = th.as_tensor(np.setdiff1d(np.arange(self.n_members), learners), device=self.device)
        optimizer, params = self.policy.optimizer, self._ensemble_params
        losses, done = [], 0
        while done < gradient_steps:
            n = min(self.STEPS_PER_DRAW, gradient_steps - done)
            draw = self.replay_buffer.sample(batch_size * n, env=self._vec_normalize_env)
            masks = self.bootstrap_masks(draw.next_observations, learners)
            targets = None if self.double_q else self._target_quantiles(draw, learners, masks)
            for j in range(n):
                part = slice(j * batch_size, (j + 1) * batch_size)
                if targets is None:
                    batch = ReplayBufferSamples(*(None if x is None else x[part] for x in draw))  # type: ignore[arg-type]
                    target = self._target_quantiles(batch, learners, masks[:, part])
                else:
                    target = targets[:, part].contiguous()  # one memory layout: no recompilation
                summed = self._online_loss(draw.observations[part], draw.actions[part], target, rows)
                losses.append(loss.optimizer_step(optimizer, summed, params, frozen, self.max_grad_norm))
            done += n
        self._n_updates += gradient_steps
        self._explorers_since_update = set()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:  # per learning member, as QR-DQN's loss of one network: its scale does not move with eliminations
            self.logger.record("train/loss", th.stack(losses).mean().item() / len(learners))

    # TD errors and elimination
    def _process_finished_episodes(self) -> None:
        """TD errors of the episodes finished before the latest update, then the elimination check."""
        finished = self.episodes.pop_finished()
        for ep in finished:
            if ep.for_td_error:
                terms = self._episode_td_error_terms(ep.member, ep.steps)  # type: ignore[arg-type]
                self.members[ep.member].add_td_error(*terms)
            else:  # no TD error (before learning, or no stored step): nan keeps td_errors aligned with returns
                self.members[ep.member].td_errors.append(float("nan"))
        if any(ep.for_td_error for ep in finished):
            self._check_elimination()
            self.record_member_logs()

    def _check_elimination(self) -> None:
        """Eliminate the members :attr:`elimination_rule` finds stable and beaten by a looser active member."""
        eliminated = eliminate_members(
            self.members, self.elimination_rule, self._sample_observations, self.n_finished_episodes, self.num_timesteps
        )
        for record in eliminated:
            message = f"HRLPC: eliminated member '{record.name}' at episode {record.eliminated_at_episode}: "
            message += str(record.eliminated_reason)
            logger.info(message)
            if self.verbose >= 1:
                print(message)
        if eliminated:
            self.logger.record("hrlpc/eliminated", int((~self.active_mask()).sum()))

    def learn(
        self: SelfHRLPC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "HRLPC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHRLPC:
        """Train for ``total_timesteps`` env steps (SB3's ``learn``), then process the finished episodes (the cut-off
        ones are closed even when it raises); returns the model.

        :raises ValueError: unless ``total_timesteps`` is a positive integer
        """
        checks.check_positive_int("total_timesteps", total_timesteps)
        try:
            super().learn(total_timesteps, callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar)
        finally:
            self.episodes.close_cut_off(for_td_error=self.num_timesteps > self.learning_starts)
        self._process_finished_episodes()
        return self

    # save and load
    def _excluded_save_params(self) -> list[str]:
        aliases = ["quantile_net", "quantile_net_target", "_ensemble_params"]  # parts of the policy, saved with it
        return [*super()._excluded_save_params(), *aliases, "batch_norm_stats", "batch_norm_stats_target"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfHRLPC], path: str | pathlib.Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfHRLPC:
        """Load a model saved with :meth:`save` (SB3's ``load`` arguments), with members, bandit and elimination state.

        Bandit and rule settings given as keyword arguments (``ucb_c``, ``stable_episodes``, ...) apply to them.

        :raises ValueError: for a missing, damaged or other algorithm's file (nothing is loaded), or ``return_range``
        """
        check_model_file(
            path, cls.__name__, ("constraints", "members", "scheduler"), hint="e.g. MaskableQRDQN.load or QRDQN.load"
        )
        if "return_range" in kwargs:
            raise ValueError(
                "return_range cannot be changed on load: the bandit's running return range is part of its state; "
                "train a new model with it."
            )
        with explain_missing_module(path):
            model = super().load(path, *args, **kwargs)
        model._apply_loaded_settings(kwargs)
        return model

    def _apply_loaded_settings(self, settings: dict[str, Any]) -> None:
        """Drop the copies SB3's ``load`` wrote into ``__dict__`` and set the given settings through the properties."""
        for name in (*BANDIT_SETTINGS, *RULE_SETTINGS):
            self.__dict__.pop(name, None)  # the properties are data descriptors: setattr never writes __dict__
            if name in settings:
                setattr(self, name, settings[name])
