"""Gain variants of the expert, a prior over a Bayesian decoder's models, and the gain-tolerant decoder."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_hrlpc.pilots import HeuristicPilot, gain_variants, pilot_population
from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    IntentDecoder,
    collect_pilot_rollouts,
    default_intent_decoder,
    gain_tolerant_intent_decoder,
    target_errors,
)

#: A tuning of the expert's law that none of the default's 10 models has (close to Gymnasium's own heuristic).
RETUNED = dict(velocity_gain=1.0, max_tilt=0.4, angle_gain=0.45, hover_gain=0.55, sink_gain=0.5)


@pytest.fixture(scope="module")
def retuned_flights():
    return collect_pilot_rollouts([HeuristicPilot("retuned", **RETUNED)], n_episodes=12, seed=7, max_steps=101)


def test_gain_variants_scale_every_gain_but_the_aim_within_the_spread():
    base = HeuristicPilot(aim_offset=0.1)
    variants = gain_variants(50, spread=0.5, seed=3, base=base)
    assert [v.name for v in variants[:2]] == ["gain_variant_000", "gain_variant_001"]
    for variant in variants:
        for key, value in variant.gains.items():
            if key == "aim_offset":
                assert value == 0.1
            else:
                assert np.exp(-0.5) - 1e-12 <= value / base.gains[key] <= np.exp(0.5) + 1e-12
    ratios = np.array([[v.gains[k] / base.gains[k] for k in base.gains if k != "aim_offset"] for v in variants])
    assert ratios.min() < np.exp(-0.4) and ratios.max() > np.exp(0.4)  # the spread is used, not just allowed
    again = gain_variants(50, spread=0.5, seed=3, base=base)
    assert [v.gains for v in again] == [v.gains for v in variants]
    assert gain_variants(1, 0.5, seed=4)[0].gains != gain_variants(1, 0.5, seed=3)[0].gains


@pytest.mark.parametrize("n, spread", [(0, 0.5), (3, 0.0), (3, -1.0)])
def test_gain_variants_reject_bad_arguments(n, spread):
    with pytest.raises(ValueError, match="must be"):
        gain_variants(n, spread)


def test_model_weights_are_the_prior_of_the_joint_posterior(retuned_flights):
    models = [HeuristicPilot("a"), HeuristicPilot("b", **RETUNED)]
    weighted = BayesianIntentDecoder(models, epsilon=0.3, model_weights=[3.0, 1.0])
    np.testing.assert_allclose(weighted.model_posterior(weighted.initial_state(2)), [[0.75, 0.25]] * 2)
    obs = retuned_flights.observations[0, :1]
    likelihood = weighted.likelihood(obs)[0]  # (M, G)
    _, state = weighted.step(obs, None, np.array([True]))
    expected = np.array([[0.75], [0.25]]) * likelihood
    np.testing.assert_allclose(np.exp(state[0][0]), expected / expected.sum())
    # no weights: every model equally likely, as before
    plain = BayesianIntentDecoder(models, epsilon=0.3)
    np.testing.assert_allclose(plain.model_weights, [0.5, 0.5])
    np.testing.assert_allclose(
        BayesianIntentDecoder(models, epsilon=0.3, model_weights=[1, 1]).model_weights, [0.5] * 2
    )


@pytest.mark.parametrize("weights", [[1.0], [1.0, -1.0], [0.0, 0.0], [1.0, float("nan")]])
def test_bad_model_weights_fail_with_what_is_expected(weights):
    with pytest.raises(ValueError, match="model_weights must be 2 non-negative numbers"):
        BayesianIntentDecoder([HeuristicPilot("a"), HeuristicPilot("b")], model_weights=weights)


def test_remembered_pilots_start_from_and_fall_back_to_the_model_weights(retuned_flights):
    models = [HeuristicPilot("a"), HeuristicPilot("b", **RETUNED)]
    decoder = BayesianIntentDecoder(models, model_weights=[0.9, 0.1], remember_pilots=True)
    np.testing.assert_allclose(np.exp(decoder.model_memory), [[0.9, 0.1]])
    state = None
    for t in range(int(retuned_flights.lengths[0])):
        _, state = decoder.step(retuned_flights.observations[0, t][None], state, np.array([t == 0]))
    decoder.observe_outcome(state, 0, "landed", float(retuned_flights.observations[0, -1, 0]))
    memory = np.exp(decoder.model_memory[0])
    assert memory.sum() == pytest.approx(1.0)
    assert memory[1] >= 1e-3 * 0.1 * (1 - 1e-9)  # the floor is spread by the prior weights
    decoder.forget_pilots()
    np.testing.assert_allclose(np.exp(decoder.model_memory), [[0.9, 0.1]])


def test_gain_tolerant_decoder_keeps_the_default_models_with_the_population_weight():
    decoder = gain_tolerant_intent_decoder(n_variants=20, population_weight=0.4)
    names = [m.name for m in decoder.pilot_models]
    assert names[:10] == [p.name for p in pilot_population()]
    assert names[10:] == [f"gain_variant_{i:03d}" for i in range(20)]
    assert decoder.model_weights[:10].sum() == pytest.approx(0.4)
    np.testing.assert_allclose(decoder.model_weights[10:], 0.6 / 20)
    assert decoder.epsilon == 0.5 and decoder.repeat_probability == 0.5
    assert "(30 models)" in repr(decoder)
    with pytest.raises(ValueError, match="population_weight"):
        gain_tolerant_intent_decoder(population_weight=1.0)
    with pytest.raises(TypeError, match="takes only"):
        gain_tolerant_intent_decoder(forgetting=0.9)


def test_gain_tolerant_decoder_finds_a_retuned_expert_better_than_the_default(retuned_flights):
    def at_step_100(decoder: IntentDecoder) -> float:
        errors = np.abs(target_errors(decoder, retuned_flights))
        return float(np.nanmean(errors[:, 100]))

    default, tolerant = at_step_100(default_intent_decoder()), at_step_100(gain_tolerant_intent_decoder())
    assert tolerant < default - 0.03, (tolerant, default)


def test_a_weighted_decoder_round_trips_through_a_file_and_old_files_load_with_equal_weights(retuned_flights, tmp_path):
    decoder = gain_tolerant_intent_decoder(n_variants=5)
    episodes = (retuned_flights.observations[:3], retuned_flights.lengths[:3])
    decoder.save(tmp_path / "decoder.decoder.zip")
    loaded = IntentDecoder.load(tmp_path / "decoder.decoder.zip")
    np.testing.assert_array_equal(loaded.model_weights, decoder.model_weights)
    np.testing.assert_array_equal(loaded.decode_episodes(*episodes), decoder.decode_episodes(*episodes))
    old = default_intent_decoder().to_dict()
    del old["config"]["model_weights"]  # a file written before model_weights existed
    np.testing.assert_allclose(IntentDecoder.from_dict(old).model_weights, 0.1)
