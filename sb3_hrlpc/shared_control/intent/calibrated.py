"""A decoder calibrated to one pilot: Bayesian inference with that pilot's own action model, learned from a short
calibration session in which the target is shown.

A small network learns the human's action distribution in target-relative coordinates,
``p_phi(a | s, g) = softmax(f_phi(x - g, y, vx, vy, angle, angular velocity, legs))``, and
:class:`CalibratedIntentDecoder` runs recursive Bayesian inference over candidate targets with
``P(a_h | s, g) = (1 - eps) p_phi(a_h | s, g) + eps / A``, mixed with repeats (``rho``) as in
:class:`~sb3_hrlpc.shared_control.intent.BayesianIntentDecoder`. The calibrated model is one more hypothesis beside
the default decoder's 10 pilot models (prior ``population_weight`` for those). The fit learns ``phi`` and ``rho``
together (``learn_repeat``). Measured: ``docs/results.md``, ``experiments/results/intent_calibrated.md``.

    decoder, _ = calibrate_intent_decoder(pilot, n_episodes=30)       # simulated pilot
    decoder, _ = CalibratedIntentDecoder.fit(recorded_dataset)          # a person's recorded episodes
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder, check_n_candidates
from sb3_hrlpc.shared_control.intent.bayesian import (
    BayesianIntentDecoder,
    bayes_update,
    check_rates,
    default_intent_decoder,
    grid_prior,
    with_repeats,
)
from sb3_hrlpc.shared_control.intent.data import IntentDataset, collect_pilot_rollouts
from sb3_hrlpc.shared_control.intent.networks import NetworkWeights, NormalisedMLP


def relative_states(states: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """The pilot model's input: the 8 state values with x measured from the target, ``(..., 8)`` float32.

    :param states: ``(..., >= 8)`` observations (only the first 8 values are used)
    :param targets: target x of each row, broadcastable to ``states.shape[:-1]``
    """
    features = np.array(np.asarray(states)[..., :STATE_DIM], dtype=np.float32)
    features[..., 0] -= np.asarray(targets, dtype=np.float32)
    return features


def earlier_states(obs: np.ndarray, previous_actions: np.ndarray, history: np.ndarray) -> np.ndarray:
    """``history`` ``(B, max_lag, 8)``, or at an episode's first step (previous action -1) the current state."""
    current = np.asarray(obs[:, :STATE_DIM], dtype=np.float32)
    return np.where((previous_actions < 0)[:, None, None], current[:, None, :], history)


def lagged_rows(log_prior: np.ndarray, max_lag: int) -> DecoderState:
    """Fresh rows ``(log prior (B, M, G), previous action -1 (B,), zero history (B, max_lag, 8))``."""
    n = len(log_prior)
    return log_prior, np.full(n, -1, dtype=np.int64), np.zeros((n, max_lag, STATE_DIM), dtype=np.float32)


