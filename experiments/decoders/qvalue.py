"""Intent inference from the agent's own Q-values: a Boltzmann-rational human, no model of the pilot needed.

Inverse planning (as in Javdani et al. 2015, Reddy et al. 2018): a human who aims at target ``g`` is assumed to
pick good actions for ``g`` more often than bad ones, with "good" measured by the agent's target-conditioned
Q-function. The decoder needs no pilot model: it reuses the Q-network the copilot already has.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, OBS_DIM, STATE_DIM, TARGET_INDEX
from sb3_hrlpc.shared_control.intent.base import DecoderState, IntentDecoder, check_n_candidates

#: A Q-function over full observations: ``q_function(obs (N, 9) float32) -> (N, A)`` Q-values.
QFunction = Callable[[np.ndarray], np.ndarray]


class QValueIntentDecoder(IntentDecoder):
    """Recursive Bayesian inference of the target with a Boltzmann-rational human over the agent's Q-values.

    The candidates ``g_1..g_G`` cover the target range evenly. For each step and candidate the decoder builds the
    full observation ``[state; g]`` and asks the Q-function for ``Q(s, .; g)``. The Q-values are normalised per
    state by their range, ``q(s, a; g) = (Q(s, a; g) - min_a Q) / (max_a Q - min_a Q)`` in [0, 1] (all zero when
    every action has the same Q), so that the temperature ``T`` does not depend on the scale of the returns. The
    human's action is then modelled as::

        P(a_h | s, g) = (1 - eps) * exp(q(s, a_h; g) / T) / sum_a exp(q(s, a; g) / T) + eps / A

    (``eps``: a share of uniformly random actions, which bounds the weight of any single action). With
    ``repeat_probability`` ``rho > 0`` every step after the first has likelihood
    ``rho * [a_h == a_prev] + (1 - rho) * P(a_h | s, g)`` (a laggy human repeats the previous action, which says
    little about the target). The log posterior is updated as::

        log p_t(g) = lambda * log p_{t-1}(g) + log P(a_h,t | s_t, g) - log Z_t

    with the forgetting factor ``lambda`` in (0, 1] (1: exact Bayes). The estimate is the posterior mean of ``g``.
    One step makes one Q-function call on a ``(B * G, 9)`` batch. The state is
    ``(log posterior (B, G), previous action (B,))``.

    **The Q-function is not saved.** :meth:`save`, :meth:`to_dict` and pickling keep the configuration only (the
    Q-function is usually bound to a trained model, which has its own file); re-attach it after loading with
    :meth:`attach_model` (an HRLPC model and the saved :attr:`member`) or :meth:`attach`. Stepping without one
    raises an error that says so.

    Pick a member whose Q-values mean something for every action (the loosest member): the Q-values of actions a
    member's constraint never allows are not trained.

    :param q_function: ``q_function(obs (N, 9)) -> (N, A)``, e.g. ``lambda o: model.q_values(o, member=name)``
        for a trained :class:`~sb3_hrlpc.HRLPC`; ``None``: attach one later
    :param temperature: Boltzmann temperature ``T`` > 0 on the range-normalised Q-values (smaller: the human is
        assumed more rational, and each action counts for more)
    :param n_candidates: number G of candidate targets
    :param epsilon: share ``eps`` in [0, 1) of uniformly random human actions
    :param forgetting: forgetting factor ``lambda`` in (0, 1]
    :param repeat_probability: probability ``rho`` in [0, 1) that the human repeats their previous action
    :param member: the HRLPC member whose Q-values :meth:`attach_model` uses (index or name; ``None``: the model's
        best member); saved with the configuration
    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units); the grid spans it
    """

    def __init__(
        self,
        q_function: QFunction | None = None,
        temperature: float = 0.1,
        n_candidates: int = 41,
        epsilon: float = 0.05,
        forgetting: float = 1.0,
        repeat_probability: float = 0.0,
        member: int | str | None = None,
        n_actions: int = N_ACTIONS,
        target_range: Sequence[float] = DEFAULT_TARGET_RANGE,
    ) -> None:
        super().__init__(n_actions, target_range)
        if not float(temperature) > 0.0:
            raise ValueError(f"temperature (T) must be > 0, got {temperature}.")
        n_candidates = check_n_candidates(n_candidates)
        if not 0.0 <= float(epsilon) < 1.0:
            raise ValueError(f"epsilon (share of random human actions) must be in [0, 1), got {epsilon}.")
        if not 0.0 < float(forgetting) <= 1.0:
            raise ValueError(f"forgetting (lambda) must be in (0, 1], got {forgetting}.")
        if not 0.0 <= float(repeat_probability) < 1.0:
            raise ValueError(f"repeat_probability (rho) must be in [0, 1), got {repeat_probability}.")
        self.temperature = float(temperature)
        self.n_candidates = int(n_candidates)
        self.epsilon = float(epsilon)
        self.forgetting = float(forgetting)
        self.repeat_probability = float(repeat_probability)
        self.member = member
        self.candidates = np.linspace(*self.target_range, self.n_candidates)
        self._log_prior = np.full(self.n_candidates, -np.log(self.n_candidates))
        self.q_function: QFunction | None = None
        if q_function is not None:
            self.attach(q_function)

    # ------------------------------------------------------------------ the Q-function
    def attach(self, q_function: QFunction) -> QValueIntentDecoder:
        """Use ``q_function(obs (N, 9)) -> (N, A)`` from now on; returns the decoder."""
        if not callable(q_function):
            raise TypeError(f"q_function must be callable as q_function(obs (N, 9)) -> (N, A), got {q_function!r}.")
        self.q_function = q_function
        return self

    def attach_model(self, model: Any) -> QValueIntentDecoder:
        """Use the Q-values of :attr:`member` of a trained HRLPC model (``model.q_values(obs, member=...)``).

        :param model: a model with ``q_values(obs, member=...)``, such as :class:`~sb3_hrlpc.HRLPC`; for other models
            pass a function to :meth:`attach`
        :return: the decoder
        """
        if not callable(getattr(model, "q_values", None)):
            raise TypeError(
                f"{type(model).__name__} has no q_values(obs, member=...); pass a Q-function to attach() instead."
            )
        member = model.member_index(self.member) if hasattr(model, "member_index") else self.member
        return self.attach(lambda obs: model.q_values(obs, member=member))

    @classmethod
    def from_model(cls, model: Any, member: int | str | None = None, **kwargs: Any) -> QValueIntentDecoder:
        """A decoder on the Q-values of ``member`` of a trained HRLPC model; ``kwargs`` as the constructor's."""
        return cls(member=member, **kwargs).attach_model(model)

    def _q_values(self, full: np.ndarray) -> np.ndarray:
        if self.q_function is None:
            raise RuntimeError(
                "QValueIntentDecoder has no Q-function (it is never saved): attach one after loading, e.g. "
                "decoder.attach_model(hrlpc_model) or decoder.attach(lambda obs: model.q_values(obs, member=...))."
            )
        q = np.asarray(self.q_function(full), dtype=np.float64)
        if q.shape != (len(full), self.n_actions):
            raise ValueError(
                f"The Q-function must map observations (N, {OBS_DIM}) to Q-values (N, {self.n_actions}); for "
                f"N = {len(full)} it returned shape {q.shape}."
            )
        if not np.all(np.isfinite(q)):
            raise ValueError("The Q-function returned NaN or infinite Q-values.")
        return q

    # ------------------------------------------------------------------ inference
    def action_probabilities(self, obs: np.ndarray) -> np.ndarray:
        """The Boltzmann model ``P(a | s, g)`` of every action (``eps`` included): ``(B, G, A)``.

        :param obs: ``(B, 8 + A)`` shared-autonomy observations (only the state is read)
        """
        obs = self._check_obs(obs)
        n, g = obs.shape[0], self.n_candidates
        full = np.empty((n, g, OBS_DIM), dtype=np.float32)
        full[:, :, :STATE_DIM] = obs[:, None, :STATE_DIM]
        full[:, :, TARGET_INDEX] = self.candidates[None, :]
        q = self._q_values(full.reshape(n * g, OBS_DIM)).reshape(n, g, self.n_actions)
        low, high = q.min(axis=2, keepdims=True), q.max(axis=2, keepdims=True)
        spread = high - low
        normalised = np.divide(q - low, spread, out=np.zeros_like(q), where=spread > 0)
        logits = normalised / self.temperature
        logits -= logits.max(axis=2, keepdims=True)
        boltzmann = np.exp(logits)
        boltzmann /= boltzmann.sum(axis=2, keepdims=True)
        return (1.0 - self.epsilon) * boltzmann + self.epsilon / self.n_actions

    def likelihood(self, obs: np.ndarray, previous_actions: np.ndarray | None = None) -> np.ndarray:
        """``P(a_h | s, g)`` of the human's action in each row (with the repeat term when ``previous_actions`` is
        given): ``(B, G)``.

        :param obs: ``(B, 8 + A)`` observations
        :param previous_actions: ``(B,)`` the human's previous actions (-1: none, the episode's first step)
        """
        obs = self._check_obs(obs)
        human = self._pilot_actions(obs)
        probabilities = self.action_probabilities(obs)
        likelihood = np.take_along_axis(probabilities, human[:, None, None], axis=2)[:, :, 0]
        if self.repeat_probability > 0 and previous_actions is not None:
            previous = np.asarray(previous_actions)[:, None]
            rho = self.repeat_probability
            mixed = rho * (previous == human[:, None]) + (1.0 - rho) * likelihood
            likelihood = np.where(previous >= 0, mixed, likelihood)
        return likelihood

    def posterior(self, state: DecoderState) -> np.ndarray:
        """The posterior ``(B, G)`` over :attr:`candidates` held in ``state``."""
        return np.exp(state[0])

    def _initial_rows(self, n: int) -> DecoderState:
        return np.tile(self._log_prior, (n, 1)), np.full(n, -1, dtype=np.int64)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        log_post = self.forgetting * state[0] + np.log(self.likelihood(obs, state[1]))
        top = log_post.max(axis=1, keepdims=True)
        log_post -= top + np.log(np.exp(log_post - top).sum(axis=1, keepdims=True))
        estimate = np.exp(log_post) @ self.candidates
        return estimate, (log_post, self._pilot_actions(obs))

    # ------------------------------------------------------------------ saving (the Q-function is not saved)
    def _config(self) -> dict[str, Any]:
        return {
            **super()._config(),
            "temperature": self.temperature,
            "n_candidates": self.n_candidates,
            "epsilon": self.epsilon,
            "forgetting": self.forgetting,
            "repeat_probability": self.repeat_probability,
            "member": self.member,
        }

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["q_function"] = None  # bound to a model that has its own file: re-attach after unpickling
        return state


__all__ = ["QFunction", "QValueIntentDecoder"]
