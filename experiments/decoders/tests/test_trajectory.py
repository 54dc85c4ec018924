"""The trajectory intent decoder (:mod:`experiments.decoders.trajectory`): evidence accumulation, features,
resets, fusion, training, saving, registry."""

from __future__ import annotations

import io

import numpy as np
import pytest

from experiments.decoders.trajectory import TrajectoryIntentDecoder, train_trajectory_decoder, trajectory_features
from sb3_hrlpc import MaskableQRDQN, SharedControlPolicy
from sb3_hrlpc.constraints import Unconstrained
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    IntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    target_errors,
)


class GoalDirectedPilot:
    """A goal-directed stand-in pilot: leans toward the target (obs[8]) and brakes a fast fall."""

    def __init__(self, name: str = "goal_directed", gain: float = 0.5) -> None:
        self.name = name
        self.gain = gain

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        wanted_speed = np.clip(self.gain * (obs[8] - obs[0]), -0.3, 0.3)
        wanted_angle = np.clip(1.5 * (obs[2] - wanted_speed), -0.3, 0.3)
        turn = 0.6 * (wanted_angle - obs[4]) - obs[5]
        if obs[3] < -0.3:
            return 2
        return 1 if turn > 0.05 else 3 if turn < -0.05 else 0


def shared_observations(n: int = 32, horizon: int = 30, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, horizon, 12)).astype(np.float32)
    obs[..., 6:8] = rng.uniform(size=(n, horizon, 2)) > 0.8
    obs[..., 8:] = np.eye(4, dtype=np.float32)[rng.integers(0, 4, (n, horizon))]
    return obs


@pytest.fixture(scope="module")
def trained() -> tuple[TrajectoryIntentDecoder, object]:
    pilots = [GoalDirectedPilot("a", 0.5), GoalDirectedPilot("b", 1.0)]
    train = collect_pilot_rollouts(pilots, n_episodes=40, seed=0, max_steps=150)
    test = collect_pilot_rollouts(pilots, n_episodes=16, seed=10_000, max_steps=150)
    decoder, history = train_trajectory_decoder(dataset=train, epochs=15, hidden_size=32, evidence_weight=0.1, seed=0)
    assert history.loss[-1] < history.loss[0]
    return decoder, test


def test_the_posterior_concentrates_on_the_target_of_goal_directed_flights(trained):
    decoder, test = trained
    errors = target_errors(decoder, test)
    prior = target_errors(PriorMeanDecoder(), test)
    late = slice(100, 150)
    assert np.nanmean(errors[:, late]) < 0.75 * np.nanmean(prior[:, late])  # measured: 0.18 vs 0.31
    # the mass near the true target grows over the episode
    n = len(test)
    state = decoder.initial_state(n)
    near_start = near_end = None
    for t in range(150):
        obs = test.observations[np.arange(n), np.minimum(t, test.lengths - 1)]
        _, state = decoder.step(obs, state, np.full(n, t == 0))
        near = (decoder.posterior(state) * (np.abs(decoder.candidates[None] - test.targets[:, None]) < 0.1)).sum(1)
        if t == 5:
            near_start = near.mean()
    near_end = near.mean()
    assert near_end > near_start + 0.12  # measured: 0.17 -> 0.38


def test_evidence_accumulates_into_a_posterior_peaked_on_the_evidence(monkeypatch):
    decoder = TrajectoryIntentDecoder(n_candidates=21, hidden_size=4, evidence_weight=0.1)
    peak = np.log(np.exp(-0.5 * ((decoder.candidates - 0.3) / 0.1) ** 2) + 1e-3)
    monkeypatch.setattr(decoder, "log_likelihoods", lambda features: np.tile(peak, (len(features), 1)))
    obs = shared_observations(3, 60)
    estimates = decoder.decode_episodes(obs)
    assert abs(estimates[:, 0]).max() < 0.3  # one step of weight 0.1: still broad
    np.testing.assert_allclose(estimates[:, -1], 0.3, atol=0.02)
    assert np.all(np.abs(estimates[:, -1] - 0.3) <= np.abs(estimates[:, 0] - 0.3))


