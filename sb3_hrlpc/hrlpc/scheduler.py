"""The UCB bandit that picks each episode's exploring HRLPC member, and the SB3 callback that runs it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, ConvertCallback
from stable_baselines3.common.type_aliases import MaybeCallback

if TYPE_CHECKING:
    from sb3_hrlpc.hrlpc.hrlpc import HRLPC


def check_ucb_c(c: float) -> float:
    """Return the UCB coefficient ``c`` as a float; raise unless ``c >= 0``."""
    if not c >= 0:
        raise ValueError(f"The UCB coefficient c (ucb_c) must be >= 0, got {c!r}.")
    return float(c)


def check_return_range(return_range: tuple[float, float] | None) -> tuple[float, float] | None:
    """Return ``(low, high)`` as floats (``None`` stays ``None``); raise unless ``high > low``."""
    if return_range is None:
        return None
    low, high = (float(v) for v in return_range)
    if not high > low:
        raise ValueError(f"return_range must be a (low, high) pair with high > low, got {return_range!r}.")
    return low, high


def check_min_share(min_share: float) -> float:
    """Return the exploration floor as a float; raise unless it is in [0, 1]."""
    if not 0.0 <= float(min_share) <= 1.0:
        raise ValueError(
            f"min_explore_share must be in [0, 1] (0: pure UCB; 1: every active member explores an equal share), "
            f"got {min_share!r}."
        )
    return float(min_share)


class UCBScheduler:
    """Upper-confidence-bound choice of the exploring member.

    ``k* = argmax_k ( mu_k + c * sqrt(log t) / sqrt(n_k) )`` over the active members, with ``t`` and ``n_k`` counting
    started episodes (so several envs work) and ``mu_k = (mean_k - low) / (high - low)`` (1 before a finished
    episode); never-picked members go first, ties to the earlier one. With ``min_share > 0`` the most starved
    active member below ``min_share * t / K_active`` episodes goes first (measured: ``docs/results.md``).

    :param n_members: ``K`` >= 1
    :param c: ``c`` >= 0 (``sqrt(2)`` is UCB1)
    :param return_range: ``(low, high)`` with ``high > low``, or ``None`` for the running min/max
    :param eps: floor of the return scale ``high - low``
    :param min_share: the exploration floor in [0, 1] (0 = pure UCB, the paper's; 1 = round robin)
    :raises ValueError: for a setting out of range
    """

    def __init__(
        self,
        n_members: int,
        c: float = 1.0,
        return_range: tuple[float, float] | None = None,
        eps: float = 1e-8,
        min_share: float = 0.0,
    ) -> None:
        if n_members < 1:
            raise ValueError(f"UCBScheduler needs at least one member, got n_members={n_members}.")
        self.n_members = int(n_members)
        self.c = check_ucb_c(c)
        self.return_range = check_return_range(return_range)
        self.eps = float(eps)
        self.min_share = check_min_share(min_share)
        self.n_started = np.zeros(self.n_members, dtype=np.int64)
        self.n_finished = np.zeros(self.n_members, dtype=np.int64)
        self.return_sums = np.zeros(self.n_members, dtype=np.float64)
        self.observed_low = float("inf")
        self.observed_high = float("-inf")

    # statistics
    @property
    def total_started(self) -> int:
        """``t``: the number of episodes started so far, all members."""
        return int(self.n_started.sum())

    @property
    def bounds(self) -> tuple[float, float]:
        """``(low, high)`` of the normalisation (``(0, 1)`` before any return when the range is running)."""
        if self.return_range is not None:
            return self.return_range
        return (self.observed_low, self.observed_high) if np.isfinite(self.observed_low) else (0.0, 1.0)

    @property
    def scale(self) -> float:
        """The return scale ``high - low`` (floored at ``eps``)."""
        low, high = self.bounds
        return max(high - low, self.eps)

    def mean_returns(self) -> np.ndarray:
        """Each member's raw mean episode return (``nan`` where it has none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_finished > 0, self.return_sums / np.maximum(self.n_finished, 1), np.nan)

    def normalised_means(self) -> np.ndarray:
        """``mu_k``: normalised mean returns (``1.0``, optimistic, for a member with no finished episode)."""
        low, _ = self.bounds
        mu = (self.mean_returns() - low) / self.scale
        return np.where(self.n_finished > 0, mu, 1.0)

    def ucb_values(self, active: Sequence[bool] | None = None) -> np.ndarray:
        """``mu_k + c sqrt(log t) / sqrt(n_k)`` per member: ``+inf`` if never picked, ``nan`` if inactive."""
        active = np.ones(self.n_members, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        t = max(self.total_started, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            bonus = self.c * np.sqrt(np.log(t)) / np.sqrt(self.n_started)
        values = np.where(self.n_started > 0, self.normalised_means() + bonus, np.inf)
        return np.where(active, values, np.nan)

    # events
    def select(self, active: Sequence[bool] | None = None) -> int:
        """The member that should explore the next episode, among ``active`` (default: all); not yet started."""
        active = np.ones(self.n_members, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        if active.shape != (self.n_members,) or not active.any():
            raise ValueError(f"select() needs a boolean vector of {self.n_members} entries with one True at least.")
        untried = np.flatnonzero(active & (self.n_started == 0))
        if len(untried) > 0:
            return int(untried[0])
        if self.min_share > 0:
            floor = self.min_share * self.total_started / active.sum()
            starved = active & (self.n_started < floor)
            if starved.any():
                return int(np.argmin(np.where(starved, self.n_started, np.iinfo(np.int64).max)))
        values = np.where(active, self.ucb_values(active), -np.inf)
        return int(np.argmax(values))  # first maximum: ties go to the earlier member

    def start(self, k: int) -> None:
        """Count a new episode of member ``k`` (``n_k`` and ``t`` grow by one)."""
        self.n_started[k] += 1

    def pick(self, active: Sequence[bool] | None = None) -> int:
        """:meth:`select` then :meth:`start` the chosen member; return it."""
        k = self.select(active)
        self.start(k)
        return k

    def record(self, k: int, episode_return: float) -> None:
        """Record the return of a finished episode of member ``k``."""
        episode_return = float(episode_return)
        self.n_finished[k] += 1
        self.return_sums[k] += episode_return
        self.observed_low = min(self.observed_low, episode_return)
        self.observed_high = max(self.observed_high, episode_return)

    def abandon(self, k: int) -> None:
        """Undo :meth:`start` for an episode that was cut off (e.g. an env reset) and will never finish."""
        if self.n_started[k] <= self.n_finished[k]:
            raise ValueError(f"Member {k} has no running episode to abandon.")
        self.n_started[k] -= 1

    def abandon_running(self, members: Sequence[int]) -> None:
        """:meth:`abandon` the running episodes of ``members`` (one entry per env), where they have one."""
        for k in members:
            if self.n_started[k] > self.n_finished[k]:
                self.abandon(int(k))

    def state_dict(self) -> dict:
        """The bandit statistics, for inspection and tests."""
        arrays = {name: getattr(self, name).copy() for name in ("n_started", "n_finished", "return_sums")}
        return {**arrays, "observed_low": self.observed_low, "observed_high": self.observed_high}


#: The bandit's settings that :class:`BanditSettings` reads and sets on the bandit.
BANDIT_SETTINGS = ("ucb_c", "min_explore_share", "return_range")


class BanditSettings:
    """The settings of the owner's bandit (``self.scheduler``; held in ``_ucb_c``, ... until it exists) as
    properties: ``model.ucb_c = 2.0`` changes the next ``learn``."""

    scheduler: UCBScheduler | None
    _ucb_c: float
    _min_explore_share: float
    _return_range: tuple[float, float] | None

    def _init_bandit_settings(
        self, ucb_c: float, return_range: tuple[float, float] | None, min_explore_share: float
    ) -> None:
        """Check and hold the settings until the bandit is created."""
        self._ucb_c = check_ucb_c(ucb_c)
        self._return_range = check_return_range(return_range)
        self._min_explore_share = check_min_share(min_explore_share)

    @property
    def ucb_c(self) -> float:
        """``c``, the bandit's UCB exploration coefficient (>= 0); settable."""
        return self._ucb_c if self.scheduler is None else self.scheduler.c

    @ucb_c.setter
    def ucb_c(self, value: float) -> None:
        self._ucb_c = check_ucb_c(value)
        if self.scheduler is not None:
            self.scheduler.c = self._ucb_c

    @property
    def min_explore_share(self) -> float:
        """The bandit's exploration floor in [0, 1] (:class:`.UCBScheduler`'s ``min_share``); settable."""
        return self._min_explore_share if self.scheduler is None else self.scheduler.min_share

    @min_explore_share.setter
    def min_explore_share(self, value: float) -> None:
        self._min_explore_share = check_min_share(value)
        if self.scheduler is not None:
            self.scheduler.min_share = self._min_explore_share

    @property
    def return_range(self) -> tuple[float, float] | None:
        """The fixed return normalisation ``(low, high)`` (``None``: running min/max); fixed at construction."""
        return self._return_range if self.scheduler is None else self.scheduler.return_range

    @return_range.setter
    def return_range(self, value: tuple[float, float] | None) -> None:
        raise AttributeError(
            "return_range cannot be changed on a model: the bandit's normalised returns depend on it from the first "
            "episode; train a new model with it."
        )


class UCBSchedulerCallback(BaseCallback):
    """The SB3 hook that runs HRLPC's bandit: at each episode end it credits the return, counts successes,
    crashes and feedback given, and picks the env's next explorer.

    It runs before the user's callbacks, which see the new pick and ``info["hrlpc_explorer"]`` (who flew it).
    """

    #: Key of the finished episode's ``info`` that names the member that explored it.
    INFO_KEY = "hrlpc_explorer"

    model: HRLPC

    def _on_step(self) -> bool:
        model = self.model
        vec_normalize = model.get_vec_normalize_env()
        rewards = self.locals["rewards"] if vec_normalize is None else vec_normalize.get_original_reward()
        model.episodes.add_rewards(rewards)
        infos = self.locals["infos"]
        for i in np.flatnonzero(self.locals["dones"]):
            self._credit_episode(int(i), infos[i])
        return True

    def _credit_episode(self, env_idx: int, info: dict[str, Any]) -> None:
        model = self.model
        assert model.scheduler is not None
        k, episode_return = model.episodes.finish(env_idx)
        model.scheduler.record(k, episode_return)
        model.members[k].returns.append(episode_return)
        model.n_finished_episodes += 1
        model.n_successes += int(bool(info.get("is_success", False)))
        model.n_crashes += int(info.get("outcome") == "crashed")
        if "feedback_given" in info:  # HumanFeedback's running count of episodes that got feedback
            model.n_feedback_given += model.episodes.new_feedback(env_idx, int(info["feedback_given"]))
        info[self.INFO_KEY] = model.members[k].name
        model.start_episode(env_idx)
        model.record_member_logs()


def with_scheduler_callback(callback: MaybeCallback) -> list[BaseCallback]:
    """A new :class:`UCBSchedulerCallback` in front of the user's callback(s), in any form SB3's ``learn`` takes."""
    if callback is None:
        callbacks: list[BaseCallback] = []
    elif isinstance(callback, list):
        callbacks = list(callback)
    else:  # one callback, a CallbackList among them: it runs (and counts its calls, and can stop training) itself
        callbacks = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
    return [UCBSchedulerCallback(), *callbacks]
