"""Recursive Bayesian inference of the target with a model of how pilots act, and the default decoder."""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import (
    DEFAULT_TARGET_RANGE,
    N_ACTIONS,
    OBS_DIM,
    PAD_HALF_WIDTH_OBS,
    STATE_DIM,
    TARGET_INDEX,
)
from sb3_hrlpc.pilots import HeuristicPilot, gain_variants, pilot_population
from sb3_hrlpc.pilots.heuristic import HeuristicBank
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder, check_n_candidates

#: The weight an outcome gives the targets it rules out (``BayesianIntentDecoder.observe_outcome``): soft, not 0.
OUTCOME_SLACK = 0.02
#: The share of the remembered posterior over models spread evenly, so that a model once ruled out can come back.
MEMORY_FLOOR = 1e-3


def grid_prior(log_models: np.ndarray, n_candidates: int) -> np.ndarray:
    """``(..., M)`` log ``p(m)`` as the ``(..., M, G)`` log prior over (model, target), the target uniform."""
    return np.repeat(log_models[..., None] - np.log(n_candidates), n_candidates, axis=-1)


def check_rates(epsilon: float, repeat_probability: float) -> None:
    """Raise a ValueError unless ``eps`` is in [0, 1] and ``rho`` in [0, 1)."""
    if not 0.0 <= float(epsilon) <= 1.0:
        raise ValueError(f"epsilon (probability of a random human action) must be in [0, 1], got {epsilon}.")
    if not 0.0 <= float(repeat_probability) < 1.0:
        raise ValueError(f"repeat_probability (rho) must be in [0, 1), got {repeat_probability}.")


def with_repeats(likelihood: np.ndarray, human: np.ndarray, previous: np.ndarray | None, rho: float) -> np.ndarray:
    """``rho [a_h == a_prev] + (1 - rho) P`` where a row has a previous action (>= 0), ``P`` elsewhere.

    :param likelihood: ``(B, ...)`` the likelihoods ``P``
    :param human: ``(B,)`` the human's actions
    :param previous: ``(B,)`` their previous actions (-1: none); ``None``: ``P`` unchanged
    :param rho: the repeat probability (0: ``P`` unchanged)
    """
    if rho <= 0 or previous is None:
        return likelihood
    shape = (-1,) + (1,) * (likelihood.ndim - 1)
    previous = np.asarray(previous).reshape(shape)
    mixed = rho * (previous == human.reshape(shape)) + (1.0 - rho) * likelihood
    return np.where(previous >= 0, mixed, likelihood)


