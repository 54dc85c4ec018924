import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_hrlpc  # noqa: F401  (registers the environments)
from sb3_hrlpc.envs import HumanFeedback, LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.envs.lunar_lander_target import PAD_HALF_WIDTH, PAD_Y, SCALE, obs_to_world_x

ENV_ID = "sb3_hrlpc/LunarLanderTarget-v0"


def rollout(env, policy, seed):
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            return np.array(observations), np.array(rewards), info


def test_registered_with_both_id_forms_and_step_limit():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 1000
    assert env.observation_space.shape == (9,)
    assert env.action_space == gym.spaces.Discrete(4)
    env2 = gym.make("sb3_hrlpc:sb3_hrlpc/LunarLanderTarget-v0")
    assert isinstance(env2.unwrapped, LunarLanderTarget)


def test_same_seed_gives_the_same_episode():
    env = gym.make(ENV_ID)
    policy_rng = np.random.default_rng(0)
    actions = policy_rng.integers(0, 4, size=1000)
    counter = iter(range(10_000))

    def policy(_):
        return int(actions[next(counter) % 1000])

    obs_a, rew_a, info_a = rollout(env, policy, seed=11)
    counter = iter(range(10_000))
    obs_b, rew_b, info_b = rollout(env, policy, seed=11)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    assert info_a["outcome"] == info_b["outcome"]
    other, _ = env.reset(seed=12)
    assert other[8] != obs_a[0][8]


def test_target_is_drawn_within_the_documented_range_and_spread_out():
    env = LunarLanderTarget()
    targets = np.array([env.reset(seed=s)[0][8] for s in range(200)])
    assert targets.min() >= -0.5 and targets.max() <= 0.5
    assert targets.std() > 0.2  # uniform on [-0.5, 0.5] has std 0.29
    # the 9th observation is the target's x, in the same units as x (index 0)
    obs, _ = env.reset(seed=0, options={"target_x": 0.3})
    assert obs[8] == pytest.approx(0.3)
    assert obs_to_world_x(obs[8]) == pytest.approx((env.helipad_x1 + env.helipad_x2) / 2)


def test_ground_under_the_pad_is_flat_at_the_target():
    env = LunarLanderTarget()
    for target in (-0.45, 0.0, 0.45):
        env.reset(seed=3, options={"target_x": target})
        centre = obs_to_world_x(target)
        assert env.helipad_x1 == pytest.approx(centre - PAD_HALF_WIDTH)
        assert env.helipad_x2 == pytest.approx(centre + PAD_HALF_WIDTH)
        edges = [fixture.shape.vertices for fixture in env.moon.fixtures]
        pad_edges = [e for e in edges if e[0][0] >= env.helipad_x1 - 1e-6 and e[1][0] <= env.helipad_x2 + 1e-6]
        covered = sum(e[1][0] - e[0][0] for e in pad_edges)
        assert covered == pytest.approx(2 * PAD_HALF_WIDTH)
        assert all(abs(v[1] - PAD_Y) < 1e-6 for e in pad_edges for v in e)


def test_flags_are_drawn_at_the_moved_pad():
    env = LunarLanderTarget(render_mode="rgb_array")

    def flag_columns(target):
        env.reset(seed=5, options={"target_x": target})
        frame = env.render()
        yellow = (frame[..., 0] == 204) & (frame[..., 1] == 204) & (frame[..., 2] == 0)
        return np.flatnonzero(yellow.any(axis=0))

    left, right = flag_columns(-0.4), flag_columns(0.4)
    assert left.min() == pytest.approx(obs_to_world_x(-0.4) * SCALE - PAD_HALF_WIDTH * SCALE, abs=1)
    assert right.min() == pytest.approx(obs_to_world_x(0.4) * SCALE - PAD_HALF_WIDTH * SCALE, abs=1)
    assert right.min() - left.min() > 200  # 0.8 observation units = 240 pixels apart
    env.close()


def test_passes_gymnasium_and_sb3_env_checkers():
    gym_check_env(LunarLanderTarget())
    sb3_check_env(LunarLanderTarget())


