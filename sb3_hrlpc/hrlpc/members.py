"""The per-member record of HRLPC: one constraint, its episodes, returns, TD errors and elimination state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.logger import Logger

from sb3_hrlpc.constraints.base import PolicyConstraint


@dataclass
class MemberRecord:
    """What HRLPC knows about one member ``k``: its constraint ``C_k`` and its history.

    :param index: the member's row ``k`` in the stacked ensemble
    :param constraint: the member's policy constraint ``C_k(s)``
    :param active: ``False`` once eliminated (it then neither explores nor learns)
    :param returns: the return of every episode this member explored, in order
    :param td_errors: normalised ``delta_tau^k`` of each of those episodes (``nan`` before learning started)
    :param raw_td_errors: the finite ones, unnormalised (not index-aligned with ``returns``)
    :param value_scales: each of those episodes' mean ``|Q^k(s, a)|``
    :param eliminated_reason: why it was eliminated (``None`` while active)
    :param eliminated_at_episode: finished episodes (all members) at its elimination
    :param eliminated_at_timestep: ``num_timesteps`` at its elimination
    """

    index: int
    constraint: PolicyConstraint
    active: bool = True
    returns: list[float] = field(default_factory=list)
    td_errors: list[float] = field(default_factory=list)
    raw_td_errors: list[float] = field(default_factory=list)
    value_scales: list[float] = field(default_factory=list)
    eliminated_reason: str | None = None
    eliminated_at_episode: int | None = None
    eliminated_at_timestep: int | None = None

    @property
    def name(self) -> str:
        """The constraint's name, used in logs and tables."""
        return self.constraint.name

    @property
    def n_episodes(self) -> int:
        """Finished episodes this member explored (the bandit's ``n_k`` counts started ones)."""
        return len(self.returns)

    @property
    def mean_return(self) -> float:
        """``mean_k``, the raw mean return (``nan`` before its first episode; ``mu_k`` is its normalisation)."""
        return float(np.mean(self.returns)) if self.returns else float("nan")

    def recent_mean_return(self, window: int = 20) -> float:
        """The mean return of its latest ``window`` episodes (``nan`` before its first episode)."""
        return float(np.mean(self.returns[-window:])) if self.returns else float("nan")

    @property
    def return_standard_error(self) -> float:
        """``se_k``: the standard error of :attr:`mean_return` (``nan`` before its second episode)."""
        n = len(self.returns)
        return float(np.std(self.returns, ddof=1) / np.sqrt(n)) if n >= 2 else float("nan")

    def add_td_error(self, td_error: float, raw: float, value_scale: float) -> None:
        """Record one episode's ``delta_tau^k`` (normalised and raw) and its mean ``|Q^k(s, a)|``."""
        self.td_errors.append(td_error)
        self.raw_td_errors.append(raw)
        self.value_scales.append(value_scale)

    @property
    def last_td_error(self) -> float:
        """The TD error of its latest episode (``nan`` if none)."""
        return float(self.td_errors[-1]) if self.td_errors else float("nan")


def members_table(members: list[MemberRecord], allowed: Sequence[float] | None = None) -> str:
    """A printable table of the members (name, allowed actions, status, episodes, mean return, TD error, reason).

    :param members: the member records
    :param allowed: each member's mean number of allowed actions on sample states (``None``: shown as ``-``)
    """
    header = ("#", "member", "allowed", "status", "episodes", "mean_return", "last_td_error", "eliminated")
    rows = []
    for m in members:
        reason = "" if m.eliminated_reason is None else f"{m.eliminated_reason} (episode {m.eliminated_at_episode})"
        n_allowed = "-" if allowed is None else f"{allowed[m.index]:.2f}"
        status = "active" if m.active else "eliminated"
        q = (f"{m.mean_return:.2f}", f"{m.last_td_error:.4f}")
        rows.append((str(m.index), m.name, n_allowed, status, str(m.n_episodes), *q, reason))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=False))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=False)).rstrip() for r in rows]
    return "\n".join(lines)


