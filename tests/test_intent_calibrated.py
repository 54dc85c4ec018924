"""The calibrated intent decoder: its learned pilot model, the likelihood, resets, calibration, saving and errors."""

from __future__ import annotations

import io
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_hrlpc import MaskableQRDQN, SharedControlPolicy
from sb3_hrlpc.cli import _load_decoder, main
from sb3_hrlpc.constraints import Unconstrained
from sb3_hrlpc.demonstrations import record_flights
from sb3_hrlpc.envs import LunarLanderTarget
from sb3_hrlpc.shared_control.intent import (
    CalibratedIntentDecoder,
    IntentDataset,
    IntentDecoder,
    PriorMeanDecoder,
    calibrate_intent_decoder,
    collect_pilot_rollouts,
    target_errors,
)
from sb3_hrlpc.shared_control.intent.calibrated import relative_states


class BangBangPilot:
    """A pilot of a design the project's population does not contain: bang-bang attitude and descent.

    It leans toward the target in proportion to its error (no speed profile), holds that lean with full
    side-engine pulses outside a dead band, and fires the main engine whenever it falls faster than a fixed speed.
    """

    def __init__(self, name: str = "bang_bang") -> None:
        self.name = name

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        if obs[3] < -0.2:
            return 2
        error = obs[8] - obs[0] - 1.5 * obs[2]
        lean = float(np.clip(-0.8 * error, -0.25, 0.25))
        attitude = lean - obs[4] - 0.8 * obs[5]
        if abs(attitude) < 0.05:
            return 0
        return 1 if attitude > 0 else 3


@pytest.fixture(scope="module")
def calibrated():
    pilot = BangBangPilot()
    decoder, history = calibrate_intent_decoder(pilot, n_episodes=12, seed=0, max_steps=150, epochs=30)
    test = collect_pilot_rollouts([pilot], n_episodes=12, seed=50_000, max_steps=150)
    return decoder, history, test


def late_error(decoder: IntentDecoder, test: IntentDataset, start: int = 40) -> float:
    return float(np.nanmean(target_errors(decoder, test)[:, start:]))


def test_calibration_learns_the_pilot_and_its_decoder_halves_the_prior_error(calibrated):
    decoder, history, test = calibrated
    assert history.n_episodes == 12 and history.n_steps > 12 * 40
    assert history.loss[-1] < 0.7 * history.loss[0]
    assert history.accuracy > 0.8  # a deterministic pilot's actions are learnable from the relative state
    ours, prior = late_error(decoder, test), late_error(PriorMeanDecoder(), test)
    assert ours < 0.6 * prior


def test_calibration_fits_the_repeat_probability_of_a_laggy_pilot_and_keeps_the_given_one_when_told_to():
    from sb3_hrlpc.pilots import LaggyPilot

    laggy = collect_pilot_rollouts([LaggyPilot(BangBangPilot(), 0.8, name="laggy")], 8, seed=0, max_steps=150)
    decoder, history = CalibratedIntentDecoder.fit(laggy, seed=0)
    # the pilot repeats w.p. 0.8 and otherwise acts (which may repeat too): rho sits at 0.8 or a little above
    assert 0.75 < decoder.repeat_probability < 0.95 and history.repeat_probability == decoder.repeat_probability
    steady = collect_pilot_rollouts([BangBangPilot()], 8, seed=0, max_steps=150)
    steady_rho = CalibratedIntentDecoder.fit(steady, seed=0)[0].repeat_probability
    assert steady_rho < decoder.repeat_probability - 0.2  # a pilot whose repeats its own policy explains
    fixed, _ = CalibratedIntentDecoder.fit(laggy, epochs=2, seed=0, learn_repeat=False, repeat_probability=0.3)
    assert fixed.repeat_probability == 0.3


class DelayedPilot:
    """Acts on the observation of ``delay`` steps before (the episode's first one until then): a reaction delay."""

    def __init__(self, pilot, delay: int = 4, name: str = "delayed") -> None:
        self.pilot, self.delay, self.name = pilot, delay, name
        self.seen: list = []

    def reset(self, seed: int | None = None) -> None:
        self.seen = []
        self.pilot.reset(seed)

    def act(self, obs: np.ndarray) -> int:
        self.seen.append(np.asarray(obs))
        return self.pilot.act(self.seen[max(len(self.seen) - 1 - self.delay, 0)])


