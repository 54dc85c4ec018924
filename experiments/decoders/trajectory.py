"""Target inference from the lander's state trajectory, optionally fused with an action-based posterior.

Every competent pilot flies the lander toward its target, whatever its control law: it leans toward the pad,
brakes its horizontal speed as it gets close and comes down there. :class:`TrajectoryIntentDecoder` reads that
motion and not the pilot's actions, so it needs no model of how a particular pilot picks its actions (and a
laggy or noisy pilot's trajectory still heads to its target even when its individual actions do not).

At step ``t`` it computes design-agnostic features of the state history (:func:`trajectory_features`: the
current position, velocities, angle, angular velocity and leg contacts; the change of ``x``, ``vx`` and the
angle over the last 5, 10 and 25 steps; the time since the episode started) and a small MLP classifier turns
them into ``log q(g | f_t)`` over a grid of candidate targets. The evidence accumulates over the episode::

    log p_t(g) = w * sum_{tau <= t} log q(g | f_tau)  [+ tau_a * log p_t^action(g)]

with ``w`` the evidence weight (successive features overlap, so each step counts for a fraction of an
independent observation) and, when an ``action_decoder`` is given, its posterior over the same grid raised to
the power ``tau_a`` (a product of likelihoods: the fusion of a state model with an action model). The estimate
is the posterior mean. :func:`train_trajectory_decoder` fits the classifier on pilot rollouts.

Measured in ``benchmarks/intent.py`` (``benchmarks/results/intent.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch as th
from torch import nn

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM
from sb3_hrlpc.pilots import flawed_pilot_population, pilot_population
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder, check_n_candidates
from sb3_hrlpc.shared_control.intent.data import IntentDataset, collect_pilot_rollouts
from sb3_hrlpc.shared_control.intent.networks import NetworkWeights, NormalisedMLP

#: Look-backs (steps) of the change features.
DEFAULT_LAGS = (5, 10, 25)
#: State indices whose change over each look-back is a feature: x, vx and the angle.
_CHANGE_INDICES = (0, 2, 4)


def n_trajectory_features(lags: Sequence[int] = DEFAULT_LAGS) -> int:
    """Number of features :func:`trajectory_features` makes with look-backs ``lags``."""
    return 8 + len(_CHANGE_INDICES) * len(lags) + 1


def trajectory_features(states: np.ndarray, lags: Sequence[int] = DEFAULT_LAGS) -> np.ndarray:
    """The features of every step of whole episodes: ``(N, T, 8) -> (N, T, F)`` float32.

    Features of step ``t``: the 8 state values; for each look-back ``L`` in ``lags``, ``s_t - s_max(t - L, 0)``
    for x, vx and the angle; and ``min(t, 300) / 100``. Only the state is used (not the pilot's actions).

    :param states: ``(N, T, 8)`` states (or ``(N, T, 8 + A)`` shared-autonomy observations; the extra values are
        ignored)
    :param lags: look-backs in steps
    """
    s = np.asarray(states, dtype=np.float64)[..., :STATE_DIM]
    n, horizon = s.shape[:2]
    parts = [s]
    for lag in lags:
        earlier = s[:, np.maximum(np.arange(horizon) - int(lag), 0)]
        parts.append(s[..., _CHANGE_INDICES] - earlier[..., _CHANGE_INDICES])
    parts.append(np.broadcast_to((np.minimum(np.arange(horizon), 300) / 100.0)[None, :, None], (n, horizon, 1)))
    return np.concatenate(parts, axis=-1).astype(np.float32)


class _Classifier(NormalisedMLP):
    """Normalised features -> two tanh hidden layers -> log-probabilities over the candidate targets."""

    def forward(self, features: th.Tensor) -> th.Tensor:
        return th.log_softmax(super().forward(features), dim=-1)


class TrajectoryIntentDecoder(NetworkWeights, IntentDecoder):
    """Infers the target from the state trajectory (no pilot model), optionally fused with an action posterior.

    See the module docstring for the model. The state is ``(recent states (B, max(lags) + 1, 8), steps so far
    (B,), accumulated state evidence (B, G))`` followed by the ``action_decoder``'s own state arrays, if any.
    An untrained decoder (fresh weights) gives near-uniform evidence; train it with
    :func:`train_trajectory_decoder`.

    :param n_candidates: number G of candidate targets, evenly spaced over ``target_range``
    :param hidden_size: units of each of the classifier's two hidden layers
    :param lags: look-backs (steps) of the change features (see :func:`trajectory_features`)
    :param evidence_weight: ``w`` > 0, the weight of each step's state evidence ``log q(g | f_t)``
    :param action_decoder: ``None`` (state only), or a decoder with a ``posterior(state) -> (B, G)`` over the same
        ``n_candidates`` and ``target_range`` (a :class:`~sb3_hrlpc.shared_control.intent.BayesianIntentDecoder`)
        whose posterior is multiplied in
    :param action_weight: ``tau_a`` >= 0, the power of the action posterior in the product (1: a plain product)
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    """

    def __init__(
        self,
        n_candidates: int = 41,
        hidden_size: int = 128,
        lags: Sequence[int] = DEFAULT_LAGS,
        evidence_weight: float = 0.02,
        action_decoder: IntentDecoder | Mapping[str, Any] | None = None,
        action_weight: float = 1.0,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
    ) -> None:
        super().__init__(n_actions, target_range)
        n_candidates = check_n_candidates(n_candidates)
        if int(hidden_size) < 1:
            raise ValueError(f"hidden_size must be >= 1, got {hidden_size}.")
        lags = tuple(int(lag) for lag in lags)
        if not lags or min(lags) < 1:
            raise ValueError(f"lags must be a non-empty sequence of look-backs >= 1, got {lags!r}.")
        if not float(evidence_weight) > 0:
            raise ValueError(f"evidence_weight must be > 0, got {evidence_weight}.")
        if not float(action_weight) >= 0:
            raise ValueError(f"action_weight must be >= 0, got {action_weight}.")
        if isinstance(action_decoder, Mapping):
            action_decoder = IntentDecoder.from_dict(action_decoder)
        if action_decoder is not None:
            if not callable(getattr(action_decoder, "posterior", None)):
                raise TypeError(
                    "action_decoder needs a posterior(state) -> (B, G) method (a BayesianIntentDecoder), got "
                    f"{action_decoder!r}."
                )
            if getattr(action_decoder, "n_candidates", None) != int(n_candidates) or tuple(
                action_decoder.target_range
            ) != tuple(self.target_range):
                raise ValueError(
                    "action_decoder must use the same candidate grid: n_candidates "
                    f"{getattr(action_decoder, 'n_candidates', None)} vs {n_candidates}, target_range "
                    f"{action_decoder.target_range} vs {self.target_range}."
                )
            if action_decoder.n_actions != self.n_actions:
                raise ValueError(f"action_decoder has {action_decoder.n_actions} actions, not {self.n_actions}.")
        self.n_candidates = int(n_candidates)
        self.hidden_size = int(hidden_size)
        self.lags = lags
        self.evidence_weight = float(evidence_weight)
        self.action_decoder = action_decoder
        self.action_weight = float(action_weight)
        self.candidates = np.linspace(*self.target_range, self.n_candidates)
        self.network = _Classifier(n_trajectory_features(lags), self.hidden_size, self.n_candidates)
        self._memory = max(lags) + 1

    # ------------------------------------------------------------------ evidence
    def log_likelihoods(self, features: np.ndarray) -> np.ndarray:
        """The classifier's ``log q(g | f)`` on features ``(..., F)``: ``(..., G)`` float64."""
        with th.no_grad():
            out = self.network(th.as_tensor(np.asarray(features, dtype=np.float32)))
        return out.numpy().astype(np.float64)

    def _initial_rows(self, n: int) -> DecoderState:
        own = (
            np.zeros((n, self._memory, STATE_DIM), dtype=np.float32),
            np.zeros(n, dtype=np.int64),
            np.zeros((n, self.n_candidates), dtype=np.float64),
        )
        if self.action_decoder is None:
            return own
        return own + tuple(self.action_decoder.initial_state(n))

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        history, steps, evidence = state[:3]
        current = obs[:, :STATE_DIM]
        history = history.copy()
        fresh = steps == 0
        history[fresh] = current[fresh, None, :]  # before the episode's first state: the first state itself
        history = np.concatenate([history[:, 1:], current[:, None, :]], axis=1)
        parts = [current.astype(np.float64)]
        for lag in self.lags:
            earlier = history[:, -1 - lag]
            parts.append(current[:, _CHANGE_INDICES].astype(np.float64) - earlier[:, _CHANGE_INDICES])
        parts.append((np.minimum(steps, 300) / 100.0)[:, None])
        features = np.concatenate(parts, axis=1)
        evidence = evidence + self.evidence_weight * self.log_likelihoods(features)
        log_post = evidence
        new_state: DecoderState = (history, steps + 1, evidence)
        if self.action_decoder is not None:
            _, action_state = self.action_decoder.step(obs, tuple(state[3:]))
            with np.errstate(divide="ignore"):
                log_action = np.log(np.maximum(self.action_decoder.posterior(action_state), 1e-300))
            log_post = evidence + self.action_weight * log_action
            new_state = new_state + tuple(action_state)
        post = np.exp(log_post - log_post.max(axis=1, keepdims=True))
        post /= post.sum(axis=1, keepdims=True)
        return post @ self.candidates, new_state

    def posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, G)`` over :attr:`candidates` held in ``state`` (state evidence x action posterior)."""
        log_post = np.asarray(state[2], dtype=np.float64)
        if self.action_decoder is not None:
            log_post = log_post + self.action_weight * np.log(
                np.maximum(self.action_decoder.posterior(tuple(state[3:])), 1e-300)
            )
        post = np.exp(log_post - log_post.max(axis=1, keepdims=True))
        return post / post.sum(axis=1, keepdims=True)

    def with_action_decoder(
        self, action_decoder: IntentDecoder | None, action_weight: float = 1.0
    ) -> TrajectoryIntentDecoder:
        """A copy that shares this decoder's trained classifier and fuses it with ``action_decoder``."""
        other = type(self)(
            self.n_candidates, self.hidden_size, self.lags, self.evidence_weight, action_decoder, action_weight,
            self.n_actions, self.target_range,
        )  # fmt: skip
        other.network.load_state_dict(self.network.state_dict())
        return other

    # ------------------------------------------------------------------ saving
    def _config(self) -> dict[str, Any]:
        return {
            **super()._config(),
            "n_candidates": self.n_candidates,
            "hidden_size": self.hidden_size,
            "lags": list(self.lags),
            "evidence_weight": self.evidence_weight,
            "action_decoder": None if self.action_decoder is None else self.action_decoder.to_dict(),
            "action_weight": self.action_weight,
        }

    def __repr__(self) -> str:
        fused = "None" if self.action_decoder is None else type(self.action_decoder).__name__
        return (
            f"TrajectoryIntentDecoder(n_candidates={self.n_candidates}, hidden_size={self.hidden_size}, "
            f"lags={self.lags}, evidence_weight={self.evidence_weight}, action_decoder={fused}, "
            f"action_weight={self.action_weight}, target_range={self.target_range})"
        )


