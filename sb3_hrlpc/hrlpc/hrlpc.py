"""HRLPC: human-in-the-loop RL with policy constraints, as a Stable-Baselines3 off-policy algorithm."""

from __future__ import annotations

import io
import logging
import pathlib
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.utils import quantile_huber_loss
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    RolloutReturn,
    Schedule,
    TrainFreq,
    TrainFrequencyUnit,
)
from stable_baselines3.common.utils import LinearSchedule, polyak_update
from stable_baselines3.common.vec_env import VecEnv

from sb3_hrlpc.common.loading import check_model_file
from sb3_hrlpc.common.masking import masked_argmax, masked_max, sample_allowed
from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.hrlpc.elimination import EliminationRule
from sb3_hrlpc.hrlpc.members import MemberRecord, members_table
from sb3_hrlpc.hrlpc.policies import EnsembleLinear, HRLPCPolicy, MlpPolicy, QuantileEnsemble
from sb3_hrlpc.hrlpc.scheduler import UCBScheduler, UCBSchedulerCallback

SelfHRLPC = TypeVar("SelfHRLPC", bound="HRLPC")

logger = logging.getLogger(__name__)


def member_losses(
    net: QuantileEnsemble, observations: th.Tensor, actions: th.Tensor, target: th.Tensor, rows: th.Tensor | None
) -> th.Tensor:
    """The sum over the learning members of each member's QR-DQN loss on one batch.

    :param net: the online ensemble
    :param observations: ``(B, obs_dim)`` sampled observations (as the network sees them)
    :param actions: ``(B, 1)`` the actions taken
    :param target: ``(L, B, N)`` the learning members' bootstrap targets
    :param rows: the ``L`` learning members' indices, ``None`` = all
    :return: sb3-contrib's ``quantile_huber_loss`` of ``Z^k(s, a)`` against the targets, summed over members
    """
    current = net(observations)
    if rows is not None:
        current = current.index_select(0, rows)
    n_learn, b, n_q = target.shape
    act_index = actions.long().view(1, b, 1, 1).expand(n_learn, b, n_q, 1)
    current = current.gather(dim=3, index=act_index).squeeze(3)  # (L, B, N)
    # sb3-contrib's loss on (B, L, N) means over members: times L gives the sum of per-member losses
    return quantile_huber_loss(current.transpose(0, 1), target.transpose(0, 1), sum_over_quantiles=True) * n_learn


_COMPILED_MEMBER_LOSSES: Any = None


def _compiled_member_losses() -> Any:
    """``torch.compile(member_losses)``, created once per process: the network is an argument, so new models of
    the same architecture reuse the compiled graphs instead of compiling again."""
    global _COMPILED_MEMBER_LOSSES
    if _COMPILED_MEMBER_LOSSES is None:
        _COMPILED_MEMBER_LOSSES = th.compile(member_losses)
    return _COMPILED_MEMBER_LOSSES


UPDATE_MEMBERS = ("active", "explorer")