def test_lags_give_the_pilot_model_the_earlier_states_in_training_and_in_decoding_alike():
    pilot = DelayedPilot(BangBangPilot(), delay=4)
    calibration = collect_pilot_rollouts([pilot], 8, seed=0, max_steps=150)
    plain, plain_history = CalibratedIntentDecoder.fit(calibration, epochs=30, seed=0)
    lagged, lagged_history = CalibratedIntentDecoder.fit(calibration, epochs=30, seed=0, lags=(4, 2, 4))
    assert lagged.lags == (2, 4) and lagged.n_features == 24 and lagged.max_lag == 4
    # the delayed pilot's action is a function of the state 4 steps before, not of the current one
    assert lagged_history.accuracy > plain_history.accuracy + 0.1
    # decoding keeps the same earlier states the training used: the step's likelihood is the model's probability
    episode = calibration.subset(np.arange(1))
    observations, target = episode.observations[0], float(episode.targets[0])
    state = lagged.initial_state(1)
    for t in range(12):
        _, state = lagged.step(observations[t][None], state, np.array([t == 0]))
    history = state[2][0]  # after step 11: the states of steps 8..11, oldest first
    np.testing.assert_allclose(history, observations[8:12, :8], atol=1e-6)
    wanted = lagged.model_inputs(observations[12, :8], history, target)
    expected = np.concatenate([observations[12, :8], observations[10, :8], observations[8, :8]]) - np.array(
        ([target] + [0.0] * 7) * 3, dtype=np.float32
    )
    np.testing.assert_allclose(wanted, expected, atol=1e-6)
    # the decoder that reads the delay finds the target better
    test = collect_pilot_rollouts([pilot], 8, seed=50_000, max_steps=150)
    assert late_error(lagged, test) < late_error(plain, test)
    buffer = io.BytesIO()
    lagged.save(buffer)
    buffer.seek(0)
    loaded = IntentDecoder.load(buffer)
    assert loaded.lags == (2, 4)
    np.testing.assert_allclose(
        loaded.decode_episodes(test.observations[:2]), lagged.decode_episodes(test.observations[:2])
    )
    with pytest.raises(ValueError, match="lags"):
        CalibratedIntentDecoder(lags=(0,))
    with pytest.raises(ValueError, match="lags"):
        CalibratedIntentDecoder(lags=(2.5,))


def test_joined_with_the_default_models_a_short_calibration_costs_a_project_pilot_little():
    from sb3_hrlpc.pilots import HeuristicPilot
    from sb3_hrlpc.shared_control.intent import default_intent_decoder

    expert = HeuristicPilot()
    short = collect_pilot_rollouts([expert], 2, seed=0, max_steps=150)  # far too little to learn the pilot
    alone, _ = CalibratedIntentDecoder.fit(short, epochs=2, seed=0, population_weight=0.0)
    joined, _ = CalibratedIntentDecoder.fit(short, epochs=2, seed=0)  # population_weight 0.5, the default
    assert alone.population is None and joined.population_weight == 0.5 and joined.population is not None
    test = collect_pilot_rollouts([expert], 6, seed=50_000, max_steps=150)
    default = late_error(default_intent_decoder(), test)
    assert late_error(joined, test) < late_error(alone, test)
    assert late_error(joined, test) < default + 0.03  # the posterior follows the population's models


def test_a_well_calibrated_model_takes_over_the_joint_posterior(calibrated):
    decoder, _, test = calibrated  # BangBangPilot, a design the population does not contain
    state = decoder.initial_state(2)
    np.testing.assert_allclose(decoder.calibrated_share(state), 0.5)  # the prior
    for t in range(60):
        _, state = decoder.step(test.observations[:2, t], state, np.full(2, t == 0))
    assert np.all(decoder.calibrated_share(state) > 0.95)
    np.testing.assert_allclose(decoder.posterior(state).sum(axis=1), 1.0)