def bayes_update(
    log_joint: np.ndarray, likelihood: np.ndarray, restart: Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """One step of recursive Bayes over (model, target): ``log p_t = log p_{t-1} + log P(a_h | ...) - log Z_t``.

    :param log_joint: ``(B, M, G)`` the log joint posterior before the step
    :param likelihood: ``(B, M, G)`` the step's likelihoods
    :param restart: ``restart(rows)`` gives the ``(R, M, G)`` log prior of the rows (a ``(B,)`` mask) where every
        hypothesis has likelihood 0 (possible only with ``eps`` 0); they restart from it
    :return: ``(B, M, G)`` the normalised log joint posterior
    """
    n = len(log_joint)
    with np.errstate(divide="ignore"):
        log_post = (log_joint + np.log(likelihood)).reshape(n, -1)
    top = log_post.max(axis=1, keepdims=True)
    vanished = ~np.isfinite(top[:, 0])
    if vanished.any():
        log_post[vanished] = restart(vanished).reshape(int(vanished.sum()), -1)
        top[vanished] = log_post[vanished].max(axis=1, keepdims=True)
    log_post -= top + np.log(np.exp(log_post - top).sum(axis=1, keepdims=True))
    return log_post.reshape(log_joint.shape)


class BayesianIntentDecoder(IntentDecoder):
    """Recursive Bayesian inference of the target over a grid of candidates, with models of how pilots act.

    A pilot model ``m`` (vectorised ``intended_action(obs (N, 9)) -> (N,)``, e.g. a
    :class:`~sb3_hrlpc.pilots.HeuristicPilot`) gives ``pi_m(s, g)``; the likelihood of the human's action is
    ``P(a_h | s, g, m) = (1 - eps) [a_h == pi_m(s, g)] + eps / A``, after the first step mixed with repeats as
    ``rho [a_h == a_prev] + (1 - rho) P``. The joint posterior over (model, target) is updated in log space::

        log p_t(m, g) = lambda * log p_{t-1}(m, g) + log P(a_h,t | s_t, g, m) - log Z_t

    and the estimate is the posterior mean of ``g``. State: ``(log posterior (B, M, G), previous action (B,))``.

    With ``remember_pilots``, :meth:`observe_outcome` weighs the episode's last posterior by its outcome (a landing
    puts the pad near the lander) and keeps the posterior over the models as the environment's next prior
    (:attr:`model_memory`); :meth:`forget_pilots` starts afresh. Measured: ``docs/results.md``.

    :param pilot_model: a model with vectorised ``intended_action``, or a sequence of M of them;
        default: ``HeuristicPilot()`` (the target-aware expert of :mod:`sb3_hrlpc.pilots`)
    :param n_candidates: number G of candidate targets
    :param epsilon: probability ``eps`` in [0, 1] that the human's action is random
    :param forgetting: forgetting factor ``lambda`` in (0, 1]
    :param repeat_probability: probability ``rho`` in [0, 1) that the human repeats their previous action
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units); the grid spans it
    :param remember_pilots: carry the posterior over the models across each environment's episodes (see above)
    :param model_weights: the prior ``p(m)`` of each of the M models (non-negative, normalised here); default:
        equal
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
        remember_pilots: bool = False,
        model_weights: Sequence[float] | None = None,
    ) -> None:
        super().__init__(n_actions, target_range)
        if pilot_model is None:
            pilot_model = HeuristicPilot()
        models = list(pilot_model) if isinstance(pilot_model, (list, tuple)) else [pilot_model]
        if not models:
            raise ValueError("pilot_model must be a model or a non-empty sequence of models.")
        for model in models:
            if not callable(getattr(model, "intended_action", None)):
                raise TypeError(
                    "A pilot model needs a vectorised intended_action(obs (N, 9)) -> (N,) (such as "
                    f"HeuristicPilot, or a mistake wrapper around one), got {model!r}."
                )
        n_candidates = check_n_candidates(n_candidates)
        check_rates(epsilon, repeat_probability)
        if not 0.0 < float(forgetting) <= 1.0:
            raise ValueError(f"forgetting (lambda) must be in (0, 1], got {forgetting}.")
        if not isinstance(remember_pilots, (bool, np.bool_)):
            raise ValueError(f"remember_pilots must be True or False, got {remember_pilots!r}.")
        self.pilot_models = models
        self.model_weights = _check_weights(model_weights, len(models))
        self._bank = HeuristicBank.from_models(models)
        self.n_candidates = int(n_candidates)
        self.epsilon = float(epsilon)
        self.forgetting = float(forgetting)
        self.repeat_probability = float(repeat_probability)
        self.candidates = np.linspace(*self.target_range, self.n_candidates)
        with np.errstate(divide="ignore"):  # a model of weight 0 is never believed
            self._log_prior = grid_prior(np.log(self.model_weights), self.n_candidates)
        self.remember_pilots = bool(remember_pilots)
        self.forget_pilots()

    def _initial_rows(self, n: int) -> DecoderState:
        return np.tile(self._log_prior, (n, 1, 1)), np.full(n, -1, dtype=np.int64)

    def _fresh_rows(self, starts: np.ndarray) -> DecoderState:
        if not self.remember_pilots:
            return self._initial_rows(int(starts.sum()))
        log_post = grid_prior(self._memory(len(starts))[starts], self.n_candidates)
        return log_post, np.full(len(log_post), -1, dtype=np.int64)

    def _memory(self, n_envs: int) -> np.ndarray:
        """:attr:`model_memory` for ``n_envs`` environments (another number: other pilots)."""
        if len(self.model_memory) != n_envs:
            self.forget_pilots(n_envs)
        return self.model_memory

    def forget_pilots(self, n_envs: int = 1) -> None:
        """Forget the pilots of ``n_envs`` environments: every model equally likely again (a new person each)."""
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
        #: ``(n_envs, M)`` the log prior over :attr:`pilot_models` each environment's next episode starts from
        with np.errstate(divide="ignore"):
            self.model_memory = np.tile(np.log(self.model_weights), (int(n_envs), 1))

    def observe_outcome(
        self, state: DecoderState, env: int, outcome: str, landing_x: float, human_share: float = float("nan")
    ) -> None:
        """Learn from how environment ``env``'s episode ended which kind of pilot flies there (``remember_pilots``).

        :param state: the decoder's state after the episode's last step (all environments)
        :param env: the environment's index (its row in ``state``)
        :param outcome: the env's ``info["outcome"]`` (``"landed"``, ``"landed_off_target"`` say where the pad is)
        :param landing_x: the lander's x (observation units) at the episode's end
        :param human_share: share of the episode's steps that executed the human's own action (not used here)
        """
        if not self.remember_pilots:
            return
        n_envs = len(state[0])
        memory = self._memory(n_envs)
        if not 0 <= int(env) < n_envs:
            raise IndexError(f"env {env} is outside the {n_envs} environments of the decoder's state.")
        near = np.abs(self.candidates - float(landing_x)) <= PAD_HALF_WIDTH_OBS
        # a soft indicator: the last observation is a step before touchdown, and a pad edge is not a wall
        if outcome == "landed":
            evidence = np.where(near, 1.0, OUTCOME_SLACK)
        elif outcome == "landed_off_target":
            evidence = np.where(near, OUTCOME_SLACK, 1.0)
        else:
            evidence = np.ones(self.n_candidates)
        weights = np.exp(state[0][int(env)]) * evidence[None, :]
        models = weights.sum(axis=1)
        models = (1.0 - MEMORY_FLOOR) * models / models.sum() + MEMORY_FLOOR * self.model_weights
        with np.errstate(divide="ignore"):
            memory[int(env)] = np.log(models)

    def likelihood(self, obs: np.ndarray, previous_actions: np.ndarray | None = None) -> np.ndarray:
        """``P(a_h | s, g, m)`` (with the repeat term when ``previous_actions`` is given): ``(B, M, G)``.

        :param obs: ``(B, 8 + A)`` observations
        :param previous_actions: ``(B,)`` the human's previous actions (-1: none, the episode's first step)
        """
        obs = self._check_obs(obs)
        states, human = obs[:, :STATE_DIM], self._pilot_actions(obs)
        n, g = obs.shape[0], self.n_candidates
        full = np.empty((n, g, OBS_DIM), dtype=np.float64)
        full[:, :, :STATE_DIM] = states[:, None, :]
        full[:, :, TARGET_INDEX] = self.candidates[None, :]
        full = full.reshape(n * g, OBS_DIM)
        if self._bank is not None:  # all models are (wrapped) heuristic pilots: one vectorised pass for all of them
            actions = self._bank.intended_actions(full).reshape(len(self.pilot_models), n, g).transpose(1, 0, 2)
        else:
            actions = np.stack([np.asarray(m.intended_action(full)).reshape(n, g) for m in self.pilot_models], axis=1)
        likelihood = (1.0 - self.epsilon) * (actions == human[:, None, None]) + self.epsilon / self.n_actions
        return with_repeats(likelihood, human, previous_actions, self.repeat_probability)

    def posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, G)`` over :attr:`candidates` held in ``state`` (summed over models)."""
        return np.exp(state[0]).sum(axis=1)

    def model_posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, M)`` over :attr:`pilot_models` held in ``state``."""
        return np.exp(state[0]).sum(axis=2)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        log_post = bayes_update(self.forgetting * state[0], self.likelihood(obs, state[1]), self._restart)
        return self.posterior((log_post,)) @ self.candidates, (log_post, self._pilot_actions(obs))

    def _restart(self, rows: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._log_prior, (int(rows.sum()), *self._log_prior.shape))

    def _config(self) -> dict[str, Any]:
        names = ("n_candidates", "epsilon", "forgetting", "repeat_probability", "remember_pilots")
        config = {**super()._config(), "pilot_model": self.pilot_models, **{k: getattr(self, k) for k in names}}
        return {**config, "model_weights": self.model_weights.tolist()}

    def __repr__(self) -> str:
        names = [getattr(m, "name", type(m).__name__) for m in self.pilot_models]
        if len(names) > 12:
            names = f"[{names[0]!r}, ..., {names[-1]!r}] ({len(names)} models)"
        return (
            f"BayesianIntentDecoder(pilot_model={names}, n_candidates={self.n_candidates}, "
            f"epsilon={self.epsilon}, forgetting={self.forgetting}, repeat_probability={self.repeat_probability}, "
            f"target_range={self.target_range}, remember_pilots={self.remember_pilots})"
        )


def remembering_pilots(decoder: IntentDecoder) -> IntentDecoder:
    """A copy of ``decoder`` that remembers each environment's pilot across its episodes (``remember_pilots=True``).

    :param decoder: a decoder with a pilot memory (:class:`BayesianIntentDecoder` or one built on it)
    :raises TypeError: when the decoder has no pilot memory to switch on
    """
    if not hasattr(decoder, "remember_pilots"):
        raise TypeError(
            "remembering pilots needs a Bayesian decoder (such as default_intent_decoder()), got "
            f"{type(decoder).__name__}."
        )
    remembering = copy.deepcopy(decoder)
    remembering.remember_pilots = True
    return remembering


def _check_weights(weights: Sequence[float] | None, n_models: int) -> np.ndarray:
    """``weights`` as a normalised ``(n_models,)`` prior over the models (equal weights for ``None``)."""
    if weights is None:
        return np.full(n_models, 1.0 / n_models)
    array = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(array) != n_models or not np.all(np.isfinite(array)) or np.any(array < 0) or not array.sum() > 0:
        raise ValueError(
            f"model_weights must be {n_models} non-negative numbers (one per pilot model) with a positive sum, "
            f"got {weights!r}."
        )
    return array / array.sum()


def _check_grid(grid: dict[str, Any], caller: str) -> None:
    """Refuse keyword arguments other than a grid's (``n_candidates``, ``target_range``, ``n_actions``)."""
    unknown = set(grid) - {"n_candidates", "target_range", "n_actions"}
    if unknown:
        raise TypeError(f"{caller} takes only n_candidates, target_range and n_actions, got {unknown}.")