class HRLPC(OffPolicyAlgorithm):
    """Human-in-the-loop RL with policy constraints (Li, Kang, Zhao, Zhu, You).

    One *member* per policy constraint ``C_k``: a QR-DQN quantile network with its own target network that
    only ever takes, and bootstraps over, the actions its constraint allows. All members share one replay
    buffer and are computed as one batched ensemble (:class:`~sb3_hrlpc.hrlpc.policies.QuantileEnsemble`).

    **Rollouts.** Before each episode (per env) a UCB bandit
    (:class:`~sb3_hrlpc.hrlpc.scheduler.UCBScheduler`) picks the exploring member among the active ones; that
    member acts epsilon-greedily among *its* allowed actions (random allowed actions before
    ``learning_starts``). The bandit runs as an SB3 callback,
    :class:`~sb3_hrlpc.hrlpc.scheduler.UCBSchedulerCallback`, which ``learn`` puts in front of the user's
    callbacks: at each episode end it credits the return to the exploring member and picks the env's next
    one. Each stored transition stays with the member that took the action.

    **Updates.** By default after each episode (``train_freq=(1, "episode")``, ``gradient_steps=-1``: as many
    gradient steps as env steps collected), as the paper does; any SB3 ``train_freq``/``gradient_steps`` works
    (several envs need a ``"step"`` unit, as everywhere in SB3). Every learning member trains on the same
    sampled batch; the loss is the *sum* over members of each member's QR-DQN quantile Huber loss, so a
    member's effective learning rate does not depend on ``K``. Bootstrap: ``r + gamma^n (1 - done)
    Z^k_target(s', a*)`` with ``a* = argmax`` over ``C_k(s')`` of the mean quantile (of the online net when
    ``double_q``), the masks computed from the constraints on the sampled next observations.

    **TD error and elimination.** After the update that follows an episode, the exploring member's TD error on
    that episode, ``delta_tau^k = mean |r + gamma (1 - done) max_{a' in C_k(s')} Q^k(s', a') - Q^k(s, a)|``
    (online net, mean over quantiles, one-step), divided by the return scale ``high - low`` of the bandit's
    normalisation, is stored in the member's ``td_errors``; then
    :class:`~sb3_hrlpc.hrlpc.elimination.EliminationRule` eliminates members that are stable and beaten by a
    strictly looser active member. Eliminated members neither explore nor learn (their rows stay in the
    stacked tensors, frozen).

    ``target_update_interval`` keeps its SB3 meaning (environment steps); with updates after each episode the
    target networks are therefore refreshed between post-episode updates and fixed within one.

    :param policy: ``"MlpPolicy"`` or a :class:`~sb3_hrlpc.hrlpc.policies.HRLPCPolicy` subclass
    :param env: the environment (a Gymnasium env, an env id or a VecEnv); 1-D ``Box`` observations and
        ``Discrete`` actions
    :param constraints: the members' policy constraints ``C_1..C_K`` (one member each, names unique)
    :param learning_rate: learning rate (paper: 1e-4), or a schedule
    :param buffer_size: size of the shared replay buffer
    :param learning_starts: env steps of random allowed actions before learning starts
    :param batch_size: minibatch size (paper: 64)
    :param tau: soft update coefficient of the target networks (1 = hard copy)
    :param gamma: discount factor
    :param train_freq: update every ``train_freq`` steps or ``(n, "episode")`` (default: after each episode)
    :param gradient_steps: gradient steps per update, ``-1`` = as many as env steps collected
    :param replay_buffer_class: replay buffer class (default: SB3's ``ReplayBuffer``, ``NStepReplayBuffer``
        when ``n_steps > 1``)
    :param replay_buffer_kwargs: its keyword arguments
    :param n_steps: n-step returns for the bootstrap (Rainbow part, SB3's ``NStepReplayBuffer``); 1 = off
    :param target_update_interval: update the target networks every this many environment steps (paper: 4)
    :param exploration_fraction: fraction of training over which epsilon decays
    :param exploration_initial_eps: initial epsilon
    :param exploration_final_eps: final epsilon
    :param max_grad_norm: gradient clipping, applied per member (each member's gradient norm), ``None`` = off
    :param n_quantiles: ``N``, quantiles per action (cost grows as ``batch * N^2``)
    :param ucb_c: ``c``, the UCB exploration coefficient (>= 0) on normalised returns
    :param return_range: ``(low, high)`` return normalisation, or ``None`` for the running min/max of the
        episode returns observed so far
    :param stable_episodes: ``T_n``, episodes over which a member's TD error must stay below ``T_l`` (paper:
        40)
    :param stability_threshold: ``T_l`` in (0, 1], the TD-error threshold in units of the return scale (paper:
        0.0125)
    :param update_members: which members learn from each update: ``"active"`` (all active members, on the
        shared batch) or ``"explorer"`` (only the members that explored since the previous update)
    :param double_q: double-Q targets (Rainbow part): next action chosen by the online net, valued by the
        target
    :param dueling: dueling heads (Rainbow part)
    :param looser_check_observations: how many replay observations the looser-than relation is checked on,
        where the constraints do not declare it
    :param compile_loss: run the loss (online forward pass of the ensemble, gather of the taken actions and
        sb3-contrib's ``quantile_huber_loss``) and its backward pass through ``torch.compile``: fused kernels
        instead of a dozen ``(B, K, N, N)`` intermediates and per-layer bias/activation passes. The first
        update pays a few seconds of compilation. Falls back to the eager function, with a warning, where
        compilation is unavailable. The values are the same either way.
    :param stats_window_size: window of SB3's rollout statistics
    :param tensorboard_log: TensorBoard log folder (``None`` = off)
    :param policy_kwargs: keyword arguments of the policy (``net_arch`` defaults to ``[128, 128]``)
    :param verbose: 0 silent, 1 info (eliminations), 2 debug
    :param seed: random seed
    :param device: torch device
    :param _init_setup_model: whether to build the networks now (``False`` when loading)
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
        if update_members not in UPDATE_MEMBERS:
            raise ValueError(f"update_members must be one of {UPDATE_MEMBERS}, got {update_members!r}.")
        if not ucb_c >= 0:
            raise ValueError(f"ucb_c (the UCB coefficient c) must be >= 0, got {ucb_c!r}.")
        if int(n_quantiles) != n_quantiles or n_quantiles < 1:
            raise ValueError(f"n_quantiles must be a positive integer, got {n_quantiles!r}.")
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}.")
        if int(target_update_interval) != target_update_interval or target_update_interval < 1:
            raise ValueError(f"target_update_interval must be a positive integer, got {target_update_interval!r}.")
        # validates T_n and T_l with clear messages
        self.elimination_rule = EliminationRule(stable_episodes, stability_threshold)
        # validates the return range
        UCBScheduler(1, ucb_c, return_range)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=False,
            n_steps=n_steps,
            policy_kwargs=None if policy_kwargs is None else dict(policy_kwargs),  # HRLPC adds keys: copy
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            support_multi_env=True,
        )
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = int(target_update_interval)
        self.max_grad_norm = max_grad_norm
        self.n_quantiles = int(n_quantiles)
        self.ucb_c = float(ucb_c)
        self.return_range = None if return_range is None else (float(return_range[0]), float(return_range[1]))
        self.stable_episodes = int(stable_episodes)
        self.stability_threshold = float(stability_threshold)
        self.update_members = update_members
        self.double_q = bool(double_q)
        self.dueling = bool(dueling)
        self.looser_check_observations = int(looser_check_observations)
        self.compile_loss = bool(compile_loss)
        self.exploration_rate = 0.0
        self._n_calls = 0
        self.constraints: list[PolicyConstraint] = [] if constraints is None else list(constraints)

        # training state (filled by _setup_model, restored by load)
        self.members: list[MemberRecord] = []
        self.scheduler: UCBScheduler | None = None
        self.n_finished_episodes = 0
        self.n_successes = 0
        self.n_crashes = 0
        self.n_feedback_given = 0
        self._env_members = np.zeros(0, dtype=np.int64)
        self._acting_members = np.zeros(0, dtype=np.int64)
        self._episode_returns = np.zeros(0, dtype=np.float64)
        self._feedback_seen = np.zeros(0, dtype=np.int64)
        self._episode_steps: list[list[tuple]] = []
        # envs whose episode the scheduler callback has credited but whose last step SB3 has not stored yet
        self._credited_not_stored = np.zeros(0, dtype=bool)
        self._pending_episodes: list[tuple[int, dict[str, np.ndarray]]] = []
        self._explorers_since_update: set[int] = set()
        self._last_ucb = np.zeros(0)
        self._np_rng: np.random.Generator | None = None

        if _init_setup_model:
            self._check_inputs()
            for key, value in (("n_members", len(self.constraints)), ("n_quantiles", self.n_quantiles)):
                if key in self.policy_kwargs and self.policy_kwargs[key] != value:
                    raise ValueError(
                        f"policy_kwargs[{key!r}]={self.policy_kwargs[key]!r} conflicts with HRLPC's "
                        f"{key}={value}; "
                        f"drop it from policy_kwargs (HRLPC sets it)."
                    )
            if "dueling" in self.policy_kwargs and bool(self.policy_kwargs["dueling"]) != self.dueling:
                raise ValueError("policy_kwargs['dueling'] conflicts with HRLPC's dueling argument; drop one.")
            self.policy_kwargs.update(n_members=len(self.constraints), n_quantiles=self.n_quantiles, dueling=dueling)
            if "optimizer_class" not in self.policy_kwargs:
                # Adam with eps as sb3_contrib.QRDQN; the fused kernel where available (same maths, faster)
                self.policy_kwargs["optimizer_class"] = th.optim.Adam
                self.policy_kwargs["optimizer_kwargs"] = dict(eps=0.01 / batch_size)
                if self.device.type in ("cpu", "cuda"):
                    self.policy_kwargs["optimizer_kwargs"]["fused"] = True
            self._setup_model()

    # ------------------------------------------------------------------------------------------------ set up
    def _check_inputs(self) -> None:
        if not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(
                f"HRLPC needs a Discrete action space (its members are quantile Q-networks), got {self.action_space}."
            )
        if not isinstance(self.observation_space, spaces.Box) or len(self.observation_space.shape) != 1:
            raise ValueError(
                "HRLPC needs a 1-D Box observation space (constraints take (B, obs_dim) arrays), "
                f"got {self.observation_space}."
            )
        if len(self.constraints) == 0:
            raise ValueError(
                "HRLPC needs at least one constraint (one member per constraint), got none; pass e.g. "
                "constraints=[Unconstrained(env.action_space.n)]."
            )
        n_actions = int(self.action_space.n)
        names = set()
        for i, c in enumerate(self.constraints):
            if not isinstance(c, PolicyConstraint):
                raise TypeError(f"constraints[{i}] is a {type(c).__name__}, expected a PolicyConstraint.")
            if c.n_actions != n_actions:
                raise ValueError(
                    f"Constraint '{c.name}' has n_actions={c.n_actions} but the action space is "
                    f"{self.action_space} "
                    f"({n_actions} actions); build it with n_actions={n_actions}."
                )
            if c.name in names:
                raise ValueError(f"Two constraints are named '{c.name}'; member names must be unique.")
            names.add(c.name)
        if self.n_envs > 1 and self._train_freq_unit() == TrainFrequencyUnit.EPISODE:
            raise ValueError(
                f"train_freq={self.train_freq!r} counts episodes, which SB3 supports with one env only, "
                "but the env "
                f"has {self.n_envs} copies: use train_freq=(n, 'step') with several envs."
            )

    def _train_freq_unit(self) -> TrainFrequencyUnit:
        tf = self.train_freq
        if isinstance(tf, TrainFreq):
            return tf.unit
        if isinstance(tf, tuple):
            return TrainFrequencyUnit(tf[1])
        return TrainFrequencyUnit.STEP

    def _setup_model(self) -> None:
        loaded_rng = self._np_rng
        super()._setup_model()
        if isinstance(self.replay_buffer, ReplayBuffer) and self.replay_buffer.optimize_memory_usage:
            raise ValueError("HRLPC does not support optimize_memory_usage=True.")
        self.quantile_net = self.policy.quantile_net
        self.quantile_net_target = self.policy.quantile_net_target
        self._ensemble_params = [
            p for m in self.quantile_net.modules() if isinstance(m, EnsembleLinear) for p in m.parameters()
        ]
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        self._np_rng = loaded_rng if loaded_rng is not None else np.random.default_rng(self.seed)
        if not self.members:  # a fresh model (a loaded one brings its members)
            self.members = [MemberRecord(index=k, constraint=c) for k, c in enumerate(self.constraints)]
            self.scheduler = UCBScheduler(len(self.members), self.ucb_c, self.return_range)
            self._last_ucb = np.full(len(self.members), np.inf)

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed SB3's generators and HRLPC's own (allowed-action sampling)."""
        super().set_random_seed(seed)
        if seed is not None:
            self._np_rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------------------------------- members API
    @property
    def n_members(self) -> int:
        """``K``, the number of members (active or not)."""
        return len(self.members)

    def active_mask(self) -> np.ndarray:
        """``(K,)`` bool: which members are still active."""
        return np.array([m.active for m in self.members], dtype=bool)

    def member_index(self, member: int | str | None = None) -> int:
        """Resolve a member given by index, name or ``None`` (the best active member, :meth:`best_member`)."""
        if member is None:
            return self.best_member().index
        if isinstance(member, (int, np.integer)):
            if not 0 <= int(member) < self.n_members:
                raise IndexError(f"member index {member} out of range: HRLPC has {self.n_members} members.")
            return int(member)
        for m in self.members:
            if m.name == member:
                return m.index
        raise KeyError(f"No member named {member!r}; members are {[m.name for m in self.members]}.")

    def best_member(self) -> MemberRecord:
        """The active member with the highest mean return.

        Members without episodes rank last. Ties go to a member no other tied member is declared looser than,
        then to the earlier member.
        """
        active = [m for m in self.members if m.active]
        means = np.array([m.mean_return if m.n_episodes else -np.inf for m in active])
        tied = [m for m, v in zip(active, means, strict=False) if v == means.max()]
        for m in tied:
            if not any(o is not m and o.constraint.declared_looser_than(m.constraint) for o in tied):
                return m
        return tied[0]

    def members_table(self) -> str:
        """A printable table of the members (status, episodes, mean return, latest TD error, elimination)."""
        return members_table(self.members)

    # ---------------------------------------------------------------------------------------- observations
    def _check_obs(self, observation: np.ndarray, where: str) -> tuple[np.ndarray, bool]:
        obs = np.asarray(observation, dtype=np.float32)
        shape = self.observation_space.shape
        if obs.shape == shape:
            return obs[None], True
        if obs.ndim == 2 and obs.shape[1:] == shape:
            return obs, False
        raise ValueError(
            f"HRLPC.{where}: observation of shape {obs.shape} does not match the observation space "
            f"shape {shape}; "
            f"pass one observation {shape} or a batch (B, {shape[0]})."
        )

    def _raw(self, obs: np.ndarray) -> np.ndarray:
        """Observations as the constraints see them (VecNormalize undone)."""
        if self._vec_normalize_env is not None:
            return self._vec_normalize_env.unnormalize_obs(obs)
        return obs

    def _member_q_values(self, obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        """``(B, A)`` mean-quantile Q-values where row ``i`` is member ``members[i]``'s (online nets,
        network-input observations). Only the members named are computed (one, when acting with one env)."""
        unique, rows = np.unique(members, return_inverse=True)
        with th.inference_mode():
            obs_t = th.as_tensor(obs, dtype=th.float32, device=self.device)
            q = self.quantile_net.q_values(obs_t, th.as_tensor(unique, device=self.device)).cpu().numpy()
        return q[rows.reshape(-1), np.arange(len(obs))]

    def _rows_masks(self, raw_obs: np.ndarray, members: np.ndarray) -> np.ndarray:
        """Masks ``(B, A)`` where row ``i`` follows the constraint of member ``members[i]``."""
        if len(members) and np.all(members == members[0]):
            return self.members[int(members[0])].constraint.mask(raw_obs)
        masks = np.zeros((len(raw_obs), int(self.action_space.n)), dtype=bool)  # type: ignore[attr-defined]
        for k in np.unique(members):
            rows = members == k
            masks[rows] = self.members[int(k)].constraint.mask(raw_obs[rows])
        return masks

    # --------------------------------------------------------------------------------------------- predict
    def q_values(self, observation: np.ndarray, member: int | str | None = None) -> np.ndarray:
        """Mean-over-quantiles Q-values of one member, disallowed actions included (unmasked).

        :param observation: one observation or a batch ``(B, obs_dim)`` (as the network sees it)
        :param member: index or name of the member; ``None`` = the best active member
        :return: ``(B, n_actions)`` (``B = 1`` for one observation)
        """
        k = self.member_index(member)
        obs, _ = self._check_obs(observation, "q_values")
        return self._member_q_values(obs, np.full(len(obs), k))

    def predict(
        self,
        observation: np.ndarray,
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
        member: int | str | None = None,
        action_masks: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """The member's greedy action among the actions its constraint allows (epsilon-greedy if not
        deterministic).

        :param observation: one observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``
        :param state: unused (kept for SB3's interface)
        :param episode_start: unused (kept for SB3's interface)
        :param deterministic: greedy actions; otherwise a random allowed action with probability
            ``exploration_rate``, as SB3's DQN does
        :param member: index or name of the member; ``None`` = the best active member
        :param action_masks: masks ``(B, A)`` to use instead of the member's constraint (True = allowed), e.g.
            when the observation given is VecNormalize-normalised and the constraint needs the original one
        :return: the actions (shape ``()`` for one observation, ``(B,)`` for a batch) and ``state``
        """
        k = self.member_index(member)
        obs, single = self._check_obs(observation, "predict")
        if action_masks is None:
            masks = self.members[k].constraint.mask(obs)
        else:
            masks = np.asarray(action_masks, dtype=bool).reshape(len(obs), -1)
        q = self._member_q_values(obs, np.full(len(obs), k))
        actions = np.where(masks, q, -np.inf).argmax(axis=1)
        if not deterministic and self.exploration_rate > 0:
            explore = self._np_rng.random(len(obs)) < self.exploration_rate  # type: ignore[union-attr]
            if explore.any():
                actions[explore] = sample_allowed(masks[explore], self._np_rng)  # type: ignore[arg-type]
        if single:
            return np.asarray(actions[0]), state
        return actions, state

    # ------------------------------------------------------------------------------------------------ rollout
    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; the feedback counters of the old env's wrappers are forgotten."""
        super().set_env(env, force_reset=force_reset)
        self._feedback_seen = np.zeros(self.n_envs, dtype=np.int64)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each env's exploring member acts epsilon-greedily among its own allowed actions."""
        assert self._last_obs is not None, "self._last_obs was not set"
        obs = np.asarray(self._last_obs)
        raw = self._last_original_obs if self._vec_normalize_env is not None else obs
        members = self._env_members
        self._acting_members = members.copy()  # who takes this step's actions (the pick may change at on_step)
        self._explorers_since_update.update(int(k) for k in np.unique(members))
        masks = self._rows_masks(np.asarray(raw, dtype=np.float32), members)
        rng = self._np_rng
        if self.num_timesteps < learning_starts:
            actions = sample_allowed(masks, rng)  # type: ignore[arg-type]
        else:
            explore = rng.random(n_envs) < self.exploration_rate  # type: ignore[union-attr]
            actions = np.zeros(n_envs, dtype=np.int64)
            if not explore.all():
                q = self._member_q_values(obs, members)  # only the exploring members' networks
                actions = np.where(masks, q, -np.inf).argmax(axis=1)
            if explore.any():
                actions[explore] = sample_allowed(masks[explore], rng)  # type: ignore[arg-type]
        return actions, actions

    def _on_step(self) -> None:
        """Target-network update every ``target_update_interval`` env steps and the epsilon schedule (as
        DQN)."""
        self._n_calls += 1
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.quantile_net.parameters(), self.quantile_net_target.parameters(), self.tau)
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store the transition (SB3) and keep it, with the member that took it, for the episode's TD error.

        The episode's return, the bandit and the next pick are handled by
        :class:`~sb3_hrlpc.hrlpc.scheduler.UCBSchedulerCallback`, which runs just before this.
        """
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # read back exactly what the buffer stored (raw observations, terminal observation, timeout handling)
        idx = (replay_buffer.pos - 1) % replay_buffer.buffer_size
        obs = replay_buffer.observations[idx]
        next_obs = replay_buffer.next_observations[idx]
        terminated = replay_buffer.dones[idx] * (1.0 - replay_buffer.timeouts[idx])
        acts = replay_buffer.actions[idx].reshape(self.n_envs)
        rews = replay_buffer.rewards[idx]
        for i in range(self.n_envs):
            self._episode_steps[i].append((obs[i].copy(), next_obs[i].copy(), acts[i], rews[i], terminated[i]))
            if dones[i]:
                self._close_episode(i, int(self._acting_members[i]))
                self._credited_not_stored[i] = False

    def _close_unstored_episodes(self) -> None:
        """Close the episodes that ended at the step where a callback stopped training.

        When a callback's ``on_step`` returns ``False`` (``StopTrainingOnMaxEpisodes`` does so at an episode's
        end), SB3 leaves ``collect_rollouts`` before it stores that step. The scheduler callback has already
        credited the episode, so it is queued here for its TD error without its last step; otherwise a later
        ``learn(reset_num_timesteps=False)`` would merge its steps into the next member's episode.
        """
        for i in np.flatnonzero(self._credited_not_stored):
            k = int(self._acting_members[i])
            if self._episode_steps[i]:
                self._close_episode(int(i), k)
            else:  # a one-step episode: nothing stored
                self.members[k].td_errors.append(float("nan"))
            self._credited_not_stored[i] = False

    def _close_episode(self, env_idx: int, k: int) -> None:
        """Queue env ``env_idx``'s finished episode, explored by member ``k``, for its TD error (computed after
        the update that follows, in :meth:`_process_finished_episodes`)."""
        steps = self._episode_steps[env_idx]
        episode = {
            "obs": np.stack([s[0] for s in steps]),
            "next_obs": np.stack([s[1] for s in steps]),
            "actions": np.array([s[2] for s in steps], dtype=np.int64),
            "rewards": np.array([s[3] for s in steps], dtype=np.float32),
            "terminated": np.array([s[4] for s in steps], dtype=np.float32),
        }
        if self.num_timesteps > self.learning_starts:
            self._pending_episodes.append((k, episode))
        else:
            self.members[k].td_errors.append(float("nan"))  # no update yet: not a meaningful TD error
        self._episode_steps[env_idx] = []

    def _pick(self, env_idx: int) -> None:
        assert self.scheduler is not None
        active = self.active_mask()
        self._last_ucb = self.scheduler.ucb_values(active)
        self._env_members[env_idx] = self.scheduler.pick(active)

    def _restart_episodes(self) -> None:
        """The env was reset: abandon running episodes and pick a member for each env."""
        assert self.scheduler is not None
        for k in self._env_members:
            if self.scheduler.n_started[k] > self.scheduler.n_finished[k]:
                self.scheduler.abandon(int(k))
        self._env_members = np.zeros(self.n_envs, dtype=np.int64)
        self._episode_returns = np.zeros(self.n_envs, dtype=np.float64)
        self._episode_steps = [[] for _ in range(self.n_envs)]
        self._credited_not_stored = np.zeros(self.n_envs, dtype=bool)
        if len(self._feedback_seen) != self.n_envs:
            self._feedback_seen = np.zeros(self.n_envs, dtype=np.int64)
        for i in range(self.n_envs):
            self._pick(i)
        self._acting_members = self._env_members.copy()

    # ------------------------------------------------------------------------------------------------- loggin
    def _record_member_logs(self) -> None:
        for m in self.members:
            tag = f"members/{m.name}"
            if m.n_episodes:
                self.logger.record(f"{tag}/mean_return", m.mean_return, exclude="stdout")
            ucb = self._last_ucb[m.index] if m.index < len(self._last_ucb) else np.nan
            if np.isfinite(ucb):
                self.logger.record(f"{tag}/ucb", float(ucb), exclude="stdout")
            self.logger.record(f"{tag}/episodes", m.n_episodes, exclude="stdout")
            if m.td_errors and np.isfinite(m.td_errors[-1]):
                self.logger.record(f"{tag}/td_error", m.td_errors[-1], exclude="stdout")
            self.logger.record(f"{tag}/active", int(m.active), exclude="stdout")
        self.logger.record("hrlpc/episodes", self.n_finished_episodes)
        self.logger.record("hrlpc/successes", self.n_successes)
        self.logger.record("hrlpc/crashes", self.n_crashes)
        self.logger.record("hrlpc/feedback_given", self.n_feedback_given)
        self.logger.record("hrlpc/active_members", int(self.active_mask().sum()))

    # ------------------------------------------------------------------------------------------------ trainin
    def _learning_members(self) -> np.ndarray:
        active = self.active_mask()
        if self.update_members == "explorer":
            explorers = np.zeros_like(active)
            explorers[list(self._explorers_since_update)] = True
            if (active & explorers).any():
                active = active & explorers
        return np.flatnonzero(active)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """Gradient steps on the learning members, all on the same sampled batches.

        The target networks do not change within one call (they are refreshed between env steps, in
        :meth:`_on_step`, as in SB3's DQN), so the bootstrap targets of up to ``STEPS_PER_DRAW`` gradient
        steps are computed together: one replay draw of ``n * batch_size`` transitions (independent uniform
        draws, the same distribution as ``n`` separate draws of ``batch_size``), one mask call per
        constraint and one forward pass of the target ensemble. The values are those of computing each step
        on its own. With ``double_q`` the online net, which changes every step, chooses the next action, so
        the targets are computed step by step.
        """
        assert self.replay_buffer is not None
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        learners = self._learning_members()
        rows = None if len(learners) == self.n_members else th.as_tensor(learners, device=self.device)
        frozen = np.flatnonzero(~np.isin(np.arange(self.n_members), learners))
        frozen_t = th.as_tensor(frozen, device=self.device)
        losses = []
        done = 0
        while done < gradient_steps:
            n = min(self.STEPS_PER_DRAW, gradient_steps - done)
            draw = self.replay_buffer.sample(batch_size * n, env=self._vec_normalize_env)
            masks = self._next_state_masks(draw.next_observations, learners)
            targets = None if self.double_q else self._target_quantiles(draw, learners, masks)
            for j in range(n):
                part = slice(j * batch_size, (j + 1) * batch_size)
                if targets is None:
                    batch = ReplayBufferSamples(*(None if x is None else x[part] for x in draw))  # type: ignore[arg-type]
                    target = self._target_quantiles(batch, learners, masks[:, part])
                else:
                    target = targets[:, part].contiguous()  # one memory layout: no recompilation
                loss = self._online_loss(draw.observations[part], draw.actions[part], target, rows)
                losses.append(loss.detach())
                self.policy.optimizer.zero_grad()
                loss.backward()
                if self.max_grad_norm is not None:
                    self._clip_grad_per_member(self.max_grad_norm)
                saved = [p.data[frozen_t].clone() for p in self._ensemble_params] if len(frozen) else []
                self.policy.optimizer.step()
                for p, s in zip(self._ensemble_params, saved, strict=False):
                    p.data[frozen_t] = s  # non-learning members stay exactly as they were (no optimizer drift)
            done += n
        self._n_updates += gradient_steps
        self._explorers_since_update = set()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if losses:
            self.logger.record("train/loss", th.stack(losses).mean().item())

    def _next_state_masks(self, next_observations: th.Tensor, learners: np.ndarray) -> th.Tensor:
        """``(L, B, A)`` bool: the actions ``C_k(s')`` allows, for each learning member ``k`` and sampled
        next observation (constraints see raw observations: VecNormalize is undone)."""
        next_raw = self._raw(next_observations.cpu().numpy())
        masks = np.stack([self.members[k].constraint.mask(next_raw) for k in learners])
        return th.as_tensor(masks, device=self.device)

    def _target_quantiles(
        self, data: ReplayBufferSamples, learners: np.ndarray, masks: th.Tensor | None = None
    ) -> th.Tensor:
        """Bootstrap targets ``(L, B, N)`` of the learning members on one sampled batch.

        ``r + gamma^n (1 - done) Z_target^k(s', a*)`` with ``a*`` the argmax over the actions ``C_k(s')``
        allows of the mean quantile of the target net (of the online net when ``double_q``).

        :param data: the sampled transitions
        :param learners: indices of the ``L`` learning members
        :param masks: ``(L, B, A)`` next-state masks (computed from the constraints when not given)
        """
        discounts = data.discounts if data.discounts is not None else self.gamma
        b = data.observations.shape[0]
        all_learn = len(learners) == self.n_members
        rows = th.as_tensor(learners, device=self.device)
        if masks is None:
            masks = self._next_state_masks(data.next_observations, learners)
        with th.no_grad():
            next_quantiles = self.quantile_net_target(data.next_observations)
            if not all_learn:
                next_quantiles = next_quantiles[rows]
            if self.double_q:
                chooser = self.quantile_net(data.next_observations)
                chooser = chooser if all_learn else chooser[rows]
            else:
                chooser = next_quantiles
            next_actions = masked_argmax(chooser.mean(dim=2), masks)  # (L, B)
            index = next_actions[:, :, None, None].expand(len(learners), b, self.n_quantiles, 1)
            next_quantiles = next_quantiles.gather(dim=3, index=index).squeeze(3)  # (L, B, N)
            if isinstance(discounts, th.Tensor):
                discounts = discounts.view(1, b, 1)
            return data.rewards.view(1, b, 1) + (1 - data.dones.view(1, b, 1)) * discounts * next_quantiles

    def _online_loss(
        self, observations: th.Tensor, actions: th.Tensor, target: th.Tensor, rows: th.Tensor | None
    ) -> th.Tensor:
        """The summed quantile Huber loss of the learning members on one batch (:func:`member_losses`, through
        ``torch.compile`` when ``compile_loss``, with an eager fallback)."""
        if self.compile_loss:
            try:
                return _compiled_member_losses()(self.quantile_net, observations, actions, target, rows)
            except Exception as e:
                # no compiler or an unsupported platform: the eager function gives the same values
                warnings.warn(f"torch.compile of the HRLPC loss failed ({e!r}); using the eager loss.")
                self.compile_loss = False
        return member_losses(self.quantile_net, observations, actions, target, rows)

    def _clip_grad_per_member(self, max_norm: float) -> None:
        params = [p for p in self._ensemble_params if p.grad is not None]
        if not params:
            return
        sq = sum(p.grad.pow(2).flatten(1).sum(dim=1) for p in params)  # type: ignore[union-attr]
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for p in params:
            p.grad.mul_(scale.view(-1, *([1] * (p.grad.ndim - 1))))  # type: ignore[union-attr]

    # ----------------------------------------------------------------------------------- TD error, eliminatio
    def episode_td_error(self, member: int | str, episode: dict[str, np.ndarray]) -> float:
        """``delta_tau^k`` of one episode, normalised by the return scale.

        :param member: the member ``k``
        :param episode: arrays ``obs``, ``next_obs`` (raw), ``actions``, ``rewards``, ``terminated``
        :return: ``mean |r + gamma (1 - terminated) max_{a' in C_k(s')} Q^k(s', a') - Q^k(s, a)| / scale``
        """
        k = self.member_index(member)
        obs, next_obs = episode["obs"], episode["next_obs"]
        n = len(obs)
        net_in = np.concatenate([obs, next_obs]).astype(np.float32)
        if self._vec_normalize_env is not None:
            net_in = self._vec_normalize_env.normalize_obs(net_in)
        with th.no_grad():
            q = self.quantile_net.q_values(th.as_tensor(net_in, device=self.device))[k]
        q_sa = q[:n].gather(1, th.as_tensor(episode["actions"], device=self.device).long().view(-1, 1)).squeeze(1)
        masks = th.as_tensor(self.members[k].constraint.mask(next_obs), device=self.device)
        next_v = masked_max(q[n:], masks)
        rewards = th.as_tensor(episode["rewards"], device=self.device)
        not_done = 1.0 - th.as_tensor(episode["terminated"], device=self.device)
        delta = (rewards + self.gamma * not_done * next_v - q_sa).abs().mean().item()
        assert self.scheduler is not None
        return float(delta / self.scheduler.scale)

    def _process_finished_episodes(self) -> None:
        """TD errors of the episodes finished before the latest update, then the elimination check."""
        if not self._pending_episodes:
            return
        for k, episode in self._pending_episodes:
            self.members[k].td_errors.append(self.episode_td_error(k, episode))
        self._pending_episodes = []
        self._check_elimination()
        self._record_member_logs()

    def _replay_observations(self) -> np.ndarray | None:
        """A sample of raw replay observations for the looser-than check."""
        if self.replay_buffer is None or self.replay_buffer.size() == 0:
            return None
        stored = self.replay_buffer.observations[: self.replay_buffer.size()]
        stored = stored.reshape(-1, stored.shape[-1])
        n = min(self.looser_check_observations, len(stored))
        rows = self._np_rng.choice(len(stored), size=n, replace=False)  # type: ignore[union-attr]
        return stored[rows].astype(np.float32)

    def _check_elimination(self) -> None:
        active = self.active_mask()
        if not any(m.active and self.elimination_rule.is_stable(m.td_errors) for m in self.members):
            return
        decisions = self.elimination_rule(
            [m.constraint for m in self.members],
            active,
            [m.mean_return for m in self.members],
            [m.td_errors for m in self.members],
            observations=self._replay_observations(),
        )
        for d in decisions:
            record = self.members[d.index]
            record.active = False
            record.eliminated_reason = d.reason
            record.eliminated_at_episode = self.n_finished_episodes
            record.eliminated_at_timestep = self.num_timesteps
            message = f"HRLPC: eliminated member '{record.name}' at episode {self.n_finished_episodes}: {d.reason}"
            logger.info(message)
            if self.verbose >= 1:
                print(message)
        if decisions:
            self.logger.record("hrlpc/eliminated", int((~self.active_mask()).sum()))

    # ------------------------------------------------------------------------------------------------ learn
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        resets = reset_num_timesteps or self._last_obs is None or len(self._env_members) != self.n_envs
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if resets:
            self._restart_episodes()
        elif len(self._credited_not_stored) != self.n_envs:  # a model saved before this attribute existed
            self._credited_not_stored = np.zeros(self.n_envs, dtype=bool)
        return out

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback set-up with :class:`~sb3_hrlpc.hrlpc.scheduler.UCBSchedulerCallback` in front of the
        user's callbacks."""
        if callback is None:
            callback = []
        elif isinstance(callback, CallbackList):
            callback = list(callback.callbacks)
        elif not isinstance(callback, list):
            callback = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
        return super()._init_callback([UCBSchedulerCallback(), *callback], progress_bar)

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: Any = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        # the previous update (if any) is done: the TD errors of the episodes before it can be computed now
        self._process_finished_episodes()
        return super().collect_rollouts(
            env, callback, train_freq, replay_buffer, action_noise, learning_starts, log_interval
        )

    def learn(
        self: SelfHRLPC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "HRLPC",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfHRLPC:
        """Train for ``total_timesteps`` env steps (SB3's ``learn``); returns the model."""
        super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
        self._close_unstored_episodes()
        self._process_finished_episodes()
        return self

    # -------------------------------------------------------------------------------------------- save / load
    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "quantile_net",
            "quantile_net_target",
            "_ensemble_params",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfHRLPC], path: str | pathlib.Path | io.BufferedIOBase, *args: Any, **kwargs: Any
    ) -> SelfHRLPC:
        """Load a model saved with :meth:`save` (SB3's ``load``: same arguments, ``env``, ``device``,
        ``custom_objects``, ...), with the members, the bandit and the elimination state.

        The file is checked first: a missing, truncated or damaged file, or a model of another algorithm (say
        ``sb3_contrib.QRDQN``), is a :class:`ValueError` that says what is wrong, and nothing is loaded.
        """
        check_model_file(
            path, cls.__name__, ("constraints", "members", "scheduler"), hint="e.g. MaskableQRDQN.load or QRDQN.load"
        )
        return super().load(path, *args, **kwargs)
