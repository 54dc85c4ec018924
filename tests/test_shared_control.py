import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.constraints import RuleConstraint, register_rule
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.shared_control.evaluation import EvaluationResults, evaluate_shared_control, wilson_interval
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder
from sb3_hrlpc.shared_control.policy import CopilotState, SharedControlPolicy
from sb3_hrlpc.shared_control.trust import OutcomeTrust


class ConstantDecoder:
    """Always estimates the same target; counts resets to check episode_start handling."""

    def __init__(self, value=0.0):
        self.value = value

    def initial_state(self, n_envs):
        return np.zeros(n_envs, dtype=np.int64)

    def step(self, obs, state, episode_start):
        state = np.where(episode_start, 0, state) + 1  # steps since the episode started
        return np.full(len(obs), self.value, dtype=np.float32), state


class TowardTargetPilot:
    def __init__(self, name="toward"):
        self.name = name

    def reset(self, seed=None):
        pass

    def act(self, obs):
        if obs[3] < -0.3:
            return 2
        return 3 if obs[0] < obs[8] else 1  # action 3 pushes right, 1 pushes left


def no_main_engine(observations):
    return np.tile([True, True, False, True], (len(observations), 1))


register_rule("shared_control_test_no_main_engine", no_main_engine)
NO_MAIN = RuleConstraint(no_main_engine, "no_main_engine")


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


def shared_env(n_envs=1):
    return make_vec_env(lambda: SharedAutonomyEnv(LunarLanderTarget(), TowardTargetPilot()), n_envs=n_envs, seed=3)


def test_predict_rebuilds_the_agent_observation_and_respects_the_constraint(model):
    policy = SharedControlPolicy(
        model, alpha=0.0, beta=0.0, intent=ConstantDecoder(0.25), arbitration_actions="constraint"
    )
    env = SharedAutonomyEnv(LunarLanderTarget(), TowardTargetPilot())
    obs, _ = env.reset(seed=0)
    action, state = policy.predict(obs)
    assert action.shape == () and state.tolist() == [1]
    batch = np.stack([obs, obs, obs])
    actions, state = policy.predict(batch, state=np.array([5, 5, 5]), episode_start=np.array([True, False, False]))
    assert state.tolist() == [1, 6, 6]
    assert not np.any(actions == 2)  # the member's constraint holds at test time
    np.testing.assert_allclose(policy.last_info["target_estimate"], 0.25)
    # beta = 0 keeps every allowed human action: the pilot's side-engine proposal is applied
    human = obs[8:].argmax()
    if human != 2:
        assert int(action) == human


def test_member_override_executes_the_members_own_greedy_action_over_its_constraint(model):
    obs = np.random.default_rng(1).uniform(-1, 1, size=(64, 12)).astype(np.float32)
    obs[:, 8:] = np.eye(4, dtype=np.float32)[np.arange(64) % 4]
    paper = SharedControlPolicy(model, alpha=1.0, beta=1.0, intent=ConstantDecoder(0.1))
    member = SharedControlPolicy(model, alpha=1.0, beta=1.0, intent=ConstantDecoder(0.1), override_action="member")
    best, _ = paper.predict(obs)
    overridden = paper.last_info["overridden"]
    own, _ = member.predict(obs)
    agent_obs = np.concatenate([obs[:, :8], np.full((64, 1), 0.1, dtype=np.float32)], axis=1)
    q = member.view.q_values(agent_obs)
    greedy = np.where(NO_MAIN.mask(agent_obs), q, -np.inf).argmax(axis=1)
    np.testing.assert_array_equal(own[overridden], greedy[overridden])  # overridden: the member's own action
    np.testing.assert_array_equal(own[~overridden], best[~overridden])  # listened to: the rule's action
    assert np.any(best == 2) and not np.any(own[overridden] == 2)  # a* over all actions may be the forbidden MAIN
    with pytest.raises(ValueError, match="override_action"):
        SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder(), override_action="human")


