import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from sb3_contrib.common.maskable.utils import get_action_masks
from stable_baselines3.common.env_util import make_vec_env

from sb3_hrlpc.constraints import (
    DEFAULT_SAFETY_RULES,
    EmptyMaskError,
    PilotConstraint,
    PilotSetConstraint,
    PolicyConstraint,
    RuleConstraint,
    SafetyConstraint,
    Unconstrained,
    UnionConstraint,
    constraint_from_config,
    graded_constraint_family,
    pilot_constraint_family,
    register_constraint,
    register_rule,
)
from sb3_hrlpc.constraints.combine import declared_contains
from sb3_hrlpc.constraints.pilot import acceptable_actions
from sb3_hrlpc.constraints.rules import (
    no_main_cut_falling_fast_near_ground,
    no_side_engine_with_leg_down,
    no_steering_into_large_tilt,
)
from sb3_hrlpc.envs import ConstraintActionMask, LunarLanderTarget
from sb3_hrlpc.pilots import (
    BiasedPilot,
    HeuristicPilot,
    NoisyPilot,
    SensorPilot,
    flawed_pilot_population,
    pilot_population,
)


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


# ------------------------------------------------------------------------------ constraints with room to learn


def visited_states(pilots, episodes=1, max_steps=400):
    """States the pilots visit flying alone (real LunarLanderTarget dynamics)."""
    env, states = LunarLanderTarget(), []
    for pilot in pilots:
        for episode in range(episodes):
            obs, _ = env.reset(seed=episode)
            pilot.reset(seed=episode)
            for _ in range(max_steps):
                states.append(obs)
                obs, _, terminated, truncated, _ = env.step(int(pilot.act(obs)))
                if terminated or truncated:
                    break
    return np.array(states, dtype=np.float32)


@pytest.fixture(scope="module")
def flawed():
    return flawed_pilot_population()


@pytest.fixture(scope="module")
def flawed_states(flawed):
    return visited_states(flawed)


def test_acceptable_actions_keeps_the_top_k_and_every_action_within_the_tolerance_of_the_spread():
    scores = np.array([[0.0, 1.0, 0.9, -1.0], [5.0, 5.0, 0.0, 0.0]])
    np.testing.assert_array_equal(acceptable_actions(scores, 1), [[0, 1, 0, 0], [1, 0, 0, 0]])  # first on ties
    np.testing.assert_array_equal(acceptable_actions(scores, 2), [[0, 1, 1, 0], [1, 1, 0, 0]])
    # spread 2.0 in row 0: 0.05 * 2 = 0.1 keeps 0.9; spread 5.0 in row 1: ties with the best are kept
    np.testing.assert_array_equal(acceptable_actions(scores, 1, 0.05), [[0, 1, 1, 0], [1, 1, 0, 0]])
    np.testing.assert_array_equal(acceptable_actions(scores, 1, 0.5), [[1, 1, 1, 0], [1, 1, 0, 0]])
    assert acceptable_actions(scores, 1, 1.0).all()


def test_mean_allowed_actions_counts_the_allowed_actions_per_state(flawed, flawed_states):
    assert Unconstrained(4).mean_allowed_actions(flawed_states) == 4.0
    assert PilotConstraint(flawed[:1]).mean_allowed_actions(flawed_states) == 1.0
    half = RuleConstraint(lambda o: np.repeat(np.array([[True, True, o[0, 0] > 9, False]]), len(o), 0), "two")
    assert half.mean_allowed_actions(flawed_states[:10]) == 2.0
    assert PilotSetConstraint(flawed[:1], top_k=3).mean_allowed_actions(flawed_states) == 3.0


def test_pilot_set_with_top1_and_no_tolerance_is_the_pilot_constraint(flawed, flawed_states):
    for pilot in flawed:
        np.testing.assert_array_equal(
            PilotSetConstraint([pilot]).mask(flawed_states), PilotConstraint([pilot]).mask(flawed_states)
        )


