"""Registries of constraint types (by class name) and named rules, so that configs rebuild from plain JSON."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    from sb3_hrlpc.constraints.base import PolicyConstraint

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


def constraint_from_config(config: dict[str, Any]) -> PolicyConstraint:
    """Rebuild a constraint from its ``get_config()`` dict.

    :param config: a mapping with a ``"type"`` key naming a registered class
    :raises ValueError: when ``config`` is not a mapping with a ``"type"`` key
    :raises KeyError: when the type is not registered
    """
    if not isinstance(config, dict) or "type" not in config:
        raise ValueError(f"A constraint config is a dict with a 'type' key (from get_config()), got {config!r}.")
    kind = config["type"]
    cls = _CONSTRAINT_TYPES.get(kind)
    if cls is None:
        raise KeyError(
            f"No constraint type {kind!r} is registered (known: {sorted(_CONSTRAINT_TYPES)}). Decorate the class "
            "with @sb3_hrlpc.constraints.register_constraint and import its module before loading."
        )
    return cls.from_config(dict(config))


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


def _same_code(a: Any, b: Any) -> bool:
    """Whether two functions have the same code and constants (one unpickled from the other, say)."""
    code_a, code_b = getattr(a, "__code__", None), getattr(b, "__code__", None)
    if code_a is None or code_b is None:
        return False
    return code_a.co_code == code_b.co_code and repr(code_a.co_consts) == repr(code_b.co_consts)


def rule_name(rule: Rule, registered_as: str | None = None) -> str | None:
    """The name ``rule`` is registered under, else ``registered_as`` where that rule has the same code (``rule``
    unpickled from it), else ``None``."""
    for name, fn in _RULES.items():
        if fn is rule:
            return name
    return registered_as if registered_as in _RULES and _same_code(_RULES[registered_as], rule) else None
