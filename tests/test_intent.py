"""Intent decoders: batched recurrent state, resets, training, Bayesian inference, saving and input checks."""

from __future__ import annotations

import io
import pickle

import numpy as np
import pytest
import torch as th

from sb3_hrlpc.shared_control.intent import (
    BayesianIntentDecoder,
    CalibratedIntentDecoder,
    IntentDataset,
    IntentDecoder,
    LSTMIntentDecoder,
    PriorMeanDecoder,
    collect_pilot_rollouts,
    mean_target_error,
    remembering_pilots,
    target_errors,
    train_lstm_decoder,
)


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


def make_decoders() -> list[IntentDecoder]:
    th.manual_seed(0)
    return [
        PriorMeanDecoder(),
        LSTMIntentDecoder(hidden_size=8),
        BayesianIntentDecoder(TowardTargetPilot(), n_candidates=21, forgetting=0.9),
    ]


ALL_DECODERS = {"argvalues": range(3), "ids": ["prior", "lstm", "bayes"]}


def synthetic_sequence(
    model: TowardTargetPilot, target: float, steps: int, rng: np.random.Generator, noise: float = 0.0
) -> np.ndarray:
    """Random states with the action the model takes for ``target`` (a random one w.p. ``noise``)."""
    states = np.column_stack(
        [
            rng.uniform(-0.8, 0.8, steps),
            rng.uniform(0.0, 1.4, steps),
            rng.uniform(-0.5, 0.5, steps),
            rng.uniform(-0.4, 0.2, steps),
            rng.uniform(-0.3, 0.3, steps),
            rng.uniform(-0.2, 0.2, steps),
            np.zeros((steps, 2)),
        ]
    )
    actions = model.intended_action(np.column_stack([states, np.full(steps, target)]))
    random = rng.random(steps) < noise
    actions[random] = rng.integers(0, 4, int(random.sum()))
    return np.column_stack([states, np.eye(4)[actions]]).astype(np.float32)


def test_rollouts_record_padded_episodes_with_targets(rollouts):
    assert rollouts.observations.shape == (40, 120, 12)
    assert np.all((rollouts.lengths >= 1) & (rollouts.lengths <= 120))
    assert np.all((rollouts.targets >= -0.5) & (rollouts.targets <= 0.5))
    assert len(np.unique(rollouts.targets)) == 40
    valid = rollouts.observations[rollouts.mask]
    np.testing.assert_array_equal(valid[:, 8:].sum(axis=1), 1.0)  # a one-hot pilot action at every valid step
    assert not rollouts.observations[~rollouts.mask].any()  # zero padding
    assert set(rollouts.pilot_names) == {"a", "b"}
    again = collect_pilot_rollouts([TowardTargetPilot("a")], n_episodes=2, seed=0, max_steps=120)
    np.testing.assert_array_equal(again.observations[0], rollouts.observations[0])  # seeded


@pytest.mark.parametrize("index", **ALL_DECODERS)
def test_episode_start_resets_that_row_only(rollouts, index):
    decoder = make_decoders()[index]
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
    if index > 0:  # row 1 did not restart, so it remembers its own past and differs
        carried = decoder.step(second[:1], decoder.initial_state(1), np.array([True]))[0]
        assert not np.isclose(decoder.step(second[:2], state)[0][1], carried[0])


@pytest.mark.parametrize("index", **ALL_DECODERS)
def test_batch_of_three_envs_equals_three_separate_runs(rollouts, index):
    decoder = make_decoders()[index]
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


@pytest.mark.parametrize("index", **ALL_DECODERS)
def test_estimates_lie_in_the_target_range(rollouts, index):
    estimates = make_decoders()[index].decode_episodes(rollouts.observations, rollouts.lengths)
    valid = estimates[rollouts.mask]
    assert np.all((valid >= -0.5) & (valid <= 0.5))
    assert np.all(np.isnan(estimates[~rollouts.mask]))


def test_prior_mean_decoder_returns_the_centre_of_the_range():
    decoder = PriorMeanDecoder(target_range=(0.1, 0.5))
    obs = np.zeros((4, 12), dtype=np.float32)
    obs[:, 8] = 1.0
    np.testing.assert_allclose(decoder.step(obs, None)[0], 0.3)