@dataclass
class TrajectoryTrainingHistory:
    """What happened while training a :class:`TrajectoryIntentDecoder`'s classifier.

    :param loss: mean cross-entropy (against the smoothed target label) per epoch, on the training steps
    :param n_episodes: training episodes
    :param n_steps: training steps (rows)
    """

    loss: list[float] = field(default_factory=list)
    n_episodes: int = 0
    n_steps: int = 0


def train_trajectory_decoder(
    pilots: Sequence[Any] | Mapping[str, Any] | None = None,
    n_episodes: int = 900,
    seed: int = 0,
    epochs: int = 15,
    hidden_size: int = 128,
    n_candidates: int = 41,
    lags: Sequence[int] = DEFAULT_LAGS,
    evidence_weight: float = 0.02,
    label_width: float = 0.05,
    max_steps: int = 300,
    batch_size: int = 512,
    learning_rate: float = 1e-3,
    dataset: IntentDataset | Sequence[IntentDataset] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
) -> tuple[TrajectoryIntentDecoder, TrajectoryTrainingHistory]:
    """Fit a :class:`TrajectoryIntentDecoder`'s classifier on pilot rollouts (state only, no action).

    Every valid step of every episode is one example: its features (:func:`trajectory_features`) and, as the
    label, a Gaussian of width ``label_width`` around the episode's target, normalised over the candidate grid
    (soft labels make neighbouring candidates similar). Cross-entropy, Adam, shuffled minibatches; the
    features are standardised with the training set's mean and standard deviation (stored in the decoder).

    :param pilots: the pilots that fly the rollouts (default: :func:`~sb3_hrlpc.pilots.pilot_population` and
        :func:`~sb3_hrlpc.pilots.flawed_pilot_population`); ignored when ``dataset`` is given
    :param n_episodes: rollouts to collect (episode ``i`` flown by pilot ``i mod n``, seed ``seed + i``)
    :param seed: seed of the first rollout and of the network's initialisation and shuffling
    :param epochs: passes over the training steps
    :param hidden_size: units of each hidden layer
    :param n_candidates: number G of candidate targets
    :param lags: look-backs of the change features
    :param evidence_weight: the decoder's ``w`` (not used in training)
    :param label_width: standard deviation (observation units) of the soft label around the target
    :param max_steps: episodes are cut after this many steps
    :param batch_size: steps per minibatch
    :param learning_rate: Adam's learning rate
    :param dataset: train on these recorded episodes (one dataset or several) instead of collecting rollouts
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget` for the rollouts
    :param progress_bar: show a progress bar while collecting rollouts
    :return: the trained decoder (state only; fuse it with :meth:`TrajectoryIntentDecoder.with_action_decoder`)
        and its training history
    """
    if dataset is None:
        if pilots is None:
            pilots = pilot_population() + flawed_pilot_population()
        datasets = [
            collect_pilot_rollouts(
                pilots, n_episodes, seed=seed, max_steps=max_steps, env_kwargs=env_kwargs, progress_bar=progress_bar,
                description="trajectory decoder rollouts",
            )
        ]  # fmt: skip
    else:
        datasets = [dataset] if isinstance(dataset, IntentDataset) else list(dataset)
    if not float(label_width) > 0:
        raise ValueError(f"label_width must be > 0, got {label_width}.")
    decoder = TrajectoryIntentDecoder(n_candidates, hidden_size, lags, evidence_weight)
    features, targets = [], []
    for data in datasets:
        f = trajectory_features(data.observations, decoder.lags)[:, :max_steps]
        mask = np.arange(f.shape[1])[None, :] < np.minimum(data.lengths, max_steps)[:, None]
        features.append(f[mask])
        targets.append(np.broadcast_to(data.targets[:, None], mask.shape)[mask])
    x = np.concatenate(features)
    y = np.concatenate(targets)
    labels = np.exp(-0.5 * ((y[:, None] - decoder.candidates[None, :]) / float(label_width)) ** 2)
    labels /= labels.sum(axis=1, keepdims=True)
    generator = th.Generator().manual_seed(int(seed))
    with th.no_grad():
        decoder.network.feature_mean.copy_(th.as_tensor(x.mean(axis=0)))
        decoder.network.feature_std.copy_(th.as_tensor(x.std(axis=0) + 1e-6))
        for layer in decoder.network.net:
            if isinstance(layer, nn.Linear):
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
    x_t, labels_t = th.as_tensor(x), th.as_tensor(labels, dtype=th.float32)
    optimizer = th.optim.Adam(decoder.network.parameters(), lr=learning_rate)
    history = TrajectoryTrainingHistory(n_episodes=sum(len(d) for d in datasets), n_steps=len(x))
    for _ in range(int(epochs)):
        order = th.randperm(len(x_t), generator=generator)
        total = 0.0
        for start in range(0, len(x_t), batch_size):
            batch = order[start : start + batch_size]
            loss = -(labels_t[batch] * decoder.network(x_t[batch])).sum(dim=1).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
        history.loss.append(total / len(x_t))
    decoder.network.eval()
    return decoder, history


__all__ = [
    "DEFAULT_LAGS",
    "TrajectoryIntentDecoder",
    "TrajectoryTrainingHistory",
    "n_trajectory_features",
    "train_trajectory_decoder",
    "trajectory_features",
]