def test_pilot_set_masks_are_the_union_of_each_pilots_acceptable_actions(flawed, flawed_states):
    wrapped = [NoisyPilot(flawed[0], 0.3, name="noisy"), BiasedPilot(flawed[1], 0.1, name="biased"), flawed[2]]
    mixed = [*wrapped, SensorPilot()]  # not all heuristic: computed pilot by pilot instead of in one pass
    rows = np.arange(len(flawed_states))[:, None]
    for pilots in (wrapped, mixed):
        for top_k, tolerance in [(1, 0.0), (1, 0.25), (2, 0.1), (3, 0.0)]:
            expected = np.zeros((len(flawed_states), 4), dtype=bool)
            for pilot in pilots:
                expected |= acceptable_actions(pilot.action_preferences(flawed_states), top_k, tolerance)
            constraint = PilotSetConstraint(pilots, top_k=top_k, tolerance=tolerance)
            np.testing.assert_array_equal(constraint.mask(flawed_states), expected)
        expected = np.zeros((len(flawed_states), 4), dtype=bool)
        expected[rows, np.stack([p.intended_action(flawed_states) for p in pilots], axis=1)] = True
        np.testing.assert_array_equal(PilotConstraint(pilots).mask(flawed_states), expected)


def test_pilot_set_always_allows_the_intended_action_and_grows_with_k_and_tolerance(flawed, flawed_states):
    pilot = flawed[1]
    intended = pilot.intended_action(flawed_states)
    rows = np.arange(len(flawed_states))
    previous = None
    for top_k, tolerance in [(1, 0.0), (1, 0.1), (1, 0.25), (2, 0.25), (3, 0.5), (4, 0.0)]:
        masks = PilotSetConstraint([pilot], top_k=top_k, tolerance=tolerance).mask(flawed_states)
        assert masks[rows, intended].all()
        assert (masks.sum(axis=1) >= top_k).all()
        if previous is not None:
            assert (masks >= previous).all()
        previous = masks
    assert previous.all()
    two = PilotSetConstraint([pilot], top_k=2).mask(flawed_states)
    assert (two.sum(axis=1) == 2).all()
    loose = PilotSetConstraint([pilot], tolerance=0.25).mask(flawed_states)
    assert 1.0 < loose.sum(axis=1).mean() < 4.0  # graded: more than top-1, less than everything


def test_pilot_set_declared_hierarchy_follows_pilots_k_and_tolerance_and_matches_the_masks(flawed, flawed_states):
    a, b = flawed[0], flawed[1]
    top1_a = PilotConstraint([a])
    tight, wide = PilotSetConstraint([a], tolerance=0.1), PilotSetConstraint([a], tolerance=0.3)
    top2 = PilotSetConstraint([a], top_k=2)
    pair, pair_wide = PilotSetConstraint([a, b], tolerance=0.1), PilotSetConstraint([a, b], tolerance=0.3)
    chains = [(tight, top1_a), (wide, tight), (pair, tight), (pair_wide, pair), (pair_wide, wide), (top2, top1_a)]
    for looser, tighter in chains:
        assert looser.is_looser_than(tighter), (looser.name, tighter.name)
        assert not tighter.is_looser_than(looser)
        assert (looser.mask(flawed_states) >= tighter.mask(flawed_states)).all()
    assert not PilotSetConstraint([a], tolerance=0.1).is_looser_than(tight)  # the same level is not looser
    assert not wide.is_looser_than(pair)  # fewer pilots, larger tolerance: incomparable
    assert not top2.is_looser_than(tight)  # larger k, smaller tolerance: incomparable
    assert Unconstrained(4).is_looser_than(pair_wide) and not pair_wide.is_looser_than(Unconstrained(4))
    assert PilotConstraint([a, b]).is_looser_than(top1_a) and pair.is_looser_than(PilotConstraint([a, b]))


def test_pilot_set_rejects_bad_parameters_and_pilots_without_preferences():
    pilot = HeuristicPilot("h")
    with pytest.raises(ValueError, match="top_k"):
        PilotSetConstraint([pilot], top_k=0)
    with pytest.raises(ValueError, match="tolerance"):
        PilotSetConstraint([pilot], tolerance=1.5)
    with pytest.raises(TypeError, match="action_preferences"):
        PilotSetConstraint([SignPilot("sign")], tolerance=0.2)
    assert PilotSetConstraint([pilot], top_k=2, tolerance=0.25).name == "h@top2~0.25"


def state(y=1.0, vy=0.0, angle=0.0, legs=(0.0, 0.0)):
    return np.array([0.0, y, 0.0, vy, angle, 0.0, legs[0], legs[1], 0.0], dtype=np.float32)


