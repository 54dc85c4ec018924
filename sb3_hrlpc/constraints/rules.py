"""Registered safety rules for the lander and :class:`SafetyConstraint`, which applies them.

A rule maps observations ``(B, 9)`` to a ``(B, 4)`` mask of the actions it allows (it forbids what it calls
dangerous). Thresholds are in observation units, chosen from states ``pilot_population()`` visits.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.registry import get_rule, register_constraint, register_rule
from sb3_hrlpc.pilots.base import FIRE_LEFT, FIRE_RIGHT, NOOP

#: Below this height (observation units) the lander is "near the ground".
NEAR_GROUND = 0.3
#: A vertical speed below this (observation units, negative is down) is "falling fast".
FAST_FALL = -0.4
#: A lean beyond this (radians) is "a large tilt".
LARGE_TILT = 0.3


def _allow_all(observations: np.ndarray) -> np.ndarray:
    return np.ones((len(observations), 4), dtype=bool)


@register_rule("no_side_engine_with_leg_down")
def no_side_engine_with_leg_down(observations: np.ndarray) -> np.ndarray:
    """With a leg on the ground, do not fire a side engine (it tips the lander over its leg)."""
    allowed = _allow_all(observations)
    leg_down = (observations[:, 6] > 0.5) | (observations[:, 7] > 0.5)
    allowed[np.ix_(leg_down, [FIRE_LEFT, FIRE_RIGHT])] = False
    return allowed


@register_rule("no_main_cut_falling_fast_near_ground")
def no_main_cut_falling_fast_near_ground(observations: np.ndarray) -> np.ndarray:
    """Falling fast (``vy < FAST_FALL``) near the ground (``y < NEAR_GROUND``), keep the main engine on."""
    allowed = _allow_all(observations)
    danger = (observations[:, 1] < NEAR_GROUND) & (observations[:, 3] < FAST_FALL)
    allowed[np.ix_(danger, [NOOP, FIRE_LEFT, FIRE_RIGHT])] = False
    return allowed


@register_rule("no_steering_into_large_tilt")
def no_steering_into_large_tilt(observations: np.ndarray) -> np.ndarray:
    """Leaning more than ``LARGE_TILT``, do not fire the side engine that leans further (left: angle grows)."""
    allowed = _allow_all(observations)
    allowed[observations[:, 4] > LARGE_TILT, FIRE_LEFT] = False
    allowed[observations[:, 4] < -LARGE_TILT, FIRE_RIGHT] = False
    return allowed


#: The safety rules of :class:`SafetyConstraint` by default, by registered name.
DEFAULT_SAFETY_RULES: tuple[str, ...] = (
    "no_side_engine_with_leg_down",
    "no_main_cut_falling_fast_near_ground",
    "no_steering_into_large_tilt",
)

ON_EMPTY = ("raise", "allow_all")


@register_constraint
class SafetyConstraint(PolicyConstraint):
    """Every action that none of the named rules forbids (the intersection of their allowed sets).

    A strict subset of the rules is declared looser (both with ``on_empty="raise"``).

    :param rules: names of rules registered with :func:`~sb3_hrlpc.constraints.register_rule`
    :param on_empty: where the rules forbid every action: ``"raise"`` (``EmptyMaskError``) or ``"allow_all"``
    :param n_actions: the size of the action space (the rules return ``(B, n_actions)`` masks)
    :param name: the constraint's name
    """

    def __init__(
        self,
        rules: Sequence[str] = DEFAULT_SAFETY_RULES,
        on_empty: str = "raise",
        n_actions: int = 4,
        name: str = "safe",
    ) -> None:
        super().__init__(name, n_actions)
        if isinstance(rules, str) or len(rules) == 0:
            raise ValueError(f"SafetyConstraint needs a non-empty list of registered rule names, got {rules!r}.")
        if on_empty not in ON_EMPTY:
            raise ValueError(f"on_empty must be one of {ON_EMPTY}, got {on_empty!r}.")
        self.rules = tuple(str(rule) for rule in rules)
        self._functions = [get_rule(rule) for rule in self.rules]
        self.on_empty = on_empty

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        allowed = np.ones((len(observations), self.n_actions), dtype=bool)
        for rule in self._functions:
            allowed &= np.asarray(rule(observations), dtype=bool)
        if self.on_empty == "allow_all":
            allowed[~allowed.any(axis=1)] = True
        return allowed

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, SafetyConstraint) and self.on_empty == other.on_empty == "raise":
            return set(self.rules) < set(other.rules)
        return False if isinstance(other, Unconstrained) else None

    def get_config(self) -> dict[str, Any]:
        return {**self._base_config(), "rules": list(self.rules), "on_empty": self.on_empty}
