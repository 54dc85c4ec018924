"""The UCB bandit that picks, before each episode, which HRLPC member explores, and the SB3 callback that
runs it during rollouts."""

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

    Before an episode the member

        k* = argmax_k ( mu_k + c * sqrt(log t) / sqrt(n_k) )

    over the active members explores, where ``t`` is the number of episodes started so far (all members),
    ``n_k`` the number of episodes started by member ``k`` and ``mu_k`` its normalised mean return. Every
    active member that has never been picked is tried first, in member order. Ties go to the earlier member.

    **Normalisation.** ``mu_k = (mean_k - low) / (high - low)`` where ``mean_k`` is the member's mean episode
    return and ``(low, high)`` is either the fixed ``return_range`` or, when it is ``None``, the running
    minimum and maximum of all episode returns observed so far (all members); ``high - low`` is floored at
    ``eps``. With a running range ``mu_k`` lies in ``[0, 1]``, so ``c`` has a scale-free meaning (``c =
    sqrt(2)`` is UCB1).

    **Several envs.** Each env's episode gets its own pick. ``n_k`` and ``t`` count episodes *started*, so an
    episode still running counts as a try (one env cannot pick a member that another env is already trying for
    the first time); a member picked but with no finished episode yet gets the optimistic ``mu_k = 1``. With
    one env a member is only picked after its previous episode finished, so this is exactly the rule above.

    **Exploration floor** (``min_share > 0``, off in the paper). Before the UCB rule, an active member whose
    share of the episodes started so far is below ``min_share / K_active`` explores (the most starved one; ties
    to the earlier member). UCB alone gives a member whose first returns are poor only ``O(log t)`` episodes,
    so a loose member that learns mostly off-policy from its tighter peers' data is never corrected by its own
    flights; the floor guarantees every active member a share of the episodes (``min_share = 1`` is round
    robin). Measured in ``docs/results.md``.

    :param n_members: the number of members ``K``
    :param c: the exploration coefficient ``c`` (>= 0)
    :param return_range: ``(low, high)`` for the normalisation, or ``None`` for the running min/max
    :param eps: floor of the return scale ``high - low``
    :param min_share: the exploration floor in [0, 1]: each active member explores at least this share of
        ``1 / K_active`` of the episodes (0 = pure UCB, the paper's rule)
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
        check_ucb_c(c)
        return_range = check_return_range(return_range)
        self.n_members = int(n_members)
        self.c = float(c)
        self.return_range = return_range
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
        if not np.isfinite(self.observed_low):
            return 0.0, 1.0
        return self.observed_low, self.observed_high

    @property
    def scale(self) -> float:
        """The return scale ``high - low`` (floored at ``eps``); also the TD-error scale with
        ``td_error_scale="return"``."""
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
        """The member that should explore the next episode (does not count it as started; see :meth:`start`).

        :param active: which members may be picked (default: all)
        """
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
        """:meth:`abandon` the running episodes of ``members`` (one entry per env, as
        :attr:`~sb3_hrlpc.hrlpc.episodes.EpisodeTracker.members`), as far as they have one."""
        for k in members:
            if self.n_started[k] > self.n_finished[k]:
                self.abandon(int(k))

    def state_dict(self) -> dict:
        """The bandit statistics, for inspection and tests."""
        return {
            "n_started": self.n_started.copy(),
            "n_finished": self.n_finished.copy(),
            "return_sums": self.return_sums.copy(),
            "observed_low": self.observed_low,
            "observed_high": self.observed_high,
        }


#: The bandit's settings that :class:`BanditSettings` reads and sets on the bandit.
BANDIT_SETTINGS = ("ucb_c", "min_explore_share", "return_range")


class BanditSettings:
    """The bandit's settings as properties of the algorithm that owns it (``self.scheduler``, a
    :class:`UCBScheduler` or ``None`` before the model is set up, when ``_ucb_c``, ``_min_explore_share`` and
    ``_return_range`` hold them): ``model.ucb_c = 2.0`` changes the next ``learn`` as the constructor's argument
    would. The bandit is saved with the model, so these are too.
    """

    scheduler: UCBScheduler | None
    _ucb_c: float
    _min_explore_share: float
    _return_range: tuple[float, float] | None

    def _init_bandit_settings(
        self, ucb_c: float, return_range: tuple[float, float] | None, min_explore_share: float
    ) -> None:
        """Check and hold the settings until the bandit is created (then the properties read the bandit's own)."""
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
        """The bandit's fixed return normalisation ``(low, high)``, ``None`` for the running min/max; fixed at
        construction."""
        return self._return_range if self.scheduler is None else self.scheduler.return_range

    @return_range.setter
    def return_range(self, value: tuple[float, float] | None) -> None:
        raise AttributeError(
            "return_range cannot be changed on a model: the bandit's normalised returns depend on it from the first "
            "episode; train a new model with it."
        )


class UCBSchedulerCallback(BaseCallback):
    """The SB3 hook that runs HRLPC's bandit during rollouts: at each episode end it credits the return and
    picks the member that explores the env's next episode.

    :class:`~sb3_hrlpc.hrlpc.HRLPC` puts one in front of the user's callbacks in every ``learn`` call (as SB3
    adds its progress bar), so a user callback's ``on_step`` already sees the new pick. SB3 calls ``on_step``
    right after ``env.step`` and before it stores the transition; the replay data are attributed to the member
    that *took* each action (``model.episodes.act()`` when HRLPC samples the action), so picking here cannot move
    an episode's last transition to the next member.

    It touches the model only through its public interface: :attr:`HRLPC.episodes
    <sb3_hrlpc.hrlpc.episodes.EpisodeTracker>` (``add_rewards``, ``finish``, ``new_feedback``), ``scheduler``,
    ``members``, the episode counters, :meth:`HRLPC.start_episode` and :meth:`HRLPC.record_member_logs`.

    At every step the (original, un-normalised) rewards are added to each env's running return. When an env's
    episode ends (``done``), for the member ``k`` that explored it (``model.episodes.finish``):

    - :meth:`UCBScheduler.record` gets the return (``n_finished[k]``, ``mu_k``, the running return range);
    - the member's ``returns`` get it, and HRLPC's counters of episodes, successes (``info["is_success"]``),
      crashes (``info["outcome"] == "crashed"``) and human feedback given (``info["feedback_given"]``, the
      running count of :class:`~sb3_hrlpc.envs.HumanFeedback`);
    - the episode's ``info`` gets ``info["hrlpc_explorer"]``, the name of that member, so that the user's
      callbacks, which run after this one and already see the next pick, can tell who flew the episode;
    - :meth:`HRLPC.start_episode` picks (:meth:`UCBScheduler.pick`, among the active members) the member of the
      env's next episode, and the per-member TensorBoard scalars are recorded.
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
    """A new :class:`UCBSchedulerCallback` in front of the user's callbacks (one callback, a list, a
    ``CallbackList`` or a function, as SB3's ``learn`` takes them)."""
    if callback is None:
        callbacks: list[BaseCallback] = []
    elif isinstance(callback, list):
        callbacks = list(callback)
    else:  # one callback, a CallbackList among them: it runs (and counts its calls, and can stop training) itself
        callbacks = [callback if isinstance(callback, BaseCallback) else ConvertCallback(callback)]
    return [UCBSchedulerCallback(), *callbacks]