def test_a_calibrated_file_from_before_the_population_joined_loads_as_the_calibrated_model_alone(calibrated):
    data = calibrated[0].to_dict()
    del data["config"]["population_weight"]
    old = IntentDecoder.from_dict(data)
    assert old.population_weight == 0.0 and old.population is None
    assert IntentDecoder.from_dict(calibrated[0].to_dict()).population_weight == 0.5
    with pytest.raises(ValueError, match="population_weight"):
        CalibratedIntentDecoder(population_weight=1.0)


def test_the_pilot_model_sees_the_target_only_through_the_relative_position(calibrated):
    decoder = calibrated[0]
    rng = np.random.default_rng(0)
    obs = rng.uniform(-0.5, 0.5, size=(64, 9)).astype(np.float32)
    shifted = obs.copy()
    shifted[:, [0, 8]] += 0.3
    np.testing.assert_allclose(decoder.action_probabilities(shifted), decoder.action_probabilities(obs), atol=1e-6)
    np.testing.assert_allclose(decoder.action_probabilities(obs).sum(axis=1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(decoder.intended_action(obs), decoder.action_probabilities(obs).argmax(axis=1))
    np.testing.assert_allclose(relative_states(obs, obs[:, 8])[:, 0], obs[:, 0] - obs[:, 8], atol=1e-7)


def test_likelihood_follows_the_documented_formula():
    decoder = CalibratedIntentDecoder(n_candidates=5, epsilon=0.2, repeat_probability=0.4)
    with th.no_grad():  # a model that ignores the state: logits (0, 0, log 2, 0) -> p = (0.2, 0.2, 0.4, 0.2)
        for parameter in decoder.network.parameters():
            parameter.zero_()
        decoder.network.net[-1].bias[2] = np.log(2.0)
    obs = np.zeros((2, 12), dtype=np.float32)
    obs[0, 8 + 2] = 1.0  # the main engine
    obs[1, 8 + 1] = 1.0  # the left engine
    base = decoder.likelihood(obs)
    np.testing.assert_allclose(base[0], 0.8 * 0.4 + 0.2 / 4)
    np.testing.assert_allclose(base[1], 0.8 * 0.2 + 0.2 / 4)
    repeated = decoder.likelihood(obs, previous_actions=np.array([2, -1]))
    np.testing.assert_allclose(repeated[0], 0.4 + 0.6 * (0.8 * 0.4 + 0.05))  # repeats its previous action
    np.testing.assert_allclose(repeated[1], base[1])  # first step: no repeat term


def test_posterior_is_normalised_and_rows_reset_alone(calibrated):
    decoder, _, test = calibrated
    first, second = test.observations[0, :20], test.observations[1, :20]
    state = decoder.initial_state(2)
    for t in range(20):
        estimate, state = decoder.step(np.stack([first[t], second[t]]), state, np.array([t == 0, t == 0]))
        np.testing.assert_allclose(decoder.posterior(state).sum(axis=1), 1.0)
        assert np.all((estimate >= -0.5) & (estimate <= 0.5))
    state_fresh = decoder.initial_state(1)
    for t in range(5):
        fresh, state_fresh = decoder.step(second[t][None], state_fresh, np.array([t == 0]))
        mixed, state = decoder.step(np.stack([second[t], first[t]]), state, np.array([t == 0, False]))
        np.testing.assert_allclose(mixed[0], fresh[0])


def test_save_load_round_trip_gives_identical_estimates(calibrated):
    decoder, _, test = calibrated
    buffer = io.BytesIO()
    decoder.save(buffer)
    buffer.seek(0)
    loaded = IntentDecoder.load(buffer)
    assert type(loaded) is CalibratedIntentDecoder and repr(loaded) == repr(decoder)
    subset = test.subset(np.arange(3))
    np.testing.assert_array_equal(
        loaded.decode_episodes(subset.observations, subset.lengths),
        decoder.decode_episodes(subset.observations, subset.lengths),
    )


def test_a_copilot_with_a_calibrated_decoder_saves_without_pickle_and_acts_the_same(tmp_path, calibrated):
    decoder, _, test = calibrated
    model = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=Unconstrained(), policy_kwargs={"net_arch": [16]}
    )
    copilot = SharedControlPolicy(model, alpha=0.5, beta=0.3, intent=decoder)
    loaded = SharedControlPolicy.load(copilot.save(tmp_path / "copilot.zip"))
    assert isinstance(loaded.intent, CalibratedIntentDecoder)
    obs = test.observations[:3, :25]
    state_a = state_b = None
    for t in range(obs.shape[1]):
        a, state_a = copilot.predict(obs[:, t], state=state_a, episode_start=np.full(3, t == 0))
        b, state_b = loaded.predict(obs[:, t], state=state_b, episode_start=np.full(3, t == 0))
        assert a.tolist() == b.tolist()


def test_passing_calibrate_intent_decoders_whole_result_as_the_decoder_says_take_its_first_element(calibrated):
    model = SimpleNamespace(action_space=gym.spaces.Discrete(4))
    with pytest.raises(TypeError, match="pass its first element"):
        SharedControlPolicy(model, alpha=0.5, beta=0.5, intent=calibrated[:2])


def test_bad_calibration_data_and_parameters_raise_clear_errors():
    empty = IntentDataset(
        np.zeros((0, 5, 12), np.float32), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, str), np.zeros(0, np.int64)
    )
    with pytest.raises(ValueError, match="no steps"):
        CalibratedIntentDecoder.fit(empty)
    wrong = IntentDataset(
        np.zeros((2, 5, 9), np.float32), np.zeros(2), np.full(2, 5), np.array(["a", "a"]), np.arange(2)
    )
    with pytest.raises(ValueError, match=r"\(N, T, 12\) shared-autonomy observations"):
        CalibratedIntentDecoder.fit(wrong)
    with pytest.raises(ValueError, match="n_episodes must be >= 1"):
        calibrate_intent_decoder(BangBangPilot(), n_episodes=0)
    with pytest.raises(ValueError, match="epsilon"):
        CalibratedIntentDecoder(epsilon=1.5)
    with pytest.raises(ValueError, match="repeat_probability"):
        CalibratedIntentDecoder(repeat_probability=1.0)
    with pytest.raises(ValueError, match="n_candidates"):
        CalibratedIntentDecoder(n_candidates=1)
    with pytest.raises(ValueError, match=r"\(N, 9\) observations"):
        CalibratedIntentDecoder().action_probabilities(np.zeros((3, 12)))
    with pytest.raises(ValueError, match="shape"):
        CalibratedIntentDecoder().step(np.zeros((2, 9), np.float32), CalibratedIntentDecoder().initial_state(2))


