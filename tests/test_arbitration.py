"""Tests of the shared-control arbitration rules (HRLPC's eqs. 5-6 and Reddy et al.'s baseline)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from sb3_hrlpc.common import layout
from sb3_hrlpc.shared_control import arbitrate, lunar_lander_similarity
from sb3_hrlpc.shared_control.arbitration import ARBITRATION_RULES, CostBudget, get_arbitration_rule, reddy_arbitrate

NOOP, LEFT, MAIN, RIGHT = layout.NOOP, layout.FIRE_LEFT, layout.FIRE_MAIN, layout.FIRE_RIGHT


# ----------------------------------------------------------------------------------------------------
# brute-force references, written from the equations with plain Python loops and exact arithmetic
# ----------------------------------------------------------------------------------------------------
def reference_arbitrate(q, human, alpha, beta, rho, allowed):
    """One state: q, rho, allowed as nested lists, alpha and beta as Fractions (exact)."""
    actions = [a for a in range(len(q)) if allowed[a]]
    best = actions[0]
    for a in actions:
        if q[a] > q[best]:
            best = a
    worst_q = min(q[a] for a in actions)
    gap = q[best] - worst_q

    def omega(x):
        return [a for a in actions if q[a] - worst_q >= x * gap]

    if human not in omega(beta):
        return best
    choice = None
    for a in omega(alpha):  # increasing index: strict comparisons keep the lowest index among full ties
        if choice is None or (rho[a][human], q[a]) > (rho[choice][human], q[choice]):
            choice = a
    return choice


def reference_reddy(q, human, alpha, allowed):
    actions = [a for a in range(len(q)) if allowed[a]]
    best = max(actions, key=lambda a: (q[a], -a))
    worst_q = min(q[a] for a in actions)
    if allowed[human] and q[human] - worst_q >= (1 - alpha) * (q[best] - worst_q):
        return human
    return best


FRACTIONS = [Fraction(k, 12) for k in range(13)]


def random_case(rng, batch_size):
    """Integer-valued Q (many ties), random masks with at least one allowed action, similarity with ties."""
    n_actions = int(rng.integers(1, 7))
    q = rng.integers(-3, 4, size=(batch_size, n_actions))
    allowed = rng.random((batch_size, n_actions)) < 0.7
    allowed[np.arange(batch_size), rng.integers(0, n_actions, batch_size)] = True
    human = rng.integers(0, n_actions, batch_size)
    rho = rng.integers(0, 3, size=(n_actions, n_actions)) / 2
    if rng.random() < 0.5:
        np.fill_diagonal(rho, 1.0)
    return q, human, allowed, rho


# ----------------------------------------------------------------------------------------------------
# hand-worked cases of every branch
# ----------------------------------------------------------------------------------------------------
def test_near_optimal_human_action_is_kept():
    # gap = 10 - 0 = 10; a_h = 2 has advantage 9 >= 0.5 * 10 (Omega_beta) and >= 0.8 * 10 (Omega_alpha)
    action, info = arbitrate(np.array([0.0, 10.0, 9.0, 3.0]), 2, alpha=0.8, beta=0.5, return_info=True)
    assert action == 2
    assert info["kept"] and not info["replaced"] and not info["overridden"]
    assert info["best_actions"] == 1


def test_human_action_is_replaced_by_most_similar_near_optimal_action():
    q = np.array([0.0, 10.0, 6.0, 9.0])
    # Omega_0.5 = {1, 2, 3} holds a_h = 2; Omega_0.8 = {1, 3}: 3 is more similar to 2 than a* = 1 is
    rho = np.eye(4)
    rho[3, 2], rho[1, 2] = 0.7, 0.2
    action, info = arbitrate(q, 2, alpha=0.8, beta=0.5, similarity=rho, return_info=True)
    assert action == 3
    assert info["replaced"] and not info["kept"] and not info["overridden"]
    np.testing.assert_array_equal(info["omega_alpha"], [False, True, False, True])
    np.testing.assert_array_equal(info["omega_beta"], [False, True, True, True])
    # with the identity similarity nothing in Omega_alpha resembles a_h: ties broken by Q give a*
    assert arbitrate(q, 2, alpha=0.8, beta=0.5) == 1


def test_dangerous_human_action_is_overridden_by_best_action():
    q = np.array([0.0, 10.0, 4.0, 9.0])
    rho = np.ones((4, 4))  # even a similarity that likes everything cannot bring a_h = 2 back
    action, info = arbitrate(q, 2, alpha=0.0, beta=0.5, similarity=rho, return_info=True)
    assert action == 1
    assert info["overridden"] and not info["kept"] and not info["replaced"]


def test_disallowed_human_action_is_never_returned_even_with_highest_q():
    q = np.array([0.0, 10.0, 12.0, 9.0])
    allowed = np.array([True, True, False, True])
    action, info = arbitrate(q, 2, alpha=0.0, beta=0.0, allowed=allowed, return_info=True)
    assert action == 1  # a* over the allowed actions
    assert info["overridden"]


def test_disallowed_action_with_highest_q_is_never_chosen():
    q = np.array([[5.0, 1.0, 100.0, 2.0]] * 3)
    allowed = np.array([[True, True, False, True]] * 3)
    rho = np.eye(4)
    rho[2, :] = 5.0  # the disallowed action 2 would be the most similar to every action
    actions = arbitrate(q, [0, 1, 3], alpha=0.0, beta=0.0, similarity=rho, allowed=allowed)
    assert 2 not in actions
    np.testing.assert_array_equal(actions, [0, 1, 3])
    # a* skips the disallowed maximum: a dangerous human action falls back to action 0
    assert arbitrate(q[0], 1, alpha=0.0, beta=0.9, allowed=allowed[0]) == 0


def test_best_and_worst_actions_are_taken_over_allowed_actions_only():
    # over all actions a' = 0 and a_h = 2 would be near-optimal (106 >= 0.5 * 110); over allowed ones
    # a' = 1, gap = 5 and a_h has advantage 1 < 2.5
    q = np.array([-100.0, 5.0, 6.0, 10.0])
    allowed = np.array([False, True, True, True])
    assert arbitrate(q, 2, alpha=0.0, beta=0.5) == 2
    assert arbitrate(q, 2, alpha=0.0, beta=0.5, allowed=allowed) == 3


def test_ties_in_similarity_are_broken_by_highest_q_then_lowest_index():
    rho = np.full((5, 5), 0.5)
    np.fill_diagonal(rho, 1.0)
    # a' = 4, gap 8: a_h = 0 (advantage 2) is in Omega_0.1 but not in Omega_0.5 = {1, 2, 3}, whose actions all
    # tie on rho = 0.5; the highest Q among them wins
    action, info = arbitrate(
        np.array([3.0, 6.0, 9.0, 8.0, 1.0]), 0, alpha=0.5, beta=0.1, similarity=rho, return_info=True
    )
    assert action == 2 and info["replaced"]
    assert arbitrate(np.array([3.0, 8.0, 8.0, 9.0, 1.0]), 0, alpha=0.5, beta=0.1, similarity=rho) == 3
    # equal rho and equal Q: the lowest index
    rho[3, 0] = 0.0
    assert arbitrate(np.array([3.0, 8.0, 8.0, 9.0, 1.0]), 0, alpha=0.5, beta=0.1, similarity=rho) == 1


def test_all_equal_q_keeps_allowed_human_action():
    q = np.full((4, 4), 3.0)
    for alpha, beta in [(0.0, 0.0), (1.0, 1.0), (0.3, 0.9)]:
        actions, info = arbitrate(q, [0, 1, 2, 3], alpha, beta, return_info=True)
        np.testing.assert_array_equal(actions, [0, 1, 2, 3])
        assert info["kept"].all()
    # a disallowed human action still falls back to a* (the lowest allowed index among equal Q)
    allowed = np.array([[False, True, True, True]] * 4)
    np.testing.assert_array_equal(arbitrate(q, [0, 1, 2, 3], 1.0, 1.0, allowed=allowed), [1, 1, 2, 3])


def test_single_state_returns_python_int_and_scalar_info():
    action, info = arbitrate([1.0, 2.0], 0, 0.0, 0.0, return_info=True)
    assert isinstance(action, int) and action == 0
    assert info["kept"] is True and info["overridden"] is False
    assert info["omega_alpha"].shape == (2,)


def test_integer_q_values_and_ignored_entries_of_disallowed_actions():
    q = np.array([[-np.inf, 2.0, np.nan, 1.0]])
    allowed = np.array([[False, True, False, True]])
    np.testing.assert_array_equal(arbitrate(q, [3], 0.0, 0.9, allowed=allowed), [1])
    np.testing.assert_array_equal(arbitrate(np.array([[0, 5, 4]]), [2], 0.5, 0.5), [2])


def test_threshold_met_exactly_counts_despite_float_rounding():
    # 0.3 * 10 = 3.0000000000000004 in floating point; advantage 3 must still be in Omega_0.3
    assert arbitrate(np.array([0.0, 10.0, 3.0]), 2, alpha=0.3, beta=0.3) == 2
    assert reddy_arbitrate(np.array([0.0, 10.0, 3.0]), 2, alpha=0.7) == 2


# ----------------------------------------------------------------------------------------------------
# against the brute-force reference
# ----------------------------------------------------------------------------------------------------
def test_arbitrate_matches_brute_force_reference_on_random_tables():
    rng = np.random.default_rng(0)
    n_checked = 0
    branches = {"kept": 0, "replaced": 0, "overridden": 0}
    for _ in range(250):
        q, human, allowed, rho = random_case(rng, batch_size=16)
        alpha, beta = FRACTIONS[rng.integers(13)], FRACTIONS[rng.integers(13)]
        actions, info = arbitrate(
            q, human, float(alpha), float(beta), similarity=rho, allowed=allowed, return_info=True
        )
        for row in range(len(q)):
            expected = reference_arbitrate(q[row].tolist(), int(human[row]), alpha, beta, rho.tolist(), allowed[row])
            assert actions[row] == expected, (q[row], human[row], alpha, beta, rho, allowed[row])
            assert allowed[row, actions[row]]
        assert np.array_equal(info["kept"], actions == human)
        assert np.all(info["kept"].astype(int) + info["replaced"] + info["overridden"] == 1)
        for key in branches:
            branches[key] += int(info[key].sum())
        n_checked += len(q)
    assert n_checked == 4000
    assert min(branches.values()) > 100  # every branch was exercised many times


def test_arbitrate_matches_reference_on_continuous_values():
    rng = np.random.default_rng(1)
    for _ in range(100):
        n_actions = int(rng.integers(2, 6))
        q = rng.normal(size=(8, n_actions)) * 50
        allowed = rng.random((8, n_actions)) < 0.8
        allowed[:, 0] = True
        human = rng.integers(0, n_actions, 8)
        rho = rng.random((n_actions, n_actions))
        alpha, beta = rng.random(), rng.random()
        actions = arbitrate(q, human, alpha, beta, similarity=rho, allowed=allowed)
        for row in range(8):
            expected = reference_arbitrate(
                q[row].tolist(), int(human[row]), Fraction(alpha), Fraction(beta), rho.tolist(), allowed[row]
            )
            assert actions[row] == expected


def test_reddy_matches_brute_force_reference():
    rng = np.random.default_rng(2)
    for _ in range(150):
        q, human, allowed, _ = random_case(rng, batch_size=16)
        alpha = FRACTIONS[rng.integers(13)]
        actions = reddy_arbitrate(q, human, float(alpha), allowed=allowed)
        expected = [reference_reddy(q[i].tolist(), int(human[i]), alpha, allowed[i]) for i in range(len(q))]
        np.testing.assert_array_equal(actions, expected)


def test_arbitration_is_invariant_to_shifting_and_scaling_q():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, human, allowed, rho = random_case(rng, batch_size=16)
        alpha, beta = float(FRACTIONS[rng.integers(13)]), float(FRACTIONS[rng.integers(13)])
        base = arbitrate(q, human, alpha, beta, similarity=rho, allowed=allowed)
        moved = arbitrate(q * 37.5 - 1e4, human, alpha, beta, similarity=rho, allowed=allowed)
        np.testing.assert_array_equal(base, moved)


# ----------------------------------------------------------------------------------------------------
# the Q-range floor min_q_range
# ----------------------------------------------------------------------------------------------------
def test_q_range_floor_keeps_a_cheap_human_action_the_paper_rule_overrides():
    q = np.array([1.0, 0.5, 0.0, 0.8])  # a range of 1: the human's MAIN costs all of it
    assert arbitrate(q, MAIN, alpha=0.6, beta=0.6) == NOOP
    # with a floor of 5 the range counts as 5: MAIN costs 1 <= (1 - 0.6) * 5 = 2, so it is kept
    actions, info = arbitrate(q, MAIN, alpha=0.6, beta=0.6, min_q_range=5.0, return_info=True)
    assert actions == MAIN and info["kept"]


def test_q_range_floor_still_overrides_a_costly_human_action():
    q = np.array([4.0, 3.0, 0.0, 3.5])  # range 4 < floor 5, but MAIN costs 4 > (1 - 0.6) * 5
    assert arbitrate(q, MAIN, alpha=0.6, beta=0.6, min_q_range=5.0) == NOOP
    assert reddy_arbitrate(q, MAIN, alpha=0.4, min_q_range=5.0) == NOOP
    assert reddy_arbitrate(q, LEFT, alpha=0.4, min_q_range=5.0) == LEFT  # costs 1 <= 0.4 * 5


def test_q_range_floor_changes_nothing_where_the_range_is_at_least_the_floor():
    rng = np.random.default_rng(11)
    for _ in range(50):
        q, human, allowed, rho = random_case(rng, batch_size=16)
        alpha, beta = float(FRACTIONS[rng.integers(13)]), float(FRACTIONS[rng.integers(13)])
        q = q * 10.0  # ranges of allowed actions are >= 10 unless all allowed Q are equal
        gaps = np.array([np.ptp(q[i][allowed[i]]) for i in range(len(q))])
        rows = gaps >= 10.0
        base = arbitrate(q, human, alpha, beta, similarity=rho, allowed=allowed)
        floored = arbitrate(q, human, alpha, beta, similarity=rho, allowed=allowed, min_q_range=10.0)
        np.testing.assert_array_equal(base[rows], floored[rows])
        np.testing.assert_array_equal(
            reddy_arbitrate(q, human, alpha, allowed=allowed)[rows],
            reddy_arbitrate(q, human, alpha, allowed=allowed, min_q_range=10.0)[rows],
        )


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "5"])
def test_q_range_floor_rejects_invalid_values(bad):
    with pytest.raises(ValueError, match="min_q_range"):
        arbitrate(np.zeros(4), 0, 0.5, 0.5, min_q_range=bad)


def test_spent_tolerance_overrides_a_cheap_action_the_rule_alone_keeps():
    q = np.array([[1.0, 0.5, 0.0, 0.8]] * 3)  # range 1; with beta 0.6 a human action may cost up to 0.4
    human = [RIGHT, RIGHT, NOOP]  # RIGHT costs 0.2, NOOP nothing
    actions, info = arbitrate(q, human, 0.6, 0.6, spent=np.array([0.0, 0.3, 5.0]), return_info=True)
    # 0.2 <= 0.4 - 0: kept; 0.2 > 0.4 - 0.3: overridden; the optimal action is kept whatever was spent
    assert actions.tolist() == [RIGHT, NOOP, NOOP] and info["overridden"].tolist() == [False, True, False]
    assert info["kept"].tolist() == [True, False, True]
    # Reddy's tolerance (alpha of the range) is spent the same way; a scalar applies to every row
    assert reddy_arbitrate(q, human, 0.4, spent=0.3).tolist() == [NOOP, NOOP, NOOP]
    assert reddy_arbitrate(q, human, 0.4, spent=0.1).tolist() == [RIGHT, RIGHT, NOOP]
    with pytest.raises(ValueError, match="spent"):
        arbitrate(q, human, 0.6, 0.6, spent=np.ones(2))
    with pytest.raises(ValueError, match="spent"):
        arbitrate(q, human, 0.6, 0.6, spent=-1.0)


def test_cost_budget_overrides_a_cheap_mistake_once_it_repeats_and_forgives_it_later():
    q = np.array([[1.0, 0.5, 0.0, 0.8]])  # the human's RIGHT costs 0.2 of a tolerance of 0.4
    budget, spent, kept = CostBudget(memory=0.5), np.zeros(1), []
    for _ in range(6):
        actions, info = arbitrate(q, [RIGHT], 0.6, 0.6, spent=spent, return_info=True)
        kept.append(bool(info["kept"][0]))
        spent = budget.spend(spent, q, info["best_actions"], actions)
    # the human's cost against what is left (0.4 - spent), then the new spent (0.5 spent + the executed cost):
    # 0.2 <= 0.4 kept, 0.2; 0.2 <= 0.2 kept, 0.3; 0.2 > 0.1 overridden (a* costs 0), 0.15; 0.2 <= 0.25 kept,
    # 0.275; 0.2 > 0.125 overridden, 0.1375; 0.2 <= 0.2625 kept
    assert kept == [True, True, False, True, False, True]
    assert budget.spend(np.array([2.0]), q, np.array([0]), np.array([3]))[0] == pytest.approx(1.2)


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan"), True, "0.5"])
def test_cost_budget_rejects_a_memory_outside_zero_one(bad):
    with pytest.raises(ValueError, match="cost_memory"):
        CostBudget(bad)


# ----------------------------------------------------------------------------------------------------
# Reddy's rule and its relation to arbitrate
# ----------------------------------------------------------------------------------------------------
def test_reddy_hand_worked_cases():
    q = np.array([[0.0, 10.0, 6.0, 9.0]] * 3)
    # threshold (1 - 0.5) * 10 = 5: a_h = 2 (advantage 6) kept, a_h = 0 overridden; alpha = 0: only optimal
    np.testing.assert_array_equal(reddy_arbitrate(q, [2, 0, 1], 0.5), [2, 1, 1])
    np.testing.assert_array_equal(reddy_arbitrate(q, [2, 0, 3], 0.0), [1, 1, 1])
    np.testing.assert_array_equal(reddy_arbitrate(q, [2, 0, 3], 1.0), [2, 0, 3])
    allowed = np.array([[True, True, True, False]] * 3)
    _, info = reddy_arbitrate(q, [3, 3, 2], 1.0, allowed=allowed, return_info=True)
    np.testing.assert_array_equal(info["overridden"], [True, True, False])
    assert not info["replaced"].any()


def test_reddy_equals_arbitrate_with_identity_similarity_when_stricter_threshold_is_one_minus_alpha():
    # With rho = identity, arbitrate keeps a_h iff a_h is in Omega_beta and Omega_alpha, else it returns a*:
    # it is Reddy's rule with 1 - alpha_reddy = max(alpha, beta).
    rng = np.random.default_rng(4)
    for _ in range(150):
        q, human, allowed, _ = random_case(rng, batch_size=16)
        alpha_r = float(FRACTIONS[rng.integers(13)])
        threshold = 1.0 - alpha_r
        expected = reddy_arbitrate(q, human, alpha_r, allowed=allowed)
        lower = float(rng.random()) * threshold
        np.testing.assert_array_equal(arbitrate(q, human, 0.0, threshold, allowed=allowed), expected)
        np.testing.assert_array_equal(arbitrate(q, human, lower, threshold, allowed=allowed), expected)
        np.testing.assert_array_equal(arbitrate(q, human, threshold, lower, allowed=allowed), expected)


def test_reddy_differs_from_arbitrate_with_alpha_one():
    # alpha = 1 only ever lets optimal actions through, so it is Reddy's rule with alpha = 0, not 1 - beta
    q = np.array([0.0, 10.0, 6.0])
    assert reddy_arbitrate(q, 2, alpha=0.5) == 2
    assert arbitrate(q, 2, alpha=1.0, beta=0.5) == 1
    assert arbitrate(q, 2, alpha=1.0, beta=0.5) == reddy_arbitrate(q, 2, alpha=0.0)


def test_rules_are_selectable_by_name_with_a_common_signature():
    assert get_arbitration_rule("hrlpc") is arbitrate
    assert set(ARBITRATION_RULES) == {"hrlpc", "reddy"}
    q = np.array([[0.0, 10.0, 6.0, 9.0]])
    reddy = get_arbitration_rule("reddy")
    np.testing.assert_array_equal(reddy(q, [2], 0.5, 0.99, similarity=np.ones((4, 4))), [2])
    actions, info = reddy(q, [0], 0.5, None, return_info=True)
    assert actions[0] == 1 and info["overridden"][0]

    def custom(*args, **kwargs):
        return 0

    assert get_arbitration_rule(custom) is custom
    with pytest.raises(ValueError, match="Unknown arbitration rule 'shared'"):
        get_arbitration_rule("shared")


# ----------------------------------------------------------------------------------------------------
# extremes of alpha and beta
# ----------------------------------------------------------------------------------------------------
def test_beta_zero_always_listens_to_allowed_human_actions():
    rng = np.random.default_rng(5)
    q, human, allowed, rho = random_case(rng, batch_size=500)
    _, info = arbitrate(q, human, 0.7, 0.0, similarity=rho, allowed=allowed, return_info=True)
    np.testing.assert_array_equal(info["overridden"], ~allowed[np.arange(500), human])
    # with alpha = 0 too and the identity similarity, the human is in full control inside the constraint
    actions = arbitrate(q, human, 0.0, 0.0, allowed=allowed)
    human_allowed = allowed[np.arange(500), human]
    np.testing.assert_array_equal(actions[human_allowed], human[human_allowed])


def test_beta_one_listens_only_to_optimal_human_actions():
    rng = np.random.default_rng(6)
    q, human, allowed, _ = random_case(rng, batch_size=500)
    _, info = arbitrate(q, human, 0.0, 1.0, allowed=allowed, return_info=True)
    best_q = np.where(allowed, q, -np.inf).max(axis=1)
    human_optimal = allowed[np.arange(500), human] & (q[np.arange(500), human] == best_q)
    np.testing.assert_array_equal(~info["overridden"], human_optimal)
    assert 50 < human_optimal.sum() < 450


def test_alpha_one_always_takes_an_optimal_action():
    rng = np.random.default_rng(7)
    q, human, allowed, rho = random_case(rng, batch_size=500)
    actions = arbitrate(q, human, 1.0, 0.0, similarity=rho, allowed=allowed)
    best_q = np.where(allowed, q, -np.inf).max(axis=1)
    np.testing.assert_array_equal(q[np.arange(500), actions], best_q)
    assert np.all(allowed[np.arange(500), actions])


# ----------------------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------------------
Q = np.array([[0.0, 1.0, 2.0], [2.0, 1.0, 0.0]])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"alpha": -0.1}, "alpha must be in \\[0, 1\\]"),
        ({"alpha": 1.5}, "alpha must be in \\[0, 1\\]"),
        ({"alpha": float("nan")}, "alpha must be in \\[0, 1\\]"),
        ({"beta": 2.0}, "beta must be in \\[0, 1\\]"),
        ({"beta": float("nan")}, "beta must be in \\[0, 1\\]"),
        ({"beta": "high"}, "beta must be a real number"),
        ({"q_values": np.zeros((2, 3, 1))}, "q_values must have shape"),
        ({"q_values": np.zeros((2, 0))}, "no action"),
        ({"q_values": np.array([[0.0, np.nan, 1.0], [0.0, 1.0, 2.0]])}, "row 0 contains NaN"),
        ({"q_values": np.array([[0.0, 1.0, 1.0], [0.0, np.inf, 2.0]])}, "row 1 is infinite"),
        ({"human_actions": np.array([0, 1, 2])}, "human_actions must be shape \\(2,\\)"),
        ({"human_actions": np.array([[0], [1]])}, "human_actions must be shape \\(2,\\)"),
        ({"human_actions": np.array([0, 3])}, "human action 3 \\(row 1\\) is out of range"),
        ({"human_actions": np.array([-1, 0])}, "human action -1 \\(row 0\\) is out of range"),
        ({"human_actions": np.array([0.5, 1.0])}, "integer action indices"),
        ({"allowed": np.ones((2, 4), dtype=bool)}, "allowed must have the shape of q_values"),
        (
            {"allowed": np.array([[True, True, True], [False, False, False]])},
            "allowed row 1 allows no action",
        ),
        ({"allowed": np.full((2, 3), 0.5)}, "boolean mask"),
        ({"similarity": np.eye(4)}, "similarity must be an \\(n_actions, n_actions\\)"),
        ({"similarity": np.full((3, 3), np.nan)}, "similarity must be finite"),
    ],
)
def test_arbitrate_rejects_invalid_input_with_clear_error(kwargs, message):
    arguments = {"q_values": Q, "human_actions": np.array([0, 1]), "alpha": 0.5, "beta": 0.5}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=message):
        arbitrate(**arguments)


def test_reddy_rejects_invalid_input():
    with pytest.raises(ValueError, match="alpha must be in \\[0, 1\\]"):
        reddy_arbitrate(Q, [0, 1], 1.2)
    with pytest.raises(ValueError, match="out of range"):
        reddy_arbitrate(Q, [0, 5], 0.5)
    with pytest.raises(ValueError, match="human_actions must be a scalar"):
        reddy_arbitrate(Q[0], [0], 0.5)


def test_float_human_actions_with_integer_values_are_accepted():
    np.testing.assert_array_equal(arbitrate(Q, np.array([2.0, 0.0]), 0.5, 0.5), [2, 0])


# ----------------------------------------------------------------------------------------------------
# LunarLander's default similarity
# ----------------------------------------------------------------------------------------------------
def test_lunar_lander_similarity_is_symmetric_with_unit_diagonal():
    rho = lunar_lander_similarity()
    assert rho.shape == (4, 4)
    np.testing.assert_array_equal(rho, rho.T)
    np.testing.assert_array_equal(np.diag(rho), np.ones(4))
    assert np.all((rho >= 0) & (rho <= 1))
    assert rho[LEFT, RIGHT] == 0.0
    assert rho[NOOP, LEFT] > rho[MAIN, LEFT] > rho[RIGHT, LEFT]
    # the diagonal is each column's unique maximum, so a near-optimal human action is always kept
    assert np.all(rho.argmax(axis=0) == np.arange(4)) and np.all((rho == 1.0).sum(axis=0) == 1)
    lunar_lander_similarity()[0, 0] = 7.0
    assert lunar_lander_similarity()[0, 0] == 1.0  # a fresh copy each call


def test_lunar_lander_similarity_replaces_side_engine_by_noop_before_opposite_engine():
    # the human fires the left engine; it is tolerated (Omega_0.2) but not near-optimal enough (Omega_0.6),
    # where noop and the right engine remain; the right engine has the higher Q, yet noop is taken
    q = np.array([7.0, 3.0, 0.0, 10.0])
    action, info = arbitrate(q, LEFT, alpha=0.6, beta=0.2, similarity=lunar_lander_similarity(), return_info=True)
    assert action == NOOP and info["replaced"]


def test_lunar_lander_similarity_is_the_documented_table():
    documented = [  # rows a, columns a_h: noop, left, main, right
        [1.0, 0.5, 0.5, 0.5],
        [0.5, 1.0, 0.25, 0.0],
        [0.5, 0.25, 1.0, 0.25],
        [0.5, 0.0, 0.25, 1.0],
    ]
    np.testing.assert_array_equal(lunar_lander_similarity(), documented)
