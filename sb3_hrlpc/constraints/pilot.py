"""Constraints built from pilots' knowledge: their top-1 intended actions, or their sets of acceptable actions."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import OBS_DIM
from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.registry import register_constraint
from sb3_hrlpc.pilots.base import KnowledgePilot, PreferencePilot, refuse_a_name
from sb3_hrlpc.pilots.heuristic import HeuristicBank


def probe_observations(n: int = 256, seed: int = 0) -> np.ndarray:
    """Fixed, varied LunarLanderTarget observations ``(n, 9)`` used to compare two pilots' knowledge."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1.0, 1.0, size=(n, 9))
    obs[:, 1] = rng.uniform(0.0, 1.5, size=n)  # height above the pad
    obs[:, 6:8] = rng.random((n, 2)) < 0.2  # leg contacts
    obs[:, 8] = rng.uniform(-0.8, 0.8, size=n)  # target x
    return obs


def check_rebuildable(pilot: KnowledgePilot, preferences: bool = False) -> None:
    """Check that ``make_pilot(pilot.name)`` rebuilds the same knowledge on :func:`probe_observations`.

    :param preferences: compare the action preferences too, not only the intended actions
    :raises ValueError: when no pilot of that name can be built, or the rebuilt one knows something else
    """
    from sb3_hrlpc.pilots.populations import make_pilot

    try:
        rebuilt = make_pilot(pilot.name)
    except KeyError:
        rebuilt = None
    probe = probe_observations()
    same = rebuilt is not None and np.array_equal(rebuilt.intended_action(probe), pilot.intended_action(probe))
    if same and preferences:
        same = np.allclose(rebuilt.action_preferences(probe), pilot.action_preferences(probe))
    if not same:
        raise ValueError(
            f"The pilot {pilot.name!r} cannot be saved by name: sb3_hrlpc.pilots.make_pilot({pilot.name!r}) "
            + ("knows no such pilot" if rebuilt is None else "builds a pilot with different knowledge")
            + ". Only pilots of the named populations (pilot_population(), volunteer_population(), "
            "flawed_pilot_population()) can be stored in a constraint's config."
        )


@register_constraint
class PilotConstraint(PolicyConstraint):
    """``C(s) = { pi_i(s) : i in pilots }``: the union of the pilots' intended (top-1) actions.

    A strict superset of pilots (by ``name``) is declared looser; a config stores the names (``make_pilot``).

    :param pilots: pilots with a ``name`` and a vectorised, deterministic ``intended_action(obs (B, obs_dim)) -> (B,)``
    :param n_actions: the size of the action space
    :param name: the constraint's name; defaults to the pilots' names joined by ``+``
    """

    #: The pilots read :class:`~sb3_hrlpc.envs.LunarLanderTarget`'s observation (with the target's x).
    obs_dim: int | None = OBS_DIM
    #: Number of top-ranked actions of each pilot that are allowed (1: its intended action).
    top_k: int = 1
    #: Share of a state's score spread within which an action counts as close to the best (0: none).
    tolerance: float = 0.0

    def __init__(self, pilots: Sequence[KnowledgePilot], n_actions: int = 4, name: str | None = None) -> None:
        if len(pilots) == 0:
            raise ValueError(f"{type(self).__name__} needs at least one pilot; use Unconstrained for no constraint.")
        for pilot in pilots:
            refuse_a_name(pilot)
            if isinstance(self, PilotSetConstraint) and not isinstance(pilot, PreferencePilot):
                raise TypeError(
                    f"{pilot!r} has no action_preferences(obs); PilotSetConstraint rates actions with it. Use "
                    "PilotConstraint for a pilot that only has an intended action."
                )
            if not isinstance(pilot, KnowledgePilot):
                raise TypeError(
                    f"{pilot!r} has no name or no intended_action(obs); {type(self).__name__} needs pilots whose "
                    "deterministic intended action can be queried (see sb3_hrlpc.pilots.pilot_population())."
                )
        names = [pilot.name for pilot in pilots]
        if len(set(names)) != len(names):
            raise ValueError(f"Pilot names must be unique within a constraint, got {names}.")
        if name is None:  # a+b, then @top<k> and ~<tolerance> where they are not 1 and 0
            name = "+".join(names) + (f"@top{self.top_k}" if self.top_k > 1 else "")
            name += f"~{self.tolerance:g}" if self.tolerance > 0 else ""
        super().__init__(name, n_actions)
        self.pilots = list(pilots)
        self.pilot_names = frozenset(names)
        # All (wrapped) HeuristicPilots: every pilot's commands in one vectorised pass (same values).
        self._bank = HeuristicBank.from_models(self.pilots)

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        masks = np.zeros((len(observations), self.n_actions), dtype=bool)
        rows = np.arange(len(observations))
        bank = getattr(self, "_bank", None)  # absent in constraints pickled before it existed
        if bank is not None and self.n_actions == 4:
            masks[rows[None, :], bank.intended_actions(observations)] = True
            return masks
        for pilot in self.pilots:
            actions = np.asarray(pilot.intended_action(observations), dtype=np.int64).reshape(-1)
            masks[rows, actions] = True
        return masks

    def contains(self, other: PilotConstraint) -> bool:
        """Declared inclusion: a superset of pilots with ``top_k`` and ``tolerance`` at least as large."""
        return self.pilot_names >= other.pilot_names and self.top_k >= other.top_k and self.tolerance >= other.tolerance

    def declared_looser_than(self, other: PolicyConstraint) -> bool | None:
        if isinstance(other, PilotConstraint):
            return self.contains(other) and not other.contains(self)  # and not the same level
        return False if isinstance(other, Unconstrained) else None

    def get_config(self) -> dict[str, Any]:
        for pilot in self.pilots:
            check_rebuildable(pilot, preferences=isinstance(self, PilotSetConstraint))
        return {**self._base_config(), "pilots": [pilot.name for pilot in self.pilots]}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PolicyConstraint:
        from sb3_hrlpc.pilots.populations import make_pilot

        kwargs = {key: value for key, value in config.items() if key != "type"}
        kwargs["pilots"] = [make_pilot(name) for name in kwargs["pilots"]]
        return cls(**kwargs)