def test_safety_rules_forbid_exactly_the_dangerous_actions():
    calm, leg = state(), state(y=0.05, legs=(1.0, 0.0))
    falling, tilted_left, tilted_right = state(y=0.2, vy=-0.6), state(angle=0.5), state(angle=-0.5)
    batch = np.stack([calm, leg, falling, tilted_left, tilted_right])
    np.testing.assert_array_equal(no_side_engine_with_leg_down(batch)[:2], [[1, 1, 1, 1], [1, 0, 1, 0]])
    np.testing.assert_array_equal(no_main_cut_falling_fast_near_ground(batch)[[0, 2]], [[1, 1, 1, 1], [0, 0, 1, 0]])
    assert no_main_cut_falling_fast_near_ground(state(y=0.8, vy=-0.6)[None]).all()  # falling fast but high up
    np.testing.assert_array_equal(
        no_steering_into_large_tilt(batch)[[0, 3, 4]], [[1, 1, 1, 1], [1, 0, 1, 1], [1, 1, 1, 0]]
    )
    safe = SafetyConstraint()
    np.testing.assert_array_equal(
        safe.mask(batch), [[1, 1, 1, 1], [1, 0, 1, 0], [0, 0, 1, 0], [1, 0, 1, 1], [1, 1, 1, 0]]
    )
    assert safe.rules == DEFAULT_SAFETY_RULES


def contradicting_rule(observations):
    """Forbids the main engine everywhere (registered to contradict no_main_cut_falling_fast_near_ground)."""
    allowed = np.ones((len(observations), 4), dtype=bool)
    allowed[:, 2] = False
    return allowed


register_rule("test_no_main_engine", contradicting_rule)


def test_safety_rules_that_empty_a_mask_raise_or_fall_back_to_every_action_as_asked():
    rules = ("no_main_cut_falling_fast_near_ground", "test_no_main_engine")
    batch = np.stack([state(), state(y=0.2, vy=-0.6)])
    with pytest.raises(EmptyMaskError, match="strict.*1 of 2 states"):
        SafetyConstraint(rules, name="strict").mask(batch)
    lenient = SafetyConstraint(rules, on_empty="allow_all").mask(batch)
    np.testing.assert_array_equal(lenient, [[1, 1, 0, 1], [1, 1, 1, 1]])
    with pytest.raises(ValueError, match="on_empty"):
        SafetyConstraint(rules, on_empty="ignore")
    with pytest.raises(KeyError, match="register_rule"):
        SafetyConstraint(("no_such_rule",))


def test_fewer_safety_rules_are_declared_looser():
    all_rules, two = SafetyConstraint(), SafetyConstraint(DEFAULT_SAFETY_RULES[:2])
    assert two.is_looser_than(all_rules) and not all_rules.is_looser_than(two)
    assert Unconstrained(4).is_looser_than(two) and not two.is_looser_than(Unconstrained(4))


def test_union_allows_what_any_part_allows_and_is_declared_looser_than_its_parts(flawed, flawed_states):
    pilots, safe = PilotSetConstraint(flawed, tolerance=0.25), SafetyConstraint()
    union = UnionConstraint([pilots, safe])
    np.testing.assert_array_equal(union.mask(flawed_states), pilots.mask(flawed_states) | safe.mask(flawed_states))
    single = PilotSetConstraint(flawed[:1], tolerance=0.25)
    for part in (pilots, safe, single, PilotConstraint(flawed[:2])):
        assert union.is_looser_than(part) and declared_contains(union, part)
    assert not union.is_looser_than(UnionConstraint([safe, pilots]))  # the same parts in another order
    assert Unconstrained(4).is_looser_than(union) and not union.is_looser_than(Unconstrained(4))
    assert union.name == f"{pilots.name} or safe"
    with pytest.raises(ValueError, match="two parts"):
        UnionConstraint([safe])


