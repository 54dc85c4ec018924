"""A copilot that learns from outcomes: OutcomeTrust turns cautious with a pilot whose episodes fail, and a decoder
that remembers pilots learns which kind of pilot flies."""

import numpy as np
import pytest

from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.constraints import RuleConstraint, register_rule
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.pilots import BiasedPilot, HeuristicPilot, pilot_population
from sb3_hrlpc.shared_control import OutcomeTrust, evaluate_shared_control
from sb3_hrlpc.shared_control.intent import BayesianIntentDecoder, PriorMeanDecoder
from sb3_hrlpc.shared_control.policy import SharedControlPolicy


def no_main_engine(observations):
    return np.tile([True, True, False, True], (len(observations), 1))


register_rule("trust_test_no_main_engine", no_main_engine)
NO_MAIN = RuleConstraint(no_main_engine, "trust_test_no_main_engine")


class FallingPilot:
    """Never fires an engine: crashes in every episode."""

    def __init__(self, name="falling"):
        self.name = name

    def reset(self, seed=None):
        pass

    def act(self, obs):
        return 0


@pytest.fixture(scope="module")
def model():
    return MaskableQRDQN(
        "MlpPolicy",
        LunarLanderTarget(),
        constraint=NO_MAIN,
        policy_kwargs={"net_arch": [16], "n_quantiles": 5},
        learning_starts=0,
        seed=0,
    )


def observations(n=64, seed=0):
    obs = np.random.default_rng(seed).uniform(-1, 1, size=(n, 12)).astype(np.float32)
    obs[:, 8:] = np.eye(4, dtype=np.float32)[np.arange(n) % 4]
    return obs


def test_a_failed_episode_makes_the_copilot_cautious_until_enough_landings_in_a_row():
    trust = OutcomeTrust(beta=0.9, patience=2, n_envs=2)
    assert trust.cautious.tolist() == [False, False]  # every pilot starts trusted
    assert trust.observe("crashed", env=0) is True
    assert trust.cautious.tolist() == [True, False]  # the other pilot is not affected
    assert trust.observe("landed", env=0) is True  # one landing is not enough with patience 2
    assert trust.observe("landed_off_target", env=0) is True  # off the pad is a failure: the count restarts
    assert trust.observe("landed", env=0) is True
    assert trust.observe("landed", env=0) is False  # two in a row: trusted again
    assert trust.observe("landed", env=1) is False  # landings keep a trusted pilot trusted
    forever = OutcomeTrust(patience=None)
    forever.observe("timeout")
    assert all(forever.observe("landed") for _ in range(20))  # without patience it stays cautious
    forever.reset(3)
    assert forever.cautious.tolist() == [False] * 3


def test_probation_flies_a_trusted_trial_after_k_cautious_episodes_and_doubles_the_wait_after_a_failed_one():
    trust = OutcomeTrust(beta=1.0, probation=2, n_envs=2)
    assert trust.observe("crashed") is True  # a failure while trusted: cautious
    assert trust.observe("landed") is True  # 1 of 2 cautious episodes
    assert trust.observe("crashed") is False  # 2 of 2, landed or not: the next episode is a trusted trial
    assert trust.on_trial.tolist() == [True, False] and trust.cautious.tolist() == [False, False]
    assert trust.observe("timeout") is True  # the trial failed: cautious again, and now it waits 4 episodes
    assert not trust.on_trial[0]
    assert [trust.observe("landed") for _ in range(4)] == [True, True, True, False]
    assert trust.observe("landed") is False  # the trial landed: trusted again
    assert not trust.on_trial[0] and trust.proven[0]
    assert trust.observe("crashed") is True  # a later failure of a trusted pilot (not a trial) keeps the wait
    assert [trust.observe("landed") for _ in range(4)] == [True, True, True, False]
    assert not trust.cautious[1] and trust.observe("landed", env=1) is False  # the other pilot: untouched
    never = OutcomeTrust(beta=1.0)  # the shipped trust: no trials, cautious for good
    never.observe("crashed")
    assert all(never.observe("landed") for _ in range(10)) and not never.on_trial.any()


