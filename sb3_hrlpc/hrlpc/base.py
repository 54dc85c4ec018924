"""The base class of HRLPC: SB3's off-policy rollouts for an ensemble of members that explore whole episodes."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn

from sb3_hrlpc.common.masking import sample_allowed
from sb3_hrlpc.hrlpc import checks
from sb3_hrlpc.hrlpc import members as records
from sb3_hrlpc.hrlpc.elimination import sample_observations
from sb3_hrlpc.hrlpc.episodes import EpisodeTracker, last_stored_step
from sb3_hrlpc.hrlpc.members import MemberRecord
from sb3_hrlpc.hrlpc.policies import HRLPCPolicy
from sb3_hrlpc.hrlpc.scheduler import UCBScheduler, with_scheduler_callback

__all__ = ["EpisodicEnsembleAlgorithm"]


class EpisodicEnsembleAlgorithm(OffPolicyAlgorithm):
    """An off-policy algorithm over an ensemble of members, one of which explores each whole episode.

    It holds the rollouts and the member queries; the subclass brings the networks, ``train``, ``_on_step``,
    :meth:`_process_finished_episodes`, and sets up :attr:`members` and :attr:`scheduler`.
    """

    policy: HRLPCPolicy
    exploration_rate: float
    looser_check_observations: int

    def _init_episode_state(self) -> None:
        """Empty members, bandit, episodes and counters (filled by ``_setup_model`` or ``load``)."""
        self.members: list[MemberRecord] = []
        self.scheduler: UCBScheduler | None = None
        self.episodes = EpisodeTracker()
        self.n_finished_episodes = self.n_successes = self.n_crashes = self.n_feedback_given = 0
        self._explorers_since_update: set[int] = set()  # the members that took an action since the latest update
        self._last_ucb = np.zeros(0)  # the bandit's UCB values at the latest pick
        self._np_rng: np.random.Generator | None = None  # the ensemble's own generator (allowed-action sampling)

    # members
    @property
    def n_members(self) -> int:
        """``K``, the number of members (active or not)."""
        return len(self.members)

    def active_mask(self) -> np.ndarray:
        """``(K,)`` bool: which members are still active."""
        return np.array([m.active for m in self.members], dtype=bool)

    def member_index(self, member: int | str | None = None) -> int:
        """The index of a member given by index, name or ``None`` (the best active member).

        :raises IndexError: for an index out of range
        :raises KeyError: for a name no member has
        """
        return self.best_member().index if member is None else records.find_member(self.members, member)

    def best_member(self) -> MemberRecord:
        """The active member with the highest recent mean return (:func:`~sb3_hrlpc.hrlpc.members.best_member`)."""
        return records.best_member(self.members)

    def q_values(self, observation: np.ndarray, member: int | str | None = None) -> np.ndarray:
        """Mean-over-quantiles Q-values of one member, disallowed actions included (unmasked).

        :param observation: one observation or a batch ``(B, obs_dim)`` (as the network sees it)
        :param member: index or name of the member; ``None`` = the best active member
        :return: ``(B, n_actions)`` (``B = 1`` for one observation)
        """
        k = self.member_index(member)
        obs, _ = checks.check_observation(observation, self.observation_space, "q_values")  # type: ignore[arg-type]
        return self.policy.member_q_values(obs, np.full(len(obs), k))

    def members_table(self, observations: np.ndarray | None = None) -> str:
        """A printable members table with each one's mean allowed actions on raw ``observations`` (default: replay)."""
        return records.members_table(self.members, self.mean_allowed_actions(observations))

    def mean_allowed_actions(self, observations: np.ndarray | None = None) -> np.ndarray | None:
        """``(K,)`` mean allowed actions per member on ``observations`` (default: replay sample; ``None`` if empty)."""
        if observations is None:
            observations = self._sample_observations()
        return None if observations is None else records.mean_allowed_actions(self.members, observations)

    def _sample_observations(self) -> np.ndarray | None:
        """``looser_check_observations`` raw replay observations (looser-than check, tables)."""
        return sample_observations(self.replay_buffer, self.looser_check_observations, self._np_rng)  # type: ignore[arg-type]

    def _raw(self, obs: np.ndarray) -> np.ndarray:
        """Observations as the constraints see them (VecNormalize undone)."""
        return obs if self._vec_normalize_env is None else self._vec_normalize_env.unnormalize_obs(obs)

    # episodes
    def start_episode(self, env_idx: int) -> int:
        """Pick (UCB, among active members) and return the member exploring env ``env_idx``'s next episode."""
        assert self.scheduler is not None
        active = self.active_mask()
        self._last_ucb = self.scheduler.ucb_values(active)
        k = self.scheduler.pick(active)
        self.episodes.start(env_idx, k)
        return k

    def record_member_logs(self) -> None:
        """Record each member's scalars and the run's totals."""
        totals = dict(episodes=self.n_finished_episodes, successes=self.n_successes, crashes=self.n_crashes)
        totals.update(feedback_given=self.n_feedback_given, active_members=int(self.active_mask().sum()))
        records.record_member_logs(self.logger, self.members, self._last_ucb, totals)

    def _process_finished_episodes(self) -> None:
        """Handle ``episodes.pop_finished()``; called before each rollout and at the end of :meth:`learn`."""
        raise NotImplementedError()

    # SB3 hooks
    def _setup_model(self) -> None:
        """SB3's set-up and the ensemble's own generator (a loaded model keeps its own)."""
        loaded_rng = self._np_rng
        super()._setup_model()
        if isinstance(self.replay_buffer, ReplayBuffer) and self.replay_buffer.optimize_memory_usage:
            # the episodes are read back from the buffer's next observations (last_stored_step)
            raise ValueError(f"{type(self).__name__} does not support optimize_memory_usage=True.")
        self._np_rng = loaded_rng if loaded_rng is not None else np.random.default_rng(self.seed)

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed SB3's generators and the ensemble's own."""
        super().set_random_seed(seed)
        if seed is not None:
            self._np_rng = np.random.default_rng(seed)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; the feedback counters of the old env's wrappers are forgotten."""
        super().set_env(env, force_reset=force_reset)
        self.episodes.forget_feedback_counts(self.n_envs)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each env's exploring member acts epsilon-greedily among its own allowed actions."""
        assert self._last_obs is not None, "self._last_obs was not set"
        obs = np.asarray(self._last_obs)
        raw = self._last_original_obs if self._vec_normalize_env is not None else obs
        members = self.episodes.act()  # who takes this step's actions (the pick may change at on_step)
        self._explorers_since_update.update(int(k) for k in np.unique(members))
        masks = records.member_masks(self.members, np.asarray(raw, dtype=np.float32), members, self.action_space.n)  # type: ignore[attr-defined]
        if self.num_timesteps < learning_starts:
            actions = sample_allowed(masks, self._np_rng)
        else:
            explore = self._np_rng.random(n_envs) < self.exploration_rate  # type: ignore[union-attr]
            actions = self.policy.allowed_actions(obs, members, masks, explore, self._np_rng)  # type: ignore[arg-type]
        return actions, actions

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store the transition (SB3) and hand what the buffer stored to :attr:`episodes`."""
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        step = last_stored_step(replay_buffer, self.n_envs)
        self.episodes.store(step, dones, for_td_error=self.num_timesteps > self.learning_starts)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        resets = reset_num_timesteps or self._last_obs is None or self.episodes.n_envs != self.n_envs
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if resets:  # the env was reset: abandon the running episodes, pick a member for each env
            assert self.scheduler is not None
            self.scheduler.abandon_running(self.episodes.members)
            self.episodes.restart(self.n_envs)
            for i in range(self.n_envs):
                self.start_episode(i)
            self.episodes.act()
        return out

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's callback set-up with a :class:`~sb3_hrlpc.hrlpc.scheduler.UCBSchedulerCallback` first."""
        return super()._init_callback(with_scheduler_callback(callback), progress_bar)

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> RolloutReturn:
        """SB3's ``collect_rollouts`` after processing the episodes finished before the previous update."""
        self._process_finished_episodes()
        return super().collect_rollouts(*args, **kwargs)
