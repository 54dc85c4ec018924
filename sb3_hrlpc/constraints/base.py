"""Policy constraints ``C(s)``: the actions a member may take in state ``s`` (``True`` = allowed, as sb3-contrib)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from sb3_hrlpc.constraints.registry import Rule, get_rule, register_constraint, rule_name


class EmptyMaskError(ValueError):
    """A constraint allowed no action in some state: it cannot be followed there."""


#: How many observations :meth:`PolicyConstraint.check_observation_space` probes a constraint with.
PROBE_STATES = 16


class PolicyConstraint(ABC):
    """A policy constraint ``C_k(s)``: which of the ``n_actions`` discrete actions are allowed in ``s``.

    Subclasses implement :meth:`_batch_mask` on a ``(B, obs_dim)`` batch.

    :param name: a short name used in logs, tables and error messages
    :param n_actions: the size ``A`` of the discrete action space
    """

    #: The observation size this constraint reads (``None``: any); checked against the env before training.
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
        :raises ValueError: for a mask of the wrong shape or values, or a rule that raised a ValueError
        :raises RuntimeError: for a rule that raised anything else (the message names the constraint)
        """
        masks, batch, single = self._checked_masks(obs)
        empty = ~masks.any(axis=1)
        if empty.any():
            i = int(np.flatnonzero(empty)[0])
            raise EmptyMaskError(
                f"Constraint '{self.name}' allows no action for observation {np.array2string(batch[i], precision=4)} "
                f"({int(empty.sum())} of {len(batch)} states in this batch); it must allow one in every state: widen "
                "the rule, or add a fallback: UnionConstraint([constraint, Unconstrained(n_actions)])."
            )
        return masks[0] if single else masks

    def mask_or_empty(self, obs: np.ndarray) -> np.ndarray:
        """:meth:`mask` without the non-empty check (for a part of a union)."""
        masks, _, single = self._checked_masks(obs)
        return masks[0] if single else masks

    def _checked_masks(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """``(masks (B, A) bool, batch (B, obs_dim), single)``: :meth:`_batch_mask` checked, errors named."""
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2:
            raise ValueError(
                f"Constraint '{self.name}' expects an observation of shape (obs_dim,) or (B, obs_dim), "
                f"got shape {obs.shape}."
            )
        try:
            raw = np.asarray(self._batch_mask(batch))
        except EmptyMaskError:  # a constraint built on another one's mask: that one's message says it all
            raise
        except Exception as e:  # named with this constraint, in the same family (ValueError stays a ValueError)
            kind = ValueError if isinstance(e, ValueError) else RuntimeError
            raise kind(
                f"Constraint '{self.name}' failed on a batch of {len(batch)} observations (the first: "
                f"{np.array2string(batch[0], precision=4)}): {type(e).__name__}: {e}"
            ) from e
        if raw.shape != (batch.shape[0], self.n_actions):
            raise ValueError(
                f"Constraint '{self.name}' returned a mask of shape {raw.shape}, "
                f"expected {(batch.shape[0], self.n_actions)}."
            )
        binary = raw.dtype == bool or np.isin(raw, (0, 1))  # probabilities, NaN, counts: not a mask
        if not np.all(binary):
            odd = raw[~binary].ravel()[:3]
            raise ValueError(
                f"Constraint '{self.name}' returned a mask with values other than True/False (0/1), e.g. {odd}: "
                "return a boolean mask (True = allowed), for example probabilities >= a threshold."
            )
        return raw.astype(bool, copy=False), batch, single

    def check_observation_space(self, observation_space: Any) -> None:
        """Check, before training, that this constraint reads ``observation_space`` (:attr:`obs_dim`, probe masks).

        :param observation_space: the env's observation space (a 1-D Box)
        :raises ValueError: when it cannot read them
        :raises EmptyMaskError: when every probe observation's mask is empty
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
        probes = np.zeros((PROBE_STATES, *shape), dtype=np.float32)
        probes[1:] = np.random.default_rng(0).normal(scale=0.5, size=(PROBE_STATES - 1, *shape))
        low, high = getattr(observation_space, "low", None), getattr(observation_space, "high", None)
        if low is not None and high is not None:
            probes = np.clip(probes, low, high).astype(np.float32)
        try:
            masks = self.mask_or_empty(probes)
        except EmptyMaskError:  # raised by a constraint it is built on: one empty probe state may be a rare one
            return
        except Exception as e:
            cause = e.__cause__ if e.__cause__ is not None else e
            raise ValueError(
                f"Constraint '{self.name}' cannot read the env's observations of shape {shape} "
                f"({type(cause).__name__}: {cause}). {hint}"
            ) from e
        if not masks.any(axis=1).any():  # one empty state may be a rare one; all of them is a broken rule
            raise EmptyMaskError(
                f"Constraint '{self.name}' allows no action in any of {PROBE_STATES} probe observations: "
                "check its rule, or add a fallback: UnionConstraint([constraint, Unconstrained(n_actions)])."
            )

    def mean_allowed_actions(self, observations: np.ndarray) -> float:
        """Mean number of actions allowed on ``observations`` ``(B, obs_dim)`` (1.0: a fixed policy there)."""
        return float(self.mask(np.atleast_2d(np.asarray(observations, dtype=np.float32))).sum(axis=1).mean())

    def get_config(self) -> dict[str, Any]:
        """A JSON-serialisable description with a ``"type"`` key, for :func:`constraint_from_config`.

        :raises NotImplementedError: for a class that does not implement it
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
        """The structural looser-than relation: ``True``/``False`` where declared, ``None`` where not."""
        return None

    def is_looser_than(self, other: PolicyConstraint, observations: np.ndarray | None = None) -> bool:
        """Whether this constraint allows every action ``other`` allows, and strictly more somewhere.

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
    """Every action allowed in every state: the loosest constraint, never eliminated."""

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
    """A constraint written as a function; only a rule registered with :func:`register_rule` saves as a config.

    :param rule: ``rule(observations (B, obs_dim)) -> (B, n_actions)`` bool, or a registered rule's name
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
        #: the rule's registered name when built: it still finds the rule after unpickling the function
        self.rule_registered_as = rule_name(rule)

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        return self.rule(observations)

    def get_config(self) -> dict[str, Any]:
        # rule_registered_as is absent in constraints pickled before it existed
        registered = rule_name(self.rule, getattr(self, "rule_registered_as", None))
        if registered is None:
            raise ValueError(
                f"Rule constraint '{self.name}' uses the function {self.rule!r}, which is not registered, so it cannot "
                "be saved as a config: register it where fn is defined, sb3_hrlpc.constraints.register_rule('my_rule', "
                "fn), and build the constraint as RuleConstraint('my_rule', ...)."
            )
        return {**self._base_config(), "rule": registered}

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        return False if isinstance(other, Unconstrained) else None