def test_cost_budget_travels_in_the_state_and_restarts_with_each_episode(model):
    # alpha = beta = 0 execute every human action until the budget says otherwise
    policy = SharedControlPolicy(model, alpha=0.0, beta=0.0, intent=ConstantDecoder(), cost_memory=0.9)
    obs = np.random.default_rng(2).uniform(-1, 1, size=(2, 12)).astype(np.float32)
    obs[:, 8:] = np.eye(4, dtype=np.float32)[[0, 0]]
    _, state = policy.predict(obs)
    assert isinstance(state, CopilotState) and state.decoder.tolist() == [1, 1]
    np.testing.assert_array_equal(policy.last_info["spent"], 0.0)  # a fresh episode has spent nothing
    for _ in range(3):
        _, state = policy.predict(obs, state=state, episode_start=np.array([False, False]))
    assert np.all(state.spent > 0)  # the noops cost something (they are not the best action here)
    _, restarted = policy.predict(obs, state=state, episode_start=np.array([True, False]))
    assert restarted.decoder.tolist() == [1, 5]
    assert policy.last_info["spent"][0] == 0.0 and policy.last_info["spent"][1] == state.spent[1]
    returns, lengths = evaluate_policy(policy, shared_env(2), n_eval_episodes=2, return_episode_rewards=True)
    assert len(returns) == 2 and all(length > 0 for length in lengths)
    with pytest.raises(TypeError, match="CopilotState"):
        policy.predict(obs, state=state.decoder)


def test_runs_unchanged_under_sb3_evaluate_policy_with_several_envs(model):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    returns, lengths = evaluate_policy(policy, shared_env(3), n_eval_episodes=3, return_episode_rewards=True)
    assert len(returns) == 3 and all(length > 0 for length in lengths)


def test_wrong_observation_shape_and_bad_thresholds_are_clear_errors(model):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    with pytest.raises(ValueError, match="SharedAutonomyEnv"):
        policy.predict(np.zeros(9, dtype=np.float32))
    with pytest.raises(ValueError, match="alpha"):
        SharedControlPolicy(model, alpha=1.5, beta=0.5, intent=ConstantDecoder())
    with pytest.raises(ValueError, match="beta"):
        SharedControlPolicy(model, alpha=0.5, beta=-0.1, intent=ConstantDecoder())
    with pytest.raises(TypeError, match="intent decoder"):
        SharedControlPolicy(model, alpha=0.5, beta=0.5, intent="bayesian")


def test_saves_and_loads_as_one_file_with_the_same_actions(model, tmp_path):
    policy = SharedControlPolicy(model, alpha=0.7, beta=0.2, intent=PriorMeanDecoder(), rule="hrlpc")
    path = tmp_path / "copilot.zip"
    policy.save(path)
    loaded = SharedControlPolicy.load(path)
    assert (loaded.alpha, loaded.beta, loaded.rule) == (0.7, 0.2, "hrlpc")
    assert loaded.constraint.name == "no_main_engine"
    obs = np.random.default_rng(0).uniform(-1, 1, size=(32, 12)).astype(np.float32)
    obs[:, 8:] = np.eye(4, dtype=np.float32)[np.arange(32) % 4]
    np.testing.assert_array_equal(policy.predict(obs)[0], loaded.predict(obs)[0])
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="corrupt"):
        SharedControlPolicy.load(corrupt)
    # a decoder that is not an IntentDecoder cannot be saved without pickle: said before anything is written
    with pytest.raises(ValueError, match="not an sb3_hrlpc IntentDecoder"):
        SharedControlPolicy(model, alpha=0.7, beta=0.2, intent=ConstantDecoder()).save(tmp_path / "duck.zip")
    assert not (tmp_path / "duck.zip").exists()


def test_evaluation_gives_the_same_numbers_for_the_same_seed(model, tmp_path):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    pilots = {"toward": TowardTargetPilot(), "other": TowardTargetPilot("other")}
    first = evaluate_shared_control(policy, pilots, n_episodes=3, seed=10, n_envs=2)
    second = evaluate_shared_control(policy, pilots, n_episodes=3, seed=10, n_envs=3)
    assert first.rows == second.rows
    assert {(r["pilot"], r["mode"]) for r in first.rows} == {
        (p, m) for p in pilots for m in ("pilot", "agent", "shared")
    }
    for row in first.rows:
        assert row["n_episodes"] == 3
        rates = row["win_rate"] + row["crash_rate"] + row["timeout_rate"] + row["off_target_rate"]
        assert rates + row["out_of_bounds_rate"] == pytest.approx(1.0)
    # the pilot alone is never overridden; paired seeds give the same targets in every mode
    assert all(r["override_rate"] == 0 for r in first.rows if r["mode"] != "shared")
    assert "win_rate" in str(first)
    assert first.to_csv(tmp_path / "rows.csv").read_text().startswith("pilot,mode,win_rate")
    assert first.plot(tmp_path / "rates.png").stat().st_size > 1000


