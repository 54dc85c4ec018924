"""Constraints built from pilots' knowledge: the union of the pilots' intended actions."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.pilots.base import KnowledgePilot


class PilotConstraint(PolicyConstraint):
    """``C(s) = { pi_i(s) : i in pilots }``: the union of the listed pilots' intended (top-1) actions.

    The looser-than relation is declared from the pilot sets: a strict superset of pilots is looser (it allows every
    action the subset allows). Pilots are identified by their ``name``.

    :param pilots: pilots with a ``name`` and a vectorised, deterministic ``intended_action(obs (B, obs_dim)) -> (B,)``
    :param n_actions: the size of the action space
    :param name: the constraint's name; defaults to the pilots' names joined by ``+``
    """

    def __init__(self, pilots: Sequence[KnowledgePilot], n_actions: int = 4, name: str | None = None) -> None:
        if len(pilots) == 0:
            raise ValueError("PilotConstraint needs at least one pilot; use Unconstrained for no constraint.")
        for pilot in pilots:
            if not isinstance(pilot, KnowledgePilot):
                raise TypeError(
                    f"{pilot!r} has no name or no intended_action(obs); PilotConstraint needs pilots whose "
                    "deterministic intended action can be queried (see sb3_hrlpc.pilots.pilot_population())."
                )
        names = [pilot.name for pilot in pilots]
        if len(set(names)) != len(names):
            raise ValueError(f"Pilot names must be unique within a constraint, got {names}.")
        super().__init__(name if name is not None else "+".join(names), n_actions)
        self.pilots = list(pilots)
        self.pilot_names = frozenset(names)

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        masks = np.zeros((len(observations), self.n_actions), dtype=bool)
        rows = np.arange(len(observations))
        for pilot in self.pilots:
            actions = np.asarray(pilot.intended_action(observations), dtype=np.int64).reshape(-1)
            masks[rows, actions] = True
        return masks

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, Unconstrained):
            return False
        if isinstance(other, PilotConstraint):
            return self.pilot_names > other.pilot_names
        return None


def pilot_constraint_family(
    pilots: Sequence[KnowledgePilot],
    n_actions: int = 4,
    unions: Sequence[Sequence[int]] | None = None,
    include_unconstrained: bool = True,
    include_singles: bool = True,
) -> list[PolicyConstraint]:
    """The paper's constraint family built from a pilot population.

    In order: ``Unconstrained`` (the loosest member, never eliminated), each pilot alone, and the unions listed in
    ``unions`` (indices into ``pilots``). By default the unions are the pairs of neighbours in the population's order
    among its first four pilots, ``(0, 1), (1, 2), (2, 3)``, and the first three together ``(0, 1, 2)``, so that a
    hierarchy exists: ``{0,1,2}`` is looser than ``{0,1}`` and ``{1,2}``, which are looser than the singles. With the
    10 pilots of :func:`sb3_hrlpc.pilots.pilot_population` that is 1 + 10 + 4 = 15 constraints.

    :param pilots: the pilot population (each with ``name`` and ``intended_action``)
    :param n_actions: the size of the action space
    :param unions: index tuples of pilots to unite; ``None`` uses the default above, ``[]`` none
    :param include_unconstrained: put an ``Unconstrained`` member first
    :param include_singles: add one constraint per pilot
    """
    family: list[PolicyConstraint] = []
    if include_unconstrained:
        family.append(Unconstrained(n_actions))
    if include_singles:
        family.extend(PilotConstraint([pilot], n_actions) for pilot in pilots)
    if unions is None:
        unions = [(0, 1), (1, 2), (2, 3), (0, 1, 2)] if len(pilots) >= 4 else []
    for index in unions:
        if len(index) < 2 or any(not 0 <= i < len(pilots) for i in index):
            raise ValueError(f"Each union must list >= 2 pilot indices in [0, {len(pilots)}), got {tuple(index)}.")
        family.append(PilotConstraint([pilots[i] for i in index], n_actions))
    if not family:
        raise ValueError("The constraint family is empty: enable include_unconstrained or include_singles.")
    return family
