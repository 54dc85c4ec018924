"""A decoder that learns each pilot from their landings: the default decoder first, then a model of this pilot.

:class:`AdaptiveIntentDecoder` records each environment's ``s*``; an episode that lands on the pad is kept with
the landing x as its target label, and after ``min_landings`` such episodes (then every ``refit_every``) a
:class:`~sb3_hrlpc.shared_control.intent.CalibratedIntentDecoder` is fitted on them and joins the default's
models in the posterior. It also remembers which default model the pilot flies like (``remember_kinds``). Each
environment is one pilot; learned models are not saved with the decoder (:meth:`calibrated_decoder` returns one
to save). An option, not the default: measured in ``docs/results.md``, ``experiments/results/intent_from_use.md``.

    policy = SharedControlPolicy.pretrained(intent=AdaptiveIntentDecoder())
    evaluate_shared_control(policy, pilots, n_episodes=50)     # learns each pilot over its 50 episodes
    policy.intent.calibrated_decoder(env=0).save("pilot_0.decoder.zip")
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder
from sb3_hrlpc.shared_control.intent.bayesian import (
    BayesianIntentDecoder,
    bayes_update,
    default_intent_decoder,
    grid_prior,
)
from sb3_hrlpc.shared_control.intent.calibrated import (
    CalibratedIntentDecoder,
    earlier_states,
    lagged_rows,
    shift_history,
)
from sb3_hrlpc.shared_control.intent.data import IntentDataset


@dataclass
class PilotMemory:
    """What an :class:`AdaptiveIntentDecoder` has learned about the pilot of one environment.

    :param landings: the kept episodes, ``(observations (T, 8 + A), landing x)``, oldest first
    :param decoder: the decoder fitted on them (``None`` before ``min_landings``)
    :param fitted_on: the value of ``n_landings`` at the last fit
    :param n_landings: landings kept so far, also those since dropped for ``max_landings``
    :param recording: the current episode's observations
    """

    landings: list[tuple[np.ndarray, float]] = field(default_factory=list)
    decoder: CalibratedIntentDecoder | None = None
    fitted_on: int = 0
    n_landings: int = 0
    recording: list[np.ndarray] = field(default_factory=list)


class AdaptiveIntentDecoder(IntentDecoder):
    """The default decoder, joined by a model of each pilot learned from their landings in shared control.

    See the module docstring. The state is :class:`CalibratedIntentDecoder`'s (the learned model has probability
    0 before it is fitted).

    :param min_landings: landings on the pad before the first fit (>= 1)
    :param refit_every: landings between fits (>= 1)
    :param max_landings: the most recent landings kept for fitting (>= ``min_landings``)
    :param max_steps: the first steps of each episode kept (>= 1)
    :param population_weight: prior probability in [0, 1) of the default decoder's models once a model is learned
    :param epsilon: probability ``eps`` in [0, 1] that the human's action is random (outside the learned model)
    :param hidden_size: units of each of the learned model's two hidden layers
    :param lags: delays ``L`` (steps) of the earlier states the learned model also reads (reaction delay)
    :param epochs: passes over the kept landings in each fit
    :param seed: seed of each fit
    :param min_human_share: keep a landing only if at least this share of its steps executed the human's own
        action, in [0, 1] (0: every landing)
    :param remember_kinds: also carry the posterior over the default's models across a pilot's episodes
        (:meth:`BayesianIntentDecoder.observe_outcome`)
    :param n_candidates: number G of candidate targets
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    """

    #: this decoder learns from each environment's outcomes (``SharedControlPolicy.learns_from_outcomes``)
    remember_pilots = True

    def __init__(
        self,
        min_landings: int = 10,
        refit_every: int = 10,
        max_landings: int = 100,
        max_steps: int = 400,
        population_weight: float = 0.5,
        epsilon: float = 0.1,
        hidden_size: int = 64,
        lags: Sequence[int] = (),
        epochs: int = 40,
        seed: int = 0,
        min_human_share: float = 0.0,
        remember_kinds: bool = True,
        n_candidates: int = 41,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
    ) -> None:
        super().__init__(n_actions, target_range)
        for name, value in (("min_landings", min_landings), ("refit_every", refit_every), ("max_steps", max_steps)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name} must be a whole number >= 1, got {value!r}.")
        if isinstance(max_landings, bool) or int(max_landings) != max_landings or max_landings < min_landings:
            raise ValueError(
                f"max_landings must be a whole number >= min_landings ({min_landings}), got {max_landings!r}."
            )
        self.min_landings = int(min_landings)
        self.refit_every = int(refit_every)
        self.max_landings = int(max_landings)
        self.max_steps = int(max_steps)
        self.epochs = int(epochs)
        self.seed = int(seed)
        #: the settings of every fitted decoder (checked here, by building one)
        self.fit_settings: dict[str, Any] = dict(
            population_weight=float(population_weight), epsilon=float(epsilon), hidden_size=int(hidden_size),
            lags=tuple(int(lag) for lag in lags), n_candidates=int(n_candidates), n_actions=int(n_actions),
            target_range=self.target_range,
        )  # fmt: skip
        template = CalibratedIntentDecoder(**self.fit_settings)
        self.population_weight = template.population_weight
        self.max_lag = template.max_lag
        self.candidates = template.candidates
        #: the default decoder's models, the hypotheses before (and beside) a learned one
        self.population = default_intent_decoder(
            n_candidates=int(n_candidates), target_range=self.target_range, n_actions=int(n_actions)
        )
        if not isinstance(remember_kinds, (bool, np.bool_)):
            raise ValueError(f"remember_kinds must be True or False, got {remember_kinds!r}.")
        self.remember_kinds = bool(remember_kinds)
        if not 0.0 <= float(min_human_share) <= 1.0:
            raise ValueError(f"min_human_share must be in [0, 1], got {min_human_share}.")
        self.min_human_share = float(min_human_share)
        self.population.remember_pilots = self.remember_kinds
        self.forget_pilots()

    def forget_pilots(self, n_envs: int = 1) -> None:
        """Forget the pilots of ``n_envs`` environments (new people): the default decoder again for each."""
        self.population.forget_pilots(n_envs)
        #: what is known about each environment's pilot
        self.pilots = [PilotMemory() for _ in range(int(n_envs))]

    def observe_outcome(
        self, state: DecoderState, env: int, outcome: str, landing_x: float, human_share: float = float("nan")
    ) -> None:
        """Keep environment ``env``'s episode if it landed on the pad, labelled with ``landing_x``; fit when due.

        :param state: the decoder's state after the episode's last step (all environments)
        :param env: the environment's index (its row in ``state``)
        :param outcome: the env's ``info["outcome"]``; only ``"landed"`` (on the pad) is kept
        :param landing_x: the lander's x (observation units) at the episode's end
        :param human_share: share of the episode's steps that executed the human's own action (NaN: unknown)
        """
        memory = self._memory(len(state[0]))
        if not 0 <= int(env) < len(memory):
            raise IndexError(f"env {env} is outside the {len(memory)} environments of the decoder's state.")
        pilot = memory[int(env)]
        # the population's part of the posterior (shifted: the learned model may hold nearly all the mass)
        population = state[0][:, : len(self.population.pilot_models)]
        population = population - population.max(axis=(1, 2), keepdims=True)
        self.population.observe_outcome((population, state[1]), int(env), outcome, landing_x)
        if outcome != "landed" or not pilot.recording or float(human_share) < self.min_human_share:
            return
        pilot.landings = [*pilot.landings, (np.stack(pilot.recording), float(landing_x))][-self.max_landings :]
        pilot.n_landings += 1
        due = pilot.decoder is None or pilot.n_landings - pilot.fitted_on >= self.refit_every
        if pilot.n_landings >= self.min_landings and due:
            pilot.decoder, _ = CalibratedIntentDecoder.fit(
                landings_dataset(pilot.landings), epochs=self.epochs, seed=self.seed, **self.fit_settings
            )
            pilot.fitted_on = pilot.n_landings

    def calibrated_decoder(self, env: int = 0) -> CalibratedIntentDecoder:
        """The decoder learned for environment ``env``'s pilot (joined with the default's models), to save or reuse.

        :raises ValueError: before that pilot has landed ``min_landings`` times
        """
        pilot = self.pilots[int(env)] if 0 <= int(env) < len(self.pilots) else PilotMemory()
        if pilot.decoder is None:
            raise ValueError(
                f"No model is learned for environment {env} yet: it needs {self.min_landings} landings on the pad "
                f"(it has {pilot.n_landings}). Fly more shared-control episodes with this pilot first."
            )
        return pilot.decoder

    def _memory(self, n_envs: int) -> list[PilotMemory]:
        if len(self.pilots) != n_envs or len(self.population.model_memory) != n_envs:  # other pilots
            self.forget_pilots(n_envs)
        return self.pilots

    def _log_prior(self, decoders: list[CalibratedIntentDecoder | None], kinds: np.ndarray) -> np.ndarray:
        """``(B, M + 1, G)`` the log prior of each row: the population alone, or joined with the learned model.

        :param kinds: ``(B, M)`` the log prior over the default's models (uniform, or what is remembered)
        """
        learned = np.array([decoder is not None for decoder in decoders])
        share = np.where(learned, self.population_weight, 1.0)  # the population's prior; the learned model the rest
        with np.errstate(divide="ignore"):
            models = np.concatenate([kinds + np.log(share)[:, None], np.log(1.0 - share)[:, None]], axis=1)
        return grid_prior(models, len(self.candidates))

    def _initial_rows(self, n: int) -> DecoderState:
        n_models = len(self.population.pilot_models)
        known = len(self.pilots) == n and len(self.population.model_memory) == n
        decoders = [p.decoder for p in self.pilots] if known else [None] * n
        kinds = self.population.model_memory if known else np.full((n, n_models), -np.log(n_models))
        return lagged_rows(self._log_prior(decoders, kinds), self.max_lag)

    def _fresh_rows(self, starts: np.ndarray) -> DecoderState:
        memory = self._memory(len(starts))
        for i in np.flatnonzero(starts):
            memory[i].recording = []
        rows = self._initial_rows(len(starts))
        return tuple(part[starts] for part in rows)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        memory = self._memory(len(obs))
        history = earlier_states(obs, state[1], state[2])
        learned = np.ones((len(obs), 1, len(self.candidates)))  # probability 0 in the prior where none is learned
        for i, pilot in enumerate(memory):
            if len(pilot.recording) < self.max_steps:
                pilot.recording.append(obs[i].copy())
            if pilot.decoder is not None:
                rows = slice(i, i + 1)
                learned[i, 0] = pilot.decoder.likelihood(
                    obs[rows], state[1][rows], history[rows] if self.max_lag else None
                )[0]
        likelihood = np.concatenate([self.population.likelihood(obs, state[1]), learned], axis=1)
        log_post = bayes_update(state[0], likelihood, lambda rows: self._initial_rows(len(obs))[0][rows])
        estimate = self.posterior((log_post,)) @ self.candidates
        return estimate, (log_post, self._pilot_actions(obs), shift_history(history, obs))

    posterior = BayesianIntentDecoder.posterior
    #: ``(B,)`` the posterior probability that the learned model, not one of the default's, is the human's
    learned_share = CalibratedIntentDecoder.calibrated_share

    def _config(self) -> dict[str, Any]:
        values = {**vars(self), **self.fit_settings, "lags": list(self.fit_settings["lags"])}
        names = ("min_landings", "refit_every", "max_landings", "max_steps", "population_weight", "epsilon")
        names += ("hidden_size", "lags", "epochs", "seed", "min_human_share", "remember_kinds", "n_candidates")
        return {**super()._config(), **{k: values[k] for k in names}}


def landings_dataset(landings: Sequence[tuple[np.ndarray, float]]) -> IntentDataset:
    """Kept landings ``(observations (T_i, 8 + A), landing x)`` as padded episodes labelled with the landing x."""
    horizon = max(len(observations) for observations, _ in landings)
    width = landings[0][0].shape[1]
    observations = np.zeros((len(landings), horizon, width), dtype=np.float32)
    for i, (episode, _) in enumerate(landings):
        observations[i, : len(episode)] = episode
    return IntentDataset(
        observations,
        np.array([x for _, x in landings], dtype=np.float64),
        np.array([len(episode) for episode, _ in landings], dtype=np.int64),
        np.full(len(landings), "pilot"),
        np.full(len(landings), -1, dtype=np.int64),
    )


__all__ = ["AdaptiveIntentDecoder", "PilotMemory", "landings_dataset"]