def find_member(members: Sequence[MemberRecord], member: int | str) -> int:
    """The index of a member given by index or name.

    :raises IndexError: for an index out of range
    :raises KeyError: for a name no member has
    :raises TypeError: for anything else
    """
    if isinstance(member, (int, np.integer)) and not isinstance(member, bool):
        if not 0 <= int(member) < len(members):
            raise IndexError(f"member index {member} out of range: HRLPC has {len(members)} members.")
        return int(member)
    if isinstance(member, str):
        for m in members:
            if m.name == member:
                return m.index
        raise KeyError(f"No member named {member!r}; members are {[m.name for m in members]}.")
    raise TypeError(f"A member is given by its index (int) or name (str), got {type(member).__name__} {member!r}.")


#: How many of a member's latest episodes :func:`best_member` judges it by.
RECENT_EPISODES = 20


def best_member(members: Sequence[MemberRecord], window: int | None = RECENT_EPISODES) -> MemberRecord:
    """The active member whose latest ``window`` episodes have the highest mean return.

    Members without episodes rank last; ties go to one no other tied member is declared looser than, then the
    earlier one.

    :param members: the member records
    :param window: how many latest episodes count (>= 1), ``None`` = all
    :raises ValueError: for a window below 1
    """
    if window is not None and int(window) < 1:
        raise ValueError(f"window must be a positive number of episodes or None, got {window!r}.")
    active = [m for m in members if m.active]
    means = np.array([m.mean_return if window is None else m.recent_mean_return(int(window)) for m in active])
    means = np.where([m.n_episodes > 0 for m in active], means, -np.inf)
    tied = [m for m, v in zip(active, means, strict=True) if v == means.max()]
    for m in tied:
        if not any(o is not m and o.constraint.declared_looser_than(m.constraint) for o in tied):
            return m
    return tied[0]


def record_member_logs(
    logger: Logger, members: Sequence[MemberRecord], ucb: np.ndarray, totals: dict[str, Any]
) -> None:
    """Record the per-member scalars (not to stdout) and the ``hrlpc/<key>`` totals.

    :param ucb: ``(K,)`` UCB values at the latest pick (non-finite ones are not recorded)
    """
    for m in members:
        tag = f"members/{m.name}"
        if m.n_episodes:
            logger.record(f"{tag}/mean_return", m.mean_return, exclude="stdout")
        value = ucb[m.index] if m.index < len(ucb) else np.nan
        if np.isfinite(value):
            logger.record(f"{tag}/ucb", float(value), exclude="stdout")
        logger.record(f"{tag}/episodes", m.n_episodes, exclude="stdout")
        if m.td_errors and np.isfinite(m.td_errors[-1]):
            logger.record(f"{tag}/td_error", m.td_errors[-1], exclude="stdout")
        logger.record(f"{tag}/active", int(m.active), exclude="stdout")
    for key, value in totals.items():
        logger.record(f"hrlpc/{key}", value)


def member_masks(members: Sequence[MemberRecord], raw_obs: np.ndarray, rows: np.ndarray, n_actions: int) -> np.ndarray:
    """Masks ``(B, A)`` where row ``i`` follows member ``rows[i]``'s constraint on the raw ``raw_obs``."""
    if len(rows) and np.all(rows == rows[0]):
        return members[int(rows[0])].constraint.mask(raw_obs)
    masks = np.zeros((len(raw_obs), n_actions), dtype=bool)
    for k in np.unique(rows):
        chosen = rows == k
        masks[chosen] = members[int(k)].constraint.mask(raw_obs[chosen])
    return masks


def learning_members(active: np.ndarray, explorers: set[int], update_members: str) -> np.ndarray:
    """The indices of the members that learn from an update (HRLPC's ``update_members``).

    :param active: ``(K,)`` bool: the active members
    :param explorers: the members that explored since the previous update
    :param update_members: ``"active"`` or ``"explorer"`` (the active explorers, else every active member)
    """
    if update_members == "explorer":
        explored = np.zeros_like(active)
        explored[list(explorers)] = True
        if (active & explored).any():
            active = active & explored
    return np.flatnonzero(active)


def mean_allowed_actions(members: Sequence[MemberRecord], observations: np.ndarray) -> np.ndarray:
    """``(K,)`` each member's mean number of allowed actions on raw ``observations``."""
    return np.array([m.constraint.mean_allowed_actions(observations) for m in members])
