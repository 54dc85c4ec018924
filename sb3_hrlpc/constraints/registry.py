"""Registries of constraint types (by class name) and named rules, so that configs rebuild from plain JSON."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

#: A rule: ``rule(observations (B, obs_dim)) -> (B, n_actions)`` bool, True = allowed.
Rule = Callable[[np.ndarray], np.ndarray]

_CONSTRAINT_TYPES: dict[str, type] = {}
_RULES: dict[str, Rule] = {}

T = TypeVar("T", bound=type)


def register_constraint(cls: T) -> T:
    """Class decorator: make ``cls`` (with ``get_config()``) rebuildable by ``constraint_from_config``.

    :raises ValueError: when another class is already registered under the same name
    """
    name = cls.__name__
    known = _CONSTRAINT_TYPES.get(name)
    if known is not None and known is not cls:
        raise ValueError(
            f"A different constraint class is already registered as {name!r} ({known.__module__}.{known.__name__}); "
            "give your class another name."
        )
    _CONSTRAINT_TYPES[name] = cls
    return cls


def registered_constraint_types() -> dict[str, type]:
    """The registered constraint classes by type name (a copy)."""
    return dict(_CONSTRAINT_TYPES)


def register_rule(name: str, rule: Rule | None = None) -> Any:
    """Register a rule under ``name`` (``register_rule("r", fn)`` or ``@register_rule("r")``); returns the function.

    :param name: the rule's name, stored in the constraint's config
    :param rule: ``rule(observations (B, obs_dim)) -> (B, n_actions)`` bool, True = allowed
    :raises ValueError: when ``name`` is already registered for another function
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"A rule's name must be a non-empty string, got {name!r}.")

    def add(fn: Rule) -> Rule:
        if not callable(fn):
            raise TypeError(f"register_rule({name!r}, ...) needs a callable rule, got {fn!r}.")
        known = _RULES.get(name)
        if known is not None and known is not fn:
            raise ValueError(f"A different function is already registered as rule {name!r}; choose another name.")
        _RULES[name] = fn
        return fn

    return add if rule is None else add(rule)


def get_rule(name: str) -> Rule:
    """The rule registered under ``name`` (a KeyError when there is none)."""
    try:
        return _RULES[name]
    except KeyError:
        raise KeyError(
            f"No rule named {name!r} is registered (known: {sorted(_RULES)}); register it with "
            "sb3_hrlpc.constraints.register_rule(name, fn) before building or loading the constraint."
        ) from None


def rule_name(rule: Rule) -> str | None:
    """The name ``rule`` is registered under, or ``None`` when it is not registered."""
    for name, fn in _RULES.items():
        if fn is rule:
            return name
    return None


def registered_rules() -> dict[str, Rule]:
    """The registered rules by name (a copy)."""
    return dict(_RULES)
