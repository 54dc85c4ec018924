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
    pilots: Sequence[PreferencePilot],
    allowed_actions: float,
    top_k: int = 1,
    observations: np.ndarray | None = None,
) -> float:
    """The tolerance at which the pilots' own sets allow ``allowed_actions`` actions on average, whatever the scale
    of their scores.

    A tolerance is a share of each state's spread of scores, so the same value allows more actions for pilots
    whose scores crowd near their best. This finds, by bisection, the tolerance whose mean size of the single
    pilots' acceptable sets (:func:`~sb3_hrlpc.constraints.pilot.acceptable_actions`) over ``observations`` is
    ``allowed_actions`` (the mean grows with the tolerance).

    :param pilots: pilots with ``action_preferences``
    :param allowed_actions: the mean number of actions a single pilot's set should allow, in ``[top_k, n_actions]``
    :param top_k: the best-ranked actions each pilot always accepts
    :param observations: ``(B, obs_dim)`` states to measure on; ``None``: ``probe_observations()``
    :return: the tolerance in ``[0, 1]``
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
    """Constraints from tight to loose that a person could state, with declared looser-than chains.

    In order, from the loosest (first, as in :func:`~sb3_hrlpc.constraints.pilot_constraint_family`) to the
    tightest:

    1. ``unconstrained``: every action (never eliminated);
    2. ``pilots_or_safe`` (only with ``include_union_with_safety``): a :class:`UnionConstraint` of the next two,
       anything safe and whatever the pilots accept even where a rule calls it dangerous. On the flawed pilots'
       states it allows hardly more than ``safe`` alone (``benchmarks/results/constraints.md``), so it is off
       by default: every member costs training time;
    3. ``safe``: a :class:`SafetyConstraint` over ``safety_rules`` (unconstrained minus the dangerous actions);
    4. ``all_pilots~<tolerance>``: the union of every pilot's acceptable actions (:class:`PilotSetConstraint`);
    5. ``all_pilots``: the union of their top-1 intended actions (:class:`PilotConstraint`);
    6. ``<pilot>~<tolerance>`` for each pilot: one pilot's acceptable actions;
    7. ``<pilot>`` for each pilot (``include_pilot_policies``): that pilot's intended policy, its top-1 action
       (:class:`PilotConstraint`, the paper's members), so the bandit always holds each pilot's own policy, the best
       pilot's included, while the looser members learn.

    The declared relations form chains up to ``unconstrained``: ``<pilot>~t ⊂ all_pilots~t ⊂ unconstrained``,
    ``all_pilots ⊂ all_pilots~t``, ``safe ⊂ unconstrained`` (and, with the union, ``all_pilots~t ⊂ pilots_or_safe``
    and ``safe ⊂ pilots_or_safe``, ``<pilot> ⊂ <pilot>~t``). With 5 pilots that is 14 members by default (9 without
    ``include_pilot_policies``). Member 3 needs ``include_safety``, 5 ``include_top1_union``, 6 ``include_singles``
    and 7 ``include_pilot_policies`` (left out when ``top_k=1, tolerance=0``: it would repeat member 6); members
    4-5 are left out for a single pilot (they would repeat member 6).

    :param pilots: the pilots, each with ``name``, ``intended_action`` and ``action_preferences``
    :param tolerance: the share of a state's score spread within which a pilot accepts an action (see
        :func:`~sb3_hrlpc.constraints.pilot.acceptable_actions`)
    :param top_k: how many best-ranked actions each pilot always accepts in the ``~tolerance`` members
    :param n_actions: the size of the action space
    :param include_singles: add each pilot's own acceptable set
    :param include_pilot_policies: add each pilot's own intended (top-1) policy
    :param include_top1_union: add the union of the pilots' top-1 actions
    :param include_safety: add the safety rules
    :param include_union_with_safety: add the union of the pilots' sets with the safety rules
    :param include_unconstrained: put ``Unconstrained`` first
    :param safety_rules: registered rule names of the ``safe`` member
    :param allowed_actions: instead of ``tolerance``, the mean number of actions a single pilot's set allows:
        the tolerance is :func:`calibrated_tolerance` of these pilots, so pilots whose scores are on another scale
        get sets of the same size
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