def test_pilot_alone_matches_a_plain_rollout(model):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    result = evaluate_shared_control(policy, [TowardTargetPilot()], n_episodes=2, seed=4, modes=["pilot"])
    env = SharedAutonomyEnv(LunarLanderTarget(), TowardTargetPilot())
    for episode in result.episodes:
        env.reset(seed=episode.seed)
        steps = 0
        while True:
            *_, terminated, truncated, info = env.step(env.pilot_action)
            steps += 1
            if terminated or truncated:
                break
        assert (episode.steps, episode.outcome) == (steps, info["outcome"])


def test_summaries_and_intervals():
    low, high = wilson_interval(0, 10)
    assert low == pytest.approx(0.0, abs=1e-12) and 0.2 < high < 0.35
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_shared_control(None, [TowardTargetPilot()], n_episodes=0)
    assert EvaluationResults([]).rows == []


class _Member:
    def __init__(self, index, name):
        self.index, self.name, self.constraint = index, name, NO_MAIN


class _ModelWithMembers:
    """The HRLPC interface MemberView reads; records the members it was asked to resolve."""

    action_space = LunarLanderTarget().action_space

    def __init__(self):
        self.members = [_Member(0, "first"), _Member(1, "second")]
        self.asked = []

    def member_index(self, member=None):
        self.asked.append(member)
        if member is None:
            return 1
        if member == "nobody":
            raise KeyError(f"No member named {member!r}")
        return member if isinstance(member, int) else [m.name for m in self.members].index(member)

    def q_values(self, obs, member=None):
        return np.zeros((len(obs), 4))


def test_the_assisting_member_is_resolved_by_the_models_member_index():
    model = _ModelWithMembers()
    assert SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member="first").member == "first"
    assert SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member=0).member == "first"
    assert SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder()).member == "second"  # the model's best
    assert model.asked == ["first", 0, None]
    with pytest.raises(KeyError, match="No member named"):
        SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member="nobody")


def test_thresholds_are_validated_without_running_the_rule(model):
    calls = []

    def rule(q_values, human_actions, alpha, beta, similarity=None, allowed=None, return_info=False, min_q_range=0.0):
        calls.append(alpha)
        return human_actions, {}

    with pytest.raises(ValueError, match="alpha"):
        SharedControlPolicy(model, alpha=2.0, beta=0.5, intent=ConstantDecoder(), rule=rule)
    SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder(), rule=rule)
    assert calls == []  # construction validates with plain checks, not a dummy arbitration
    reddy = SharedControlPolicy(model, alpha=0.5, beta=7.0, intent=ConstantDecoder(), rule="reddy")
    assert (reddy.alpha, reddy.beta) == (0.5, 7.0)  # Reddy's rule ignores beta
    with pytest.raises(ValueError, match="Reddy"):
        SharedControlPolicy(model, alpha=1.5, beta=0.5, intent=ConstantDecoder(), rule="reddy")


def test_pilots_are_named_one_way_for_evaluation_and_rollouts():
    from sb3_hrlpc.shared_control.evaluation import named_pilots

    pilot = TowardTargetPilot("a")
    assert named_pilots([pilot]) == [("a", pilot)]
    assert named_pilots({7: pilot}) == [("7", pilot)]
    with pytest.raises(ValueError, match="No pilots given"):
        named_pilots([])
    with pytest.raises(ValueError, match="has no `name`"):
        named_pilots([object()])
    with pytest.raises(TypeError, match="must have reset"):
        named_pilots({"x": object()})
    with pytest.raises(TypeError, match="list of pilots .* for one pilot pass \\[pilot\\]"):
        named_pilots(pilot)  # one pilot, not in a list
    with pytest.raises(TypeError, match="list of pilots .*make_pilot\\(name\\)"):
        named_pilots("volunteer_01_steady")  # a name, not a pilot


def test_the_wrong_kind_of_object_is_a_type_error_that_says_what_to_pass(model, tmp_path):
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    with pytest.raises(TypeError, match="flies a copilot, got MaskableQRDQN: wrap a trained model as SharedControl"):
        evaluate_shared_control(model, [TowardTargetPilot("a")], n_episodes=1)
    alone = evaluate_shared_control(None, [TowardTargetPilot("a")], n_episodes=1, modes=("pilot",))  # no copilot
    assert [row["mode"] for row in alone.rows] == ["pilot"]
    with pytest.raises(ValueError, match="n_episodes must be a whole number >= 1, got 1.5"):
        evaluate_shared_control(copilot, [TowardTargetPilot("a")], n_episodes=1.5)
    with pytest.raises(TypeError, match="got str \\(a path: load it first"):
        SharedControlPolicy(str(tmp_path / "model.zip"), alpha=0.5, beta=0.5)
    with pytest.raises(TypeError, match="got NoneType"):
        SharedControlPolicy(None, alpha=0.5, beta=0.5)
    with pytest.raises(TypeError, match="pass copilot.model, or, to tune a copilot, .*tune_copilot"):
        SharedControlPolicy(copilot, alpha=0.5, beta=0.5)


