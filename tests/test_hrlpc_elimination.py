"""EliminationRule: a member goes when it is stable AND a strictly looser active member has a higher mean return."""

import numpy as np
import pytest

from sb3_hrlpc.constraints.base import RuleConstraint, Unconstrained
from sb3_hrlpc.hrlpc.elimination import EliminationRule

T_N, T_L = 5, 0.1
STABLE = [0.5] * 3 + [0.05] * T_N
UNSTABLE = [0.05] * (T_N - 1) + [0.2]


def forbid_action_0(obs):
    m = np.ones((len(obs), 3), dtype=bool)
    m[:, 0] = False
    return m


def forbid_actions_0_1(obs):
    m = np.zeros((len(obs), 3), dtype=bool)
    m[:, 2] = True
    return m


def forbid_action_2(obs):
    m = np.ones((len(obs), 3), dtype=bool)
    m[:, 2] = False
    return m


OBS = np.zeros((8, 2), dtype=np.float32)
UNC = Unconstrained(3)
LOOSE = RuleConstraint(forbid_action_0, "no_0", 3)
TIGHT = RuleConstraint(forbid_actions_0_1, "only_2", 3)
OTHER = RuleConstraint(forbid_action_2, "no_2", 3)


def decide(constraints, means, tds, active=None):
    rule = EliminationRule(T_N, T_L)
    active = [True] * len(constraints) if active is None else active
    return rule(constraints, active, means, tds, observations=OBS)


def test_stable_member_with_a_looser_better_member_is_eliminated():
    decisions = decide([UNC, TIGHT], [10.0, 5.0], [UNSTABLE, STABLE])
    assert [(d.index, d.by) for d in decisions] == [(1, 0)]
    assert "unconstrained" in decisions[0].reason and "stable" in decisions[0].reason


def test_no_elimination_when_not_stable():
    assert decide([UNC, TIGHT], [10.0, 5.0], [STABLE, UNSTABLE]) == []
    # fewer than T_n episodes, all small
    assert decide([UNC, TIGHT], [10.0, 5.0], [STABLE, [0.01] * (T_N - 1)]) == []
    # a nan TD error (an episode before learning started) is not below T_l
    assert decide([UNC, TIGHT], [10.0, 5.0], [STABLE, [0.01] * (T_N - 1) + [np.nan]]) == []


def test_no_elimination_when_the_looser_member_is_not_better():
    assert decide([UNC, TIGHT], [5.0, 5.0], [STABLE, STABLE]) == []
    assert decide([UNC, TIGHT], [4.0, 5.0], [STABLE, STABLE]) == []


def test_no_elimination_by_a_better_member_that_is_not_looser():
    # OTHER allows {0, 1}, TIGHT allows {2}: incomparable; TIGHT is not looser than LOOSE either
    assert decide([OTHER, TIGHT], [10.0, 5.0], [STABLE, STABLE]) == []
    assert decide([TIGHT, LOOSE], [10.0, 5.0], [STABLE, STABLE]) == []


def test_looser_relation_is_checked_on_observations_for_rules():
    decisions = decide([LOOSE, TIGHT], [10.0, 5.0], [STABLE, STABLE])
    assert [(d.index, d.by) for d in decisions] == [(1, 0)]


def test_inactive_members_neither_eliminate_nor_are_eliminated():
    assert decide([UNC, TIGHT], [10.0, 5.0], [STABLE, STABLE], active=[False, True]) == []
    assert decide([UNC, TIGHT], [10.0, 5.0], [STABLE, STABLE], active=[True, False]) == []


def test_the_loosest_member_is_never_eliminated_even_when_stable_and_worst():
    constraints = [UNC, LOOSE, TIGHT]
    decisions = decide(constraints, [-100.0, 10.0, 20.0], [STABLE, STABLE, STABLE])
    assert 0 not in [d.index for d in decisions]
    # the chain: TIGHT < LOOSE < UNC; with UNC best, both others go, UNC stays
    decisions = decide(constraints, [30.0, 20.0, 10.0], [STABLE, STABLE, STABLE])
    assert sorted(d.index for d in decisions) == [1, 2]


@pytest.mark.parametrize("t_n", [0, -3, 2.5])
def test_invalid_stable_episodes_raise(t_n):
    with pytest.raises(ValueError, match="T_n"):
        EliminationRule(t_n, 0.1)


@pytest.mark.parametrize("t_l", [0.0, -0.1, 1.5])
def test_invalid_stability_threshold_raises(t_l):
    with pytest.raises(ValueError, match="T_l"):
        EliminationRule(10, t_l)


def test_a_margin_keeps_a_member_beaten_by_less_than_z_standard_errors():
    rule = EliminationRule(T_N, T_L, margin=1.0)
    # means 10 and 5 with standard errors 3 and 4: the difference, 5, is exactly 1.0 x hypot(3, 4) = 5: not more
    assert rule([UNC, TIGHT], [True, True], [10.0, 5.0], [UNSTABLE, STABLE], OBS, return_errors=[3.0, 4.0]) == []
    decisions = rule([UNC, TIGHT], [True, True], [10.1, 5.0], [UNSTABLE, STABLE], OBS, return_errors=[3.0, 4.0])
    assert [(d.index, d.by) for d in decisions] == [(1, 0)] and "1 standard errors" in decisions[0].reason
    # a member with fewer than two episodes has no standard error and eliminates nobody under a margin
    assert rule([UNC, TIGHT], [True, True], [99.0, 5.0], [UNSTABLE, STABLE], OBS, return_errors=[np.nan, 1.0]) == []
    # the paper's rule (margin 0) ignores the standard errors
    paper = EliminationRule(T_N, T_L)
    assert paper([UNC, TIGHT], [True, True], [5.1, 5.0], [UNSTABLE, STABLE], OBS, return_errors=[30.0, 40.0])


def test_a_margin_needs_standard_errors_and_must_be_non_negative():
    with pytest.raises(ValueError, match="return_errors"):
        EliminationRule(T_N, T_L, margin=1.0)([UNC, TIGHT], [True, True], [10.0, 5.0], [UNSTABLE, STABLE], OBS)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="margin"):
            EliminationRule(T_N, T_L, margin=bad)


def test_a_rule_pickled_before_the_margin_existed_is_the_papers_rule():
    import pickle

    rule = EliminationRule(T_N, T_L)
    del rule.__dict__["margin"]  # what an HRLPC model saved before the option holds
    old = pickle.loads(pickle.dumps(rule))
    assert old.margin == 0.0
    decisions = old([UNC, TIGHT], [True, True], [5.1, 5.0], [UNSTABLE, STABLE], OBS, return_errors=[30.0, 40.0])
    assert [(d.index, d.by) for d in decisions] == [(1, 0)]
