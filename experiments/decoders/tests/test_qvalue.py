"""The Q-value intent decoder (:mod:`experiments.decoders.qvalue`): the decoder API on batches, Bayesian inference
with a Boltzmann-rational human, saving, input checks and its use in a copilot."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from experiments.decoders.qvalue import QValueIntentDecoder
from sb3_hrlpc import MaskableQRDQN
from sb3_hrlpc.constraints import RuleConstraint, register_rule
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.shared_control.intent import IntentDataset, IntentDecoder, collect_pilot_rollouts
from sb3_hrlpc.shared_control.policy import MemberView, SharedControlPolicy


class TowardTargetPilot:
    """Tiny stand-in pilot: leans toward the target (obs[8]) and fires the main engine when falling fast."""

    def __init__(self, name: str = "toward_target", threshold: float = 0.05) -> None:
        self.name = name
        self.threshold = threshold

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        return int(self.intended_action(np.asarray(obs)[None])[0])

    def intended_action(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        wanted_angle = -np.clip(0.5 * (obs[:, 8] - obs[:, 0]), -0.25, 0.25)  # lean right to go right
        turn = wanted_angle - obs[:, 4] - obs[:, 5]
        return np.select([obs[:, 3] < -0.3, turn > self.threshold, turn < -self.threshold], [2, 1, 3], default=0)


@pytest.fixture(scope="module")
def rollouts() -> IntentDataset:
    pilots = [TowardTargetPilot("a"), TowardTargetPilot("b", threshold=0.15)]
    return collect_pilot_rollouts(pilots, n_episodes=40, seed=0, max_steps=120)


#: How far each action moves the lander in the synthetic world of :func:`target_q`: 0 and 2 stay, 1 left, 3 right.
STEER = np.array([0.0, -0.15, 0.0, 0.15])


def target_q(obs: np.ndarray) -> np.ndarray:
    """A synthetic target-conditioned Q-function whose best action is known: get closer to the target.

    ``Q(s, a; g) = -|x + STEER[a] - g| - 0.05 [a = main engine]`` for full observations ``(N, 9)``.
    """
    obs = np.asarray(obs, dtype=np.float64)
    q = -np.abs(obs[:, :1] + STEER[None, :] - obs[:, 8:9])
    q[:, 2] -= 0.05
    return q


def boltzmann_sequence(target: float, steps: int, rng: np.random.Generator, temperature: float) -> np.ndarray:
    """Random states with actions drawn from ``softmax(range-normalised target_q / T)`` for ``target``."""
    states = np.zeros((steps, 8))
    states[:, 0] = rng.uniform(-0.8, 0.8, steps)
    states[:, 1] = rng.uniform(0.0, 1.4, steps)
    q = target_q(np.column_stack([states, np.full(steps, target)]))
    q = (q - q.min(axis=1, keepdims=True)) / (q.max(axis=1, keepdims=True) - q.min(axis=1, keepdims=True))
    p = np.exp(q / temperature)
    p /= p.sum(axis=1, keepdims=True)
    actions = np.array([rng.choice(4, p=row) for row in p])
    return np.column_stack([states, np.eye(4)[actions]]).astype(np.float32)


def make_decoder() -> QValueIntentDecoder:
    th.manual_seed(0)
    return QValueIntentDecoder(target_q, n_candidates=21, forgetting=0.9, repeat_probability=0.3)


def test_qvalue_decoder_episode_start_resets_that_row_only(rollouts):
    decoder = make_decoder()
    first, second = rollouts.observations[0, :30], rollouts.observations[1, :30]
    state = decoder.initial_state(2)
    for t in range(30):  # row 0 runs episode 0, row 1 runs episode 1
        _, state = decoder.step(np.stack([first[t], second[t]]), state, np.array([t == 0, t == 0]))
    # Row 0 starts episode 1 afresh while row 1 goes on: row 0 must match a fresh run of episode 1.
    fresh = decoder.initial_state(1)
    for t in range(10):
        estimate, state = decoder.step(np.stack([second[t], second[t]]), state, np.array([t == 0, False]))
        expected, fresh = decoder.step(second[t][None], fresh, np.array([t == 0]))
        np.testing.assert_allclose(estimate[0], expected[0], atol=1e-6)
    # row 1 did not restart, so it remembers its own past and differs
    carried = decoder.step(second[:1], decoder.initial_state(1), np.array([True]))[0]
    assert not np.isclose(decoder.step(second[:2], state)[0][1], carried[0])


def test_qvalue_decoder_batch_of_three_envs_equals_three_separate_runs(rollouts):
    decoder = make_decoder()
    # Three envs with staggered episode boundaries: env i starts a new episode at step 15 * (i + 1).
    horizon = 60
    streams, starts = [], []
    for i in range(3):
        cut = 15 * (i + 1)
        episode_a, episode_b = rollouts.observations[i, :cut], rollouts.observations[3 + i, : horizon - cut]
        streams.append(np.concatenate([episode_a, episode_b]))
        starts.append(np.isin(np.arange(horizon), [0, cut]))
    streams, starts = np.stack(streams), np.stack(starts)

    batch_state, batch_estimates = decoder.initial_state(3), []
    for t in range(horizon):
        estimate, batch_state = decoder.step(streams[:, t], batch_state, starts[:, t])
        batch_estimates.append(estimate)
    batch_estimates = np.stack(batch_estimates, axis=1)
    for i in range(3):
        state = None
        for t in range(horizon):
            estimate, state = decoder.step(streams[i, t][None], state, starts[i, t : t + 1])
            np.testing.assert_allclose(batch_estimates[i, t], estimate[0], atol=1e-5)


def test_qvalue_decoder_estimates_lie_in_the_target_range(rollouts):
    estimates = make_decoder().decode_episodes(rollouts.observations, rollouts.lengths)
    valid = estimates[rollouts.mask]
    assert np.all((valid >= -0.5) & (valid <= 0.5))
    assert np.all(np.isnan(estimates[~rollouts.mask]))


def test_qvalue_decoder_wrong_observation_shapes_raise_clear_errors():
    decoder = make_decoder()
    with pytest.raises(ValueError, match=r"shape \(B, 12\).*got shape \(2, 9\).*not the 9-float"):
        decoder.step(np.zeros((2, 9)), None)
    with pytest.raises(ValueError, match=r"shape \(B, 12\).*got shape \(12,\).*obs\[None\]"):
        decoder.step(np.zeros(12), None)
    obs = np.zeros((2, 12), dtype=np.float32)
    obs[:, 8] = 1
    with pytest.raises(ValueError, match=r"episode_start must have shape \(2,\)"):
        decoder.step(obs, None, np.array([True, False, True]))
    with pytest.raises(ValueError, match=r"initial_state\(n_envs\)"):
        decoder.step(obs, decoder.initial_state(3))
    decoder.step(obs, decoder.initial_state(2))  # the right shapes work


@pytest.mark.parametrize("target", [-0.42, -0.1, 0.07, 0.33])
def test_qvalue_decoder_finds_the_target_of_a_boltzmann_rational_human(target):
    rng = np.random.default_rng(int(1000 * (target + 1)))
    decoder = QValueIntentDecoder(target_q, temperature=0.2)
    sequence = boltzmann_sequence(target, 150, rng, temperature=0.2)
    state = decoder.initial_state(1)
    for t, obs in enumerate(sequence):
        estimate, state = decoder.step(obs[None], state, np.array([t == 0]))
    posterior = decoder.posterior(state)
    np.testing.assert_allclose(posterior.sum(axis=1), 1.0)
    assert abs(estimate[0] - target) < 0.05
    assert abs(decoder.candidates[posterior[0].argmax()] - target) <= 0.05


def test_qvalue_likelihood_is_the_documented_boltzmann_model_on_range_normalised_q():
    decoder = QValueIntentDecoder(lambda o: np.tile([0.0, 1.0, 2.0, 4.0], (len(o), 1)), temperature=0.5, epsilon=0.2)
    obs = np.zeros((1, 12), dtype=np.float32)
    obs[0, 8 + 1] = 1.0  # the human fires the left engine
    q = np.array([0.0, 0.25, 0.5, 1.0])  # range-normalised
    boltzmann = np.exp(q / 0.5) / np.exp(q / 0.5).sum()
    expected = 0.8 * boltzmann + 0.2 / 4
    np.testing.assert_allclose(decoder.action_probabilities(obs)[0, 0], expected)
    np.testing.assert_allclose(decoder.likelihood(obs)[0], expected[1])
    lagged = QValueIntentDecoder(decoder.q_function, temperature=0.5, epsilon=0.2, repeat_probability=0.4)
    np.testing.assert_allclose(lagged.likelihood(obs, np.array([1]))[0], 0.4 + 0.6 * expected[1])
    np.testing.assert_allclose(lagged.likelihood(obs, np.array([3]))[0], 0.6 * expected[1])
    np.testing.assert_allclose(lagged.likelihood(obs, np.array([-1]))[0], expected[1])  # first step: no repeat


def test_qvalue_decoder_is_invariant_to_the_scale_of_q_and_learns_nothing_from_flat_q():
    rng = np.random.default_rng(3)
    sequence = boltzmann_sequence(0.2, 60, rng, temperature=0.1)[None]
    plain = QValueIntentDecoder(target_q).decode_episodes(sequence)
    scaled = QValueIntentDecoder(lambda o: 250.0 * target_q(o) - 30.0).decode_episodes(sequence)
    np.testing.assert_allclose(scaled, plain, atol=1e-9)
    flat = QValueIntentDecoder(lambda o: np.full((len(o), 4), 5.0)).decode_episodes(sequence)
    np.testing.assert_allclose(flat, 0.0, atol=1e-12)  # every action equally good: the prior mean stays


def test_qvalue_forgetting_lets_the_posterior_follow_a_changed_target():
    rng = np.random.default_rng(4)
    sequence = np.concatenate([boltzmann_sequence(-0.35, 80, rng, 0.2), boltzmann_sequence(0.35, 80, rng, 0.2)])
    exact = QValueIntentDecoder(target_q, temperature=0.2).decode_episodes(sequence[None])[0]
    forgetful = QValueIntentDecoder(target_q, temperature=0.2, forgetting=0.9).decode_episodes(sequence[None])[0]
    assert abs(forgetful[-1] - 0.35) < 0.1
    assert abs(forgetful[-1] - 0.35) < abs(exact[-1] - 0.35)


def test_qvalue_decoder_saves_its_config_but_not_its_q_function(tmp_path):
    decoder = QValueIntentDecoder(target_q, temperature=0.3, n_candidates=11, epsilon=0.1, member="loose")
    sequence = boltzmann_sequence(0.1, 40, np.random.default_rng(5), 0.3)[None]
    expected = decoder.decode_episodes(sequence)
    path = tmp_path / "qvalue.decoder.zip"
    decoder.save(path)
    copies = [IntentDecoder.load(path), IntentDecoder.from_dict(decoder.to_dict()), pickle.loads(pickle.dumps(decoder))]
    for copy in copies:
        assert type(copy) is QValueIntentDecoder and copy.q_function is None and copy.member == "loose"
        assert repr(copy) == repr(decoder)
        with pytest.raises(RuntimeError, match="attach"):
            copy.decode_episodes(sequence)
        np.testing.assert_array_equal(copy.attach(target_q).decode_episodes(sequence), expected)
    assert decoder.q_function is target_q  # pickling the decoder left the original alone


def test_qvalue_decoder_attaches_to_the_q_values_of_a_trained_hrlpc_member():
    from sb3_hrlpc import HRLPC
    from sb3_hrlpc.constraints import RuleConstraint, Unconstrained
    from sb3_hrlpc.envs import LunarLanderTarget

    no_main = RuleConstraint(lambda o: np.tile([True, True, False, True], (len(o), 1)), "no_main")
    model = HRLPC(
        "MlpPolicy", LunarLanderTarget(), [no_main, Unconstrained(4)], policy_kwargs={"net_arch": [8]}, seed=0
    )
    decoder = QValueIntentDecoder.from_model(model, member="unconstrained", n_candidates=5)
    full = np.zeros((5, 9), dtype=np.float32)
    full[:, 8] = decoder.candidates
    np.testing.assert_array_equal(decoder.q_function(full), model.q_values(full, member="unconstrained"))
    obs = np.zeros((2, 12), dtype=np.float32)
    obs[:, 8] = 1.0
    estimate, _ = decoder.step(obs, None)
    assert estimate.shape == (2,) and np.all(np.abs(estimate) <= 0.5)
    copy = pickle.loads(pickle.dumps(decoder)).attach_model(model)  # the saved member is used again
    np.testing.assert_array_equal(copy.step(obs, None)[0], estimate)


def test_qvalue_decoder_rejects_bad_parameters_and_bad_q_functions():
    for kwargs, message in (
        ({"temperature": 0.0}, "temperature"),
        ({"n_candidates": 1}, "n_candidates"),
        ({"epsilon": 1.0}, "epsilon"),
        ({"forgetting": 1.5}, "forgetting"),
        ({"repeat_probability": -0.1}, "repeat_probability"),
    ):
        with pytest.raises(ValueError, match=message):
            QValueIntentDecoder(target_q, **kwargs)
    with pytest.raises(TypeError, match="callable"):
        QValueIntentDecoder(q_function=3)
    with pytest.raises(TypeError, match="q_values"):
        QValueIntentDecoder().attach_model(object())
    obs = np.zeros((2, 12), dtype=np.float32)
    obs[:, 8] = 1.0
    with pytest.raises(ValueError, match=r"returned shape \(42, 3\)"):
        QValueIntentDecoder(lambda o: np.zeros((len(o), 3)), n_candidates=21).step(obs, None)
    with pytest.raises(ValueError, match="NaN or infinite"):
        QValueIntentDecoder(lambda o: np.full((len(o), 4), np.nan)).step(obs, None)
    with pytest.raises(ValueError, match="one-hot of the pilot's action"):
        QValueIntentDecoder(target_q).step(np.zeros((1, 12)), None)


def test_loading_finds_the_qvalue_decoder_by_its_registered_name():
    decoder = QValueIntentDecoder()
    data = decoder.to_dict()
    assert (
        data["class"] == "QValueIntentDecoder" and IntentDecoder._registry["QValueIntentDecoder"] is QValueIntentDecoder
    )
    assert type(IntentDecoder.from_dict(data)) is QValueIntentDecoder
    with pytest.raises(ValueError, match="Unknown intent decoder class"):
        IntentDecoder.from_dict({**data, "class": "NoSuchDecoder"})


def no_main_engine(observations):
    return np.tile([True, True, False, True], (len(observations), 1))


register_rule("qvalue_test_no_main_engine", no_main_engine)


class TowardTargetShared:
    def __init__(self, name="toward"):
        self.name = name

    def reset(self, seed=None):
        pass

    def act(self, obs):
        if obs[3] < -0.3:
            return 2
        return 3 if obs[0] < obs[8] else 1  # action 3 pushes right, 1 pushes left


def test_a_qvalue_decoder_on_the_models_own_q_values_runs_the_policy():
    model = MaskableQRDQN(
        "MlpPolicy",
        LunarLanderTarget(),
        constraint=RuleConstraint(no_main_engine, "no_main_engine"),
        policy_kwargs={"net_arch": [16], "n_quantiles": 5},
        learning_starts=0,
        seed=0,
    )
    env = make_vec_env(lambda: SharedAutonomyEnv(LunarLanderTarget(), TowardTargetShared()), n_envs=2, seed=3)
    decoder = QValueIntentDecoder(MemberView(model, None).q_values, n_candidates=11)
    policy = SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=decoder)
    returns, lengths = evaluate_policy(policy, env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(returns) == 2 and all(length > 0 for length in lengths)
    assert np.all(np.abs(policy.last_info["target_estimate"]) <= 0.5)