def test_an_outcome_that_is_not_the_envs_is_refused_and_changes_nothing(model):
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder(), trust=OutcomeTrust())
    for wrong in ("banana", True, None):  # a typo, info["is_success"], nothing
        with pytest.raises(ValueError, match="outcome must be one of .*'landed'.*info\\['is_success'\\] is not"):
            copilot.observe_outcome(wrong)
    assert not copilot.trust.cautious.any()  # refused before the trust heard anything
    assert copilot.observe_outcome("crashed") and copilot.trust.cautious[0]


def _agent_agreement_by_replay(model, seed):
    """Fly one agent-alone episode by hand and count the steps where the agent did what the pilot proposed."""
    env = SharedAutonomyEnv(LunarLanderTarget(), TowardTargetPilot())
    env.reset(seed=seed)
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    agreed = steps = 0
    while True:
        full = env.full_observation[None]
        action = int(np.argmax(np.where(NO_MAIN.mask(full), policy.view.q_values(full), -np.inf)))
        agreed += int(action == env.pilot_action)
        steps += 1
        *_, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return agreed, steps


def test_fidelity_is_the_share_of_steps_that_execute_the_humans_own_action(model, tmp_path):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    results = evaluate_shared_control(policy, [TowardTargetPilot()], n_episodes=2, seed=7, n_envs=2)
    rows = {r["mode"]: r for r in results.rows}
    assert rows["pilot"]["fidelity"] == 1.0  # the pilot alone: its own action every step
    # shared control: the arbitration kept the human's action on every step it did not override
    assert rows["shared"]["fidelity"] == pytest.approx(1.0 - rows["shared"]["override_rate"])
    # the agent alone: its agreement with what the pilot proposed, counted by replaying the episodes by hand
    replayed = [_agent_agreement_by_replay(model, seed) for seed in (7, 8)]
    expected = sum(a for a, _ in replayed) / sum(s for _, s in replayed)
    assert rows["agent"]["fidelity"] == pytest.approx(expected)
    assert rows["agent"]["override_rate"] == 0  # no copilot arbitrates when the agent flies alone
    for episode in results.episodes:
        assert 0 <= episode.pilot_action_steps <= episode.steps
        assert episode.fidelity == pytest.approx(episode.pilot_action_steps / episode.steps)


def test_fidelity_reaches_the_table_csv_summary_and_plot(model, tmp_path):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    results = evaluate_shared_control(policy, [TowardTargetPilot()], n_episodes=1, seed=2, n_envs=1)
    assert "fidelity" in str(results).splitlines()[0]
    assert "fidelity" in results.to_csv(tmp_path / "rows.csv").read_text().splitlines()[0].split(",")
    summary = results.summary_frame()
    assert list(summary["mode"]) == ["pilot", "agent", "shared"]
    assert summary.loc[summary["mode"] == "pilot", "fidelity_mean"].item() == 1.0
    assert results.plot(tmp_path / "rates.png").stat().st_size > 1000
    assert results.episodes_frame()["pilot_action_steps"].sum() > 0


def test_the_omega_sets_run_over_the_chosen_actions():
    from sb3_hrlpc.constraints import PilotConstraint
    from sb3_hrlpc.hrlpc import HRLPC
    from sb3_hrlpc.pilots import pilot_population

    pilots = pilot_population()[:2]
    constraints = [PilotConstraint(pilots[:1]), PilotConstraint(pilots[1:]), PilotConstraint(pilots)]
    model = HRLPC("MlpPolicy", LunarLanderTarget(), constraints=constraints, policy_kwargs={"net_arch": [16]})
    obs = np.stack([LunarLanderTarget().reset(seed=s)[0] for s in range(20)])
    own = SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member=0, arbitration_actions="constraint")
    assert SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder()).arbitration_actions == "all"  # measured
    supported = SharedControlPolicy(
        model, 0.5, 0.5, intent=ConstantDecoder(), member=0, arbitration_actions="supported"
    )
    every = SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member=0, arbitration_actions="all")
    np.testing.assert_array_equal(own.arbitration_constraint.mask(obs), constraints[0].mask(obs))
    union = constraints[0].mask(obs) | constraints[1].mask(obs) | constraints[2].mask(obs)
    np.testing.assert_array_equal(supported.arbitration_constraint.mask(obs), union)
    assert every.arbitration_constraint.mask(obs).all()
    model.members[1].active = False  # an eliminated member no longer widens the union
    narrower = SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), member=0, arbitration_actions="supported")
    np.testing.assert_array_equal(
        narrower.arbitration_constraint.mask(obs), constraints[0].mask(obs) | constraints[2].mask(obs)
    )
    with pytest.raises(ValueError, match="arbitration_actions"):
        SharedControlPolicy(model, 0.5, 0.5, intent=ConstantDecoder(), arbitration_actions="some")