def shift_history(history: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """``history`` with the current state appended and the oldest dropped."""
    if history.shape[1] == 0:
        return history
    current = np.asarray(obs[:, :STATE_DIM], dtype=np.float32)
    return np.concatenate([history[:, 1:], current[:, None, :]], axis=1)


@dataclass
class CalibrationHistory:
    """What happened while fitting a :class:`CalibratedIntentDecoder`'s pilot model.

    :param loss: mean cross-entropy per epoch on the calibration steps
    :param accuracy: share of calibration steps whose action is the model's most likely one, after training
    :param n_episodes: calibration episodes
    :param n_steps: calibration steps (rows)
    :param repeat_probability: the fitted ``rho`` (``learn_repeat``), or the decoder's given one
    """

    loss: list[float] = field(default_factory=list)
    accuracy: float = float("nan")
    n_episodes: int = 0
    n_steps: int = 0
    repeat_probability: float = float("nan")


class CalibratedIntentDecoder(NetworkWeights, IntentDecoder):
    """Recursive Bayesian inference of the target with an action model learned from one pilot's calibration.

    See the module docstring. State: ``(log joint posterior (B, M + 1, G) over the population's M models and the
    calibrated one (last), previous action (B,), the last max(lags) states (B, max(lags), 8))``. A fresh decoder
    is untrained: fit it with :meth:`fit` or :func:`calibrate_intent_decoder`.

    :param n_candidates: number G of candidate targets, evenly spaced over ``target_range``
    :param hidden_size: units of each of the pilot model's two hidden layers
    :param epsilon: probability ``eps`` in [0, 1] that the human's action is random (outside the learned model)
    :param repeat_probability: probability ``rho`` in [0, 1) that the human repeats their previous action
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    :param lags: the delays ``L`` (steps, 1-100) of earlier states the pilot model also reads (reaction delay)
    :param population_weight: prior probability in [0, 1) of the default decoder's pilot models together; 0: the
        calibrated model alone
    """

    def __init__(
        self,
        n_candidates: int = 41,
        hidden_size: int = 64,
        epsilon: float = 0.1,
        repeat_probability: float = 0.5,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
        lags: Sequence[int] = (),
        population_weight: float = 0.5,
    ) -> None:
        super().__init__(n_actions, target_range)
        n_candidates = check_n_candidates(n_candidates)
        if int(hidden_size) < 1:
            raise ValueError(f"hidden_size must be >= 1, got {hidden_size}.")
        check_rates(epsilon, repeat_probability)
        lags = list(lags)
        if any(isinstance(lag, bool) or int(lag) != lag or not 1 <= lag <= 100 for lag in lags):
            raise ValueError(f"lags must be whole numbers of steps in [1, 100], got {lags!r}.")
        self.n_candidates = int(n_candidates)
        self.hidden_size = int(hidden_size)
        self.epsilon = float(epsilon)
        self.repeat_probability = float(repeat_probability)
        self.lags = tuple(sorted({int(lag) for lag in lags}))
        if not 0.0 <= float(population_weight) < 1.0:
            raise ValueError(
                f"population_weight (the prior of the default decoder's pilot models) must be in [0, 1), got "
                f"{population_weight}; 0 uses the calibrated model alone."
            )
        self.population_weight = float(population_weight)
        #: the default decoder, whose models are hypotheses beside the calibrated one (``None`` with weight 0)
        self.population = None
        if self.population_weight > 0:
            self.population = default_intent_decoder(
                n_candidates=int(n_candidates), target_range=target_range, n_actions=n_actions
            )
        n_population = 0 if self.population is None else len(self.population.pilot_models)
        model_prior = [self.population_weight / max(n_population, 1)] * n_population + [1.0 - self.population_weight]
        #: ``(M + 1, G)`` the log prior over (model, target): the population's models, then the calibrated one
        self._log_prior = grid_prior(np.log(np.asarray(model_prior)), int(n_candidates))
        self.candidates = np.linspace(*self.target_range, self.n_candidates)
        self.network = NormalisedMLP(self.n_features, self.hidden_size, self.n_actions)

    @property
    def n_features(self) -> int:
        """The pilot model's input size: the target-relative state now and at each lag."""
        return STATE_DIM * (1 + len(self.lags))

    @property
    def max_lag(self) -> int:
        """How many earlier states the decoder keeps (the largest lag, 0 without lags)."""
        return max(self.lags, default=0)

    def model_inputs(self, states: np.ndarray, history: np.ndarray | None, targets: Any) -> np.ndarray:
        """The pilot model's input: the target-relative state and, for each lag ``L``, the one ``L`` steps before.

        :param states: ``(..., >= 8)`` the current states
        :param history: ``(..., max_lag, 8)`` the earlier states, oldest first; ``None``: the current ones
        :param targets: target x of each row, broadcastable to ``states.shape[:-1]``
        :return: ``(..., n_features)`` float32
        """
        parts = [relative_states(states, targets)]
        for lag in self.lags:
            earlier = states if history is None else history[..., self.max_lag - lag, :]
            parts.append(relative_states(earlier, targets))
        return np.concatenate(parts, axis=-1)

    def action_probabilities(self, obs: np.ndarray, history: np.ndarray | None = None) -> np.ndarray:
        """The learned ``p_phi(a | s, g)`` on full observations ``(N, 9)`` (state and target): ``(N, A)``.

        :param history: ``(N, max_lag, 8)`` the earlier states (with ``lags``); ``None``: the current ones
        """
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != STATE_DIM + 1:
            raise ValueError(f"action_probabilities expects (N, {STATE_DIM + 1}) observations, got {obs.shape}.")
        with th.no_grad():
            logits = self.network(th.as_tensor(self.model_inputs(obs, history, obs[:, STATE_DIM])))
        return th.softmax(logits, dim=-1).numpy().astype(np.float64)

    def intended_action(self, obs: np.ndarray) -> np.ndarray:
        """The learned model's most likely action on full observations ``(N, 9)``: ``(N,)`` (a pilot model's API)."""
        return self.action_probabilities(obs).argmax(axis=1)

    def likelihood(
        self, obs: np.ndarray, previous_actions: np.ndarray | None = None, history: np.ndarray | None = None
    ) -> np.ndarray:
        """``P(a_h | s, g)`` for every candidate ``g`` (with the repeat term when ``previous_actions`` is given).

        :param obs: ``(B, 8 + A)`` shared-autonomy observations
        :param previous_actions: ``(B,)`` the human's previous actions (-1: none, the episode's first step)
        :param history: ``(B, max_lag, 8)`` the earlier states (with ``lags``); ``None``: the current ones
        :return: ``(B, G)``
        """
        obs = self._check_obs(obs)
        human = self._pilot_actions(obs)
        n, g = len(obs), self.n_candidates
        states = np.repeat(obs[:, None, :STATE_DIM], g, axis=1)
        earlier = None if history is None else np.repeat(np.asarray(history)[:, None], g, axis=1)
        with th.no_grad():
            logits = self.network(th.as_tensor(self.model_inputs(states, earlier, self.candidates[None, :])))
        probs = th.softmax(logits, dim=-1).numpy().astype(np.float64)[np.arange(n), :, human]
        likelihood = (1.0 - self.epsilon) * probs + self.epsilon / self.n_actions
        return with_repeats(likelihood, human, previous_actions, self.repeat_probability)

    posterior = BayesianIntentDecoder.posterior

    def calibrated_share(self, state: DecoderState) -> np.ndarray:
        """``(B,)`` the posterior probability that the calibrated model, not one of the population's, is the human's."""
        return np.exp(state[0][:, -1]).sum(axis=1)

    def _initial_rows(self, n: int) -> DecoderState:
        return lagged_rows(np.tile(self._log_prior, (n, 1, 1)), self.max_lag)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        history = earlier_states(obs, state[1], state[2])
        likelihood = self.likelihood(obs, state[1], history if self.lags else None)[:, None, :]
        if self.population is not None:
            likelihood = np.concatenate([self.population.likelihood(obs, state[1]), likelihood], axis=1)
        log_post = bayes_update(state[0], likelihood, self._restart)
        estimate = self.posterior((log_post,)) @ self.candidates
        return estimate, (log_post, self._pilot_actions(obs), shift_history(history, obs))

    _restart = BayesianIntentDecoder._restart

    @classmethod
    def _from_config(cls, config: dict[str, Any], weights: Any) -> Any:
        # a file written before the population joined is the calibrated model alone
        return super()._from_config({"population_weight": 0.0, **config}, weights)

    @classmethod
    def fit(
        cls,
        dataset: IntentDataset,
        epochs: int = 40,
        batch_size: int = 256,
        learning_rate: float = 3e-3,
        seed: int = 0,
        learn_repeat: bool = True,
        **decoder_kwargs: Any,
    ) -> tuple[CalibratedIntentDecoder, CalibrationHistory]:
        """Learn the pilot model from calibration episodes whose targets are known (every valid step an example).

        With ``learn_repeat`` the loss is the negative log of ``rho [a_t == a_{t-1}] + (1 - rho) p_phi(a_t | s_t, g)``
        and ``rho`` is fitted with ``phi``; without it, cross-entropy on ``p_phi``. Adam on shuffled minibatches,
        inputs standardised with the calibration set's statistics.

        :param dataset: the pilot's calibration episodes, with their targets
        :param epochs: passes over the calibration steps
        :param batch_size: steps per minibatch
        :param learning_rate: Adam's learning rate
        :param seed: seed of the network's initialisation and of the shuffling
        :param learn_repeat: fit the repeat probability ``rho`` with the pilot model
        :param decoder_kwargs: the decoder's parameters (``n_candidates``, ``hidden_size``, ``epsilon``, ...)
        :return: the calibrated decoder and its training history
        :raises ValueError: on an empty dataset, observations that are not shared-autonomy ones, a target or
            observation that is not a finite number, or a fit whose result is not finite
        """
        decoder = cls(**decoder_kwargs)
        observations = np.asarray(dataset.observations)
        if observations.ndim != 3 or observations.shape[2] != decoder.obs_dim:
            raise ValueError(
                f"Calibration needs (N, T, {decoder.obs_dim}) shared-autonomy observations, got {observations.shape}."
            )
        mask = dataset.mask
        if len(dataset) == 0 or not mask.any():
            raise ValueError("The calibration dataset has no steps; fly at least one calibration episode.")
        dataset.check_finite()
        targets = np.broadcast_to(np.asarray(dataset.targets, dtype=np.float32)[:, None], mask.shape)[mask]
        rows = observations[mask]
        actions = decoder._pilot_actions(rows.astype(np.float32))
        previous = np.full(mask.shape, -1, dtype=np.int64)  # each step's previous action (-1: an episode's first)
        previous[:, 1:] = np.argmax(observations[:, :-1, STATE_DIM:], axis=2)
        steps = np.arange(observations.shape[1])
        history = np.zeros((*mask.shape, decoder.max_lag, STATE_DIM), dtype=np.float32)  # oldest first, as decoding
        for lag in decoder.lags:  # the episode's first state stands in for the steps before it
            history[:, :, decoder.max_lag - lag] = observations[:, np.maximum(steps - lag, 0), :STATE_DIM]
        features = th.as_tensor(decoder.model_inputs(rows, history[mask], targets))
        labels = th.as_tensor(actions, dtype=th.long)
        repeated = th.as_tensor(previous[mask] == actions, dtype=th.float32)
        has_previous = th.as_tensor(previous[mask] >= 0)
        generator = th.Generator().manual_seed(int(seed))
        with th.random.fork_rng(devices=[]):
            th.manual_seed(int(seed))
            decoder.network = NormalisedMLP(decoder.n_features, decoder.hidden_size, decoder.n_actions)
        decoder.network.feature_mean.copy_(features.mean(dim=0))
        if len(features) > 1:
            decoder.network.feature_std.copy_(features.std(dim=0).clamp_min(1e-3))
        # rho = sigmoid(repeat_logit), started at the share of steps that repeat the previous action
        start = float(repeated[has_previous].mean()) if bool(has_previous.any()) else 0.5
        start = min(max(start, 0.01), 0.99)
        repeat_logit = th.tensor([np.log(start / (1.0 - start))], dtype=th.float32, requires_grad=True)
        parameters = [*decoder.network.parameters(), *([repeat_logit] if learn_repeat else [])]
        optimizer = th.optim.Adam(parameters, lr=learning_rate)
        history = CalibrationHistory(n_episodes=len(dataset), n_steps=len(labels))
        for _ in range(int(epochs)):
            order = th.randperm(len(labels), generator=generator)
            total = 0.0
            for start in range(0, len(labels), int(batch_size)):
                batch = order[start : start + int(batch_size)]
                logits = decoder.network(features[batch])
                if learn_repeat:
                    rho = th.sigmoid(repeat_logit)
                    policy = th.softmax(logits, dim=1).gather(1, labels[batch, None])[:, 0]
                    mixture = th.where(has_previous[batch], rho * repeated[batch] + (1 - rho) * policy, policy)
                    loss = -th.log(mixture.clamp_min(1e-12)).mean()
                else:
                    loss = nn.functional.cross_entropy(logits, labels[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += loss.item() * len(batch)
            history.loss.append(total / len(labels))
        if learn_repeat:  # below 1, as the decoder requires
            decoder.repeat_probability = min(float(th.sigmoid(repeat_logit.detach())), 0.99)
        history.repeat_probability = decoder.repeat_probability
        weights = th.cat([p.detach().reshape(-1) for p in decoder.network.parameters()])
        if not (np.isfinite([*history.loss, decoder.repeat_probability]).all() and bool(weights.isfinite().all())):
            raise ValueError(
                f"The calibration diverged: its loss, weights or repeat probability (rho = "
                f"{decoder.repeat_probability}) are not finite numbers, so no decoder is made. Try a smaller "
                f"learning_rate (got {learning_rate}) or fewer epochs."
            )
        with th.no_grad():
            history.accuracy = float((decoder.network(features).argmax(dim=1) == labels).float().mean())
        return decoder, history

    def _config(self) -> dict[str, Any]:
        config = {k: getattr(self, k) for k in ("n_candidates", "hidden_size", "epsilon", "repeat_probability")}
        return {**super()._config(), **config, "lags": list(self.lags), "population_weight": self.population_weight}


def calibrate_intent_decoder(
    pilot: Any,
    n_episodes: int = 30,
    seed: int = 0,
    max_steps: int = 300,
    env_kwargs: dict[str, Any] | None = None,
    **fit_kwargs: Any,
) -> tuple[CalibratedIntentDecoder, CalibrationHistory]:
    """Calibrate a decoder to one simulated pilot: it flies ``n_episodes`` alone, the targets known.

    :param pilot: the pilot (anything :func:`~sb3_hrlpc.shared_control.intent.collect_pilot_rollouts` flies)
    :param n_episodes: calibration episodes ``K``
    :param seed: seed of the first calibration episode (episode ``i`` uses ``seed + i``) and of the fit
    :param max_steps: episodes are cut after this many steps
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`
    :param fit_kwargs: passed to :meth:`CalibratedIntentDecoder.fit` (``epochs``, ``epsilon``, ...)
    :return: the calibrated decoder and its training history
    """
    if int(n_episodes) < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}.")
    dataset = collect_pilot_rollouts(
        [pilot], int(n_episodes), seed=seed, max_steps=max_steps, env_kwargs=env_kwargs, description="calibration"
    )
    return CalibratedIntentDecoder.fit(dataset, seed=seed, **fit_kwargs)


__all__ = [
    "CalibratedIntentDecoder",
    "CalibrationHistory",
    "bayes_update",
    "calibrate_intent_decoder",
    "earlier_states",
    "lagged_rows",
    "relative_states",
    "shift_history",
]