def test_step_features_match_the_batched_features_and_rows_reset_alone():
    decoder = TrajectoryIntentDecoder(hidden_size=8)
    obs = shared_observations(4, 40)
    lengths = np.array([40, 12, 30, 1])
    estimates = decoder.decode_episodes(obs, lengths)
    log_q = decoder.log_likelihoods(trajectory_features(obs))
    evidence = np.cumsum(decoder.evidence_weight * log_q, axis=1)
    post = np.exp(evidence - evidence.max(-1, keepdims=True))
    expected = (post / post.sum(-1, keepdims=True)) @ decoder.candidates
    valid = np.arange(40)[None] < lengths[:, None]
    np.testing.assert_allclose(estimates[valid], expected[valid], atol=1e-9)
    # a row that starts a new episode forgets its history; the others keep theirs
    state = decoder.initial_state(2)
    for t in range(20):
        _, state = decoder.step(obs[:2, t], state)
    estimate, _ = decoder.step(obs[2:4, 0][[0, 1]], state, np.array([True, False]))
    fresh, _ = decoder.step(obs[2:3, 0], None)
    assert estimate[0] == pytest.approx(fresh[0])
    assert estimate[1] != pytest.approx(fresh[0])


def test_fusion_multiplies_the_state_evidence_with_the_action_posterior():
    state_only = TrajectoryIntentDecoder(hidden_size=8, evidence_weight=0.1)
    bayes = BayesianIntentDecoder(epsilon=0.3)
    fused = state_only.with_action_decoder(bayes, action_weight=0.5)
    obs = shared_observations(5, 10)
    s_state = s_fused = s_bayes = None
    for t in range(10):
        _, s_state = state_only.step(obs[:, t], s_state)
        _, s_bayes = bayes.step(obs[:, t], s_bayes)
        estimate, s_fused = fused.step(obs[:, t], s_fused)
    product = state_only.posterior(s_state) * bayes.posterior(s_bayes) ** 0.5
    product /= product.sum(1, keepdims=True)
    np.testing.assert_allclose(fused.posterior(s_fused), product, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(estimate, product @ fused.candidates, atol=1e-9)
    with pytest.raises(ValueError, match="same candidate grid"):
        TrajectoryIntentDecoder(n_candidates=21, action_decoder=BayesianIntentDecoder(n_candidates=41))
    with pytest.raises(TypeError, match="posterior"):
        TrajectoryIntentDecoder(action_decoder=PriorMeanDecoder())
    with pytest.raises(ValueError, match="evidence_weight"):
        TrajectoryIntentDecoder(evidence_weight=0.0)


@pytest.mark.parametrize("fuse", [False, True])
def test_save_load_round_trip_and_registry(trained, fuse):
    decoder, test = trained
    if fuse:
        decoder = decoder.with_action_decoder(default_intent_decoder())
    buffer = io.BytesIO()
    decoder.save(buffer)
    buffer.seek(0)
    loaded = IntentDecoder.load(buffer)
    assert type(loaded) is TrajectoryIntentDecoder
    assert IntentDecoder._registry["TrajectoryIntentDecoder"] is TrajectoryIntentDecoder
    assert (loaded.action_decoder is None) is (not fuse)
    subset = test.subset(np.arange(4))
    np.testing.assert_array_equal(
        loaded.decode_episodes(subset.observations, subset.lengths),
        decoder.decode_episodes(subset.observations, subset.lengths),
    )
    again = IntentDecoder.from_dict(loaded.to_dict())
    assert repr(again) == repr(decoder)


def test_a_copilot_with_the_fused_decoder_saves_without_pickle_and_acts_the_same(tmp_path, trained):
    decoder = trained[0].with_action_decoder(default_intent_decoder())
    env = LunarLanderTarget()
    model = MaskableQRDQN("MlpPolicy", env, constraint=Unconstrained(), policy_kwargs={"net_arch": [16]})
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.3, intent=decoder)
    loaded = SharedControlPolicy.load(copilot.save(tmp_path / "copilot.zip"))
    assert isinstance(loaded.intent, TrajectoryIntentDecoder)
    obs = trained[1].observations[:3, :30]
    state_a = state_b = None
    for t in range(obs.shape[1]):
        a, state_a = copilot.predict(obs[:, t], state=state_a, episode_start=np.full(3, t == 0))
        b, state_b = loaded.predict(obs[:, t], state=state_b, episode_start=np.full(3, t == 0))
        assert a.tolist() == b.tolist()
