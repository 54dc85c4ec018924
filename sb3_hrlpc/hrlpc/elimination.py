"""HRLPC's elimination rule, a pure function of the members' statistics (no networks, no env), and its application
to the member records."""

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
    :param by: the active member with a strictly looser constraint and a higher mean return
    :param reason: a human-readable reason, kept on the member's record and logged
    """

    index: int
    by: int
    reason: str


class EliminationRule:
    """Decides which active members to eliminate after an update.

    An active member ``k`` is eliminated when both hold:

    (a) **stable**: it has at least ``T_n`` TD errors and each of its last ``T_n`` per-episode TD errors
        ``delta_tau^k`` is strictly below ``T_l`` (a ``nan`` TD error is never below);
    (b) some other active member ``j`` has a strictly looser constraint
        (``C_j.is_looser_than(C_k, observations)``) and a strictly higher raw mean return (``mean_j > mean_k``,
        :attr:`MemberRecord.mean_return`; the bandit's ``mu`` is its affine normalisation, so either compares alike;
        with a
        ``margin`` ``z`` > 0, higher by more than ``z`` standard errors of the difference,
        ``mean_j - mean_k > z sqrt(se_j^2 + se_k^2)``, where ``se`` is a member's standard deviation of episode returns
        over the square root of its episodes).

    A member that no other member is looser than (a loosest one, e.g. ``Unconstrained``) cannot satisfy (b)
    and is never eliminated; at least one member therefore stays active. All members are judged against the
    active set as it was before this call (simultaneous decisions); since "strictly looser" is a strict
    partial order, the loosest members survive regardless.

    :param stable_episodes: ``T_n``, the number of latest episodes over which the TD error must stay low (>=
        1)
    :param stability_threshold: ``T_l``, the threshold of the normalised TD error (normalised as HRLPC's
        ``td_error_scale`` says; by default by the buffer's one-step reward range), in (0, 1]
    :param margin: ``z`` >= 0, how many standard errors the looser member's mean return must be higher by in (b);
        0 (the default) is the paper's rule. Measured on the recorded 300k runs, 5 of the 7 eliminations that fired
        were decided by less than one standard error (``docs/results.md``).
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
        if len(td_errors) < self.stable_episodes:
            return False
        last = np.asarray(td_errors[-self.stable_episodes :], dtype=np.float64)
        return bool(np.all(last < self.stability_threshold))

    def __call__(
        self,
        constraints: Sequence[PolicyConstraint],
        active: Sequence[bool],
        mean_returns: Sequence[float],
        td_errors: Sequence[Sequence[float]],
        observations: np.ndarray | None = None,
        return_errors: Sequence[float] | None = None,
    ) -> list[Elimination]:
        """Return the eliminations to apply now (possibly none).

        :param constraints: ``C_k`` of every member
        :param active: whether each member is still active
        :param mean_returns: each member's raw mean episode return ``mean_k`` (``nan`` if it has no episode)
        :param td_errors: each member's per-episode TD-error history
        :param observations: ``(B, obs_dim)`` states on which the looser-than relation is checked where the
            constraints do not declare it structurally
        :param return_errors: each member's standard error of its mean return ``se_k`` (``nan`` with fewer than two
            episodes); needed when ``margin`` > 0
        :return: one :class:`Elimination` per eliminated member, in member order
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
                # nan compares False, so a member without episodes (or, with a margin, fewer than two) never
                # eliminates another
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
    """One setting of the owner's ``elimination_rule`` as an attribute of the owner: reading gives the rule's value,
    setting it replaces the rule with one that differs in that setting only (checked as the constructor checks it).

    :param name: the :class:`EliminationRule` argument (and attribute) it stands for
    :param doc: the attribute's docstring
    """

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
    """The elimination rule's settings as attributes of the algorithm that owns it (``self.elimination_rule``, an
    :class:`EliminationRule`, saved with the model): setting one replaces the rule, from the next elimination check.
    """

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
    """Apply ``rule`` to the members: deactivate the eliminated ones, with their reason, and return them.

    :param members: the member records (changed in place)
    :param rule: the elimination rule (``T_n``, ``T_l``)
    :param observations: gives the states the looser-than relation is checked on (called only when some active
        member is stable, since drawing them costs random draws)
    :param at_episode: the number of finished episodes, kept on the eliminated records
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
