"""Unions of constraints and the declared inclusion between constraints built from parts."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.registry import constraint_from_config, register_constraint


def _same_structure(a: PolicyConstraint, b: PolicyConstraint) -> bool:
    """Whether ``a`` and ``b`` are built alike (equal configs, names aside); False when one has no config."""
    try:
        config_a, config_b = a.get_config(), b.get_config()
    except (NotImplementedError, ValueError):
        return False
    config_a.pop("name", None)
    config_b.pop("name", None)
    return config_a == config_b


def declared_contains(a: PolicyConstraint, b: PolicyConstraint) -> bool:
    """Whether the structure says that ``a`` allows every action ``b`` allows (False where it says nothing)."""
    if a is b or _same_structure(a, b) or isinstance(a, Unconstrained):
        return True
    if isinstance(b, Unconstrained):
        return False
    if isinstance(b, UnionConstraint):
        return all(declared_contains(a, part) for part in b.parts)
    if isinstance(a, UnionConstraint):
        return any(declared_contains(part, b) for part in a.parts)
    return a.declared_looser_than(b) is True


@register_constraint
class UnionConstraint(PolicyConstraint):
    """``C(s) = C_1(s) ∪ C_2(s) ∪ ...``: every action some part allows; declared looser than each part.

    :param parts: the constraints to unite (two or more)
    :param name: the constraint's name; defaults to the parts' names joined by `` or ``
    """

    def __init__(self, parts: Sequence[PolicyConstraint], name: str | None = None) -> None:
        if len(parts) < 2:
            raise ValueError(f"UnionConstraint needs at least two parts, got {len(parts)}.")
        sizes = {part.n_actions for part in parts}
        if len(sizes) != 1:
            raise ValueError(f"The parts of a union must share one action space, got sizes {sorted(sizes)}.")
        dims = {part.obs_dim for part in parts} - {None}
        if len(dims) > 1:
            raise ValueError(f"The parts of a union must read observations of one size, got sizes {sorted(dims)}.")
        super().__init__(name if name is not None else " or ".join(part.name for part in parts), sizes.pop())
        self.parts = list(parts)
        self.obs_dim = dims.pop() if dims else None

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        allowed = np.zeros((len(observations), self.n_actions), dtype=bool)
        for part in self.parts:  # a part may allow nothing where another part allows something
            allowed |= part.mask_or_empty(observations)
        return allowed

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, Unconstrained):
            return False
        if declared_contains(self, other):
            return not declared_contains(other, self)
        return None

    def get_config(self) -> dict[str, Any]:
        return {"type": type(self).__name__, "name": self.name, "parts": [part.get_config() for part in self.parts]}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolicyConstraint:
        return cls([constraint_from_config(part) for part in config["parts"]], name=config.get("name"))