def test_bad_trust_settings_are_clear_errors():
    with pytest.raises(ValueError, match="beta"):
        OutcomeTrust(beta=1.5)
    with pytest.raises(ValueError, match="min_q_range"):
        OutcomeTrust(min_q_range=-1)
    with pytest.raises(ValueError, match="patience"):
        OutcomeTrust(patience=0)
    with pytest.raises(IndexError, match="outside the 1 environments"):
        OutcomeTrust().observe("crashed", env=1)
    assert OutcomeTrust.from_dict(OutcomeTrust(0.8, 2.0, 5, 0.5).to_dict()).to_dict() == {
        "beta": 0.8,
        "min_q_range": 2.0,
        "patience": 5,
        "cost_memory": 0.5,
        "relax_budget": False,
        "probation": None,
    }
    older = OutcomeTrust.from_dict({"beta": 0.8, "min_q_range": 0.0, "patience": None})
    assert older.cost_memory is None and older.relax_budget is False and older.probation is None
    assert OutcomeTrust.from_dict(OutcomeTrust(probation=3).to_dict()).probation == 3
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="probation"):
            OutcomeTrust(probation=bad)
    assert OutcomeTrust.from_dict(OutcomeTrust(relax_budget=True).to_dict()).relax_budget is True
    with pytest.raises(ValueError, match="relax_budget"):
        OutcomeTrust(relax_budget="yes")
    with pytest.raises(ValueError, match="cost_memory"):
        OutcomeTrust(cost_memory=1.0)


def test_cautious_rows_arbitrate_with_the_trusts_beta_floor_and_the_members_override(model):
    obs = observations()
    trusting = SharedControlPolicy(model, alpha=0.0, beta=0.0, intent=PriorMeanDecoder(), min_q_range=5.0)
    cautious = SharedControlPolicy(
        model, alpha=0.0, beta=0.9, intent=PriorMeanDecoder(), min_q_range=0.0, override_action="member"
    )
    policy = SharedControlPolicy(
        model, alpha=0.0, beta=0.0, intent=PriorMeanDecoder(), min_q_range=5.0, trust=OutcomeTrust(beta=0.9)
    )
    policy.trust.reset(len(obs))
    np.testing.assert_array_equal(policy.predict(obs)[0], trusting.predict(obs)[0])  # all trusted
    for env in range(0, len(obs), 2):
        policy.observe_outcome("crashed", env=env)
    actions, _ = policy.predict(obs)
    rows = np.arange(len(obs)) % 2 == 0
    np.testing.assert_array_equal(actions[rows], cautious.predict(obs)[0][rows])
    np.testing.assert_array_equal(actions[~rows], trusting.predict(obs)[0][~rows])
    np.testing.assert_array_equal(policy.last_info["cautious"], rows)
    assert policy.last_info["overridden"][rows].sum() > policy.last_info["overridden"][~rows].sum()


def test_a_cautious_budget_spends_only_on_cautious_rows_and_acts_as_that_copilot_would(model):
    obs = observations(8, seed=3)
    trust = OutcomeTrust(beta=0.3, min_q_range=2.0, cost_memory=0.8, n_envs=8)
    policy = SharedControlPolicy(model, alpha=0.0, beta=0.0, intent=PriorMeanDecoder(), trust=trust)
    cautious_copilot = SharedControlPolicy(
        model,
        alpha=0.0,
        beta=0.3,
        intent=PriorMeanDecoder(),
        min_q_range=2.0,
        override_action="member",
        cost_memory=0.8,
    )
    for env in range(4):
        policy.observe_outcome("crashed", env=env)
    rows = np.arange(8) < 4
    state, reference = None, None
    for step in range(4):  # the same observations again: the cautious rows' budget adds up
        start = np.full(8, step == 0)
        actions, state = policy.predict(obs, state=state, episode_start=start)
        expected, reference = cautious_copilot.predict(obs, state=reference, episode_start=start)
        np.testing.assert_array_equal(actions[rows], expected[rows])
    assert np.all(state.spent[~rows] == 0) and np.any(state.spent[rows] > 0)  # trusted rows have no budget
    np.testing.assert_allclose(state.spent[rows], reference.spent[rows])