def test_doing_nothing_crashes():
    env = gym.make(ENV_ID)
    for seed in range(3):
        _, rewards, info = rollout(env, lambda _: 0, seed)
        assert info["outcome"] == "crashed"
        assert info["is_success"] is False
        assert rewards[-1] < -90  # terminal -100 on top of shaping


def test_flying_off_screen_is_out_of_bounds():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.unwrapped.lander.linearVelocity = (-40.0, 0.0)
    for _ in range(100):
        obs, _, terminated, truncated, info = env.step(0)
        if terminated or truncated:
            break
    assert info["outcome"] == "out_of_bounds"
    assert abs(obs[0]) >= 1.0


def test_timeout_is_reported_on_truncation():
    env = LunarLanderTarget(max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(2)
    assert truncated and not terminated
    assert info["outcome"] == "timeout" and info["is_success"] is False


def test_dangerous_actions_are_penalised():
    falling_low = np.array([0, 0.2, 0, -1.0, 0, 0, 0, 0, 0], dtype=np.float32)
    assert LunarLanderTarget.is_dangerous(falling_low, 0)
    assert not LunarLanderTarget.is_dangerous(falling_low, 2)
    tilted_left = np.array([0, 1.0, 0, 0, 0.6, 0, 0, 0, 0], dtype=np.float32)
    assert LunarLanderTarget.is_dangerous(tilted_left, 1)
    assert not LunarLanderTarget.is_dangerous(tilted_left, 3)
    calm = np.array([0, 1.0, 0, -0.1, 0.0, 0, 0, 0, 0], dtype=np.float32)
    assert not any(LunarLanderTarget.is_dangerous(calm, a) for a in range(4))


def test_invalid_construction_and_actions_give_clear_errors():
    with pytest.raises(ValueError, match="target_range"):
        LunarLanderTarget(target_range=(-0.95, 0.5))
    with pytest.raises(ValueError, match="discrete"):
        LunarLanderTarget(continuous=True)
    env = LunarLanderTarget()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="Invalid action"):
        env.step(7)


class _Scripted(gym.Env):
    """Ends after two steps with a scripted success flag."""

    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, successes):
        self.successes = list(successes)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        done = self.t == 2
        info = {"is_success": self.successes.pop(0)} if done else {}
        return np.zeros(1, dtype=np.float32), 1.0, done, False, info


def test_feedback_rewards_success_and_penalises_failure_at_episode_end_only():
    env = HumanFeedback(_Scripted([True, False]), success_bonus=50.0, failure_penalty=20.0)
    env.reset()
    assert env.step(0)[1] == 1.0
    _, reward, *_, info = env.step(0)
    assert reward == 51.0 and info["feedback"] == 50.0 and info["feedback_given"] == 1
    env.reset()
    env.step(0)
    _, reward, *_, info = env.step(0)
    assert reward == 1.0 - 20.0 and info["feedback_given"] == 2


def test_feedback_stops_after_the_agent_succeeds():
    env = HumanFeedback(_Scripted([False, True, True, False]), stop_after_successes=1)
    given = []
    for _ in range(4):
        env.reset()
        env.step(0)
        _, reward, *_, info = env.step(0)
        given.append((reward, info["feedback_given"], info["feedback_active"]))
    assert given == [(-99.0, 1, True), (101.0, 2, False), (1.0, 2, False), (1.0, 2, False)]
    with pytest.raises(ValueError):
        HumanFeedback(_Scripted([]), stop_after_successes=0)


class _ConstantPilot:
    name = "constant"

    def __init__(self, action):
        self.action = action
        self.seen = []

    def reset(self, seed=None):
        self.seen.clear()

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.action


def test_shared_autonomy_hides_the_target_and_shows_the_pilot_action():
    pilot = _ConstantPilot(2)
    env = SharedAutonomyEnv(LunarLanderTarget(), pilot)
    assert env.observation_space.shape == (12,)
    obs, info = env.reset(seed=4, options={"target_x": 0.25})
    full = pilot.seen[-1]
    assert full.shape == (9,) and full[8] == pytest.approx(0.25)  # the pilot sees the target
    np.testing.assert_array_equal(obs[:8], full[:8])
    np.testing.assert_array_equal(obs[8:], [0, 0, 1, 0])  # one-hot of the pilot's action
    assert 0.25 not in obs[8:].tolist() and info["pilot_action"] == 2
    sb3_check_env(env)