def test_graded_family_goes_from_unconstrained_to_each_pilots_own_policy_with_declared_chains(flawed, flawed_states):
    family = graded_constraint_family(flawed)
    names = [c.name for c in family]
    assert len(family) == 14 and len(set(names)) == 14
    assert names[:4] == ["unconstrained", "safe", "all_pilots~0.25", "all_pilots"]
    assert names[4:9] == [f"{p.name}~0.25" for p in flawed]
    assert names[9:] == [p.name for p in flawed]  # each pilot's own top-1 policy, the paper's member
    by_name = dict(zip(names, family))
    for single in family[4:]:
        assert by_name["all_pilots~0.25"].is_looser_than(single)
    for pilot in flawed:
        assert by_name[f"{pilot.name}~0.25"].is_looser_than(by_name[pilot.name])
    assert by_name["all_pilots~0.25"].is_looser_than(by_name["all_pilots"])
    assert all(family[0].is_looser_than(c) for c in family[1:])
    # every declared relation holds on real states; the graded members leave room, a pilot's own policy does not
    masks = {c.name: c.mask(flawed_states) for c in family}
    for a in family:
        for b in family:
            if a.declared_looser_than(b):
                assert (masks[a.name] >= masks[b.name]).all(), (a.name, b.name)
    allowed = [c.mean_allowed_actions(flawed_states) for c in family]
    assert all(n > 1.0 for n in allowed[:9]) and all(n == 1.0 for n in allowed[9:])
    assert allowed[0] == 4.0 and max(allowed[1:]) < 4.0
    assert len(graded_constraint_family(flawed, include_pilot_policies=False)) == 9
    with_union = graded_constraint_family(flawed, include_union_with_safety=True)
    assert len(with_union) == 15 and with_union[1].is_looser_than(by_name["safe"])
    assert len(graded_constraint_family(flawed, include_singles=False, include_safety=False)) == 8
    assert len(graded_constraint_family(flawed, tolerance=0.0)) == 8  # a top-1 set is the pilot's policy already


def test_the_paper_family_still_has_its_15_members():
    assert [c.name for c in pilot_constraint_family(pilot_population())][:2] == ["unconstrained", "pilot_01_expert"]
    assert len(pilot_constraint_family(pilot_population())) == 15


# ------------------------------------------------------------------------------------------ config registry
def round_trip(constraint: PolicyConstraint) -> PolicyConstraint:
    config = constraint.get_config()
    assert config["type"] == type(constraint).__name__
    return constraint_from_config(json.loads(json.dumps(config)))


def test_every_built_in_constraint_survives_a_json_round_trip(flawed, flawed_states):
    members = [
        *graded_constraint_family(flawed, include_union_with_safety=True),
        PilotSetConstraint(flawed[:2], top_k=2, tolerance=0.1, name="custom"),
        *pilot_constraint_family(pilot_population()),
        RuleConstraint("no_side_engine_with_leg_down"),
        RuleConstraint(no_steering_into_large_tilt, name="tilt"),
        SafetyConstraint(DEFAULT_SAFETY_RULES[:1], on_empty="allow_all", name="legs"),
        Unconstrained(4, name="free"),
    ]
    for constraint in members:
        rebuilt = round_trip(constraint)
        assert type(rebuilt) is type(constraint) and rebuilt.name == constraint.name
        assert rebuilt.get_config() == constraint.get_config()
        np.testing.assert_array_equal(rebuilt.mask(flawed_states), constraint.mask(flawed_states))
        assert rebuilt is not constraint


def test_a_rule_with_an_unregistered_function_cannot_be_saved_and_says_to_register_it():
    constraint = RuleConstraint(lambda o: np.ones((len(o), 4), dtype=bool), "anything")
    with pytest.raises(ValueError, match=r"register_rule\('my_rule', fn\)"):
        constraint.get_config()
    with pytest.raises(ValueError, match="already registered"):
        register_rule("no_side_engine_with_leg_down", lambda o: o)
    register_rule("no_side_engine_with_leg_down", no_side_engine_with_leg_down)  # the same function again is fine


def test_pilots_that_cannot_be_rebuilt_by_name_are_an_error():
    with pytest.raises(ValueError, match="make_pilot"):
        PilotConstraint([SignPilot("sign")]).get_config()
    impostor = HeuristicPilot("pilot_01_expert", aim_offset=0.3)  # a known name with other knowledge
    with pytest.raises(ValueError, match="different knowledge"):
        PilotConstraint([impostor]).get_config()


def test_unknown_types_and_bad_configs_are_clear_errors():
    with pytest.raises(KeyError, match="register_constraint"):
        constraint_from_config({"type": "NoSuchConstraint"})
    with pytest.raises(ValueError, match="type"):
        constraint_from_config({"name": "x"})