def test_relax_budget_flies_only_proven_pilots_without_the_budget_and_changes_nothing_unless_told(model):
    obs = observations(6, seed=5)
    with_budget = SharedControlPolicy(model, alpha=0.0, beta=0.2, intent=PriorMeanDecoder(), cost_memory=0.9)
    without = SharedControlPolicy(model, alpha=0.0, beta=0.2, intent=PriorMeanDecoder())
    trust = OutcomeTrust(beta=1.0, patience=1, relax_budget=True, n_envs=6)
    policy = SharedControlPolicy(model, alpha=0.0, beta=0.2, intent=PriorMeanDecoder(), cost_memory=0.9, trust=trust)

    def fly(copilot, steps=5):
        state, actions = None, []
        for step in range(steps):  # the same observations again: the budget adds up where there is one
            action, state = copilot.predict(obs, state=state, episode_start=np.full(6, step == 0))
            actions.append(action)
        return np.array(actions), state

    np.testing.assert_array_equal(fly(policy)[0], fly(with_budget)[0])  # told nothing: the copilot's own settings
    assert trust.unbudgeted_rows(6).tolist() == [False] * 6
    for env, outcome in enumerate(["landed", "landed", "crashed", "crashed", "crashed", "timeout"]):
        policy.observe_outcome(outcome, env=env)
    policy.observe_outcome("landed", env=2)  # cautious, then patience 1 landing: trusted and proven again
    proven = np.array([True, True, True, False, False, False])
    assert trust.unbudgeted_rows(6).tolist() == proven.tolist()
    actions, state = fly(policy)
    np.testing.assert_array_equal(actions[:, proven], fly(without)[0][:, proven])
    assert np.any(fly(with_budget)[0][:, proven] != actions[:, proven])  # the budget would have changed them
    assert np.all(state.spent[proven] == 0)
    np.testing.assert_array_equal(policy.last_info["unbudgeted"], proven)
    policy.observe_outcome("landed_off_target", env=0)  # a failure ends the proof
    assert trust.unbudgeted_rows(6).tolist() == [False, True, True, False, False, False]
    assert trust.cautious.tolist() == [True, False, False, True, True, True]


def test_evaluation_tells_the_copilot_each_pilots_outcomes_in_seed_order(model):
    policy = SharedControlPolicy(
        model, alpha=0.0, beta=0.0, intent=PriorMeanDecoder(), trust=OutcomeTrust(beta=1.0, patience=None)
    )
    told = []
    observe = policy.observe_outcome
    policy.observe_outcome = lambda outcome, env=0: told.append((env, outcome)) or observe(outcome, env)
    pilots = {"falling": FallingPilot(), "also_falling": FallingPilot("also_falling")}
    results = evaluate_shared_control(policy, pilots, n_episodes=3, seed=20, modes=["shared"], n_envs=8)
    by_pilot = {name: [e.outcome for e in results.episodes if e.pilot == name] for name in pilots}
    assert [outcome for env, outcome in told if env == 0] == by_pilot["falling"]  # one env per pilot, in order
    assert [outcome for env, outcome in told if env == 1] == by_pilot["also_falling"]
    assert [e.seed for e in results.episodes if e.pilot == "falling"] == [20, 21, 22]
    assert policy.trust.cautious.tolist() == [True, True]  # they crashed: the copilot no longer trusts them
    again = evaluate_shared_control(policy, pilots, n_episodes=3, seed=20, modes=["shared"])
    assert again.rows == results.rows  # every evaluation starts by trusting every pilot