def test_lstm_training_reduces_held_out_target_error(rollouts):
    decoder, history = train_lstm_decoder(
        dataset=rollouts,
        seed=0,
        epochs=30,
        hidden_size=16,
        batch_size=8,
        learning_rate=1e-2,
        held_out_fraction=0.25,
        progress_bar=False,
    )
    assert history.n_train == 30 and history.n_held_out == 10
    assert len(history.train_mse) == 30 and len(history.held_out_error) == 30
    assert history.train_mse[-1] < 0.5 * history.train_mse[0]
    assert history.final_held_out_error < 0.7 * history.initial_held_out_error
    # On fresh episodes (other seeds), the trained decoder beats the untrained one and the prior mean.
    fresh = collect_pilot_rollouts([TowardTargetPilot("a")], n_episodes=10, seed=1000, max_steps=120)
    th.manual_seed(0)
    untrained_error = mean_target_error(LSTMIntentDecoder(hidden_size=16), fresh)
    trained_error = mean_target_error(decoder, fresh)
    assert trained_error < 0.7 * untrained_error
    assert trained_error < mean_target_error(PriorMeanDecoder(), fresh)


@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_bayesian_decoder_converges_to_the_true_target_with_a_normalised_posterior(noise):
    model = TowardTargetPilot()
    decoder = BayesianIntentDecoder(model, n_candidates=41, epsilon=0.3)
    rng = np.random.default_rng(0)
    targets = np.array([-0.45, -0.2, 0.05, 0.3, 0.5])
    sequences = np.stack([synthetic_sequence(model, g, 80, rng, noise) for g in targets])
    state = decoder.initial_state(len(targets))
    errors = []
    for t in range(80):
        estimate, state = decoder.step(sequences[:, t], state, np.full(len(targets), t == 0))
        posterior = decoder.posterior(state)
        assert np.all(posterior >= 0)
        np.testing.assert_allclose(posterior.sum(axis=1), 1.0, atol=1e-9)
        np.testing.assert_allclose(estimate, posterior @ decoder.candidates)
        errors.append(np.abs(estimate - targets))
    errors = np.array(errors)
    assert errors[-10:].mean() < 0.3 * errors[:3].mean()
    assert errors[-1].max() < 0.05
    assert np.all(decoder.candidates[posterior.argmax(axis=1)] == pytest.approx(targets, abs=0.05))


def test_bayesian_likelihood_follows_the_documented_formula():
    models = [TowardTargetPilot(), TowardTargetPilot(threshold=0.3)]
    decoder = BayesianIntentDecoder(models, n_candidates=5, epsilon=0.4, repeat_probability=0.25)
    obs = synthetic_sequence(models[0], 0.2, 6, np.random.default_rng(1))
    human = obs[:, 8:].argmax(axis=1)
    agree = np.zeros((6, 2, 5))
    for m, model in enumerate(models):
        for j, g in enumerate(decoder.candidates):
            agree[:, m, j] = model.intended_action(np.column_stack([obs[:, :8], np.full(6, g)])) == human
    base = 0.6 * agree + 0.4 / 4
    np.testing.assert_allclose(decoder.likelihood(obs), base)
    previous = np.array([-1, human[1], (human[2] + 1) % 4, -1, human[4], 0])
    repeated = (previous == human)[:, None, None]
    expected = np.where((previous >= 0)[:, None, None], 0.25 * repeated + 0.75 * base, base)
    np.testing.assert_allclose(decoder.likelihood(obs, previous), expected)


def test_joint_inference_finds_the_model_that_generated_the_actions():
    eager, late = TowardTargetPilot("eager"), TowardTargetPilot("late", threshold=0.3)
    decoder = BayesianIntentDecoder([eager, late], epsilon=0.2)
    sequence = synthetic_sequence(late, 0.2, 100, np.random.default_rng(3))
    state = decoder.initial_state(1)
    for t in range(100):
        estimate, state = decoder.step(sequence[t][None], state, np.array([t == 0]))
    assert decoder.model_posterior(state)[0, 1] > 0.95
    np.testing.assert_allclose(decoder.posterior(state).sum(), 1.0)
    np.testing.assert_allclose(decoder.model_posterior(state).sum(), 1.0)
    assert abs(estimate[0] - 0.2) < 0.05


def test_forgetting_lets_the_posterior_follow_a_changed_target():
    model = TowardTargetPilot()
    rng = np.random.default_rng(2)
    sequence = np.concatenate([synthetic_sequence(model, -0.4, 150, rng), synthetic_sequence(model, 0.4, 40, rng)])
    final = {}
    for forgetting in (1.0, 0.95):
        decoder = BayesianIntentDecoder(model, forgetting=forgetting)
        final[forgetting] = decoder.decode_episodes(sequence[None])[0, -1]
    assert abs(final[1.0] + 0.4) < 0.05  # exact Bayes keeps believing the first target
    assert abs(final[0.95] - 0.4) < 0.15  # forgetting follows the new one


