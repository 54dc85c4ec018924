"""Policy constraints C(s): the set of actions a member may take in state ``s``.

Masks follow sb3-contrib's convention: a boolean array with ``True`` = allowed.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np


class EmptyMaskError(ValueError):
    """A constraint allowed no action in some state: it cannot be followed there."""


class PolicyConstraint(ABC):
    """A policy constraint ``C_k(s)``: which of the ``n_actions`` discrete actions are allowed in ``s``.

    Subclasses implement :meth:`_batch_mask` on a 2-D batch of observations. :meth:`mask` accepts a single
    observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``, checks that every state allows at least one action
    and raises :class:`EmptyMaskError` otherwise (the mask is never silently replaced).

    :param name: a short name used in logs, tables and error messages
    :param n_actions: the size ``A`` of the discrete action space
    """

    def __init__(self, name: str, n_actions: int) -> None:
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        self.name = str(name)
        self.n_actions = int(n_actions)

    @abstractmethod
    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        """Allowed actions for a batch: ``(B, obs_dim) -> (B, n_actions)`` bool."""

    def mask(self, obs: np.ndarray) -> np.ndarray:
        """Allowed actions (``True`` = allowed).

        :param obs: one observation ``(obs_dim,)`` or a batch ``(B, obs_dim)``
        :return: ``(n_actions,)`` or ``(B, n_actions)`` boolean mask
        :raises EmptyMaskError: when some state allows no action
        """
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2:
            raise ValueError(
                f"Constraint '{self.name}' expects an observation of shape (obs_dim,) or (B, obs_dim), "
                f"got shape {obs.shape}."
            )
        masks = np.asarray(self._batch_mask(batch), dtype=bool)
        if masks.shape != (batch.shape[0], self.n_actions):
            raise ValueError(
                f"Constraint '{self.name}' returned a mask of shape {masks.shape}, "
                f"expected {(batch.shape[0], self.n_actions)}."
            )
        empty = ~masks.any(axis=1)
        if empty.any():
            i = int(np.flatnonzero(empty)[0])
            raise EmptyMaskError(
                f"Constraint '{self.name}' allows no action for observation {np.array2string(batch[i], precision=4)} "
                f"({int(empty.sum())} of {len(batch)} states in this batch). A constraint must allow at least one "
                "action in every state: widen the rule, or combine it with a fallback such as Unconstrained."
            )
        return masks[0] if single else masks

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        """The structural looser-than relation, where it is known without looking at states.

        :return: ``True``/``False`` when the structure decides it, ``None`` when it does not.
        """
        return None

    def is_looser_than(self, other: PolicyConstraint, observations: np.ndarray | None = None) -> bool:
        """Whether this constraint is strictly looser than ``other``.

        Looser means: every action ``other`` allows, this one allows too, and strictly more somewhere. The
        relation is taken from the structure where it is declared (for example a superset of pilots), else it
        is checked on ``observations``.

        :param other: the constraint to compare with
        :param observations: ``(B, obs_dim)`` states to check on when no structural relation is declared
        :raises ValueError: when the relation is not declared and no observations are given
        """
        if other is self:
            return False
        declared = self.declared_looser_than(other)
        if declared is not None:
            return declared
        if observations is None:
            raise ValueError(
                f"No structural looser-than relation is declared between '{self.name}' and '{other.name}'; "
                "pass observations=(B, obs_dim) to check it on states."
            )
        mine, theirs = self.mask(observations), other.mask(observations)
        return bool(np.all(mine >= theirs) and np.any(mine > theirs))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, n_actions={self.n_actions})"


class Unconstrained(PolicyConstraint):
    """Every action allowed in every state: the loosest constraint, never eliminated.

    It is declared looser than any constraint that is not itself unconstrained.
    """

    def __init__(self, n_actions: int = 4, name: str = "unconstrained") -> None:
        super().__init__(name, n_actions)

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        return np.ones((len(observations), self.n_actions), dtype=bool)

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        return not isinstance(other, Unconstrained)


class RuleConstraint(PolicyConstraint):
    """A constraint written as a function of a batch of observations.

    :param rule: ``rule(observations (B, obs_dim)) -> (B, n_actions)`` bool, True = allowed
    :param name: the constraint's name
    :param n_actions: the size of the action space
    """

    def __init__(self, rule: Callable[[np.ndarray], np.ndarray], name: str, n_actions: int = 4) -> None:
        super().__init__(name, n_actions)
        self.rule = rule

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        return self.rule(observations)

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, Unconstrained):
            return False
        return None
