"""Intent decoders: estimate the hidden landing target from the history of shared-autonomy observations.

In shared control the agent sees ``s* = [8 state values; one-hot(a_h)]``
(:class:`~sb3_hrlpc.envs.SharedAutonomyEnv`) and not the target. An :class:`IntentDecoder` turns the history
of ``s*`` into an estimate of the target's x (in observation units, the same as index 0 of the state), which
the shared-control policy puts back at index 8 of the observation before asking the agent's Q-network.

Decoders run on batches of parallel envs, one step at a time, with an explicit recurrent state (like SB3's
recurrent policies)::

    state = decoder.initial_state(n_envs)
    # obs_star (B, 12) float, episode_start (B,) bool
    estimate, state = decoder.step(obs_star, state, episode_start)

Rows whose ``episode_start`` is True reset their state before consuming their observation.

Decoders here:

- :class:`LSTMIntentDecoder`, the paper's: an LSTM over the ``s*`` history regressing the target at every
  step, trained by :func:`train_lstm_decoder` on rollouts of a pilot population
  (``examples/train_intent_decoder.py``);
- :class:`BayesianIntentDecoder`: recursive Bayesian inference over a grid of candidate targets with a model
  of how pilots act (their deterministic ``intended_action``);
- :class:`PriorMeanDecoder`: always the centre of the target range (a floor for benchmarks).

Every decoder saves to one file (:meth:`IntentDecoder.save`, :meth:`IntentDecoder.load`), converts to and from
a plain dict (:meth:`IntentDecoder.to_dict`, :meth:`IntentDecoder.from_dict`) so that a policy can store it
inside its own file, and pickles.
"""

from __future__ import annotations

import io
import os
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch as th
from torch import nn
from tqdm.auto import tqdm

from sb3_hrlpc.pilots.heuristic import HeuristicBank

#: Number of state values in ``s*`` (the target is hidden).
STATE_DIM = 8
#: Default number of actions (LunarLander).
N_ACTIONS = 4
#: Default range of the target's x (observation units), as in :class:`~sb3_hrlpc.envs.LunarLanderTarget`.
DEFAULT_TARGET_RANGE = (-0.5, 0.5)
#: Version of the dict / file format written by :meth:`IntentDecoder.to_dict`.
FORMAT_VERSION = 1

DecoderState = tuple[np.ndarray, ...]


def _check_target_range(target_range: Sequence[float]) -> tuple[float, float]:
    if len(target_range) != 2:
        raise ValueError(f"target_range must be (low, high), got {target_range!r}.")
    low, high = float(target_range[0]), float(target_range[1])
    if not low < high:
        raise ValueError(f"target_range must satisfy low < high, got {target_range!r}.")
    return low, high


