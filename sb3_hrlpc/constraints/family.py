"""A graded family of constraints from tight to loose, for HRLPC members that have room to learn."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sb3_hrlpc.constraints.base import PolicyConstraint, Unconstrained
from sb3_hrlpc.constraints.combine import UnionConstraint
from sb3_hrlpc.constraints.pilot import PilotConstraint, PilotSetConstraint, acceptable_actions, probe_observations
from sb3_hrlpc.constraints.rules import DEFAULT_SAFETY_RULES, SafetyConstraint
from sb3_hrlpc.pilots.base import PreferencePilot


def calibrated_tolerance(
    pilots: Sequence[PreferencePilot], allowed_actions: float, top_k: int = 1, observations: np.ndarray | None = None
) -> float:
    """The tolerance (found by bisection) at which a single pilot's acceptable set allows ``allowed_actions``
    actions on average, whatever the scale of the pilots' scores.

    :param pilots: pilots with ``action_preferences``
    :param allowed_actions: the mean number of actions a single pilot's set should allow, in ``[top_k, n_actions]``
    :param top_k: the best-ranked actions each pilot always accepts
    :param observations: ``(B, obs_dim)`` states to measure on; ``None``: ``probe_observations()``
    :return: the tolerance in ``[0, 1]``
    :raises ValueError: when ``allowed_actions`` is out of range
    """
    obs = probe_observations() if observations is None else np.asarray(observations)
    scores = [np.asarray(p.action_preferences(obs), dtype=float) for p in pilots]
    n_actions = scores[0].shape[1]
    if not top_k <= allowed_actions <= n_actions:
        raise ValueError(f"allowed_actions must be in [top_k={top_k}, {n_actions}], got {allowed_actions}.")

    def mean_allowed(tolerance: float) -> float:
        return float(np.mean([acceptable_actions(s, top_k, tolerance).sum(axis=1).mean() for s in scores]))

    low, high = 0.0, 1.0
    for _ in range(30):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if mean_allowed(middle) < allowed_actions else (low, middle)
    return round(high, 3)


def graded_constraint_family(
    pilots: Sequence[PreferencePilot],
    tolerance: float = 0.25,
    top_k: int = 1,
    n_actions: int = 4,
    include_singles: bool = True,
    include_pilot_policies: bool = True,
    include_top1_union: bool = True,
    include_safety: bool = True,
    include_union_with_safety: bool = False,
    include_unconstrained: bool = True,
    safety_rules: Sequence[str] = DEFAULT_SAFETY_RULES,
    allowed_actions: float | None = None,
) -> list[PolicyConstraint]:
    """Constraints from loose to tight that a person could state, with declared looser-than chains.

    In order: ``unconstrained``; ``pilots_or_safe`` (the union of the next two; off by default, it allows hardly
    more than ``safe``: benchmarks/results/constraints.md); ``safe`` (:class:`SafetyConstraint`);
    ``all_pilots~<t>`` (every pilot's acceptable actions); ``all_pilots`` (their top-1 actions); ``<pilot>~<t>``
    per pilot; ``<pilot>`` per pilot (its top-1 policy, the paper's members). Members that would repeat another
    are left out (the unions for one pilot, the top-1 ones when ``top_k=1, tolerance=0``). 5 pilots: 14 members.

    :param pilots: the pilots, each with ``name``, ``intended_action`` and ``action_preferences``
    :param tolerance: the share of a state's score spread within which a pilot accepts an action, in [0, 1]
    :param top_k: how many best-ranked actions each pilot always accepts in the ``~tolerance`` members
    :param n_actions: the size of the action space
    :param include_singles: add each pilot's own acceptable set
    :param include_pilot_policies: add each pilot's own intended (top-1) policy
    :param include_top1_union: add the union of the pilots' top-1 actions
    :param include_safety: add the safety rules
    :param include_union_with_safety: add the union of the pilots' sets with the safety rules
    :param include_unconstrained: put ``Unconstrained`` first
    :param safety_rules: registered rule names of the ``safe`` member
    :param allowed_actions: instead of ``tolerance``, the mean size of a single pilot's set
        (:func:`calibrated_tolerance`)
    :raises ValueError: for no pilots or an empty family
    """
    if len(pilots) == 0:
        raise ValueError("graded_constraint_family needs at least one pilot.")
    if allowed_actions is not None:
        tolerance = calibrated_tolerance(pilots, allowed_actions, top_k)
    family: list[PolicyConstraint] = []
    if include_unconstrained:
        family.append(Unconstrained(n_actions))
    suffix = (f"@top{top_k}" if top_k > 1 else "") + (f"~{tolerance:g}" if tolerance > 0 else "")
    name = "all_pilots" + suffix if len(pilots) > 1 else None
    everyone = PilotSetConstraint(pilots, top_k=top_k, tolerance=tolerance, n_actions=n_actions, name=name)
    safe = SafetyConstraint(safety_rules, n_actions=n_actions)
    if include_union_with_safety:
        family.append(UnionConstraint([everyone, safe], name="pilots_or_safe"))
    if include_safety:
        family.append(safe)
    if len(pilots) > 1:
        family.append(everyone)
        if include_top1_union and suffix:
            family.append(PilotConstraint(pilots, n_actions, name="all_pilots"))
    if include_singles:
        family.extend(PilotSetConstraint([p], top_k=top_k, tolerance=tolerance, n_actions=n_actions) for p in pilots)
    elif len(pilots) == 1:
        family.append(everyone)
    if include_pilot_policies and suffix:
        family.extend(PilotConstraint([p], n_actions) for p in pilots)
    if not family:
        raise ValueError("The constraint family is empty: enable at least one of its members.")
    return family
