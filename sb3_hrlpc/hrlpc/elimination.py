"""HRLPC's elimination rule (a pure function of the members' statistics) and its application to the records."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_hrlpc.constraints.base import PolicyConstraint
from sb3_hrlpc.hrlpc.members import MemberRecord


@dataclass(frozen=True)
class Elimination:
    """One decision of :class:`EliminationRule`.

    :param index: the eliminated member
    :param by: the strictly looser active member with a higher mean return
    :param reason: a human-readable reason (kept on the record, logged)
    """

    index: int
    by: int
    reason: str


class EliminationRule:
    """Decides which active members to eliminate after an update.

    An active member ``k`` is eliminated when (a) it is stable: its last ``T_n`` TD errors ``delta_tau^k`` are
    all strictly below ``T_l`` (``nan`` never is), and (b) another active member ``j`` has a strictly looser
    constraint and ``mean_j - mean_k > z sqrt(se_j^2 + se_k^2)`` (raw mean returns, standard errors; ``z = 0``:
    simply higher), judged against the active set before the call: a loosest member stays (``docs/results.md``).

    :param stable_episodes: ``T_n`` >= 1
    :param stability_threshold: ``T_l`` in (0, 1], on the normalised TD error (HRLPC's ``td_error_scale``)
    :param margin: ``z`` >= 0 (0 = the paper's rule)
    :raises ValueError: for a setting out of range
    """

    #: ``z``; a class default, so that rules pickled before the margin existed read as the paper's rule
    margin: float = 0.0

    def __init__(self, stable_episodes: int = 40, stability_threshold: float = 0.0125, margin: float = 0.0) -> None:
        if int(stable_episodes) != stable_episodes or stable_episodes < 1:
            raise ValueError(f"stable_episodes (T_n) must be a positive integer, got {stable_episodes!r}.")
        if not 0.0 < stability_threshold <= 1.0:
            raise ValueError(
                "stability_threshold (T_l) must be in (0, 1] (it is a normalised TD error: see HRLPC's "
                f"td_error_scale), got {stability_threshold!r}."
            )
        if isinstance(margin, bool) or not np.isfinite(margin) or margin < 0:
            raise ValueError(
                f"margin (z, in standard errors of the mean-return difference) must be a finite number >= 0, got "
                f"{margin!r}; 0 is the paper's rule."
            )
        self.stable_episodes = int(stable_episodes)
        self.stability_threshold = float(stability_threshold)
        self.margin = float(margin)

    def is_stable(self, td_errors: Sequence[float]) -> bool:
        """Condition (a): at least ``T_n`` TD errors and the last ``T_n`` all below ``T_l``."""
        last = np.asarray(td_errors[-self.stable_episodes :], dtype=np.float64)
        return len(td_errors) >= self.stable_episodes and bool(np.all(last < self.stability_threshold))

    def __call__(
        self,
        constraints: Sequence[PolicyConstraint],
        active: Sequence[bool],
        mean_returns: Sequence[float],
        td_errors: Sequence[Sequence[float]],
        observations: np.ndarray | None = None,
        return_errors: Sequence[float] | None = None,
    ) -> list[Elimination]:
        """The eliminations to apply now, one per eliminated member in member order (possibly none).

        :param constraints: ``C_k`` of every member
        :param active: whether each member is still active
        :param mean_returns: raw mean returns ``mean_k`` (``nan`` without episodes)
        :param td_errors: each member's per-episode TD-error history
        :param observations: ``(B, obs_dim)`` states for the looser-than check where it is not declared
        :param return_errors: standard errors ``se_k`` (``nan`` below two episodes); needed when ``margin`` > 0
        :raises ValueError: when the lengths differ, or a margin lacks ``return_errors``
        """
        n = len(constraints)
        if not (len(active) == len(mean_returns) == len(td_errors) == n):
            raise ValueError("constraints, active, mean_returns and td_errors must have one entry per member.")
        if self.margin > 0 and (return_errors is None or len(return_errors) != n):
            raise ValueError("An elimination margin needs return_errors: one standard error per member.")
        decisions = []
        for k in range(n):
            if not active[k] or not self.is_stable(td_errors[k]):
                continue
            mean_k = mean_returns[k]
            for j in range(n):
                if j == k or not active[j]:
                    continue
                # nan compares False: a member without episodes (with a margin: two) never eliminates
                required = 0.0 if self.margin == 0 else self.margin * np.hypot(return_errors[j], return_errors[k])
                if not mean_returns[j] - mean_k > required:
                    continue
                if constraints[j].is_looser_than(constraints[k], observations=observations):
                    by_margin = f" by more than {self.margin:g} standard errors" if self.margin > 0 else ""
                    reason = (
                        f"stable (last {self.stable_episodes} TD errors < {self.stability_threshold:g}) and "
                        f"'{constraints[j].name}' is strictly looser with a higher mean return{by_margin} "
                        f"({mean_returns[j]:.3f} > {mean_k:.3f})"
                    )
                    decisions.append(Elimination(index=k, by=j, reason=reason))
                    break
        return decisions


class _RuleSetting:
    """One setting of the owner's ``elimination_rule`` as an owner attribute; setting it replaces the rule."""

    def __init__(self, name: str, doc: str) -> None:
        self.name, self.__doc__ = name, doc

    def __get__(self, owner: Any, owner_type: type | None = None) -> Any:
        return self if owner is None else getattr(owner.elimination_rule, self.name)

    def __set__(self, owner: Any, value: Any) -> None:
        rule = owner.elimination_rule
        settings = {name: getattr(rule, name) for name in ("stable_episodes", "stability_threshold", "margin")}
        owner.elimination_rule = EliminationRule(**{**settings, self.name: value})


#: The elimination rule's settings that :class:`EliminationSettings` reads and sets on the rule.
RULE_SETTINGS = ("stable_episodes", "stability_threshold", "elimination_margin")


class EliminationSettings:
    """The settings of the owner's ``elimination_rule`` as settable attributes (effective from the next check)."""

    elimination_rule: EliminationRule
    stable_episodes = _RuleSetting("stable_episodes", "``T_n`` of the elimination rule; settable.")
    stability_threshold = _RuleSetting("stability_threshold", "``T_l`` of the elimination rule; settable.")
    elimination_margin = _RuleSetting("margin", "``z`` of the elimination rule, in standard errors; settable.")


def sample_observations(replay_buffer: ReplayBuffer | None, n: int, rng: np.random.Generator) -> np.ndarray | None:
    """Up to ``n`` distinct raw replay observations (``None`` for an empty buffer), for the looser-than check."""
    if replay_buffer is None or replay_buffer.size() == 0:
        return None
    stored = replay_buffer.observations[: replay_buffer.size()]
    stored = stored.reshape(-1, stored.shape[-1])
    rows = rng.choice(len(stored), size=min(n, len(stored)), replace=False)
    return stored[rows].astype(np.float32)


def eliminate_members(
    members: Sequence[MemberRecord],
    rule: EliminationRule,
    observations: Callable[[], np.ndarray | None],
    at_episode: int,
    at_timestep: int,
) -> list[MemberRecord]:
    """Apply ``rule``: deactivate the eliminated members in place, with their reason, and return them.

    :param observations: gives the looser-than check's states (called only when an active member is stable)
    :param at_episode: finished episodes, kept on the eliminated records
    :param at_timestep: ``num_timesteps``, kept on the eliminated records
    """
    if not any(m.active and rule.is_stable(m.td_errors) for m in members):
        return []
    decisions = rule(
        [m.constraint for m in members],
        [m.active for m in members],
        [m.mean_return for m in members],
        [m.td_errors for m in members],
        observations=observations(),
        return_errors=[m.return_standard_error for m in members],
    )
    for d in decisions:
        record = members[d.index]
        record.active = False
        record.eliminated_reason = d.reason
        record.eliminated_at_episode = at_episode
        record.eliminated_at_timestep = at_timestep
    return [members[d.index] for d in decisions]