class IntentDecoder(ABC):
    """Base class of intent decoders: a recurrent map from the ``s*`` history to a target estimate.

    The state is a tuple of numpy arrays whose first dimension is the number of envs, so that it can travel in
    the ``state`` of an SB3 ``predict`` call. Subclasses implement :meth:`_initial_rows` (the state of fresh
    episodes), :meth:`_step` (one batched update) and :meth:`_config` / :meth:`_weights` for saving.

    :param n_actions: number of discrete actions A; observations have ``8 + A`` values
    :param target_range: ``(low, high)`` range of the target's x (observation units); estimates lie inside it
    """

    _registry: ClassVar[dict[str, type[IntentDecoder]]] = {}

    def __init__(self, n_actions: int = N_ACTIONS, target_range: Sequence[float] = DEFAULT_TARGET_RANGE) -> None:
        if int(n_actions) < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}.")
        self.n_actions = int(n_actions)
        self.target_range = _check_target_range(target_range)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        IntentDecoder._registry[cls.__name__] = cls

    @property
    def obs_dim(self) -> int:
        """Size of one ``s*`` observation: 8 state values and the one-hot pilot action."""
        return STATE_DIM + self.n_actions

    @property
    def prior_mean(self) -> float:
        """Centre of the target range."""
        return 0.5 * (self.target_range[0] + self.target_range[1])

    # ------------------------------------------------------------------ public API
    def initial_state(self, n_envs: int) -> DecoderState:
        """Return the state of ``n_envs`` envs at the start of an episode.

        :param n_envs: number of parallel envs B
        :return: a tuple of arrays, each of first dimension B
        """
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
        return self._initial_rows(int(n_envs))

    def step(
        self,
        obs_star: np.ndarray,
        state: DecoderState | None,
        episode_start: np.ndarray | None = None,
    ) -> tuple[np.ndarray, DecoderState]:
        """Consume one observation per env and return the target estimates.

        :param obs_star: ``(B, 8 + A)`` shared-autonomy observations ``s* = [state; one-hot(a_h)]``
        :param state: the state returned by the previous call (or :meth:`initial_state`); ``None`` starts
            afresh
        :param episode_start: ``(B,)`` bool, True where the observation is the first of an episode (that row's
            state is reset first); ``None`` means no row starts an episode
        :return: ``(estimates (B,) float64 in observation units, new_state)``
        """
        obs = self._check_obs(obs_star)
        n_envs = obs.shape[0]
        if state is None:
            state = self.initial_state(n_envs)
        state = self._check_state(state, n_envs)
        if episode_start is None:
            starts = np.zeros(n_envs, dtype=bool)
        else:
            starts = np.asarray(episode_start).astype(bool).reshape(-1)
            if starts.shape != (n_envs,):
                raise ValueError(
                    f"episode_start must have shape ({n_envs},) (one flag per env), got {np.shape(episode_start)}."
                )
        if starts.any():
            fresh = self._initial_rows(int(starts.sum()))
            state = tuple(part.copy() for part in state)
            for part, new in zip(state, fresh, strict=True):
                part[starts] = new
        estimate, new_state = self._step(obs, state)
        return np.asarray(estimate, dtype=np.float64), new_state

    def decode_episodes(self, observations: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
        """Run the decoder over whole episodes at once (one batched :meth:`step` per time step).

        :param observations: ``(N, T, 8 + A)`` observations of N episodes
        :param lengths: ``(N,)`` valid steps of each episode; past its end an episode's estimates are NaN (its
            last valid observation is fed again, so padding never reaches the decoder). ``None``: all T valid
        :return: ``(N, T)`` estimate after each step
        """
        observations = np.asarray(observations, dtype=np.float32)
        if observations.ndim != 3:
            raise ValueError(f"decode_episodes expects (N, T, {self.obs_dim}) observations, got {observations.shape}.")
        n, horizon = observations.shape[:2]
        if lengths is None:
            lengths = np.full(n, horizon)
        lengths = np.asarray(lengths, dtype=np.int64)
        if lengths.shape != (n,) or np.any(lengths < 1) or np.any(lengths > horizon):
            raise ValueError(f"lengths must be (N,) = ({n},) integers in [1, {horizon}], got {lengths!r}.")
        estimates = np.empty((n, horizon), dtype=np.float64)
        state = self.initial_state(n)
        rows = np.arange(n)
        for t in range(horizon):
            obs = observations[rows, np.minimum(t, lengths - 1)]
            estimates[:, t], state = self.step(obs, state, np.full(n, t == 0))
        estimates[np.arange(horizon)[None, :] >= lengths[:, None]] = np.nan
        return estimates

    # ------------------------------------------------------------------ saving
    def to_dict(self) -> dict[str, Any]:
        """Return everything needed to rebuild the decoder: its class, config and weights (tensors)."""
        return {
            "format_version": FORMAT_VERSION,
            "class": type(self).__name__,
            "config": self._config(),
            "weights": self._weights(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> IntentDecoder:
        """Rebuild a decoder from :meth:`to_dict`'s output.

        Called on :class:`IntentDecoder` it returns whichever decoder class ``data`` names; called on a
        subclass it also checks that the class matches.
        """
        try:
            name = data["class"]
        except (KeyError, TypeError) as e:
            raise ValueError(
                "Not an intent decoder dict: it has no 'class' entry (use IntentDecoder.to_dict())."
            ) from e
        if data.get("format_version", FORMAT_VERSION) > FORMAT_VERSION:
            raise ValueError(
                f"Intent decoder format {data['format_version']} is newer than this version of sb3_hrlpc "
                f"understands ({FORMAT_VERSION}); upgrade sb3_hrlpc."
            )
        if name not in IntentDecoder._registry:
            raise ValueError(f"Unknown intent decoder class {name!r}; known: {sorted(IntentDecoder._registry)}.")
        decoder_cls = IntentDecoder._registry[name]
        if not issubclass(decoder_cls, cls):
            raise TypeError(f"The data holds a {name}, not a {cls.__name__}; load it with IntentDecoder.from_dict.")
        return decoder_cls._from_config(dict(data["config"]), data.get("weights", {}))

    def save(self, path: str | os.PathLike | io.BufferedIOBase) -> None:
        """Save the decoder (class, config, weights) to one file written with ``torch.save``."""
        th.save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | os.PathLike | io.BufferedIOBase, device: str | th.device = "cpu") -> IntentDecoder:
        """Load a decoder written by :meth:`save`.

        The file may hold pickled Python objects (the Bayesian decoder's pilot models), so, as with any SB3
        model, only load files you trust.

        :param path: the file
        :param device: where torch weights go
        """
        data = th.load(path, map_location=device, weights_only=False)
        return cls.from_dict(data)

    # ------------------------------------------------------------------ subclass hooks
    @abstractmethod
    def _initial_rows(self, n: int) -> DecoderState:
        """State of ``n`` fresh episodes."""

    @abstractmethod
    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        """One update on validated ``obs (B, 8 + A)`` float32 and a state whose reset rows are fresh."""

    def _config(self) -> dict[str, Any]:
        return {"n_actions": self.n_actions, "target_range": self.target_range}

    def _weights(self) -> dict[str, Any]:
        return {}

    @classmethod
    def _from_config(cls, config: dict[str, Any], weights: Mapping[str, Any]) -> IntentDecoder:
        return cls(**config)

    # ------------------------------------------------------------------ checks
    def _check_obs(self, obs_star: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs_star, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"{type(self).__name__} expects a batch of shared-autonomy observations of shape "
                f"(B, {self.obs_dim}) (8 state values and a one-hot of the {self.n_actions} pilot actions), "
                f"got shape {obs.shape}. Pass SharedAutonomyEnv observations (not the 9-float full "
                "observation); reshape a single one with obs[None]."
            )
        return obs

    def _check_state(self, state: DecoderState, n_envs: int) -> DecoderState:
        reference = self._initial_rows(1)
        if not isinstance(state, tuple) or len(state) != len(reference):
            raise ValueError(
                f"{type(self).__name__} state must be a tuple of {len(reference)} arrays "
                "(from initial_state), "
                f"got {type(state).__name__}."
            )
        for part, ref in zip(state, reference, strict=True):
            if not isinstance(part, np.ndarray) or part.shape[1:] != ref.shape[1:] or part.shape[0] != n_envs:
                raise ValueError(
                    f"{type(self).__name__} state arrays must have shape ({n_envs}, *{ref.shape[1:]}) "
                    f"for {n_envs} envs, got {getattr(part, 'shape', type(part).__name__)}; call "
                    "initial_state(n_envs) when the number of envs changes."
                )
        return state

    def __repr__(self) -> str:
        config = ", ".join(f"{k}={v!r}" for k, v in self._config().items() if k != "pilot_models")
        return f"{type(self).__name__}({config})"


# ====================================================================== baseline
class PriorMeanDecoder(IntentDecoder):
    """Always estimates the centre of the target range: the floor any decoder should beat.

    Its state counts the steps of the current episode (unused by the estimate, kept so every decoder has one).

    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    """

    def _initial_rows(self, n: int) -> DecoderState:
        return (np.zeros(n, dtype=np.int64),)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        return np.full(obs.shape[0], self.prior_mean), (state[0] + 1,)


# ====================================================================== LSTM (the paper's)
class _LSTMNetwork(nn.Module):
    """LSTM over ``s*`` followed by a linear head squashed into the target range."""

    def __init__(self, input_dim: int, hidden_size: int, num_layers: int, target_range: tuple[float, float]) -> None:
        super().__init__()
        self.lstm = nn.LSTM(input_dim, hidden_size, num_layers=num_layers, batch_first=True)
        self.head = nn.Linear(hidden_size, 1)
        low, high = target_range
        self.register_buffer("centre", th.tensor(0.5 * (low + high)), persistent=False)
        self.register_buffer("half_width", th.tensor(0.5 * (high - low)), persistent=False)

    def forward(
        self, x: th.Tensor, hidden: tuple[th.Tensor, th.Tensor] | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        out, hidden = self.lstm(x, hidden)
        estimate = self.centre + self.half_width * th.tanh(self.head(out).squeeze(-1))
        return estimate, hidden


class LSTMIntentDecoder(IntentDecoder):
    """The paper's decoder: an LSTM over the ``s*`` history that regresses the target's x at every step.

    The output ``centre + half_width * tanh(linear(h_t))`` lies inside the target range. Train it with
    :func:`train_lstm_decoder`; an untrained decoder gives (small) random estimates. The state is ``(h, c)``,
    each of shape ``(B, num_layers, hidden_size)``.

    :param n_actions: number of discrete actions A (inputs have ``8 + A`` values)
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    :param hidden_size: LSTM hidden units
    :param num_layers: stacked LSTM layers
    :param device: torch device of the network
    """

    def __init__(
        self,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
        hidden_size: int = 64,
        num_layers: int = 1,
        device: str | th.device = "cpu",
    ) -> None:
        super().__init__(n_actions, target_range)
        if int(hidden_size) < 1 or int(num_layers) < 1:
            raise ValueError(f"hidden_size and num_layers must be >= 1, got {hidden_size} and {num_layers}.")
        self.hidden_size = int(hidden_size)
        self.num_layers = int(num_layers)
        self.device = th.device(device)
        self.network = _LSTMNetwork(self.obs_dim, self.hidden_size, self.num_layers, self.target_range).to(self.device)
        self.network.eval()

    def _initial_rows(self, n: int) -> DecoderState:
        zeros = np.zeros((n, self.num_layers, self.hidden_size), dtype=np.float32)
        return zeros, zeros.copy()

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        h, c = (th.as_tensor(part, device=self.device).transpose(0, 1).contiguous() for part in state)
        with th.no_grad():
            estimate, (h, c) = self.network(th.as_tensor(obs, device=self.device)[:, None, :], (h, c))
        new_state = tuple(part.transpose(0, 1).cpu().numpy().copy() for part in (h, c))
        return estimate[:, 0].cpu().numpy(), new_state

    def predict_sequences(self, observations: th.Tensor) -> th.Tensor:
        """Differentiable estimates for whole sequences ``(N, T, 8 + A) -> (N, T)`` (used in training)."""
        return self.network(observations)[0]

    def _config(self) -> dict[str, Any]:
        return {**super()._config(), "hidden_size": self.hidden_size, "num_layers": self.num_layers}

    def _weights(self) -> dict[str, Any]:
        return {name: tensor.detach().cpu() for name, tensor in self.network.state_dict().items()}

    @classmethod
    def _from_config(cls, config: dict[str, Any], weights: Mapping[str, Any]) -> LSTMIntentDecoder:
        decoder = cls(**config)
        decoder.network.load_state_dict(dict(weights))
        return decoder


# ====================================================================== Bayesian
def _default_pilot_model() -> Any:
    try:
        from sb3_hrlpc.pilots import HeuristicPilot
    except ImportError:  # the package may not export it (yet)
        from sb3_hrlpc.pilots.heuristic import HeuristicPilot
    return HeuristicPilot()


class BayesianIntentDecoder(IntentDecoder):
    """Recursive Bayesian inference of the target over a grid of candidates, with a model of how pilots act.

    The candidates ``g_1..g_G`` cover the target range evenly. A pilot model is any object with a vectorised
    ``intended_action(obs (N, 9)) -> (N,)`` (for example :class:`~sb3_hrlpc.pilots.HeuristicPilot`, or a
    mistake wrapper of one): the action ``pi_m(s, g)`` that a pilot of kind ``m`` who aims at ``g`` means to take
    in state ``s``. The likelihood of the human's action is::

        P(a_h | s, g, m) = (1 - eps) * [a_h == pi_m(s, g)] + eps / A

    with ``eps`` the probability that the human acts at random (robustness to noisy humans: one wrong action
    multiplies a candidate's odds by ``eps / A / (1 - eps + eps / A)`` instead of ruling it out). Laggy humans
    repeat their previous action; with ``repeat_probability`` ``rho > 0`` the likelihood of every step after the
    first becomes ``rho * [a_h == a_prev] + (1 - rho) * P(a_h | s, g, m)``, so repeated actions count for less.

    With several models the posterior is joint over (model, target), so the decoder also finds which kind of
    pilot the human flies like (a biased model explains a biased human). It is updated in log space::

        log p_t(m, g) = lambda * log p_{t-1}(m, g) + log P(a_h,t | s_t, g, m) - log Z_t

    with the forgetting factor ``lambda`` in (0, 1] (1: exact Bayes; below 1 old evidence fades, so the
    posterior can follow a human who changes their mind and recover from early mistakes, at the price of never
    becoming fully certain). The estimate is the posterior mean of ``g``. One step makes one ``intended_action``
    call per model on a ``(B * G, 9)`` batch. The state is ``(log posterior (B, M, G), previous action (B,))``.

    :param pilot_model: a model with vectorised ``intended_action``, or a sequence of M of them;
        default: ``HeuristicPilot()`` (the target-aware expert of :mod:`sb3_hrlpc.pilots`)
    :param n_candidates: number G of candidate targets
    :param epsilon: probability ``eps`` in [0, 1] that the human's action is random (with 0, a row whose
        action no candidate explains restarts from the uniform prior)
    :param forgetting: forgetting factor ``lambda`` in (0, 1]
    :param repeat_probability: probability ``rho`` in [0, 1) that the human repeats their previous action
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units); the grid spans it
    """

    def __init__(
        self,
        pilot_model: Any | Sequence[Any] | None = None,
        n_candidates: int = 41,
        epsilon: float = 0.3,
        forgetting: float = 1.0,
        repeat_probability: float = 0.0,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
    ) -> None:
        super().__init__(n_actions, target_range)
        if pilot_model is None:
            pilot_model = _default_pilot_model()
        models = list(pilot_model) if isinstance(pilot_model, (list, tuple)) else [pilot_model]
        if not models:
            raise ValueError("pilot_model must be a model or a non-empty sequence of models.")
        for model in models:
            if not callable(getattr(model, "intended_action", None)):
                raise TypeError(
                    "A pilot model needs a vectorised intended_action(obs (N, 9)) -> (N,) (such as "
                    f"HeuristicPilot, or a mistake wrapper around one), got {model!r}."
                )
        if int(n_candidates) < 2:
            raise ValueError(f"n_candidates must be >= 2, got {n_candidates}.")
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"epsilon (probability of a random human action) must be in [0, 1], got {epsilon}.")
        if not 0.0 < float(forgetting) <= 1.0:
            raise ValueError(f"forgetting (lambda) must be in (0, 1], got {forgetting}.")
        if not 0.0 <= float(repeat_probability) < 1.0:
            raise ValueError(f"repeat_probability (rho) must be in [0, 1), got {repeat_probability}.")
        self.pilot_models = models
        self._bank = HeuristicBank.from_models(models)
        self.n_candidates = int(n_candidates)
        self.epsilon = float(epsilon)
        self.forgetting = float(forgetting)
        self.repeat_probability = float(repeat_probability)
        self.candidates = np.linspace(*self.target_range, self.n_candidates)
        shape = (len(models), self.n_candidates)
        self._log_prior = np.full(shape, -np.log(shape[0] * shape[1]))

    def _initial_rows(self, n: int) -> DecoderState:
        return np.tile(self._log_prior, (n, 1, 1)), np.full(n, -1, dtype=np.int64)

    def likelihood(self, obs: np.ndarray, previous_actions: np.ndarray | None = None) -> np.ndarray:
        """``P(a_h | s, g, m)`` (with the repeat term when ``previous_actions`` is given): ``(B, M, G)``.

        :param obs: ``(B, 8 + A)`` observations
        :param previous_actions: ``(B,)`` the human's previous actions (-1: none, the episode's first step)
        """
        obs = self._check_obs(obs)
        states, human = obs[:, :STATE_DIM], self._human_actions(obs)
        n, g = obs.shape[0], self.n_candidates
        full = np.empty((n, g, STATE_DIM + 1), dtype=np.float64)
        full[:, :, :STATE_DIM] = states[:, None, :]
        full[:, :, STATE_DIM] = self.candidates[None, :]
        full = full.reshape(n * g, STATE_DIM + 1)
        if self._bank is not None:  # all models are (wrapped) heuristic pilots: one vectorised pass for all of them
            actions = self._bank.intended_actions(full).reshape(len(self.pilot_models), n, g).transpose(1, 0, 2)
        else:
            actions = np.stack([np.asarray(m.intended_action(full)).reshape(n, g) for m in self.pilot_models], axis=1)
        agree = actions == human[:, None, None]
        likelihood = (1.0 - self.epsilon) * agree + self.epsilon / self.n_actions
        if self.repeat_probability > 0 and previous_actions is not None:
            previous = np.asarray(previous_actions)[:, None, None]
            rho = self.repeat_probability
            mixed = rho * (previous == human[:, None, None]) + (1.0 - rho) * likelihood
            likelihood = np.where(previous >= 0, mixed, likelihood)
        return likelihood

    def posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, G)`` over :attr:`candidates` held in ``state`` (summed over models)."""
        return np.exp(state[0]).sum(axis=1)

    def model_posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, M)`` over :attr:`pilot_models` held in ``state``."""
        return np.exp(state[0]).sum(axis=2)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        n = obs.shape[0]
        with np.errstate(divide="ignore"):
            log_post = (self.forgetting * state[0] + np.log(self.likelihood(obs, state[1]))).reshape(n, -1)
        top = log_post.max(axis=1, keepdims=True)
        vanished = ~np.isfinite(top[:, 0])  # only possible with epsilon = 0: no candidate explains the action
        if vanished.any():
            log_post[vanished] = self._log_prior.reshape(-1)
            top[vanished] = self._log_prior.max()
        log_post -= top + np.log(np.exp(log_post - top).sum(axis=1, keepdims=True))
        log_post = log_post.reshape(state[0].shape)
        estimate = np.exp(log_post).sum(axis=1) @ self.candidates
        return estimate, (log_post, self._human_actions(obs))

    def _human_actions(self, obs: np.ndarray) -> np.ndarray:
        one_hot = obs[:, STATE_DIM:]
        if np.any(np.abs(one_hot.sum(axis=1) - 1.0) > 1e-4) or np.any((one_hot != 0) & (one_hot != 1)):
            raise ValueError(
                f"The last {self.n_actions} values of each observation must be a one-hot of the pilot's "
                "action (SharedAutonomyEnv's layout); got rows that are not."
            )
        return one_hot.argmax(axis=1)

    def _config(self) -> dict[str, Any]:
        return {
            **super()._config(),
            "pilot_model": self.pilot_models,
            "n_candidates": self.n_candidates,
            "epsilon": self.epsilon,
            "forgetting": self.forgetting,
            "repeat_probability": self.repeat_probability,
        }

    def __repr__(self) -> str:
        names = [getattr(m, "name", type(m).__name__) for m in self.pilot_models]
        return (
            f"BayesianIntentDecoder(pilot_model={names}, n_candidates={self.n_candidates}, "
            f"epsilon={self.epsilon}, forgetting={self.forgetting}, repeat_probability={self.repeat_probability}, "
            f"target_range={self.target_range})"
        )


# ====================================================================== data and training
@dataclass
class IntentDataset:
    """Padded shared-autonomy episodes with their targets, for training and measuring decoders.

    :param observations: ``(N, T, 8 + A)`` float32 ``s*`` observations, zero past each episode's length
    :param targets: ``(N,)`` the target's x of each episode (observation units)
    :param lengths: ``(N,)`` number of valid steps of each episode (at most T)
    :param pilot_names: ``(N,)`` the pilot that flew each episode
    :param seeds: ``(N,)`` the seed each episode was reset with
    """

    observations: np.ndarray
    targets: np.ndarray
    lengths: np.ndarray
    pilot_names: np.ndarray
    seeds: np.ndarray

    def __len__(self) -> int:
        return len(self.targets)

    @property
    def mask(self) -> np.ndarray:
        """``(N, T)`` True where a step is part of its episode."""
        return np.arange(self.observations.shape[1])[None, :] < self.lengths[:, None]

    def subset(self, index: np.ndarray) -> IntentDataset:
        """The episodes at ``index`` (an integer or boolean array)."""
        return IntentDataset(
            self.observations[index], self.targets[index], self.lengths[index], self.pilot_names[index],
            self.seeds[index],
        )  # fmt: skip


def _pilot_items(pilots: Sequence[Any] | Mapping[str, Any]) -> list[tuple[str, Any]]:
    if isinstance(pilots, Mapping):
        items = [(str(name), pilot) for name, pilot in pilots.items()]
    else:
        items = [(str(getattr(pilot, "name", f"pilot_{i}")), pilot) for i, pilot in enumerate(pilots)]
    if not items:
        raise ValueError("pilots is empty: give at least one pilot (a list of pilots or a mapping name -> pilot).")
    for name, pilot in items:
        if not (callable(getattr(pilot, "act", None)) and callable(getattr(pilot, "reset", None))):
            raise TypeError(f"Pilot {name!r} must have reset(seed) and act(obs) -> int, got {pilot!r}.")
    return items


def collect_pilot_rollouts(
    pilots: Sequence[Any] | Mapping[str, Any],
    n_episodes: int,
    seed: int = 0,
    max_steps: int = 300,
    env_kwargs: dict[str, Any] | None = None,
    progress_bar: bool = False,
    description: str = "pilot rollouts",
) -> IntentDataset:
    """Let each pilot fly alone in :class:`~sb3_hrlpc.envs.SharedAutonomyEnv`; record ``s*`` and the target.

    The applied action is the pilot's own action. Episode ``i`` is flown by pilot ``i mod len(pilots)`` and
    reset with seed ``seed + i`` (which also seeds the pilot); it is cut after ``max_steps`` steps.

    :param pilots: the pilots (a list of pilots with a ``name``, or a mapping name -> pilot)
    :param n_episodes: number of episodes N, spread evenly over the pilots
    :param seed: seed of the first episode
    :param max_steps: episodes are truncated (and padded) to this length T
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget` (e.g. ``target_range``)
    :param progress_bar: show a tqdm progress bar
    :param description: the progress bar's label
    :return: the padded episodes
    """
    from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv

    items = _pilot_items(pilots)
    if int(n_episodes) < 1 or int(max_steps) < 1:
        raise ValueError(f"n_episodes and max_steps must be >= 1, got {n_episodes} and {max_steps}.")
    n_episodes, max_steps = int(n_episodes), int(max_steps)
    envs = [SharedAutonomyEnv(LunarLanderTarget(**(env_kwargs or {})), pilot) for _, pilot in items]
    obs_dim = envs[0].observation_space.shape[0]
    observations = np.zeros((n_episodes, max_steps, obs_dim), dtype=np.float32)
    targets = np.zeros(n_episodes)
    lengths = np.zeros(n_episodes, dtype=np.int64)
    names = np.empty(n_episodes, dtype=object)
    seeds = seed + np.arange(n_episodes)
    try:
        for i in tqdm(range(n_episodes), desc=description, disable=not progress_bar, unit="ep"):
            env = envs[i % len(items)]
            names[i] = items[i % len(items)][0]
            obs, info = env.reset(seed=int(seeds[i]))
            targets[i] = info["target_x"]
            for t in range(max_steps):
                observations[i, t] = obs
                lengths[i] = t + 1
                obs, _, terminated, truncated, _ = env.step(env.pilot_action)
                if terminated or truncated:
                    break
    finally:
        for env in envs:
            env.close()
    return IntentDataset(observations, targets, lengths, names.astype(str), seeds)


def target_errors(decoder: IntentDecoder, dataset: IntentDataset) -> np.ndarray:
    """Absolute target error ``|estimate - target|`` of ``decoder`` at every step, NaN past episode ends.

    :return: ``(N, T)`` errors
    """
    estimates = decoder.decode_episodes(dataset.observations, dataset.lengths)
    return np.abs(estimates - dataset.targets[:, None])


def mean_target_error(decoder: IntentDecoder, dataset: IntentDataset) -> float:
    """Mean absolute target error of ``decoder`` over every valid step of ``dataset``."""
    return float(np.nanmean(target_errors(decoder, dataset)))


@dataclass
class TrainingHistory:
    """What happened while training an LSTM decoder (errors in observation units).

    :param initial_held_out_error: mean absolute target error on held-out episodes before training
    :param train_mse: mean squared error on training episodes, per epoch
    :param held_out_error: mean absolute target error on held-out episodes after each epoch
    :param n_train: training episodes
    :param n_held_out: held-out episodes
    """

    initial_held_out_error: float
    train_mse: list[float] = field(default_factory=list)
    held_out_error: list[float] = field(default_factory=list)
    n_train: int = 0
    n_held_out: int = 0

    @property
    def final_held_out_error(self) -> float:
        """Held-out error after the last epoch."""
        return self.held_out_error[-1] if self.held_out_error else self.initial_held_out_error


def _sequence_error(decoder: LSTMIntentDecoder, observations: th.Tensor, targets: th.Tensor, mask: th.Tensor) -> float:
    with th.no_grad():
        errors = (decoder.predict_sequences(observations) - targets[:, None]).abs()
    return float((errors * mask).sum() / mask.sum())


def train_lstm_decoder(
    pilots: Sequence[Any] | Mapping[str, Any] | None = None,
    n_episodes: int = 300,
    seed: int = 0,
    epochs: int = 40,
    hidden_size: int = 64,
    num_layers: int = 1,
    max_steps: int = 300,
    batch_size: int = 16,
    learning_rate: float = 3e-3,
    held_out_fraction: float = 0.2,
    env_kwargs: dict[str, Any] | None = None,
    dataset: IntentDataset | None = None,
    device: str | th.device = "cpu",
    progress_bar: bool = True,
) -> tuple[LSTMIntentDecoder, TrainingHistory]:
    """Train the paper's LSTM intent decoder on rollouts of a pilot population.

    Each pilot flies alone in :class:`~sb3_hrlpc.envs.SharedAutonomyEnv` (:func:`collect_pilot_rollouts`); the
    decoder regresses the target (known from ``info["target_x"]``) at every step of every episode (mean
    squared error over valid steps, episodes truncated and padded to ``max_steps``), with Adam. A random
    ``held_out_fraction`` of the episodes is kept aside to measure the mean absolute target error before
    training and after each epoch.

    From the command line: ``python examples/train_intent_decoder.py --episodes 600 --out lstm_decoder.pt``.

    :param pilots: the pilots that fly the rollouts (list or mapping name -> pilot); default
        ``pilot_population()``
    :param n_episodes: number of rollout episodes (ignored when ``dataset`` is given)
    :param seed: seeds the rollouts (episode i uses ``seed + i``), the split, the initial weights and the
        batches
    :param epochs: passes over the training episodes
    :param hidden_size: LSTM hidden units
    :param num_layers: stacked LSTM layers
    :param max_steps: episodes are truncated (and padded) to this many steps
    :param batch_size: episodes per gradient step
    :param learning_rate: Adam's learning rate
    :param held_out_fraction: fraction of episodes held out, in [0, 1) (at least one episode when > 0)
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget`; its ``target_range``
        is the decoder's output range
    :param dataset: pre-collected episodes to train on instead of new rollouts
    :param device: torch device
    :param progress_bar: show tqdm progress bars (rollouts and epochs)
    :return: ``(decoder, history)``
    """
    if not 0.0 <= held_out_fraction < 1.0:
        raise ValueError(f"held_out_fraction must be in [0, 1), got {held_out_fraction}.")
    if epochs < 0 or batch_size < 1:
        raise ValueError(f"epochs must be >= 0 and batch_size >= 1, got {epochs} and {batch_size}.")
    env_kwargs = dict(env_kwargs or {})
    target_range = env_kwargs.get("target_range", DEFAULT_TARGET_RANGE)
    if dataset is None:
        if pilots is None:
            from sb3_hrlpc.pilots import pilot_population

            pilots = pilot_population()
        dataset = collect_pilot_rollouts(
            pilots,
            n_episodes,
            seed=seed,
            max_steps=max_steps,
            env_kwargs=env_kwargs,
            progress_bar=progress_bar,
        )
    n_total = len(dataset)
    n_held_out = int(round(held_out_fraction * n_total))
    if held_out_fraction > 0:
        n_held_out = max(1, n_held_out)
    if n_total - n_held_out < 1:
        raise ValueError(f"Too few episodes ({n_total}) to hold out {held_out_fraction:.0%} and still train.")

    rng = np.random.default_rng(seed)
    order = rng.permutation(n_total)
    held_out, train = order[:n_held_out], order[n_held_out:]
    th.manual_seed(seed)
    decoder = LSTMIntentDecoder(
        n_actions=dataset.observations.shape[2] - STATE_DIM,
        target_range=target_range,
        hidden_size=hidden_size,
        num_layers=num_layers,
        device=device,
    )

    def tensors(index: np.ndarray) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        part = dataset.subset(index)
        return (
            th.as_tensor(part.observations, device=decoder.device),
            th.as_tensor(part.targets, dtype=th.float32, device=decoder.device),
            th.as_tensor(part.mask, dtype=th.float32, device=decoder.device),
        )

    train_obs, train_targets, train_mask = tensors(train)
    held_obs, held_targets, held_mask = tensors(held_out)
    evaluate = n_held_out > 0
    history = TrainingHistory(
        initial_held_out_error=_sequence_error(decoder, held_obs, held_targets, held_mask)
        if evaluate
        else float("nan"),
        n_train=len(train),
        n_held_out=n_held_out,
    )
    optimizer = th.optim.Adam(decoder.network.parameters(), lr=learning_rate)
    decoder.network.train()
    bar = tqdm(range(epochs), desc="training LSTM decoder", disable=not progress_bar, unit="epoch")
    for _ in bar:
        permutation = th.as_tensor(rng.permutation(len(train)), device=decoder.device)
        total, weight = 0.0, 0.0
        for start in range(0, len(train), batch_size):
            batch = permutation[start : start + batch_size]
            mask = train_mask[batch]
            squared = (decoder.predict_sequences(train_obs[batch]) - train_targets[batch, None]) ** 2
            loss = (squared * mask).sum() / mask.sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * float(mask.sum())
            weight += float(mask.sum())
        history.train_mse.append(total / weight)
        if evaluate:
            decoder.network.eval()
            history.held_out_error.append(_sequence_error(decoder, held_obs, held_targets, held_mask))
            decoder.network.train()
            bar.set_postfix(train_mse=f"{history.train_mse[-1]:.4f}", held_out_mae=f"{history.held_out_error[-1]:.3f}")
    decoder.network.eval()
    return decoder, history


__all__ = [
    "BayesianIntentDecoder",
    "DecoderState",
    "IntentDataset",
    "IntentDecoder",
    "LSTMIntentDecoder",
    "PriorMeanDecoder",
    "TrainingHistory",
    "collect_pilot_rollouts",
    "mean_target_error",
    "target_errors",
    "train_lstm_decoder",
]


def default_intent_decoder() -> BayesianIntentDecoder:
    """The decoder that measured best in ``benchmarks/intent.py``: a joint posterior over the 10 pilots of
    :func:`sb3_hrlpc.pilots.pilot_population` and 41 candidate targets (``epsilon=0.3``, ``repeat_probability=0.5``).
    """
    from sb3_hrlpc.pilots import pilot_population

    return BayesianIntentDecoder(pilot_population(), epsilon=0.3, repeat_probability=0.5)
