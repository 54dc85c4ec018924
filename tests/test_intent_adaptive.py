"""The adaptive intent decoder: the default decoder until a pilot has landed, then a model learned from the landings."""

from __future__ import annotations

import numpy as np
import pytest
from test_intent_calibrated import BangBangPilot  # tests/test_intent_calibrated.py

from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.shared_control import evaluate_shared_control
from sb3_hrlpc.shared_control.intent import (
    AdaptiveIntentDecoder,
    CalibratedIntentDecoder,
    IntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    target_errors,
)
from sb3_hrlpc.shared_control.intent.adaptive import landings_dataset


@pytest.fixture(scope="module")
def flights():
    """Solo flights of a pilot of a design outside the default's population, and test flights of it."""
    pilot = BangBangPilot()
    return (
        collect_pilot_rollouts([pilot], n_episodes=12, seed=0, max_steps=150),
        collect_pilot_rollouts([pilot], n_episodes=12, seed=50_000, max_steps=150),
    )


def fly(decoder: AdaptiveIntentDecoder, dataset, episode: int, n_envs: int = 1, env: int = 0):
    """Feed one recorded episode to environment ``env`` of ``n_envs`` (the others fed the same rows); the state."""
    state = None
    for t in range(int(dataset.lengths[episode])):
        obs = np.repeat(dataset.observations[episode, t][None], n_envs, axis=0)
        _, state = decoder.step(obs, state, np.full(n_envs, t == 0))
    return state


def land(decoder: AdaptiveIntentDecoder, dataset, episodes, outcome: str = "landed", n_envs: int = 1, env: int = 0):
    """Fly ``episodes`` and report each as ending with ``outcome`` at its true target."""
    for i in episodes:
        state = fly(decoder, dataset, i, n_envs, env)
        decoder.observe_outcome(state, env, outcome, float(dataset.targets[i]))


def late_error(decoder: IntentDecoder, test, start: int = 40) -> float:
    return float(np.nanmean(target_errors(decoder, test)[:, start:]))


def test_before_a_landing_it_is_the_default_decoder_exactly(flights):
    _, test = flights
    adaptive = AdaptiveIntentDecoder()
    assert np.allclose(
        adaptive.decode_episodes(test.observations, test.lengths),
        default_intent_decoder().decode_episodes(test.observations, test.lengths),
        equal_nan=True,
    )


def test_crashes_timeouts_and_landings_beside_the_pad_teach_nothing(flights):
    train, _ = flights
    decoder = AdaptiveIntentDecoder(min_landings=2)
    for outcome in ("crashed", "timeout", "landed_off_target", "out_of_bounds"):
        land(decoder, train, range(3), outcome=outcome)
    assert decoder.pilots[0].n_landings == 0 and decoder.pilots[0].decoder is None


def test_landings_are_kept_with_the_landing_x_and_the_steps_the_decoder_saw(flights):
    train, _ = flights
    decoder = AdaptiveIntentDecoder(min_landings=5, max_steps=60)
    state = fly(decoder, train, 3)
    decoder.observe_outcome(state, 0, "landed", 0.123)
    ((observations, label),) = decoder.pilots[0].landings
    assert label == 0.123
    assert np.array_equal(observations, train.observations[3, :60])


def test_it_fits_after_min_landings_and_refits_every_refit_every_keeping_the_latest(flights):
    train, _ = flights
    decoder = AdaptiveIntentDecoder(min_landings=3, refit_every=2, max_landings=4, epochs=2)
    land(decoder, train, range(2))
    assert decoder.pilots[0].decoder is None
    with pytest.raises(ValueError, match="needs 3 landings on the pad \\(it has 2\\)"):
        decoder.calibrated_decoder(0)
    land(decoder, train, [2])
    first = decoder.calibrated_decoder(0)
    assert isinstance(first, CalibratedIntentDecoder) and decoder.pilots[0].fitted_on == 3
    land(decoder, train, [3])
    assert decoder.calibrated_decoder(0) is first  # one landing since the fit: not due
    land(decoder, train, [4])
    assert decoder.calibrated_decoder(0) is not first and decoder.pilots[0].fitted_on == 5
    assert [label for _, label in decoder.pilots[0].landings] == pytest.approx(train.targets[1:5])


def test_the_learned_model_decodes_a_pilot_of_another_design_and_takes_over_the_posterior(flights):
    train, test = flights
    decoder = AdaptiveIntentDecoder(min_landings=12, remember_kinds=False)
    land(decoder, train, range(12))
    learned = decoder.calibrated_decoder(0)
    assert late_error(learned, test) < 0.6 * late_error(PriorMeanDecoder(), test)
    # stepping the adaptive decoder is stepping its learned decoder (the default's models joined, 0.5 each side)
    length, state, ours = int(test.lengths[0]), None, []
    for t in range(length):
        estimate, state = decoder.step(test.observations[0, t][None], state, np.array([t == 0]))
        ours.append(estimate[0])
    assert np.allclose(ours, learned.decode_episodes(test.observations[:1, :length])[0])
    assert decoder.learned_share(state)[0] > 0.95