def default_intent_decoder(**grid: Any) -> BayesianIntentDecoder:
    """The one definition of the default decoder (best in ``benchmarks/intent.py``): a joint posterior over the 10
    pilots of :func:`~sb3_hrlpc.pilots.pilot_population` and 41 candidates (``epsilon=0.3``, ``rho=0.5``).

    :param grid: another ``n_candidates``, ``target_range`` or ``n_actions`` for the same models
    """
    _check_grid(grid, "default_intent_decoder")
    return BayesianIntentDecoder(pilot_population(), epsilon=0.3, repeat_probability=0.5, **grid)


def gain_tolerant_intent_decoder(
    n_variants: int = 150,
    spread: float = 0.7,
    population_weight: float = 0.5,
    epsilon: float = 0.5,
    seed: int = 0,
    **grid: Any,
) -> BayesianIntentDecoder:
    """The default decoder's 10 pilot models joined with ``n_variants`` random gain variants of the expert
    (:func:`~sb3_hrlpc.pilots.gain_variants`), for pilots tuned otherwise; about ``(10 + n_variants) / 10`` times
    the default's decoding time. Measured: ``experiments/results/intent_gain_tolerant.md``.

    :param n_variants: number of random gain variants (>= 1)
    :param spread: each gain is scaled by ``exp(U(-spread, spread))`` (0.7: by 0.5-2)
    :param population_weight: prior weight of the default's 10 models, together, in (0, 1); the variants share
        the rest equally
    :param epsilon: probability ``eps`` that the human's action is random
    :param seed: seed of the variants
    :param grid: another ``n_candidates``, ``target_range`` or ``n_actions``
    """
    _check_grid(grid, "gain_tolerant_intent_decoder")
    if not 0.0 < float(population_weight) < 1.0:
        raise ValueError(f"population_weight must be in (0, 1), got {population_weight}.")
    population = pilot_population()
    variants = gain_variants(n_variants, spread, seed=seed)
    weights = [population_weight / len(population)] * len(population)
    weights += [(1.0 - population_weight) / len(variants)] * len(variants)
    return BayesianIntentDecoder(
        population + variants, epsilon=epsilon, repeat_probability=0.5, model_weights=weights, **grid
    )


__all__ = ["BayesianIntentDecoder", "default_intent_decoder", "gain_tolerant_intent_decoder", "remembering_pilots"]
