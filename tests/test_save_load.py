"""Save and load, the same checks for every algorithm of the package (as sb3-contrib's test_save_load does):
the networks, the actions and the training state come back, and a loaded model goes on learning."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch as th

from sb3_hrlpc import HRLPC, MaskableQRDQN
from sb3_hrlpc.constraints.base import RuleConstraint, Unconstrained

MODEL_CLASSES = [HRLPC, MaskableQRDQN]
SMALL = dict(learning_starts=50, buffer_size=2_000, batch_size=16, seed=0, device="cpu")


def lean_rule(obs: np.ndarray) -> np.ndarray:
    """Push left (0) only while the pole leans left: action 1 is always allowed."""
    masks = np.ones((len(obs), 2), dtype=bool)
    masks[:, 0] = obs[:, 2] < 0.0
    return masks


def make(model_class: type, env: str = "CartPole-v1"):
    """A small model whose masks come from ``lean_rule`` (HRLPC: beside an unconstrained member)."""
    rule = RuleConstraint(lean_rule, "lean_rule", 2)
    if model_class is HRLPC:
        return HRLPC("MlpPolicy", env, [Unconstrained(2), rule], compile_loss=False, n_quantiles=5,
                     policy_kwargs=dict(net_arch=[16]), **SMALL)  # fmt: skip
    return MaskableQRDQN("MlpPolicy", env, constraint=rule, policy_kwargs=dict(net_arch=[16], n_quantiles=5), **SMALL)


def observations(n: int = 32) -> np.ndarray:
    return np.random.default_rng(1).normal(scale=0.2, size=(n, 4)).astype(np.float32)


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
def test_a_loaded_model_has_the_same_parameters_and_actions(model_class, tmp_path):
    model = make(model_class).learn(300)
    model.save(tmp_path / "model")
    loaded = model_class.load(tmp_path / "model.zip", device="cpu")
    saved_params, loaded_params = model.policy.state_dict(), loaded.policy.state_dict()
    assert saved_params.keys() == loaded_params.keys()
    for key in saved_params:
        th.testing.assert_close(saved_params[key], loaded_params[key])
    obs = observations()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.num_timesteps == model.num_timesteps
    assert loaded.exploration_rate == model.exploration_rate


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
def test_a_model_saved_to_a_file_object_loads_from_it(model_class):
    model = make(model_class).learn(100)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = model_class.load(buffer, device="cpu")
    obs = observations()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
def test_a_loaded_model_goes_on_learning_with_its_replay_buffer(model_class, tmp_path):
    model = make(model_class).learn(300)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = model_class.load(tmp_path / "model.zip", env=model.get_env(), device="cpu")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    np.testing.assert_array_equal(
        loaded.replay_buffer.observations[: model.replay_buffer.size()],
        model.replay_buffer.observations[: model.replay_buffer.size()],
    )
    before = [p.detach().clone() for p in loaded.policy.parameters()]
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded.num_timesteps >= model.num_timesteps + 200
    assert any(not th.equal(b, p) for b, p in zip(before, loaded.policy.parameters(), strict=True))


def test_a_loaded_hrlpc_keeps_its_members_bandit_and_episode_tracker(tmp_path):
    model = make(HRLPC).learn(400)
    model.save(tmp_path / "model")
    loaded = HRLPC.load(tmp_path / "model.zip", device="cpu")
    assert [m.name for m in loaded.members] == [m.name for m in model.members]
    for saved, back in zip(model.members, loaded.members, strict=True):
        assert back.returns == saved.returns
        np.testing.assert_array_equal(back.td_errors, saved.td_errors)
        assert back.active == saved.active
    for key, value in model.scheduler.state_dict().items():
        np.testing.assert_array_equal(loaded.scheduler.state_dict()[key], value)
    np.testing.assert_array_equal(loaded.episodes.members, model.episodes.members)
    assert loaded.best_member().name == model.best_member().name


def test_the_bandits_and_the_elimination_rules_settings_given_to_load_reach_them(tmp_path):
    make(HRLPC).save(tmp_path / "model")
    loaded = HRLPC.load(tmp_path / "model.zip", ucb_c=2.5, min_explore_share=0.3, stability_threshold=0.02)
    assert (loaded.scheduler.c, loaded.ucb_c) == (2.5, 2.5)
    assert (loaded.scheduler.min_share, loaded.min_explore_share) == (0.3, 0.3)
    rule = loaded.elimination_rule
    assert (rule.stability_threshold, rule.stable_episodes, rule.margin) == (0.02, 40, 0.0)  # the others kept
    with pytest.raises(ValueError, match="T_l"):
        HRLPC.load(tmp_path / "model.zip", stability_threshold=2.0)
    with pytest.raises(ValueError, match="return_range cannot be changed on load"):
        HRLPC.load(tmp_path / "model.zip", return_range=(-1.0, 1.0))


def test_the_bandits_and_the_elimination_rules_settings_set_on_the_model_reach_them_and_are_saved(tmp_path):
    model = make(HRLPC)
    model.ucb_c, model.min_explore_share = 3.0, 0.4
    model.stable_episodes, model.stability_threshold, model.elimination_margin = 10, 0.05, 1.5
    assert (model.scheduler.c, model.scheduler.min_share) == (3.0, 0.4)
    rule = model.elimination_rule
    assert (rule.stable_episodes, rule.stability_threshold, rule.margin) == (10, 0.05, 1.5)
    with pytest.raises(ValueError, match="ucb_c"):
        model.ucb_c = -1.0
    with pytest.raises(ValueError, match="T_n"):
        model.stable_episodes = 0
    with pytest.raises(AttributeError, match="return_range cannot be changed"):
        model.return_range = (0.0, 1.0)
    assert (model.ucb_c, model.stable_episodes) == (3.0, 10)  # a refused value changes nothing
    model.save(tmp_path / "model")
    loaded = HRLPC.load(tmp_path / "model.zip")
    assert (loaded.ucb_c, loaded.min_explore_share, loaded.stable_episodes) == (3.0, 0.4, 10)
    assert (loaded.elimination_rule.stability_threshold, loaded.elimination_margin) == (0.05, 1.5)


@pytest.mark.parametrize(("model_class", "other_class"), [(HRLPC, MaskableQRDQN), (MaskableQRDQN, HRLPC)])
def test_a_model_of_the_other_algorithm_is_a_clear_error(model_class, other_class, tmp_path):
    make(other_class).save(tmp_path / "model")
    with pytest.raises(ValueError, match=f"another algorithm, not {model_class.__name__}"):
        model_class.load(tmp_path / "model.zip")