def test_a_model_of_another_env_or_a_decoder_of_other_actions_is_refused_when_the_copilot_is_built(model):
    from sb3_contrib import QRDQN

    cartpole = QRDQN("MlpPolicy", "CartPole-v1", policy_kwargs={"net_arch": [8], "n_quantiles": 5}, seed=0)
    with pytest.raises(ValueError, match=r"LunarLanderTarget-v0's observation .* shape \(4,\)"):
        SharedControlPolicy(cartpole, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    with pytest.raises(ValueError, match="one-hot of 3 pilot actions, the model has 4"):
        SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(n_actions=3))
    with pytest.raises(ValueError, match=r"similarity \(rho\) must be a 4 x 4 matrix"):
        SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder(), similarity=np.eye(3))


def test_a_decoder_grid_beyond_the_pad_or_of_a_fractional_size_is_refused():
    from sb3_hrlpc.pilots import pilot_population
    from sb3_hrlpc.shared_control.intent import BayesianIntentDecoder

    with pytest.warns(UserWarning, match=r"reaches beyond where the env can put the pad"):
        wide = PriorMeanDecoder(target_range=(-1.0, 1.0))  # a warning: decoder files saved with such a range load
    with pytest.warns(UserWarning, match=r"reaches beyond"):
        assert PriorMeanDecoder.from_dict(wide.to_dict()).target_range == (-1.0, 1.0)
    with pytest.raises(ValueError, match="n_candidates must be a whole number >= 2, got 2.7"):
        BayesianIntentDecoder(pilot_population()[:1], n_candidates=2.7)


def test_observe_outcome_for_an_env_the_copilot_does_not_fly_is_an_index_error(model):
    from sb3_hrlpc.pilots import pilot_population
    from sb3_hrlpc.shared_control.intent import BayesianIntentDecoder

    remembers = BayesianIntentDecoder(pilot_population()[:2], remember_pilots=True)
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=remembers, trust=OutcomeTrust())
    policy.predict(shared_env().reset())  # one env
    with pytest.raises(IndexError, match="env 3 is outside the 1 environments"):
        policy.observe_outcome("crashed", env=3)


def test_an_uncopyable_pilot_is_refused_with_what_to_do():
    import threading

    class DevicePilot(TowardTargetPilot):
        def __init__(self):
            super().__init__("device")
            self.handle = threading.Lock()  # as a joystick or a socket

    with pytest.raises(TypeError, match="Pilot 'device' cannot be copied .* fly it in your own loop"):
        evaluate_shared_control(None, [DevicePilot()], 1, modes=("pilot",))


def test_a_copilot_with_thresholds_set_out_of_range_is_not_saved(model, tmp_path):
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder())
    policy.alpha = 3.0
    with pytest.raises(ValueError, match="alpha"):
        policy.save(tmp_path / "copilot.zip")
    assert not (tmp_path / "copilot.zip").exists()


def test_loading_refuses_a_change_of_the_omega_sets_actions(model, tmp_path):
    path = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=PriorMeanDecoder()).save(tmp_path / "c.zip")
    with pytest.raises(TypeError, match="arbitration_actions cannot be changed on load"):
        SharedControlPolicy.load(path, arbitration_actions="constraint")


def test_a_users_decoder_cannot_take_a_built_in_decoders_name():
    from sb3_hrlpc.shared_control.intent import BayesianIntentDecoder, IntentDecoder

    with pytest.raises(TypeError, match="already has an intent decoder named BayesianIntentDecoder"):

        class BayesianIntentDecoder(IntentDecoder):  # noqa: F811
            pass

    assert IntentDecoder._registry["BayesianIntentDecoder"] is BayesianIntentDecoder