def test_a_copilot_file_keeps_its_trust_and_trust_needs_the_hrlpc_rule(model, tmp_path):
    trust = OutcomeTrust(0.85, 1.0, 4, cost_memory=0.5)
    policy = SharedControlPolicy(model, alpha=0.6, beta=0.6, intent=PriorMeanDecoder(), trust=trust)
    policy.save(tmp_path / "copilot.zip")
    loaded = SharedControlPolicy.load(tmp_path / "copilot.zip")
    assert loaded.trust.to_dict() == {
        "beta": 0.85,
        "min_q_range": 1.0,
        "patience": 4,
        "cost_memory": 0.5,
        "relax_budget": False,
        "probation": None,
    }
    assert loaded.cautious_budget is not None and loaded.budget is None
    assert "trust=OutcomeTrust" in repr(loaded)
    SharedControlPolicy(model, alpha=0.6, beta=0.6, intent=PriorMeanDecoder()).save(tmp_path / "plain.zip")
    plain = SharedControlPolicy.load(tmp_path / "plain.zip")
    assert plain.trust is None and plain.observe_outcome("crashed") is False
    with pytest.raises(ValueError, match="hrlpc"):
        SharedControlPolicy(model, alpha=0.6, beta=0.6, rule="reddy", trust=OutcomeTrust())
    with pytest.raises(TypeError, match="OutcomeTrust"):
        SharedControlPolicy(model, alpha=0.6, beta=0.6, trust={"beta": 0.9})


def test_the_copilot_passes_each_outcome_with_the_last_posterior_and_position_to_a_decoder_that_remembers(
    model, tmp_path
):
    models = [HeuristicPilot("expert"), BiasedPilot(HeuristicPilot("expert"), 0.3, name="aims_right")]
    decoder = BayesianIntentDecoder(models, n_candidates=11, remember_pilots=True)
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=decoder)
    assert policy.learns_from_outcomes and not SharedControlPolicy(model, 0.5, 0.5).learns_from_outcomes
    told = []
    decoder.observe_outcome = lambda state, env, outcome, landing_x, human_share: told.append(
        (state, env, outcome, landing_x, human_share)
    )
    obs = observations(3, seed=1)
    actions, state = policy.predict(obs)
    assert policy.observe_outcome("landed", env=2) is False  # no trust: never cautious
    ((seen, env, outcome, landing_x, human_share),) = told
    assert seen is state and (env, outcome) == (2, "landed") and landing_x == pytest.approx(float(obs[2, 0]))
    assert human_share == float(actions[2] == obs[2, 8:].argmax())  # one step: was the human's action executed?
    del decoder.observe_outcome  # the real method again
    policy.reset_pilots(3)
    assert decoder.model_memory.shape == (3, 2)

    pilots = {"falling": FallingPilot(), "also_falling": FallingPilot("also_falling")}
    results = evaluate_shared_control(policy, pilots, n_episodes=2, seed=5, modes=["shared"], n_envs=8)
    assert decoder.model_memory.shape == (2, 2)  # one environment per pilot, as with a trust
    assert [e.seed for e in results.episodes if e.pilot == "falling"] == [5, 6]
    saved = BayesianIntentDecoder(pilot_population()[:2], n_candidates=5, remember_pilots=True)
    path = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=saved).save(tmp_path / "remembers.zip")
    loaded = SharedControlPolicy.load(path)
    assert loaded.intent.remember_pilots is True and loaded.learns_from_outcomes  # the copilot file keeps it


def test_last_info_says_what_was_executed_when_the_members_own_action_is_the_humans(model):
    obs = observations(256)
    policy = SharedControlPolicy(model, alpha=0.0, beta=1.0, intent=PriorMeanDecoder(), override_action="member")
    actions, _ = policy.predict(obs)
    info, human = policy.last_info, obs[:, 8:].argmax(1)
    np.testing.assert_array_equal(info["kept"], actions == human)
    assert not np.any(info["overridden"] & (actions == human))  # an override executes another action than a_h
    assert np.any(info["kept"] & (info["best_actions"] != human))  # the member's own action was the human's