@register_constraint
class EveryOther(PolicyConstraint):
    """A user's constraint: every other action, from ``offset``."""

    def __init__(self, offset: int = 0, n_actions: int = 4, name: str = "every_other") -> None:
        super().__init__(name, n_actions)
        self.offset = offset

    def _batch_mask(self, observations):
        return np.tile(np.arange(self.n_actions) % 2 == self.offset, (len(observations), 1))

    def get_config(self):
        return {**self._base_config(), "offset": self.offset}


class NoConfig(PolicyConstraint):
    def _batch_mask(self, observations):
        return np.ones((len(observations), self.n_actions), dtype=bool)


def test_a_user_constraint_class_can_register_and_round_trip():
    rebuilt = round_trip(EveryOther(offset=1))
    assert isinstance(rebuilt, EveryOther) and rebuilt.offset == 1
    np.testing.assert_array_equal(rebuilt.mask(np.zeros(9)), [False, True, False, True])
    with pytest.raises(ValueError, match="already registered"):
        register_constraint(type("EveryOther", (EveryOther,), {}))
    with pytest.raises(NotImplementedError, match="register_constraint"):
        NoConfig("no_config", 4).get_config()


def test_new_constraints_survive_pickling_as_hrlpc_save_needs(flawed, flawed_states):
    for constraint in graded_constraint_family(flawed, include_union_with_safety=True, top_k=2):
        copy = pickle.loads(pickle.dumps(constraint))
        assert copy.name == constraint.name
        np.testing.assert_array_equal(copy.mask(flawed_states), constraint.mask(flawed_states))
    rule = pickle.loads(pickle.dumps(RuleConstraint("no_steering_into_large_tilt")))
    assert rule.get_config()["rule"] == "no_steering_into_large_tilt"


def test_graded_family_of_one_pilot_and_with_top_k():
    pilot = flawed_pilot_population()[1]
    names = [c.name for c in graded_constraint_family([pilot])]
    assert names == ["unconstrained", "safe", f"{pilot.name}~0.25", pilot.name]
    family = graded_constraint_family(flawed_pilot_population(), top_k=2, tolerance=0.0)
    assert [c.name for c in family][:3] == ["unconstrained", "safe", "all_pilots@top2"]
    assert family[3].name == "all_pilots" and family[4].name.endswith("@top2")
    with pytest.raises(ValueError, match="at least one pilot"):
        graded_constraint_family([])


# ---------------------------------------------------------------------------------- a user's own constraints
def lunar_states(n=200, seed=0):
    env = LunarLanderTarget()
    obs, states, rng = env.reset(seed=seed)[0], [], np.random.default_rng(seed)
    for _ in range(n):
        states.append(obs)
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(4)))
        if terminated or truncated:
            obs = env.reset()[0]
    return np.array(states, dtype=np.float32)


def test_a_union_with_a_fallback_allows_where_its_rule_allows_nothing():
    nothing_when_high = RuleConstraint(lambda o: np.tile(o[:, 1:2] < 0.5, (1, 4)), "nothing_when_high")
    states = lunar_states()
    with pytest.raises(EmptyMaskError):
        nothing_when_high.mask(states)
    union = UnionConstraint([nothing_when_high, Unconstrained(4)])
    assert union.mask(states).all()  # the error message's advice works


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        (lambda o: np.full((len(o), 4), 0.3), "values other than True/False"),  # probabilities
        (lambda o: np.full((len(o), 4), np.nan), "values other than True/False"),
        (lambda o: np.ones((1, 4), dtype=bool), r"mask of shape \(1, 4\), expected \(16, 4\)"),  # ignores the batch
        (lambda o: np.zeros((len(o), 4), dtype=bool), "allows no action in any of 16 probe observations"),
    ],
)
def test_a_broken_rule_is_refused_when_the_model_is_built(rule, message):
    from sb3_hrlpc import HRLPC

    with pytest.raises(ValueError, match=message):
        HRLPC("MlpPolicy", LunarLanderTarget(), [Unconstrained(4), RuleConstraint(rule, "mine")], compile_loss=False)


