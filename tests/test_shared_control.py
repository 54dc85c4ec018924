import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.constraints import RuleConstraint, register_rule
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.shared_control.evaluation import EvaluationResults, evaluate_shared_control, wilson_interval
from sb3_hrlpc.shared_control.intent import PriorMeanDecoder
from sb3_hrlpc.shared_control.policy import SharedControlPolicy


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
    policy = SharedControlPolicy(model, alpha=0.0, beta=0.0, intent=ConstantDecoder(0.25))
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