def test_calibration_refuses_non_finite_data_and_a_fit_that_is_not_finite(monkeypatch):
    observations = np.zeros((2, 5, 12), np.float32)
    observations[:, :, 8] = 1.0  # the pilot's action: one-hot
    names, seeds = np.array(["a", "b"]), np.array([3, 4])
    nan_target = IntentDataset(observations, np.array([0.1, np.nan]), np.full(2, 5), names, seeds)
    with pytest.raises(ValueError, match=r"Episode 1 of the dataset \(pilot b, seed 4\) has target nan"):
        CalibratedIntentDecoder.fit(nan_target, epochs=1)
    bad_state = observations.copy()
    bad_state[0, 2, 1] = np.inf
    dataset = IntentDataset(bad_state, np.zeros(2), np.full(2, 5), names, seeds)
    with pytest.raises(ValueError, match=r"Episode 0 .* has a non-finite observation"):
        CalibratedIntentDecoder.fit(dataset, epochs=1)
    past_the_end = bad_state.copy()
    past_the_end[0, 2, 1] = 0.0
    past_the_end[0, 4, 1] = np.nan  # beyond the episode's length: padding, not data
    fitted, _ = CalibratedIntentDecoder.fit(
        IntentDataset(past_the_end, np.zeros(2), np.array([4, 5]), names, seeds), epochs=1
    )
    assert np.isfinite(fitted.repeat_probability)
    import sb3_hrlpc.shared_control.intent.calibrated as calibrated_module

    class Diverging(calibrated_module.NormalisedMLP):  # a fit that blows up: every logit NaN
        def forward(self, features):
            return super().forward(features) * float("nan")

    monkeypatch.setattr(calibrated_module, "NormalisedMLP", Diverging)
    finite = IntentDataset(observations, np.zeros(2), np.full(2, 5), names, seeds)
    with pytest.raises(ValueError, match="The calibration diverged"):
        CalibratedIntentDecoder.fit(finite, epochs=1)