def test_shared_autonomy_applies_the_agents_action_not_the_pilots():
    plain = LunarLanderTarget()
    plain.reset(seed=9)
    expected, *_ = plain.step(0)
    env = SharedAutonomyEnv(LunarLanderTarget(), _ConstantPilot(2))
    env.reset(seed=9)
    obs, *_ = env.step(0)  # the pilot wants the main engine; the agent's noop is applied
    np.testing.assert_allclose(obs[:8], expected[:8])


def test_the_heuristic_expert_lands_on_the_moved_pad():
    from sb3_hrlpc.pilots import HeuristicPilot

    env = gym.make(ENV_ID)
    pilot = HeuristicPilot("expert")
    for seed, target in ((0, -0.45), (1, 0.45), (2, 0.1)):
        obs, _ = env.reset(seed=seed, options={"target_x": target})
        while True:
            obs, _, terminated, truncated, info = env.step(pilot.act(obs))
            if terminated or truncated:
                break
        assert info["outcome"] == "landed" and info["is_success"]
        assert env.unwrapped.helipad_x1 <= env.unwrapped.lander.position.x <= env.unwrapped.helipad_x2


def _pilot_actions_over_episodes(env, n_episodes, seed):
    """Fly ``n_episodes`` with the pilot's own actions; reset with ``seed`` once, then without a seed."""
    actions = []
    obs, info = env.reset(seed=seed)
    for _ in range(n_episodes):
        episode = [info["pilot_action"]]
        while True:
            obs, _, terminated, truncated, info = env.step(info["pilot_action"])
            episode.append(info["pilot_action"])
            if terminated or truncated:
                break
        actions.append(episode)
        obs, info = env.reset()
    return actions


def test_shared_autonomy_seeded_once_repeats_every_episode_with_a_noisy_pilot():
    from sb3_hrlpc.pilots import HeuristicPilot, NoisyPilot

    def make():
        return SharedAutonomyEnv(LunarLanderTarget(), NoisyPilot(HeuristicPilot("expert"), epsilon=0.5))

    first = _pilot_actions_over_episodes(make(), n_episodes=3, seed=21)
    second = _pilot_actions_over_episodes(make(), n_episodes=3, seed=21)
    assert first == second  # episodes 2 and 3 (reset without a seed) included
    other = _pilot_actions_over_episodes(make(), n_episodes=3, seed=22)
    assert other[1] != first[1]


def test_a_seeded_reset_seeds_the_pilot_from_the_episode_seed():
    from sb3_hrlpc.envs.wrappers import PILOT_SEED_OFFSET

    class SeedRecorder(_ConstantPilot):
        def reset(self, seed=None):
            self.seed = seed

    pilot = SeedRecorder(0)
    env = SharedAutonomyEnv(LunarLanderTarget(), pilot)
    env.reset(seed=5)
    assert pilot.seed == 5 + PILOT_SEED_OFFSET
    env.reset()
    assert isinstance(pilot.seed, int)  # drawn from the env's generator, never None (fresh entropy)


def test_gymnasium_recreates_the_wrappers_from_the_spec():
    pilot = _ConstantPilot(2)
    env = SharedAutonomyEnv(HumanFeedback(gym.make(ENV_ID), success_bonus=50.0, stop_after_successes=3), pilot)
    names = [wrapper.name for wrapper in env.spec.additional_wrappers]
    assert names[-2:] == ["HumanFeedback", "SharedAutonomyEnv"]
    remade = gym.make(env.spec)
    assert isinstance(remade, SharedAutonomyEnv)
    assert isinstance(remade.pilot, _ConstantPilot) and remade.pilot.action == 2  # Gymnasium copies the pilot
    feedback = remade.env
    assert isinstance(feedback, HumanFeedback)
    assert (feedback.success_bonus, feedback.failure_penalty, feedback.stop_after_successes) == (50.0, 100.0, 3)
    obs, info = remade.reset(seed=3)
    expected, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, expected)
    remade.close()


