"""Policy constraints C(s): the set of actions a member may take in state ``s``.

Masks follow sb3-contrib's convention: a boolean array with ``True`` = allowed.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sb3_hrlpc.constraints.registry import Rule, get_rule, register_constraint, rule_name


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

    #: The number of values an observation must have for this constraint to read it (``None``: any number). HRLPC
    #: checks it against the env's observation space before training.
    obs_dim: int | None = None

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

    def check_observation_space(self, observation_space: Any) -> None:
        """Raise a ValueError, before any training, unless this constraint can read the observations of
        ``observation_space`` (a 1-D Box): its declared :attr:`obs_dim`, then one mask of a zero observation.

        :param observation_space: the env's observation space
        """
        # a Discrete state reaches a constraint as one value (sb3_hrlpc.qrdqn_mask's masks)
        shape = (1,) if not observation_space.shape else tuple(observation_space.shape)
        hint = (
            "Train on sb3_hrlpc.envs.LunarLanderTarget (its observations carry the target's x, which the pilots "
            "read), or give constraints that read this env's observations (for example Unconstrained(n_actions))."
        )
        if self.obs_dim is not None and (self.obs_dim,) != shape:
            raise ValueError(
                f"Constraint '{self.name}' reads observations of {self.obs_dim} values, but the env's have shape "
                f"{shape}. {hint}"
            )
        try:
            self.mask(np.zeros((1, *shape), dtype=np.float32))
        except EmptyMaskError:  # it reads the observation; that it allows nothing in this one state is no misfit
            pass
        except Exception as e:
            raise ValueError(
                f"Constraint '{self.name}' cannot read the env's observations of shape {shape} "
                f"({type(e).__name__}: {e}). {hint}"
            ) from e

    def mean_allowed_actions(self, observations: np.ndarray) -> float:
        """Mean number of actions the constraint allows on a sample of states (1.0: a fixed policy there).

        :param observations: ``(B, obs_dim)`` states, for example states visited by the pilots
        """
        masks = self.mask(np.atleast_2d(np.asarray(observations, dtype=np.float32)))
        return float(masks.sum(axis=1).mean())

    def get_config(self) -> dict[str, Any]:
        """A JSON-serialisable description from which :func:`~sb3_hrlpc.constraints.constraint_from_config`
        rebuilds an equal constraint; it has a ``"type"`` key (the registered class name).

        :raises NotImplementedError: for a class that does not implement it (decorate it with
            ``@register_constraint`` and implement ``get_config``)
        """
        raise NotImplementedError(
            f"{type(self).__name__} cannot describe itself as a config: implement get_config() and decorate the "
            "class with @sb3_hrlpc.constraints.register_constraint."
        )

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolicyConstraint:
        """Rebuild a constraint from :meth:`get_config`'s output (the ``"type"`` key is dropped)."""
        kwargs = {key: value for key, value in config.items() if key != "type"}
        return cls(**kwargs)

    def _base_config(self) -> dict[str, Any]:
        return {"type": type(self).__name__, "name": self.name, "n_actions": self.n_actions}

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


@register_constraint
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

    def get_config(self) -> dict[str, Any]:
        return self._base_config()


@register_constraint
class RuleConstraint(PolicyConstraint):
    """A constraint written as a function of a batch of observations.

    A rule given as a function works everywhere but cannot be saved as a config; a rule registered by name
    (:func:`~sb3_hrlpc.constraints.register_rule`) can: pass the name, or the registered function.

    :param rule: ``rule(observations (B, obs_dim)) -> (B, n_actions)`` bool, True = allowed; or the name of a
        registered rule
    :param name: the constraint's name; defaults to the rule's registered name
    :param n_actions: the size of the action space
    """

    def __init__(self, rule: Rule | str, name: str | None = None, n_actions: int = 4) -> None:
        if isinstance(rule, str):
            rule = get_rule(rule)
        if not callable(rule):
            raise TypeError(f"RuleConstraint needs a function or a registered rule's name, got {rule!r}.")
        if name is None:
            name = rule_name(rule)
            if name is None:
                raise ValueError("RuleConstraint with an unregistered function needs a name=...")
        super().__init__(name, n_actions)
        self.rule = rule

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        return self.rule(observations)

    def get_config(self) -> dict[str, Any]:
        registered = rule_name(self.rule)
        if registered is None:
            raise ValueError(
                f"Rule constraint '{self.name}' uses the function {self.rule!r}, which is not registered, so it "
                "cannot be saved as a config: register the rule by name with "
                "sb3_hrlpc.constraints.register_rule('my_rule', fn) (at import time of the code that defines fn) "
                "and build the constraint as RuleConstraint('my_rule', ...)."
            )
        return {**self._base_config(), "rule": registered}

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, Unconstrained):
            return False
        return None