def test_a_rule_that_fails_in_some_states_is_named_in_the_error():
    def legs(o):
        if (o[:, 6] > 0).any():
            raise KeyError("legs!")
        return np.ones((len(o), 4), dtype=bool)

    states = np.zeros((3, 9), dtype=np.float32)
    states[1, 6] = 1.0
    with pytest.raises(RuntimeError, match="Constraint 'legs' failed on a batch of 3 observations.*KeyError"):
        RuleConstraint(legs, "legs").mask(states)
    assert RuleConstraint(lambda o: np.ones((len(o), 4), dtype=np.int64), "ints").mask(states).dtype == bool


def test_tolerance_one_accepts_every_action():
    scores = np.array([[0.05, 0.0399, 0.1649, -0.0399]])  # best - 1 * (best - worst) rounds above worst
    assert acceptable_actions(scores, tolerance=1.0).all()
    expert_states = lunar_states()
    assert PilotSetConstraint([HeuristicPilot("expert")], tolerance=1.0).mask(expert_states).all()


class NoLeftExpert(HeuristicPilot):
    """A user's pilot: the expert, but it never fires the left engine."""

    def _intended_actions(self, obs):
        actions = np.asarray(super()._intended_actions(obs))
        return np.where(actions == 1, 0, actions)


def test_a_constraint_from_a_users_pilot_subclass_follows_that_pilots_own_knowledge():
    states = lunar_states()
    pilot = NoLeftExpert("no_left")
    mask = PilotConstraint([pilot]).mask(states)
    intended = np.asarray(pilot.intended_action(states))
    np.testing.assert_array_equal(mask.argmax(1), intended)
    assert not mask[:, 1].any()


def test_a_registered_rule_keeps_its_name_when_its_function_comes_back_as_a_copy():
    def no_main(o):
        m = np.ones((len(o), 4), dtype=bool)
        m[:, 2] = False
        return m

    register_rule("test_kept_name_no_main", no_main)
    constraint = RuleConstraint("test_kept_name_no_main")
    import cloudpickle

    loaded = cloudpickle.loads(cloudpickle.dumps(constraint))  # as SB3 saves and loads the model's constraints
    assert loaded.rule is not no_main  # a local function is pickled by value: the loaded one is a copy
    assert loaded.get_config()["rule"] == "test_kept_name_no_main"
    loaded.rule = lambda o: np.ones((len(o), 4), dtype=bool)  # another rule under that name is not shipped as it
    with pytest.raises(ValueError, match="not registered"):
        loaded.get_config()


def test_a_constraint_built_on_another_keeps_its_empty_mask_error_and_is_built_when_few_probes_are_empty():
    from sb3_hrlpc import HRLPC

    far_left = RuleConstraint(lambda o: np.tile(o[:, :1] > -1.0, (1, 4)), "far_left")  # empty only where x <= -1

    class OnTopOf(PolicyConstraint):
        def _batch_mask(self, observations):
            return far_left.mask(observations)

    on_top = OnTopOf("on_top", 4)
    with pytest.raises(EmptyMaskError, match="far_left"):
        on_top.mask(np.full((2, 9), -2.0, dtype=np.float32))
    HRLPC("MlpPolicy", LunarLanderTarget(), [Unconstrained(4), on_top], compile_loss=False)  # not refused


def test_a_calibrated_tolerance_allows_as_many_actions_whatever_the_scale_of_the_pilots_scores():
    from sb3_hrlpc.constraints import calibrated_tolerance
    from sb3_hrlpc.constraints.pilot import acceptable_actions, probe_observations

    class Rescaled:  # the same ranking of actions, scores on another scale (a steep monotone transform)
        def __init__(self, pilot):
            self.pilot = pilot

        def action_preferences(self, obs):
            return np.exp(3.0 * np.asarray(self.pilot.action_preferences(obs), dtype=float))

    pilots = flawed_pilot_population()
    rescaled = [Rescaled(p) for p in pilots]
    obs = probe_observations()

    def mean_allowed(group, tolerance):
        return np.mean([acceptable_actions(p.action_preferences(obs), 1, tolerance).sum(axis=1).mean() for p in group])

    assert abs(mean_allowed(pilots, 0.25) - mean_allowed(rescaled, 0.25)) > 0.1  # a fixed share depends on the scale
    for target in (1.5, 2.0):
        for group in (pilots, rescaled):
            assert mean_allowed(group, calibrated_tolerance(group, target)) == pytest.approx(target, abs=0.05)
    with pytest.raises(ValueError, match="allowed_actions"):
        calibrated_tolerance(pilots, 0.5)