def test_the_cli_loads_a_saved_calibrated_decoder_for_play_and_evaluate(tmp_path, calibrated):
    decoder = calibrated[0]
    decoder.save(tmp_path / "calibrated.decoder.zip")
    loaded = _load_decoder(str(tmp_path / "calibrated.decoder.zip"))
    assert isinstance(loaded, CalibratedIntentDecoder) and repr(loaded) == repr(decoder)


def test_recorded_flights_become_the_same_episodes_as_rollouts_of_that_pilot():
    pilot = BangBangPilot()
    flights = record_flights(pilot, 3, seed=7, max_steps=60)
    from_flights = IntentDataset.from_flights(flights)
    rollouts = collect_pilot_rollouts([pilot], n_episodes=3, seed=7, max_steps=60)
    np.testing.assert_array_equal(from_flights.lengths, rollouts.lengths)
    np.testing.assert_allclose(from_flights.targets, rollouts.targets)
    np.testing.assert_allclose(from_flights.observations, rollouts.observations, atol=1e-6)
    assert list(from_flights.seeds) == [7, 8, 9] and set(from_flights.pilot_names) == {"bang_bang"}
    assert IntentDataset.from_flights(flights, max_steps=10).observations.shape == (3, 10, 12)
    with pytest.raises(ValueError, match="No recorded steps"):
        IntentDataset.from_flights([])


def test_hrlpc_calibrate_fits_recorded_flights_and_the_decoder_loads_for_play(tmp_path, capsys):
    flights = tmp_path / "me.jsonl"
    record_flights(BangBangPilot(), 4, path=flights, seed=0, max_steps=120)
    out = tmp_path / "me.decoder.zip"
    assert main(["calibrate", "--flights", str(flights), "--epochs", "5", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "4 recorded flights of bang_bang" in printed and "hrlpc play --decoder" in printed
    decoder = _load_decoder(str(out))
    assert isinstance(decoder, CalibratedIntentDecoder)
    assert not out.with_name(out.name + ".partial").exists()
    # an existing file is kept unless --overwrite is given
    assert main(["calibrate", "--flights", str(flights), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_hrlpc_calibrate_a_simulated_pilot_compares_with_the_default_decoder(tmp_path, capsys):
    out = tmp_path / "late.decoder.zip"
    args = ["calibrate", "--pilot", "volunteer_11_late_noisy", "--episodes", "3", "--epochs", "2", "--max-steps", "80"]
    assert main([*args, "--check-episodes", "2", "--lags", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "3 calibration episodes of volunteer_11_late_noisy" in printed and "fitted repeat probability" in printed
    assert "with the default decoder" in printed and out.exists()
    assert IntentDecoder.load(out).lags == (3,)


def test_hrlpc_calibrate_rejects_a_missing_file_an_unknown_pilot_and_a_corrupt_flight_file(tmp_path, capsys):
    out = str(tmp_path / "d.decoder.zip")
    assert main(["calibrate", "--flights", str(tmp_path / "none.jsonl"), "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["calibrate", "--pilot", "nobody", "--out", out]) == 2
    assert "nobody" in capsys.readouterr().err
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    assert main(["calibrate", "--flights", str(bad), "--out", out]) == 2
    assert "not a recorded flight" in capsys.readouterr().err
    assert main(["calibrate", "--out", out]) == 2  # neither --flights nor --pilot
    capsys.readouterr()
    short = ["calibrate", "--pilot", "volunteer_01_steady", "--episodes", "1", "--epochs", "1", "--max-steps", "20"]
    assert main([*short, "--population-weight", "1", "--out", out]) == 2
    assert "--population-weight: must be in [0, 1)" in capsys.readouterr().err
    assert not (tmp_path / "d.decoder.zip").exists()
