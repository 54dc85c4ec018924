"""MaskableQRDQN: masks honoured in warm-up, exploration, greedy action and bootstrap; QRDQN otherwise."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from sb3_contrib import QRDQN
from sb3_contrib.common.maskable.evaluation import evaluate_policy as maskable_evaluate_policy
from sb3_contrib.common.wrappers import ActionMasker
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_hrlpc.constraints.base import RuleConstraint, Unconstrained
from sb3_hrlpc.qrdqn_mask import ActionMaskInInfo, MaskableQRDQN
from sb3_hrlpc.qrdqn_mask.qrdqn_mask import MaskableReplayBuffer

N_ACTIONS = 4
SMALL = dict(policy_kwargs=dict(n_quantiles=5, net_arch=[16]), batch_size=16, buffer_size=5_000, seed=0)


def toy_rule(observations: np.ndarray) -> np.ndarray:
    """Bucket ``b = floor(4 * obs[0])`` allows actions ``b`` and ``b + 1 (mod 4)`` only."""
    bucket = np.clip((observations[:, 0] * N_ACTIONS).astype(int), 0, N_ACTIONS - 1)
    masks = np.zeros((len(observations), N_ACTIONS), dtype=bool)
    rows = np.arange(len(observations))
    masks[rows, bucket] = True
    masks[rows, (bucket + 1) % N_ACTIONS] = True
    return masks


class ToyEnv(gym.Env):
    """Random 2-D states; two of four actions allowed per state (``toy_rule``); counts disallowed actions."""

    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(N_ACTIONS)

    def __init__(self, episode_length: int = 8) -> None:
        self.episode_length = episode_length
        self.violations = 0
        self.steps = 0
        self.counts = np.zeros((N_ACTIONS, N_ACTIONS), dtype=int)  # (bucket, action)

    def _draw(self) -> np.ndarray:
        self.obs = self.np_random.random(2).astype(np.float32)
        return self.obs

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        allowed = toy_rule(self.obs[None])[0]
        bucket = min(int(self.obs[0] * N_ACTIONS), N_ACTIONS - 1)
        self.violations += int(not allowed[action])
        self.counts[bucket, action] += 1
        self.steps += 1
        self.t += 1
        reward = 1.0 if action == bucket else 0.0
        return self._draw(), reward, self.t >= self.episode_length, False, {}


class MaskedToyEnv(ToyEnv):
    """ToyEnv that gives its masks through sb3-contrib's ``action_masks()`` convention."""

    def action_masks(self) -> np.ndarray:
        return toy_rule(self.obs[None])[0]


def toy_constraint() -> RuleConstraint:
    return RuleConstraint(lambda obs: toy_rule(obs), name="toy", n_actions=N_ACTIONS)


def make_model(source: str, n_envs: int = 1, **kwargs) -> MaskableQRDQN:
    """A small MaskableQRDQN on ToyEnv, masks from the env (``"env"``) or a constraint (``"constraint"``)."""
    env_class = MaskedToyEnv if source == "env" else ToyEnv
    vec_env = DummyVecEnv([env_class for _ in range(n_envs)])
    constraint = toy_constraint() if source == "constraint" else None
    return MaskableQRDQN("MlpPolicy", vec_env, constraint=constraint, **{**SMALL, **kwargs})


def toy_envs(model) -> list[ToyEnv]:
    return [env.unwrapped for env in model.get_env().envs]


def favour_action(model, action: int, bonus: float = 100.0) -> None:
    """Make ``action`` the unmasked greedy action everywhere (add ``bonus`` to its output biases)."""
    last = [m for m in model.policy.quantile_net.modules() if isinstance(m, th.nn.Linear)][-1]
    with th.no_grad():
        last.bias[action::N_ACTIONS] += bonus


