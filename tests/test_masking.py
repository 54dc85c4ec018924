"""Masks, the same checks for every algorithm of the package: no disallowed action is ever taken or predicted,
and the mask helpers of ``sb3_hrlpc.common.masking`` agree with each other."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_hrlpc import HRLPC, MaskableQRDQN
from sb3_hrlpc.common.masking import (
    as_mask_batch,
    check_masks_allow_an_action,
    masked_argmax,
    masked_argmax_np,
    masked_max,
    masked_max_np,
    sample_allowed,
)
from sb3_hrlpc.constraints.base import RuleConstraint

MODEL_CLASSES = [HRLPC, MaskableQRDQN]
SMALL = dict(learning_starts=100, buffer_size=2_000, batch_size=16, seed=0, device="cpu")


def only_push_right_when_leaning_right(obs: np.ndarray) -> np.ndarray:
    """Leaning right (obs[2] > 0): only action 1; leaning left: only action 0. One allowed action per state."""
    masks = np.zeros((len(obs), 2), dtype=bool)
    masks[np.arange(len(obs)), (obs[:, 2] > 0).astype(int)] = True
    return masks


def make(model_class: type):
    rule = RuleConstraint(only_push_right_when_leaning_right, "rule", 2)
    if model_class is HRLPC:
        return HRLPC("MlpPolicy", "CartPole-v1", [rule], compile_loss=False, n_quantiles=5,
                     policy_kwargs=dict(net_arch=[16]), **SMALL)  # fmt: skip
    return MaskableQRDQN("MlpPolicy", "CartPole-v1", constraint=rule,
                         policy_kwargs=dict(net_arch=[16], n_quantiles=5), **SMALL)  # fmt: skip


class ChecksEveryAction(BaseCallback):
    """Checks each action against the rule on the observation it was taken in (the previous ``new_obs``)."""

    def __init__(self) -> None:
        super().__init__()
        self.previous_obs: np.ndarray | None = None
        self.checked = 0

    def _on_step(self) -> bool:
        if self.previous_obs is not None:
            allowed = only_push_right_when_leaning_right(self.previous_obs)
            actions = np.asarray(self.locals["actions"]).reshape(-1)
            assert allowed[np.arange(len(actions)), actions].all(), "a disallowed action was taken"
            self.checked += len(actions)
        self.previous_obs = np.asarray(self.locals["new_obs"]).copy()
        return True


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
def test_no_disallowed_action_is_taken_in_warm_up_exploration_or_greedy_steps(model_class):
    model = make(model_class)
    checker = ChecksEveryAction()
    model.learn(600, callback=checker)  # warm-up (100 steps), then epsilon-greedy as epsilon decays
    assert checker.checked >= 590


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
@pytest.mark.parametrize("exploration_rate", [0.0, 1.0])
def test_predict_gives_only_allowed_actions_greedy_or_exploring(model_class, exploration_rate):
    model = make(model_class).learn(200)
    model.exploration_rate = exploration_rate
    obs = np.random.default_rng(0).normal(scale=0.2, size=(200, 4)).astype(np.float32)
    actions, _ = model.predict(obs, deterministic=False)
    np.testing.assert_array_equal(actions, (obs[:, 2] > 0).astype(int))  # the one allowed action of each state
    single, _ = model.predict(obs[0], deterministic=True)
    assert np.shape(single) == () and int(single) == int(obs[0, 2] > 0)


@pytest.mark.parametrize("model_class", MODEL_CLASSES)
def test_a_mask_of_the_wrong_shape_given_to_predict_is_a_clear_error(model_class):
    model = make(model_class)
    obs = np.zeros((3, 4), dtype=np.float32)
    with pytest.raises(ValueError, match=r"does not match 3 observation\(s\)"):
        model.predict(obs, action_masks=np.ones((2, 2), dtype=bool))


# ------------------------------------------------------------------------------------------- the helpers
def test_torch_and_numpy_masked_maxima_agree_and_ignore_disallowed_actions():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(50, 5)).astype(np.float32)
    masks = rng.random((50, 5)) < 0.5
    masks[np.arange(50), rng.integers(0, 5, 50)] = True
    best = masked_argmax_np(values, masks)
    assert masks[np.arange(50), best].all()
    np.testing.assert_array_equal(best, masked_argmax(th.as_tensor(values), th.as_tensor(masks)).numpy())
    np.testing.assert_allclose(masked_max_np(values, masks), values[np.arange(50), best])
    np.testing.assert_allclose(
        masked_max(th.as_tensor(values), th.as_tensor(masks)).numpy(), values[np.arange(50), best]
    )


@pytest.mark.parametrize("source", ["rng", "space"])
def test_sample_allowed_draws_every_allowed_action_and_nothing_else(source):
    masks = np.array([[True, False, True, False], [False, False, False, True], [True, True, True, True]])
    space = spaces.Discrete(4, seed=0)
    kwargs = dict(rng=np.random.default_rng(0)) if source == "rng" else dict(space=space)
    draws = np.stack([sample_allowed(masks, **kwargs) for _ in range(400)])  # (400, 3)
    for row, mask in enumerate(masks):
        assert set(draws[:, row]) == set(np.flatnonzero(mask))


def test_a_mask_row_that_allows_nothing_is_a_clear_error_everywhere():
    masks = np.array([[True, False], [False, False]])
    for check in (
        lambda: check_masks_allow_an_action(masks),
        lambda: as_mask_batch(masks, 2, 2),
        lambda: sample_allowed(masks, rng=np.random.default_rng(0)),
        lambda: sample_allowed(masks, space=spaces.Discrete(2)),
    ):
        with pytest.raises(ValueError, match="row 1 allows no action"):
            check()


def test_sample_allowed_needs_exactly_one_source_of_randomness():
    with pytest.raises(ValueError, match="exactly one of rng"):
        sample_allowed(np.ones((1, 2), dtype=bool))