def acceptable_actions(scores: np.ndarray, top_k: int = 1, tolerance: float = 0.0) -> np.ndarray:
    """Which actions a pilot accepts, from its scores ``(B, A)``: ``(B, A)`` bool.

    Accepted: the ``top_k`` best (ties by action index) and every ``score >= best - tolerance * (best - worst)``.

    :param scores: the pilot's action preferences, higher is preferred
    :param top_k: how many best-ranked actions are always accepted (>= 1)
    :param tolerance: the share of the spread, in ``[0, 1]``
    """
    n_actions = scores.shape[1]
    if top_k == 1:
        accepted = np.zeros(scores.shape, dtype=bool)
        accepted[np.arange(len(scores)), scores.argmax(axis=1)] = True
    elif top_k >= n_actions:
        accepted = np.ones(scores.shape, dtype=bool)
    else:
        order = np.argsort(-scores, axis=1, kind="stable")
        ranks = np.empty_like(order)
        np.put_along_axis(ranks, order, np.broadcast_to(np.arange(n_actions), scores.shape).copy(), axis=1)
        accepted = ranks < top_k
    if tolerance >= 1.0:
        accepted[:] = True
    elif tolerance > 0.0:
        best, worst = scores.max(axis=1, keepdims=True), scores.min(axis=1, keepdims=True)
        spread = best - worst
        accepted |= scores >= best - tolerance * spread - 1e-9 * spread  # rounding must not drop a boundary action
    return accepted


@register_constraint
class PilotSetConstraint(PilotConstraint):
    """The union of the pilots' sets of acceptable actions (:func:`acceptable_actions` of ``action_preferences``).

    Never empty (the intended action is accepted); declared looser as :meth:`PilotConstraint.contains` says.

    :param pilots: pilots with ``name``, ``intended_action`` and ``action_preferences``
    :param top_k: number of best-ranked actions each pilot accepts (1 to ``n_actions``)
    :param tolerance: share of the score spread within which an action counts as close to the best, in [0, 1]
    :param n_actions: the size of the action space
    :param name: the constraint's name; default ``a+b`` with ``@top<k>`` and ``~<tolerance>`` where not 1 and 0
    """

    def __init__(
        self,
        pilots: Sequence[PreferencePilot],
        top_k: int = 1,
        tolerance: float = 0.0,
        n_actions: int = 4,
        name: str | None = None,
    ) -> None:
        if not 1 <= int(top_k) <= n_actions:
            raise ValueError(f"top_k must be in [1, n_actions={n_actions}], got {top_k}.")
        if not 0.0 <= float(tolerance) <= 1.0:
            raise ValueError(f"tolerance is a share of the score spread, in [0, 1]; got {tolerance}.")
        self.top_k = int(top_k)
        self.tolerance = float(tolerance)
        super().__init__(pilots, n_actions=n_actions, name=name)

    def _batch_mask(self, observations: np.ndarray) -> np.ndarray:
        masks = np.zeros((len(observations), self.n_actions), dtype=bool)
        if self._bank is not None and self.n_actions == 4:
            scores = self._bank.action_preferences(observations)  # (M, B, 4)
            accepted = acceptable_actions(scores.reshape(-1, 4), self.top_k, self.tolerance)
            return accepted.reshape(scores.shape).any(axis=0)
        for pilot in self.pilots:
            scores = np.asarray(pilot.action_preferences(observations), dtype=np.float64)
            if scores.shape != masks.shape:
                raise ValueError(
                    f"Pilot {pilot.name!r}'s action_preferences returned shape {scores.shape}, expected {masks.shape}."
                )
            masks |= acceptable_actions(scores, self.top_k, self.tolerance)
        return masks

    def get_config(self) -> dict[str, Any]:
        return {**super().get_config(), "top_k": self.top_k, "tolerance": self.tolerance}


def pilot_constraint_family(
    pilots: Sequence[KnowledgePilot],
    n_actions: int = 4,
    unions: Sequence[Sequence[int]] | None = None,
    include_unconstrained: bool = True,
    include_singles: bool = True,
) -> list[PolicyConstraint]:
    """The paper's constraint family: ``Unconstrained``, each pilot alone, then the ``unions`` of pilots.

    With the 10 pilots of :func:`sb3_hrlpc.pilots.pilot_population` and the default unions: 15 constraints.

    :param pilots: the pilot population (each with ``name`` and ``intended_action``)
    :param n_actions: the size of the action space
    :param unions: index tuples of pilots to unite; ``None``: ``(0, 1), (1, 2), (2, 3), (0, 1, 2)`` (with 4+ pilots)
    :param include_unconstrained: put an ``Unconstrained`` member first
    :param include_singles: add one constraint per pilot
    :raises ValueError: for a bad union or an empty family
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