PHASES = {
    # before learning_starts: uniform among allowed actions
    "warmup": dict(learning_starts=10_000),
    # after learning_starts with epsilon = 1: every action is an exploration draw
    "explore": dict(learning_starts=0, exploration_initial_eps=1.0, exploration_final_eps=1.0, train_freq=16),
    # epsilon = 0: every action is the greedy one
    "greedy": dict(learning_starts=0, exploration_initial_eps=0.0, exploration_final_eps=0.0, train_freq=16),
}


@pytest.mark.parametrize("source", ["env", "constraint"])
@pytest.mark.parametrize("phase", list(PHASES))
def test_disallowed_actions_are_never_taken(source: str, phase: str) -> None:
    model = make_model(source, **PHASES[phase])
    if phase == "greedy":
        favour_action(model, 3)  # disallowed in buckets 0 and 1: an unmasked greedy policy would take it there
    model.learn(2_000)
    env = toy_envs(model)[0]
    assert env.steps >= 2_000
    assert env.violations == 0
    if phase != "greedy":
        # uniform among allowed: both allowed actions of every bucket are drawn
        allowed_counts = env.counts[toy_rule(np.array([[0.1, 0], [0.3, 0], [0.6, 0], [0.9, 0]]))]
        assert allowed_counts.min() > 100


def test_unmasked_qrdqn_takes_disallowed_actions_on_the_toy_env() -> None:
    # the check above can fail: the same env counts violations of a QRDQN that ignores masks
    model = QRDQN("MlpPolicy", DummyVecEnv([MaskedToyEnv]), learning_starts=10_000, **SMALL).learn(500)
    assert model.get_env().envs[0].unwrapped.violations > 100


@pytest.mark.parametrize("source", ["env", "constraint"])
def test_greedy_predict_is_the_best_allowed_action(source: str) -> None:
    model = make_model(source)
    favour_action(model, 3)
    obs = np.random.default_rng(0).random((256, 2)).astype(np.float32)
    masks = toy_rule(obs)
    action_masks = masks if source == "env" else None
    actions, _ = model.predict(obs, deterministic=True, action_masks=action_masks)
    assert masks[np.arange(len(obs)), actions].all()
    # where action 3 is allowed it is the best one
    np.testing.assert_array_equal(actions[masks[:, 3]], 3)
    # a single observation gives a scalar action, honouring the mask too
    single, _ = model.predict(obs[0], deterministic=True, action_masks=None if action_masks is None else masks[0])
    assert np.shape(single) == () and masks[0, int(single)]
    # without masks the same network takes action 3 everywhere, disallowed or not
    unmasked, _ = QRDQN.predict(model, obs, deterministic=True)
    np.testing.assert_array_equal(unmasked, 3)


# ---------------------------------------------------------------------------------------------- bootstrap
S0 = np.array([1.0, 0.0], dtype=np.float32)
S1 = np.array([0.0, 1.0], dtype=np.float32)


def chain_rule(observations: np.ndarray) -> np.ndarray:
    """In s1 only action 0 is allowed; in s0 both."""
    masks = np.ones((len(observations), 2), dtype=bool)
    masks[observations[:, 1] > 0.5, 1] = False
    return masks