def test_the_printed_table_shows_the_out_of_bounds_rate(model):
    results = evaluate_shared_control(
        None, [TowardTargetPilot()], 1, modes=("pilot",), env_kwargs={"max_episode_steps": 20}
    )
    assert "out_of_bounds_rate" in str(results)


def test_an_env_or_other_non_model_as_the_model_is_a_type_error_at_construction_that_says_what_to_pass():
    with pytest.raises(TypeError, match=r"trained HRLPC, MaskableQRDQN or QRDQN .*got LunarLanderTarget \(an environ"):
        SharedControlPolicy(LunarLanderTarget(), 0.6, 0.3)  # it has Discrete actions and 9-float observations
    with pytest.raises(TypeError, match=r"trained HRLPC, MaskableQRDQN or QRDQN .*got dict"):
        SharedControlPolicy({"action_space": None}, 0.6, 0.3, intent=ConstantDecoder())


def test_a_negative_seed_is_refused_before_any_episode_is_flown(model):
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=ConstantDecoder())
    with pytest.raises(ValueError, match="seed must be a whole number between 0 and 4294967295, got -1"):
        evaluate_shared_control(copilot, [TowardTargetPilot("a")], n_episodes=1, seed=-1)


def test_the_policys_defaults_are_the_copilot_configs_defaults():
    import dataclasses
    import inspect

    from sb3_hrlpc.shared_control.config import CopilotConfig

    signature = inspect.signature(SharedControlPolicy.__init__).parameters
    for field in dataclasses.fields(CopilotConfig):
        if field.name in signature:
            assert signature[field.name].default == field.default, field.name


def no_engine_right(observations):
    return np.tile([True, True, False, False], (len(observations), 1))


register_rule("shared_control_test_no_engine_right", no_engine_right)


@pytest.mark.parametrize("alpha, beta", [(0.6, 0.3), (1.0, 1.0)])
def test_the_paper_arbitration_executes_a_star_over_all_actions_as_eq_6(alpha, beta):
    from sb3_hrlpc.shared_control import PAPER_ARBITRATION, arbitrate

    # a member that may not fire the main or the right engine: its own greedy action is never a* where a* is one
    constraint = RuleConstraint(no_engine_right, "shared_control_test_no_engine_right")
    narrow = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=constraint, policy_kwargs={"net_arch": [16]}, seed=0
    )
    paper = SharedControlPolicy(narrow, alpha, beta, intent=ConstantDecoder(0.1), **PAPER_ARBITRATION)
    venv, q_values = shared_env(n_envs=4), paper.view.q_values
    obs, executed = venv.reset(), []
    for _ in range(60):
        actions, _ = paper.predict(obs, episode_start=np.zeros(4, dtype=bool))
        agent_obs = np.concatenate([obs[:, :8], np.full((4, 1), 0.1, dtype=np.float32)], axis=1)
        expected = arbitrate(q_values(agent_obs), obs[:, 8:].argmax(axis=1), alpha, beta, similarity=paper.similarity)
        assert actions.tolist() == np.asarray(expected).tolist()
        executed += actions.tolist()
        obs, *_ = venv.step(actions)
    assert {2, 3} & set(executed)  # actions the member's own constraint never allows: the paper's a* over all


def test_the_readme_models_default_copilot_lifts_the_volunteers_and_keeps_them_on_screen():
    # the README's training example, shortened as it says; the defaults of SharedControlPolicy were chosen on it
    import gymnasium as gym

    from sb3_hrlpc import HRLPC
    from sb3_hrlpc.constraints import graded_constraint_family
    from sb3_hrlpc.envs import HumanFeedback
    from sb3_hrlpc.pilots import pilot_population, volunteer_population

    env = HumanFeedback(gym.make("sb3_hrlpc/LunarLanderTarget-v0"))
    options = dict(min_explore_share=0.5, bootstrap="supported", conservative_weight=1.0)
    family = graded_constraint_family(pilot_population()[:5])
    readme = HRLPC("MlpPolicy", env, family, compile_loss=False, gradient_steps=8, seed=0, **options).learn(5000)
    frame = evaluate_shared_control(
        SharedControlPolicy(readme), volunteer_population(), 3, seed=10_000, modes=("pilot", "shared")
    ).to_frame()
    means = frame.groupby("mode")[["win_rate", "out_of_bounds_rate"]].mean()
    assert means.loc["shared", "win_rate"] >= means.loc["pilot", "win_rate"]
    assert means.loc["shared", "out_of_bounds_rate"] <= 0.05