def test_each_environment_learns_its_own_pilot_and_forget_pilots_starts_afresh(flights):
    train, test = flights
    decoder = AdaptiveIntentDecoder(min_landings=2, epochs=2)
    land(decoder, train, range(2), n_envs=2, env=1)
    assert decoder.pilots[0].decoder is None and decoder.pilots[1].decoder is not None
    state = decoder.initial_state(2)
    assert np.isneginf(state[0][0, -1]).all()  # env 0: the population alone
    assert np.exp(state[0][1, :-1]).sum() == pytest.approx(0.5)  # env 1: population_weight to the population
    decoder.forget_pilots(2)
    assert all(p.decoder is None for p in decoder.pilots)
    land(decoder, train, range(2), n_envs=2, env=0)
    fly(decoder, test, 0, n_envs=3)  # another number of environments: other pilots
    assert len(decoder.pilots) == 3 and all(p.decoder is None for p in decoder.pilots)


def test_it_remembers_which_of_the_defaults_models_the_pilot_flies_like(flights):
    from sb3_hrlpc.pilots import pilot_population

    expert = collect_pilot_rollouts([pilot_population()[0]], n_episodes=3, seed=0, max_steps=150)
    decoder, forgetful = (
        AdaptiveIntentDecoder(min_landings=50),
        AdaptiveIntentDecoder(min_landings=50, remember_kinds=False),
    )
    for d in (decoder, forgetful):
        land(d, expert, range(3))
    kinds = np.exp(decoder.initial_state(1)[0][0, :-1]).sum(axis=1)  # (M,) the next episode's prior over the models
    assert kinds.sum() == pytest.approx(1.0) and kinds.max() > 0.15  # the uniform prior is 0.1 each
    assert np.allclose(np.exp(forgetful.initial_state(1)[0][0, :-1]).sum(axis=1), 0.1)


def test_landings_dataset_pads_the_kept_episodes_and_labels_them():
    a, b = np.zeros((3, 12), np.float32), np.ones((5, 12), np.float32)
    dataset = landings_dataset([(a, 0.1), (b, -0.2)])
    assert dataset.observations.shape == (2, 5, 12) and dataset.lengths.tolist() == [3, 5]
    assert dataset.targets.tolist() == [0.1, -0.2]


def test_a_copilot_with_it_learns_from_outcomes_and_it_saves_its_settings(tmp_path):
    decoder = AdaptiveIntentDecoder(min_landings=4, refit_every=3, lags=(3,), population_weight=0.3)
    policy = SharedControlPolicy.pretrained(intent=decoder, trust=None)
    assert policy.learns_from_outcomes
    decoder.save(tmp_path / "adaptive.decoder.zip")
    loaded = IntentDecoder.load(tmp_path / "adaptive.decoder.zip")
    assert isinstance(loaded, AdaptiveIntentDecoder) and loaded._config() == decoder._config()


class SharesSeen(AdaptiveIntentDecoder):
    """An adaptive decoder that also notes the human share each outcome came with."""

    def observe_outcome(self, state, env, outcome, landing_x, human_share=float("nan")):
        self.shares = [*getattr(self, "shares", []), human_share]
        super().observe_outcome(state, env, outcome, landing_x, human_share)


@pytest.mark.slow
def test_flying_with_the_shipped_copilot_every_landing_on_the_pad_is_kept_with_the_steps_it_flew():
    from sb3_hrlpc.pilots import HeuristicPilot

    policy = SharedControlPolicy.pretrained(intent=SharesSeen(min_landings=3, epochs=2), trust=None)
    results = evaluate_shared_control(policy, [HeuristicPilot()], n_episodes=5, seed=0, modes=("shared",))
    episodes = results.episodes_frame()
    landed = episodes[episodes["outcome"] == "landed"]
    memory = policy.intent.pilots[0]
    assert len(landed) >= 3 and memory.n_landings == len(landed)
    # every step the copilot decided is kept (each is one observation the decoder stepped on)
    assert [len(observations) for observations, _ in memory.landings] == landed["steps"].tolist()
    assert isinstance(policy.intent.calibrated_decoder(0), CalibratedIntentDecoder)
    # the copilot tells the decoder each episode's fidelity, the share of steps that executed the human's action
    assert policy.intent.shares == pytest.approx((episodes["pilot_action_steps"] / episodes["steps"]).tolist())


def test_a_landing_the_copilot_flew_is_not_kept_below_min_human_share(flights):
    train, _ = flights
    decoder = AdaptiveIntentDecoder(min_human_share=0.5)
    for share in (0.3, 0.6, float("nan")):  # NaN: not known, kept
        decoder.observe_outcome(fly(decoder, train, 0), 0, "landed", 0.1, human_share=share)
    assert decoder.pilots[0].n_landings == 2
    with pytest.raises(ValueError, match="min_human_share must be in \\[0, 1\\]"):
        AdaptiveIntentDecoder(min_human_share=1.5)


def test_bad_settings_raise_clear_errors():
    with pytest.raises(ValueError, match="min_landings must be a whole number >= 1"):
        AdaptiveIntentDecoder(min_landings=0)
    with pytest.raises(ValueError, match="max_landings must be a whole number >= min_landings"):
        AdaptiveIntentDecoder(min_landings=10, max_landings=5)
    with pytest.raises(ValueError, match="population_weight"):
        AdaptiveIntentDecoder(population_weight=1.0)
    with pytest.raises(ValueError, match="lags"):
        AdaptiveIntentDecoder(lags=(0,))
    decoder = AdaptiveIntentDecoder()
    with pytest.raises(IndexError, match="env 3 is outside the 1 environments"):
        decoder.observe_outcome(decoder.initial_state(1), 3, "landed", 0.0)