def test_bayesian_decoder_uses_the_heuristic_pilot_by_default():
    from sb3_hrlpc.pilots import HeuristicPilot

    decoder = BayesianIntentDecoder()
    assert len(decoder.pilot_models) == 1 and isinstance(decoder.pilot_models[0], HeuristicPilot)


@pytest.mark.parametrize("index", range(3), ids=["prior", "lstm", "bayes"])
def test_save_load_and_dict_round_trips_give_identical_estimates(rollouts, tmp_path, index):
    decoder = make_decoders()[index]
    copies = [IntentDecoder.from_dict(decoder.to_dict()), pickle.loads(pickle.dumps(decoder))]
    saved = decoder
    if index == 2:  # a decoder file names its pilot models: a pilot of the populations, or a HeuristicPilot's gains
        with pytest.raises(ValueError, match="'toward_target' cannot be saved by name"):
            decoder.save(tmp_path / "toward_target.decoder.zip")
        assert not (tmp_path / "toward_target.decoder.zip").exists()
        from sb3_hrlpc.pilots import HeuristicPilot

        saved = BayesianIntentDecoder(HeuristicPilot(position_gain=0.8), n_candidates=21, forgetting=0.9)
    path = tmp_path / "decoder.decoder.zip"
    saved.save(path)
    buffer = io.BytesIO()
    saved.save(buffer)
    buffer.seek(0)
    for original, copy in [
        *((decoder, copy) for copy in copies),
        (saved, IntentDecoder.load(path)),
        (saved, type(saved).load(buffer)),
    ]:
        assert type(copy) is type(original)
        np.testing.assert_array_equal(
            copy.decode_episodes(rollouts.observations[:4], rollouts.lengths[:4]),
            original.decode_episodes(rollouts.observations[:4], rollouts.lengths[:4]),
        )


def test_loading_a_file_as_the_wrong_decoder_class_fails(tmp_path):
    path = tmp_path / "prior.decoder.zip"
    PriorMeanDecoder().save(path)
    with pytest.raises(TypeError, match="PriorMeanDecoder, not a LSTMIntentDecoder"):
        LSTMIntentDecoder.load(path)
    with pytest.raises(ValueError, match="no 'class' entry"):
        IntentDecoder.from_dict({"config": {}})


@pytest.mark.parametrize("index", **ALL_DECODERS)
def test_wrong_observation_shapes_raise_clear_errors(index):
    decoder = make_decoders()[index]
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


def test_bayesian_decoder_rejects_bad_actions_and_parameters():
    decoder = BayesianIntentDecoder(TowardTargetPilot())
    with pytest.raises(ValueError, match="one-hot of the pilot's action"):
        decoder.step(np.zeros((1, 12)), None)
    with pytest.raises(ValueError, match="epsilon"):
        BayesianIntentDecoder(TowardTargetPilot(), epsilon=1.5)
    with pytest.raises(ValueError, match="forgetting"):
        BayesianIntentDecoder(TowardTargetPilot(), forgetting=0.0)
    with pytest.raises(ValueError, match="repeat_probability"):
        BayesianIntentDecoder(TowardTargetPilot(), repeat_probability=1.0)
    with pytest.raises(TypeError, match="intended_action"):
        BayesianIntentDecoder(object())


def test_target_errors_are_nan_past_each_episode_end(rollouts):
    errors = target_errors(PriorMeanDecoder(), rollouts)
    assert np.all(np.isnan(errors[~rollouts.mask])) and not np.any(np.isnan(errors[rollouts.mask]))
    np.testing.assert_allclose(errors[:, 0], np.abs(rollouts.targets))


def test_the_package_keeps_every_public_name_of_the_old_module():
    import sb3_hrlpc.shared_control.intent as intent

    old_names = {
        "BayesianIntentDecoder", "DecoderState", "IntentDataset", "IntentDecoder", "LSTMIntentDecoder",
        "PriorMeanDecoder", "TrainingHistory", "collect_pilot_rollouts", "default_intent_decoder",
        "mean_target_error", "target_errors", "train_lstm_decoder", "FORMAT_VERSION", "STATE_DIM", "N_ACTIONS",
        "DEFAULT_TARGET_RANGE",
    }  # fmt: skip
    assert old_names <= set(intent.__all__)
    assert all(hasattr(intent, name) for name in old_names)


