"""HRLPC's episode bookkeeping: which member explores each env's episode, its running return, its stored steps,
and the finished episodes waiting for their TD error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer


@dataclass
class FinishedEpisode:
    """One finished episode, explored by one member, as the replay buffer stored it.

    :param member: the member ``k`` that explored (took every action of) the episode
    :param steps: arrays ``obs``, ``next_obs`` (raw), ``actions``, ``rewards``, ``terminated``; ``None`` when no
        step was stored (a one-step episode cut off by a callback)
    :param for_td_error: whether its TD error means something (learning had started when it ended)
    """

    member: int
    steps: dict[str, np.ndarray] | None
    for_td_error: bool


class EpisodeTracker:
    """Per-env episodes of HRLPC from the member's pick to the TD error.

    One episode's life: :meth:`start` (a member is picked for the env), :meth:`act` at every action (the member
    that takes it), :meth:`add_rewards` at every step, :meth:`finish` when the env reports ``done`` (the return
    is credited; the scheduler callback does this before SB3 stores the step), :meth:`store` when SB3 has
    stored the step (the episode is then closed and queued), and :meth:`pop_finished` hands the queued
    episodes out for their TD error. :meth:`close_cut_off` closes the episodes credited but never stored,
    because a callback stopped training at their last step.

    Read-only views: ``members`` ``(n_envs,)``, the member exploring each env's current (or next) episode;
    ``acting_members``, the member that took each env's latest action (it differs from ``members`` between an
    episode's end and its last step's storing); ``returns``, each env's running (original, un-normalised) return.
    """

    members: np.ndarray
    acting_members: np.ndarray
    returns: np.ndarray

    def __init__(self) -> None:
        self._feedback_seen = np.zeros(0, dtype=np.int64)
        self._finished: list[FinishedEpisode] = []
        self.restart(0)

    def restart(self, n_envs: int) -> None:
        """Forget every running episode and track ``n_envs`` envs (each needs :meth:`start` next)."""
        self.members = np.zeros(n_envs, dtype=np.int64)
        self.acting_members = np.zeros(n_envs, dtype=np.int64)
        self.returns = np.zeros(n_envs, dtype=np.float64)
        self._steps: list[list[tuple]] = [[] for _ in range(n_envs)]
        self._credited_not_stored = np.zeros(n_envs, dtype=bool)
        if len(self._feedback_seen) != n_envs:
            self.forget_feedback_counts(n_envs)

    @property
    def n_envs(self) -> int:
        """How many envs are tracked."""
        return len(self.members)

    def start(self, env_idx: int, member: int) -> None:
        """Member ``member`` explores env ``env_idx``'s next episode."""
        self.members[env_idx] = member

    def act(self) -> np.ndarray:
        """The members that take this step's actions, one per env (remembered for :meth:`store`)."""
        self.acting_members = self.members.copy()
        return self.acting_members

    def add_rewards(self, rewards: np.ndarray) -> None:
        """Add one step's rewards ``(n_envs,)`` to the running returns."""
        self.returns += np.asarray(rewards, dtype=np.float64).reshape(-1)

    def finish(self, env_idx: int) -> tuple[int, float]:
        """Credit env ``env_idx``'s finished episode: return ``(member, episode return)`` and reset the return.

        The episode's last step is not stored yet: :meth:`store` closes it (or :meth:`close_cut_off`).
        """
        episode_return = float(self.returns[env_idx])
        self.returns[env_idx] = 0.0
        self._credited_not_stored[env_idx] = True
        return int(self.members[env_idx]), episode_return

    def store(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        dones: np.ndarray,
        for_td_error: bool,
    ) -> None:
        """Keep one stored step of every env ``(n_envs, ...)``; close the episodes that ended (``dones``).

        :param for_td_error: whether the episodes that end here get a TD error (learning has started)
        """
        for i in range(self.n_envs):
            self._steps[i].append((obs[i].copy(), next_obs[i].copy(), actions[i], rewards[i], terminated[i]))
            if dones[i]:
                self._close(i, for_td_error)

    def close_cut_off(self, for_td_error: bool) -> None:
        """Close the episodes credited by :meth:`finish` whose last step was never stored.

        When a callback's ``on_step`` returns ``False`` (``StopTrainingOnMaxEpisodes`` does so at an episode's
        end), SB3 leaves ``collect_rollouts`` before it stores that step; the episode is queued without it, so
        that a later ``learn(reset_num_timesteps=False)`` does not merge its steps into the next member's.
        """
        for i in np.flatnonzero(self._credited_not_stored):
            self._close(int(i), for_td_error and bool(self._steps[i]))

    def new_feedback(self, env_idx: int, running_count: int) -> int:
        """How many episodes got human feedback since env ``env_idx``'s previous report.

        :param running_count: :class:`~sb3_hrlpc.envs.HumanFeedback`'s running count (``info["feedback_given"]``);
            a smaller count than before means a new wrapper, whose count starts again
        """
        last = int(self._feedback_seen[env_idx])
        self._feedback_seen[env_idx] = running_count
        return running_count - last if running_count >= last else running_count

    def forget_feedback_counts(self, n_envs: int) -> None:
        """Forget the feedback counts of the env's wrappers (a new env is set)."""
        self._feedback_seen = np.zeros(n_envs, dtype=np.int64)

    def pop_finished(self) -> list[FinishedEpisode]:
        """The episodes closed since the previous call, in the order they ended."""
        finished, self._finished = self._finished, []
        return finished

    def _close(self, env_idx: int, for_td_error: bool) -> None:
        steps = self._steps[env_idx]
        arrays = None
        if steps:
            arrays = {
                "obs": np.stack([s[0] for s in steps]),
                "next_obs": np.stack([s[1] for s in steps]),
                "actions": np.array([s[2] for s in steps], dtype=np.int64),
                "rewards": np.array([s[3] for s in steps], dtype=np.float32),
                "terminated": np.array([s[4] for s in steps], dtype=np.float32),
            }
        self._finished.append(FinishedEpisode(int(self.acting_members[env_idx]), arrays, for_td_error))
        self._steps[env_idx] = []
        self._credited_not_stored[env_idx] = False


def last_stored_step(replay_buffer: ReplayBuffer, n_envs: int) -> tuple[np.ndarray, ...]:
    """What the replay buffer stored at its latest step, every env's: ``(obs, next_obs, actions, rewards,
    terminated)``, for :meth:`EpisodeTracker.store` (read back, so that the episodes hold exactly the buffer's data:
    raw observations, the terminal observation, the timeout handling)."""
    idx = (replay_buffer.pos - 1) % replay_buffer.buffer_size
    return (
        replay_buffer.observations[idx],
        replay_buffer.next_observations[idx],
        replay_buffer.actions[idx].reshape(n_envs),
        replay_buffer.rewards[idx],
        replay_buffer.dones[idx] * (1.0 - replay_buffer.timeouts[idx]),  # terminated
    )
