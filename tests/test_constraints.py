import gymnasium as gym
import numpy as np
import pytest
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3.common.env_util import make_vec_env

from sb3_hrlpc.constraints import (
    EmptyMaskError,
    PilotConstraint,
    RuleConstraint,
    Unconstrained,
    pilot_constraint_family,
)
from sb3_hrlpc.envs import ConstraintActionMask, LunarLanderTarget


class SignPilot:
    """Fires the engine that pushes toward the target; main engine when falling fast (vectorised)."""

    def __init__(self, name, threshold=-0.3):
        self.name = name
        self.threshold = threshold

    def intended_action(self, obs):
        obs = np.atleast_2d(obs)
        action = np.where(obs[:, 0] < obs[:, 8], 1, 3)
        return np.where(obs[:, 3] < self.threshold, 2, action)


def observations(n=64, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 9)).astype(np.float32)
    return obs


def test_unconstrained_allows_everything_on_single_and_batched_observations():
    c = Unconstrained(4)
    assert c.mask(np.zeros(9)).tolist() == [True] * 4
    assert c.mask(observations()).shape == (64, 4) and c.mask(observations()).all()


def test_pilot_constraint_mask_is_the_union_of_intended_actions():
    a, b = SignPilot("a", threshold=-0.3), SignPilot("b", threshold=-10.0)  # b never fires the main engine
    obs = observations(500)
    union = PilotConstraint([a, b]).mask(obs)
    expected = np.zeros((500, 4), dtype=bool)
    expected[np.arange(500), a.intended_action(obs)] = True
    expected[np.arange(500), b.intended_action(obs)] = True
    np.testing.assert_array_equal(union, expected)
    assert union.sum(axis=1).max() == 2 and union.sum(axis=1).min() == 1
    # a single observation gives the matching row
    np.testing.assert_array_equal(PilotConstraint([a, b]).mask(obs[3]), expected[3])
    assert PilotConstraint([a, b]).name == "a+b"


def test_looser_than_is_declared_by_pilot_supersets():
    a, b, c = SignPilot("a"), SignPilot("b", -0.5), SignPilot("c", -0.8)
    ab, abc, only_a = PilotConstraint([a, b]), PilotConstraint([a, b, c]), PilotConstraint([a])
    none = Unconstrained(4)
    assert abc.is_looser_than(ab) and ab.is_looser_than(only_a) and abc.is_looser_than(only_a)
    assert not ab.is_looser_than(abc) and not only_a.is_looser_than(ab)
    assert not ab.is_looser_than(PilotConstraint([b, a]))  # the same set is not strictly looser
    assert not ab.is_looser_than(PilotConstraint([c]))  # incomparable sets
    assert none.is_looser_than(abc) and not abc.is_looser_than(none)
    assert not none.is_looser_than(Unconstrained(4)) and not none.is_looser_than(none)


def test_looser_than_is_checked_on_observations_for_rule_constraints():
    no_main = RuleConstraint(lambda o: np.tile([True, True, False, True], (len(o), 1)), "no_main")
    only_noop = RuleConstraint(lambda o: np.tile([True, False, False, False], (len(o), 1)), "noop")
    obs = observations()
    assert no_main.is_looser_than(only_noop, observations=obs)
    assert not only_noop.is_looser_than(no_main, observations=obs)
    assert Unconstrained(4).is_looser_than(no_main)
    with pytest.raises(ValueError, match="observations"):
        no_main.is_looser_than(only_noop)


def test_empty_mask_raises_an_error_naming_the_constraint_and_the_observation():
    never = RuleConstraint(lambda o: o[:, :4] > 5, "impossible_rule")
    obs = np.full(9, 0.125, dtype=np.float32)
    with pytest.raises(EmptyMaskError, match="impossible_rule") as err:
        never.mask(obs)
    assert "0.125" in str(err.value)
    with pytest.raises(EmptyMaskError, match="1 of 2 states"):
        half = RuleConstraint(lambda o: np.repeat(o[:, :1] > 0, 4, axis=1), "positive_x")
        half.mask(np.stack([obs, -obs]))


def test_wrong_mask_shape_and_observation_rank_are_errors():
    bad = RuleConstraint(lambda o: np.ones((len(o), 3), dtype=bool), "three_actions")
    with pytest.raises(ValueError, match="shape"):
        bad.mask(observations())
    with pytest.raises(ValueError, match="obs_dim"):
        Unconstrained(4).mask(np.zeros((2, 3, 9)))


def test_constraint_family_has_unconstrained_singles_and_a_union_hierarchy():
    pilots = [SignPilot(f"p{i}", threshold=-0.1 * (i + 1)) for i in range(10)]
    family = pilot_constraint_family(pilots)
    assert len(family) == 15
    assert isinstance(family[0], Unconstrained)
    names = [c.name for c in family]
    assert names[1:11] == [f"p{i}" for i in range(10)]
    assert names[11:] == ["p0+p1", "p1+p2", "p2+p3", "p0+p1+p2"]
    by_name = dict(zip(names, family))
    assert by_name["p0+p1+p2"].is_looser_than(by_name["p0+p1"])
    assert by_name["p0+p1"].is_looser_than(by_name["p0"])
    assert all(family[0].is_looser_than(c) for c in family[1:])
    with pytest.raises(ValueError, match="union"):
        pilot_constraint_family(pilots, unions=[(0, 12)])


def test_constraint_served_as_action_masks_to_sb3_contrib():
    pilot = SignPilot("sign")
    constraint = PilotConstraint([pilot])
    env = ConstraintActionMask(LunarLanderTarget(), constraint)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.action_masks(), constraint.mask(obs))
    vec = make_vec_env(lambda: ConstraintActionMask(LunarLanderTarget(), constraint), n_envs=2)
    vec_obs = vec.reset()
    np.testing.assert_array_equal(get_action_masks(vec), constraint.mask(vec_obs))
    with pytest.raises(ValueError, match="actions"):
        ConstraintActionMask(gym.make("CartPole-v1"), constraint)


def test_paper_family_from_the_real_pilot_population_masks_real_states():
    from sb3_hrlpc.pilots import pilot_population

    pilots = pilot_population()
    family = pilot_constraint_family(pilots)
    env = LunarLanderTarget()
    obs, _ = env.reset(seed=0)
    states = [obs]
    for _ in range(60):
        obs, *_ = env.step(int(pilots[0].act(obs)))
        states.append(obs)
    states = np.array(states)
    masks = np.stack([c.mask(states) for c in family])  # (K, B, A)
    assert masks.any(axis=2).all()  # every constraint allows something everywhere
    singles = masks[1:11]
    assert (singles.sum(axis=2) == 1).all()  # a single pilot allows exactly its intended action
    assert len({m.tobytes() for m in singles}) > 3  # the pilots' knowledge differs