@pytest.mark.filterwarnings("error:.*Not able to test alternative render modes.*:UserWarning")
def test_wrappers_pass_the_gymnasium_checker_including_its_render_mode_check():
    gym_check_env(HumanFeedback(gym.make(ENV_ID)), skip_render_check=False)
    gym_check_env(SharedAutonomyEnv(gym.make(ENV_ID), _ConstantPilot(2)), skip_render_check=False)


def test_the_layout_constants_describe_the_env():
    from sb3_hrlpc.common import layout
    from sb3_hrlpc.envs import OUTCOMES
    from sb3_hrlpc.envs.lunar_lander_target import PAD_HALF_WIDTH, WORLD_W

    env = LunarLanderTarget()
    obs, _ = env.reset(seed=0, options={"target_x": 0.3})
    assert env.observation_space.shape == (layout.OBS_DIM,) and env.action_space.n == layout.N_ACTIONS
    assert obs[layout.TARGET_INDEX] == pytest.approx(0.3) and layout.STATE_DIM == layout.TARGET_INDEX
    assert layout.PAD_HALF_WIDTH_OBS == pytest.approx(PAD_HALF_WIDTH / (WORLD_W / 2))
    assert layout.TARGET_LIMIT == pytest.approx(1.0 - layout.PAD_HALF_WIDTH_OBS - layout.SCREEN_MARGIN)
    assert OUTCOMES is layout.OUTCOMES and env.target_range == layout.DEFAULT_TARGET_RANGE
    # the time limit is one number: the env's default and the registered spec's
    assert env.max_episode_steps == layout.MAX_EPISODE_STEPS == gym.spec(ENV_ID).max_episode_steps
    env.reset(seed=0, options={"target_x": layout.TARGET_LIMIT})
    with pytest.raises(ValueError, match="must lie in"):
        env.reset(seed=0, options={"target_x": layout.TARGET_LIMIT + 0.01})


def test_old_import_paths_of_the_constants_still_work():
    from sb3_hrlpc.common import layout
    from sb3_hrlpc.envs.wrappers import STATE_DIM
    from sb3_hrlpc.pilots.base import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, N_ACTIONS, NOOP, OBS_DIM, TARGET_INDEX
    from sb3_hrlpc.shared_control.intent import DEFAULT_TARGET_RANGE
    from sb3_hrlpc.shared_control.intent import N_ACTIONS as INTENT_N_ACTIONS
    from sb3_hrlpc.shared_control.intent import STATE_DIM as INTENT_STATE_DIM

    assert (NOOP, FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT) == (layout.NOOP, layout.FIRE_LEFT, layout.FIRE_MAIN, 3)
    assert STATE_DIM == INTENT_STATE_DIM == layout.STATE_DIM == 8 and TARGET_INDEX == 8 and OBS_DIM == 9
    assert N_ACTIONS == INTENT_N_ACTIONS == 4 and DEFAULT_TARGET_RANGE == (-0.5, 0.5)


def test_seeding_the_pilot_leaves_the_envs_own_random_stream_alone():
    plain, shared = LunarLanderTarget(), SharedAutonomyEnv(LunarLanderTarget(), _ConstantPilot(0))
    plain.reset(seed=8)
    shared.reset(seed=8)
    for _ in range(2):  # episodes after a reset without a seed: same terrain, target and engine dispersion
        expected, _ = plain.reset()
        obs, info = shared.reset()
        np.testing.assert_array_equal(shared.full_observation, expected)
        for action in (2, 1, 2, 3, 2):
            expected, *_ = plain.step(action)
            shared.step(action)
            np.testing.assert_array_equal(shared.full_observation, expected)


def test_a_pilot_that_cannot_be_copied_can_still_fly_in_the_shared_autonomy_env():
    import threading

    class LivePilot(_ConstantPilot):  # holds live state, as the keyboard pilot holds pygame
        lock = None

    pilot = LivePilot(1)
    pilot.lock = threading.Lock()
    env = SharedAutonomyEnv(gym.make(ENV_ID), pilot)  # construction copies nothing
    assert env.spec.additional_wrappers[-1].kwargs["pilot"] is pilot
    obs, info = env.reset(seed=0)
    assert info["pilot_action"] == 1