def test_the_intent_modules_import_at_module_level_only():
    import ast
    import pathlib

    import sb3_hrlpc.shared_control.intent as intent

    for path in pathlib.Path(intent.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                inner = [n for n in ast.walk(node) if isinstance(n, (ast.Import, ast.ImportFrom))]
                assert not inner, f"{path.name}:{node.name} imports inside a function"


@pytest.mark.parametrize(
    "decoder_cls",
    [
        PriorMeanDecoder,
        LSTMIntentDecoder,
        BayesianIntentDecoder,
        CalibratedIntentDecoder,
    ],
)
def test_loading_finds_every_decoder_class_by_its_registered_name(decoder_cls):
    decoder = decoder_cls()
    data = decoder.to_dict()
    assert data["class"] == decoder_cls.__name__ and IntentDecoder._registry[decoder_cls.__name__] is decoder_cls
    assert type(IntentDecoder.from_dict(data)) is decoder_cls
    with pytest.raises(ValueError, match="Unknown intent decoder class"):
        IntentDecoder.from_dict({**data, "class": "NoSuchDecoder"})


def test_the_shared_control_policy_uses_the_one_default_decoder():
    from sb3_hrlpc import MaskableQRDQN, SharedControlPolicy
    from sb3_hrlpc.constraints import Unconstrained
    from sb3_hrlpc.envs import LunarLanderTarget
    from sb3_hrlpc.shared_control.intent import default_intent_decoder

    model = MaskableQRDQN(
        "MlpPolicy", LunarLanderTarget(), constraint=Unconstrained(4), policy_kwargs={"net_arch": [8], "n_quantiles": 3}
    )
    assert repr(SharedControlPolicy(model, 0.5, 0.5).intent) == repr(default_intent_decoder())


def split_posterior(decoder: BayesianIntentDecoder, cells: list[tuple[int, float]]) -> tuple[np.ndarray, np.ndarray]:
    """A one-env decoder state whose posterior is spread evenly over ``(model, target)`` cells."""
    log_post = np.full((1, len(decoder.pilot_models), decoder.n_candidates), -np.inf)
    for model, target in cells:
        log_post[0, model, int(np.argmin(np.abs(decoder.candidates - target)))] = -np.log(len(cells))
    return log_post, np.full(1, -1, dtype=np.int64)


def test_a_decoder_that_remembers_pilots_learns_from_the_outcome_which_kind_of_pilot_flies():
    from sb3_hrlpc.pilots import BiasedPilot, HeuristicPilot

    models = [HeuristicPilot("expert"), BiasedPilot(HeuristicPilot("expert"), 0.3, name="aims_right")]
    decoder = BayesianIntentDecoder(models, n_candidates=21, remember_pilots=True)
    # an expert aiming at the pad at 0.3, or a pilot aiming 0.3 right of a pad at 0.0: the actions cannot tell
    state = split_posterior(decoder, [(0, 0.3), (1, 0.0)])
    decoder.observe_outcome(state, 0, "landed", landing_x=0.02)  # it landed on a pad near 0: the biased pilot
    memory = np.exp(decoder.model_memory[0])
    assert memory[1] > 0.95 and memory.sum() == pytest.approx(1.0)
    # the next episode starts from what was learned: the model posterior, with every target equally likely
    fresh = decoder._fresh_rows(np.array([True]))
    np.testing.assert_allclose(np.exp(fresh[0][0]).sum(axis=1), memory)
    np.testing.assert_allclose(np.exp(fresh[0][0])[1], memory[1] / decoder.n_candidates)

    decoder.forget_pilots()
    decoder.observe_outcome(state, 0, "landed_off_target", landing_x=0.02)  # not near 0: the expert
    assert np.exp(decoder.model_memory[0])[0] > 0.95
    decoder.forget_pilots()
    decoder.observe_outcome(state, 0, "crashed", landing_x=0.02)  # a crash says nothing about the pad
    np.testing.assert_allclose(np.exp(decoder.model_memory[0]), [0.5, 0.5])
    with pytest.raises(IndexError, match="outside the 1 environments"):
        decoder.observe_outcome(state, 1, "landed", landing_x=0.0)

    plain = BayesianIntentDecoder(models, n_candidates=21)
    plain.observe_outcome(state, 0, "landed", landing_x=0.02)
    np.testing.assert_allclose(np.exp(plain.model_memory[0]), [0.5, 0.5])  # without remember_pilots: nothing
    with pytest.raises(ValueError, match="remember_pilots"):
        BayesianIntentDecoder(models, remember_pilots="yes")


def test_remembering_pilots_switches_the_memory_on_in_a_copy_and_refuses_decoders_without_one():
    decoder = BayesianIntentDecoder(epsilon=0.2)
    remembering = remembering_pilots(decoder)
    assert remembering.remember_pilots and not decoder.remember_pilots
    assert remembering is not decoder and remembering.epsilon == 0.2
    with pytest.raises(TypeError, match="needs a Bayesian decoder.*PriorMeanDecoder"):
        remembering_pilots(PriorMeanDecoder())
