"""HRLPC's episode bookkeeping: each env's exploring member, running return and stored steps, until the TD error."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer


@dataclass
class FinishedEpisode:
    """One finished episode, as the replay buffer stored it.

    :param member: the member ``k`` that took its actions
    :param steps: arrays ``obs``, ``next_obs`` (raw), ``actions``, ``rewards``, ``terminated`` (``None``: no step)
    :param for_td_error: whether learning had started when it ended
    """

    member: int
    steps: dict[str, np.ndarray] | None
    for_td_error: bool


class EpisodeTracker:
    """Per-env episodes of HRLPC from the member's pick to the TD error.

    Life of an episode: :meth:`start`, :meth:`act` and :meth:`add_rewards` each step, :meth:`finish` at ``done``
    (return credited, before SB3 stores the step), :meth:`store` (closed and queued), :meth:`pop_finished`.
    Read-only: ``members`` (each env's current or next explorer), ``acting_members`` (who took the latest
    action), ``returns`` (running original returns), all ``(n_envs,)``.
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
        """Credit env ``env_idx``'s finished episode: return ``(member, return)``; :meth:`store` closes it."""
        episode_return = float(self.returns[env_idx])
        self.returns[env_idx] = 0.0
        self._credited_not_stored[env_idx] = True
        return int(self.members[env_idx]), episode_return

    def store(self, step: tuple[np.ndarray, ...], dones: np.ndarray, for_td_error: bool) -> None:
        """Keep one stored step of every env (:func:`last_stored_step`); close the episodes that ended (``dones``)."""
        obs, next_obs, actions, rewards, terminated = step
        for i in range(self.n_envs):
            self._steps[i].append((obs[i].copy(), next_obs[i].copy(), actions[i], rewards[i], terminated[i]))
            if dones[i]:
                self._close(i, for_td_error)

    def close_cut_off(self, for_td_error: bool) -> None:
        """Close the episodes credited by :meth:`finish` whose last step a stopping callback kept SB3 from storing."""
        for i in np.flatnonzero(self._credited_not_stored):
            self._close(int(i), for_td_error and bool(self._steps[i]))

    def new_feedback(self, env_idx: int, running_count: int) -> int:
        """Episodes that got feedback since env ``env_idx``'s previous report.

        :param running_count: ``info["feedback_given"]`` of ``HumanFeedback`` (a drop means a new wrapper)
        """
        last = int(self._feedback_seen[env_idx])
        self._feedback_seen[env_idx] = running_count
        return running_count - last if running_count >= last else running_count

    def forget_feedback_counts(self, n_envs: int) -> None:
        """Forget the feedback counts (a new env is set)."""
        self._feedback_seen = np.zeros(n_envs, dtype=np.int64)

    def pop_finished(self) -> list[FinishedEpisode]:
        """The episodes closed since the previous call, in the order they ended."""
        finished, self._finished = self._finished, []
        return finished

    def _close(self, env_idx: int, for_td_error: bool) -> None:
        steps = self._steps[env_idx]
        arrays = None
        if steps:
            obs, next_obs, actions, rewards, terminated = ([s[i] for s in steps] for i in range(5))
            arrays = dict(obs=np.stack(obs), next_obs=np.stack(next_obs), actions=np.array(actions, dtype=np.int64))
            arrays.update(rewards=np.array(rewards, np.float32), terminated=np.array(terminated, np.float32))
        self._finished.append(FinishedEpisode(int(self.acting_members[env_idx]), arrays, for_td_error))
        self._steps[env_idx] = []
        self._credited_not_stored[env_idx] = False


def last_stored_step(replay_buffer: ReplayBuffer, n_envs: int) -> tuple[np.ndarray, ...]:
    """``(obs, next_obs, actions, rewards, terminated)`` the buffer stored at its latest step, for every env."""
    rb = replay_buffer
    idx = (rb.pos - 1) % rb.buffer_size
    terminated = rb.dones[idx] * (1.0 - rb.timeouts[idx])
    return rb.observations[idx], rb.next_observations[idx], rb.actions[idx].reshape(n_envs), rb.rewards[idx], terminated