class ChainEnv(gym.Env):
    """s0 --any action--> s1 --action 0: reward 0 / action 1 (disallowed in s1): reward 10--> end."""

    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.obs = S0
        return S0, {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.obs is S0:
            self.obs = S1
            return S1, 0.0, False, False, {}
        return S0, 10.0 * int(action), True, False, {}

    def action_masks(self) -> np.ndarray:
        return chain_rule(self.obs[None])[0]


# the same replay data for every model, as in a buffer shared with an unconstrained learner: it includes the
# disallowed (s1, a1) with its reward of 10 (obs, action, reward, next_obs, done)
CHAIN_DATA = [(S0, 0, 0.0, S1, 0.0), (S0, 1, 0.0, S1, 0.0), (S1, 0, 0.0, S0, 1.0), (S1, 1, 10.0, S0, 1.0)]


def q_after_training_on_chain_data(model) -> np.ndarray:
    for obs, action, reward, next_obs, done in CHAIN_DATA:
        extra = {}
        if isinstance(model.replay_buffer, MaskableReplayBuffer):
            extra["next_action_masks"] = np.ones((1, 2), bool) if done else chain_rule(next_obs[None])
        model.replay_buffer.add(
            obs[None], next_obs[None], np.array([action]), np.array([reward]), np.array([done]), [{}], **extra
        )
    model.set_logger(configure(None, []))
    for _ in range(20):
        model.train(gradient_steps=20, batch_size=16)
        model.policy.quantile_net_target.load_state_dict(model.policy.quantile_net.state_dict())
    with th.no_grad():
        return model.policy.quantile_net(th.as_tensor(np.stack([S0, S1]))).mean(dim=1).numpy()


CHAIN_KW = dict(learning_rate=1e-2, gamma=0.9, buffer_size=10, seed=0, policy_kwargs=dict(n_quantiles=5, net_arch=[16]))


@pytest.mark.parametrize("source", ["env", "constraint"])
def test_bootstrap_max_ignores_disallowed_next_actions(source: str) -> None:
    constraint = RuleConstraint(chain_rule, "chain", n_actions=2) if source == "constraint" else None
    masked_q = q_after_training_on_chain_data(MaskableQRDQN("MlpPolicy", ChainEnv(), constraint=constraint, **CHAIN_KW))
    unmasked_q = q_after_training_on_chain_data(QRDQN("MlpPolicy", ChainEnv(), **CHAIN_KW))
    # both learnt the disallowed action's value from the data ...
    assert masked_q[1, 1] == pytest.approx(10.0, abs=1.0)
    assert unmasked_q[1, 1] == pytest.approx(10.0, abs=1.0)
    # ... but only the unmasked one bootstraps it into s0: gamma * 10 = 9 instead of gamma * Q(s1, a0) = 0
    np.testing.assert_allclose(unmasked_q[0], 9.0, atol=1.0)
    np.testing.assert_allclose(masked_q[0], 0.0, atol=1.0)


# ------------------------------------------------------------------------------------ QRDQN equivalence
CARTPOLE_KW = dict(
    learning_starts=100,
    train_freq=4,
    target_update_interval=50,
    exploration_fraction=0.5,
    buffer_size=1_000,
    batch_size=16,
    seed=3,
    policy_kwargs=dict(n_quantiles=5, net_arch=[16]),
)


@pytest.mark.parametrize("source", ["env", "constraint"])
def test_all_true_masks_behave_exactly_as_qrdqn(source: str) -> None:
    reference = QRDQN("MlpPolicy", "CartPole-v1", **CARTPOLE_KW).learn(600)
    if source == "env":
        env = ActionMasker(gym.make("CartPole-v1"), lambda env: np.ones(2, dtype=bool))
        model = MaskableQRDQN("MlpPolicy", env, **CARTPOLE_KW).learn(600)
    else:
        model = MaskableQRDQN("MlpPolicy", "CartPole-v1", constraint=Unconstrained(2), **CARTPOLE_KW).learn(600)
    assert model._n_updates == reference._n_updates > 0
    # same actions (warm-up, exploration and greedy) ...
    np.testing.assert_array_equal(model.replay_buffer.actions[:600], reference.replay_buffer.actions[:600])
    # ... and the same updates
    for mine, theirs in zip(model.policy.state_dict().values(), reference.policy.state_dict().values(), strict=True):
        assert th.equal(mine, theirs)


# ------------------------------------------------------------------------------------------ vectorised
@pytest.mark.parametrize("source", ["env", "constraint"])
def test_two_envs_never_take_disallowed_actions(source: str) -> None:
    model = make_model(source, n_envs=2, learning_starts=200, exploration_fraction=0.5, train_freq=8)
    model.learn(1_200)
    envs = toy_envs(model)
    assert [env.violations for env in envs] == [0, 0]
    assert min(env.steps for env in envs) >= 600
    if source == "env":
        # every stored next-state mask is the mask of its next observation, env by env (dones excepted)
        buffer = model.replay_buffer
        live = buffer.dones[: buffer.pos] == 0
        next_obs = buffer.next_observations[: buffer.pos][live]
        np.testing.assert_array_equal(buffer.next_action_masks[: buffer.pos][live], toy_rule(next_obs))
        # and sampling keeps each mask with its transition
        batch = buffer.sample(256)
        rows = batch.dones.numpy().reshape(-1) == 0
        np.testing.assert_array_equal(
            batch.next_action_masks.numpy()[rows], toy_rule(batch.next_observations.numpy()[rows])
        )


def test_truncated_episodes_keep_the_final_state_mask_with_action_mask_in_info() -> None:
    env = DummyVecEnv([lambda: ActionMaskInInfo(TimeLimit(MaskedToyEnv(episode_length=100), 5))] * 2)
    model = MaskableQRDQN("MlpPolicy", env, learning_starts=1_000, **SMALL).learn(400)
    buffer = model.replay_buffer
    assert buffer.timeouts[: buffer.pos].sum() > 50  # many truncations, each bootstrapped
    # every next-state mask, truncations included, is the mask of the stored next observation
    next_obs = buffer.next_observations[: buffer.pos].reshape(-1, 2)
    np.testing.assert_array_equal(buffer.next_action_masks[: buffer.pos].reshape(-1, N_ACTIONS), toy_rule(next_obs))


def test_truncation_without_final_mask_warns_and_stores_all_true() -> None:
    env = DummyVecEnv([lambda: TimeLimit(MaskedToyEnv(episode_length=100), 5)])
    model = MaskableQRDQN("MlpPolicy", env, learning_starts=1_000, **SMALL)
    with pytest.warns(UserWarning, match="truncated by a time limit"):
        model.learn(50)
    buffer = model.replay_buffer
    truncated = buffer.timeouts[: buffer.pos, 0] == 1
    assert truncated.sum() == 10
    assert buffer.next_action_masks[: buffer.pos, 0][truncated].all()


# ------------------------------------------------------------------------------------------- save / load
@pytest.mark.parametrize("source", ["env", "constraint"])
def test_save_load_round_trip_gives_identical_predictions(source: str, tmp_path) -> None:
    model = make_model(source, learning_starts=100, train_freq=8).learn(400)
    obs = np.random.default_rng(1).random((128, 2)).astype(np.float32)
    masks = toy_rule(obs) if source == "env" else None
    before, _ = model.predict(obs, deterministic=True, action_masks=masks)
    model.save(tmp_path / "model.zip")
    loaded = MaskableQRDQN.load(tmp_path / "model.zip")
    after, _ = loaded.predict(obs, deterministic=True, action_masks=masks)
    np.testing.assert_array_equal(after, before)
    assert toy_rule(obs)[np.arange(len(obs)), after].all()
    if source == "constraint":
        # the lambda constraint came back with the model and still drives predict
        assert isinstance(loaded.constraint, RuleConstraint)
        np.testing.assert_array_equal(loaded.constraint.mask(obs), toy_rule(obs))
    else:
        assert loaded.replay_buffer_class is MaskableReplayBuffer
    # it goes on learning with an env
    loaded.set_env(model.get_env())
    loaded.learn(100, reset_num_timesteps=False)
    assert sum(env.violations for env in toy_envs(loaded)) == 0


def test_load_refuses_a_constraint_model_whose_constraint_is_gone(tmp_path) -> None:
    make_model("constraint").save(tmp_path / "model.zip")
    with pytest.raises(RuntimeError, match="custom_objects"):
        MaskableQRDQN.load(tmp_path / "model.zip", custom_objects={"constraint": None})


# -------------------------------------------------------------------------------------------- evaluation
def test_sb3_evaluate_policy_honours_the_constraint() -> None:
    model = make_model("constraint")
    favour_action(model, 3)
    env = DummyVecEnv([lambda: Monitor(ToyEnv())])
    mean_reward, _ = evaluate_policy(model, env, n_eval_episodes=20, deterministic=True)
    assert env.envs[0].unwrapped.steps == 160
    assert env.envs[0].unwrapped.violations == 0
    assert np.isfinite(mean_reward)


def test_env_masks_at_evaluation_go_through_maskable_evaluate_policy() -> None:
    model = make_model("env")
    favour_action(model, 3)
    env = DummyVecEnv([lambda: Monitor(MaskedToyEnv())])
    maskable_evaluate_policy(model, env, n_eval_episodes=20, deterministic=True, use_masking=True)
    assert env.envs[0].unwrapped.violations == 0
    # SB3's evaluate_policy runs too, but passes no masks: the greedy action 3 is then taken where disallowed
    evaluate_policy(model, env, n_eval_episodes=20, deterministic=True)
    assert env.envs[0].unwrapped.violations > 0


# ------------------------------------------------------------------------------------------------ errors
def test_rejects_a_non_discrete_action_space() -> None:
    # QRDQN's check of supported_action_spaces
    with pytest.raises(AssertionError, match="only supports .*Discrete"):
        MaskableQRDQN("MlpPolicy", "Pendulum-v1", constraint=Unconstrained(1))


def test_rejects_a_constraint_with_another_number_of_actions() -> None:
    with pytest.raises(ValueError, match="n_actions=3"):
        MaskableQRDQN("MlpPolicy", ToyEnv(), constraint=RuleConstraint(lambda o: np.ones((len(o), 3), bool), "r", 3))


def test_rejects_an_env_without_masks_and_no_constraint() -> None:
    with pytest.raises(ValueError, match="needs action masks"):
        MaskableQRDQN("MlpPolicy", "CartPole-v1")


@pytest.mark.parametrize("bad_mask", [np.ones(3, bool), np.ones((2, N_ACTIONS), bool), np.ones((1, 5), bool)])
def test_predict_rejects_a_mask_of_the_wrong_shape(bad_mask: np.ndarray) -> None:
    model = make_model("env")
    with pytest.raises(ValueError, match="does not match"):
        model.predict(np.zeros(2, np.float32), action_masks=bad_mask)


def test_predict_rejects_a_mask_that_allows_nothing() -> None:
    with pytest.raises(ValueError, match="allows no action"):
        make_model("env").predict(np.zeros((1, 2), np.float32), action_masks=np.zeros((1, N_ACTIONS), bool))


def test_learn_rejects_env_masks_of_the_wrong_shape() -> None:
    env = ActionMasker(ToyEnv(), lambda env: np.ones(N_ACTIONS + 1, dtype=bool))
    with pytest.raises(ValueError, match="does not match"):
        MaskableQRDQN("MlpPolicy", env, **SMALL).learn(10)


def test_env_masks_need_a_maskable_replay_buffer_and_one_step_returns() -> None:
    with pytest.raises(TypeError, match="MaskableReplayBuffer"):
        MaskableQRDQN("MlpPolicy", MaskedToyEnv(), replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="n_steps=3"):
        MaskableQRDQN("MlpPolicy", MaskedToyEnv(), n_steps=3)
    # with a constraint, n-step returns work (the mask is computed from the n-th next observation)
    model = MaskableQRDQN("MlpPolicy", ToyEnv(), constraint=toy_constraint(), n_steps=3, learning_starts=50, **SMALL)
    model.learn(200)
    assert model._n_updates > 0 and toy_envs(model)[0].violations == 0


def test_replay_buffer_add_needs_the_next_masks() -> None:
    buffer = MaskableReplayBuffer(10, ToyEnv.observation_space, ToyEnv.action_space)
    obs = np.zeros((1, 2), np.float32)
    with pytest.raises(ValueError, match="next_action_masks"):
        buffer.add(obs, obs, np.array([0]), np.array([0.0]), np.array([0.0]), [{}])


# ----------------------------------------------------------------------------- defects a peer's suite found
class DiscreteStateEnv(gym.Env):
    """Discrete observations (a state index in 0..4); actions: 4, of which the constraint allows some."""

    observation_space = spaces.Discrete(5)
    action_space = spaces.Discrete(N_ACTIONS)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = 0
        return self.state, {}

    def step(self, action):
        self.state = (self.state + 1) % 5
        return self.state, float(action == self.state % N_ACTIONS), self.state == 0, False, {}


def state_rule(obs: np.ndarray) -> np.ndarray:
    """Discrete state ``s`` (one column) allows action ``s mod 4`` only."""
    masks = np.zeros((len(obs), N_ACTIONS), dtype=bool)
    masks[np.arange(len(obs)), obs[:, 0].astype(int) % N_ACTIONS] = True
    return masks


def test_a_constraint_on_discrete_observations_masks_a_batch_of_observations() -> None:
    constraint = RuleConstraint(state_rule, "state", N_ACTIONS)
    constraint.obs_dim = 1  # a Discrete state reaches the constraint as one value: declaring so is accepted
    model = MaskableQRDQN("MlpPolicy", DiscreteStateEnv(), constraint=constraint, learning_starts=20, **SMALL)
    model.learn(60)
    states = np.arange(10) % 5
    actions, _ = model.predict(states, deterministic=True)
    np.testing.assert_array_equal(actions, states % N_ACTIONS)  # the only allowed action of each state


class ImageEnv(ToyEnv):
    observation_space = spaces.Box(0, 255, (36, 36, 3), np.uint8)


def test_a_constraint_on_image_observations_is_refused_at_construction() -> None:
    with pytest.raises(ValueError, match="1-D Box or Discrete observation space"):
        MaskableQRDQN("CnnPolicy", ImageEnv(), constraint=toy_constraint(), **SMALL)


class DictEnv(ToyEnv):
    observation_space = spaces.Dict({"x": spaces.Box(0.0, 1.0, (2,), np.float32)})


@pytest.mark.parametrize("source", ["env", "constraint"])
def test_dict_observations_are_refused_at_construction_with_a_clear_message(source) -> None:
    constraint = toy_constraint() if source == "constraint" else None
    with pytest.raises(ValueError, match="does not support Dict observation spaces.*FlattenObservation"):
        MaskableQRDQN("MlpPolicy", DictEnv(), constraint=constraint, **SMALL)


def test_the_masked_replay_buffer_extends_like_sb3s_replay_buffer() -> None:
    space = spaces.Box(0.0, 1.0, (2,), np.float32)
    buffer = MaskableReplayBuffer(100, space, spaces.Discrete(N_ACTIONS), device="cpu", n_envs=2)
    n = 5
    obs = np.random.default_rng(0).random((n, 2, 2)).astype(np.float32)
    args = (obs, obs[::-1], np.zeros((n, 2, 1)), np.ones((n, 2)), np.zeros((n, 2)), [[{}, {}]] * n)
    masks = np.zeros((n, 2, N_ACTIONS), dtype=bool)
    masks[..., 1] = True
    buffer.extend(*args, next_action_masks=masks)
    assert buffer.size() == n
    np.testing.assert_array_equal(buffer.next_action_masks[:n], masks)
    with pytest.warns(UserWarning, match="no next_action_masks"):
        buffer.extend(*args)  # SB3's own signature: every action allowed in the next states
    assert buffer.size() == 2 * n
    assert buffer.next_action_masks[n : 2 * n].all()
