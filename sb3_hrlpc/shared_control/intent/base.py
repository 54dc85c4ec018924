"""The intent decoders' API: batched recurrent steps, the class registry, saving, and the prior-mean floor.

A decoder turns the history of ``s* = [8 state values; one-hot(a_h)]`` into an estimate of the target's x
(observation units), one batched step at a time with an explicit state (like SB3's recurrent policies)::

    state = decoder.initial_state(n_envs)
    estimate, state = decoder.step(obs_star, state, episode_start)  # (B, 12) float, (B,) bool

Decoders save to one safe file (JSON and safetensors, nothing pickled) and load by class name from a registry
every subclass joins when defined; no module a saved decoder names is ever imported.
"""

from __future__ import annotations

import io
import os
import warnings
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import torch as th

from sb3_hrlpc.common.layout import DEFAULT_TARGET_RANGE, N_ACTIONS, STATE_DIM, TARGET_LIMIT
from sb3_hrlpc.shared_control.decoder_file import load_decoder, save_decoder

#: Version of the dict / file format written by :meth:`IntentDecoder.to_dict`.
FORMAT_VERSION = 1

#: A decoder's recurrent state: a tuple of arrays whose first dimension is the number of envs.
DecoderState = tuple[np.ndarray, ...]


def check_target_range(target_range: Sequence[float]) -> tuple[float, float]:
    """Return ``target_range`` as ``(low, high)`` floats.

    :raises ValueError: unless it is a pair with ``low < high``; a range beyond ``|x| <= TARGET_LIMIT`` (where
        :class:`~sb3_hrlpc.envs.LunarLanderTarget` can put the pad) is a warning
    """
    if len(target_range) != 2:
        raise ValueError(f"target_range must be (low, high), got {target_range!r}.")
    low, high = float(target_range[0]), float(target_range[1])
    if not low < high:
        raise ValueError(f"target_range must satisfy low < high, got {target_range!r}.")
    if not -TARGET_LIMIT <= low < high <= TARGET_LIMIT:  # a warning: decoders saved with such a range still load
        warnings.warn(
            f"target_range {target_range!r} reaches beyond where the env can put the pad (|x| <= {TARGET_LIMIT}, "
            f"observation units): candidates there are never the target. The env's default draws targets from "
            f"{DEFAULT_TARGET_RANGE}.",
            stacklevel=3,
        )
    return low, high


class UnknownDecoderClassError(ValueError):
    """A saved decoder names a class this process has not defined.

    :param name: the class name in the saved decoder
    :param known: the registered class names
    """

    def __init__(self, name: str, known: list[str]) -> None:
        hint = "Decoders register themselves when their class is defined: import the module that defines it first."
        if "." in name or ":" in name:
            hint = "Saved decoders name a registered class, never a module: sb3_hrlpc imports nothing a saved decoder "
            hint += "names. Import the module that defines the class yourself first."
        super().__init__(f"Unknown intent decoder class {name!r}; known: {known}. {hint}")
        self.name = name


def check_n_candidates(n_candidates: Any) -> int:
    """Return the number of candidate targets ``G`` as an int; raise unless it is a whole number >= 2."""
    number = isinstance(n_candidates, (int, float, np.integer)) and not isinstance(n_candidates, bool)
    if not number or int(n_candidates) != n_candidates or n_candidates < 2:
        raise ValueError(f"n_candidates must be a whole number >= 2, got {n_candidates!r}.")
    return int(n_candidates)


class IntentDecoder(ABC):
    """Base class of intent decoders: a recurrent map from the ``s*`` history to a target estimate.

    The state is a tuple of arrays of first dimension B (it travels in SB3's ``predict`` state). Subclasses
    implement :meth:`_initial_rows`, :meth:`_step`, and :meth:`_config` / :meth:`_weights` for saving.

    :param n_actions: number of discrete actions A; observations have ``8 + A`` values
    :param target_range: ``(low, high)`` range of the target's x (observation units); estimates lie inside it
    """

    _registry: ClassVar[dict[str, type[IntentDecoder]]] = {}

    def __init__(self, n_actions: int = N_ACTIONS, target_range: Sequence[float] = DEFAULT_TARGET_RANGE) -> None:
        if int(n_actions) < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}.")
        self.n_actions = int(n_actions)
        self.target_range = check_target_range(target_range)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        known = IntentDecoder._registry.get(cls.__name__)
        if known is not None and known.__module__.startswith("sb3_hrlpc.") and known.__module__ != cls.__module__:
            raise TypeError(
                f"sb3_hrlpc already has an intent decoder named {cls.__name__} ({known.__module__}), and decoders are "
                "saved and loaded by class name: give this class another name."
            )
        IntentDecoder._registry[cls.__name__] = cls  # a class defined again (a reloaded module) replaces itself

    @property
    def obs_dim(self) -> int:
        """Size of one ``s*`` observation: 8 state values and the one-hot pilot action."""
        return STATE_DIM + self.n_actions

    @property
    def prior_mean(self) -> float:
        """Centre of the target range."""
        return 0.5 * (self.target_range[0] + self.target_range[1])

    def initial_state(self, n_envs: int) -> DecoderState:
        """Return the state of ``n_envs`` (B >= 1) envs at the start of an episode."""
        if int(n_envs) < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
        return self._initial_rows(int(n_envs))

    def step(
        self, obs_star: np.ndarray, state: DecoderState | None, episode_start: np.ndarray | None = None
    ) -> tuple[np.ndarray, DecoderState]:
        """Consume one observation per env and return the target estimates.

        :param obs_star: ``(B, 8 + A)`` shared-autonomy observations ``s* = [state; one-hot(a_h)]``
        :param state: the state returned by the previous call; ``None`` starts afresh
        :param episode_start: ``(B,)`` bool, True where a row's state is reset first; ``None``: no row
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
            fresh = self._fresh_rows(starts)
            state = tuple(part.copy() for part in state)
            for part, new in zip(state, fresh, strict=True):
                part[starts] = new
        estimate, new_state = self._step(obs, state)
        return np.asarray(estimate, dtype=np.float64), new_state

    def decode_episodes(self, observations: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
        """Run the decoder over whole episodes at once (one batched :meth:`step` per time step).

        :param observations: ``(N, T, 8 + A)`` observations of N episodes
        :param lengths: ``(N,)`` valid steps of each episode (estimates past it are NaN); ``None``: all T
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
        """Rebuild a decoder from :meth:`to_dict`'s output (of the class it names, checked against ``cls``)."""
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
        if not isinstance(name, str):
            raise ValueError(f"Not an intent decoder dict: its 'class' entry is {name!r}, not a class name.")
        if name not in IntentDecoder._registry:
            raise UnknownDecoderClassError(name, sorted(IntentDecoder._registry))
        decoder_cls = IntentDecoder._registry[name]
        if not issubclass(decoder_cls, cls):
            raise TypeError(f"The data holds a {name}, not a {cls.__name__}; load it with IntentDecoder.from_dict.")
        return decoder_cls._from_config(dict(data["config"]), data.get("weights", {}))

    def save(self, path: str | os.PathLike | io.BufferedIOBase) -> None:
        """Save the decoder to one safe file: a zip of JSON and safetensors, nothing pickled.

        :param path: the file (conventionally ``*.decoder.zip``, written atomically), or a binary file object
        :raises ValueError: when a part cannot be saved without pickle (pilot models that are not named
            population members or plain ``HeuristicPilot``)
        """
        save_decoder(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike | io.BufferedIOBase, device: str | th.device = "cpu") -> IntentDecoder:
        """Load a decoder written by :meth:`save` (its class must be registered); nothing is unpickled or imported.

        An old-format file (a torch pickle) is read with ``weights_only=True`` and a ``FutureWarning``.

        :param path: the file, or a binary file object
        :param device: where the tensors of an old-format file are mapped
        :raises FileNotFoundError: when the file does not exist
        :raises ValueError: (``DecoderFileError``) when it is not a decoder file, is damaged, names an unregistered
            class, or is a pickle that cannot be read safely
        :raises TypeError: when called on a subclass and the file holds another decoder
        """
        return load_decoder(path, cls, device)

    @abstractmethod
    def _initial_rows(self, n: int) -> DecoderState:
        """State of ``n`` fresh episodes."""

    def _fresh_rows(self, starts: np.ndarray) -> DecoderState:
        """State of the episodes starting where ``starts`` (``(B,)`` bool) is True."""
        return self._initial_rows(int(starts.sum()))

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
                f"{type(self).__name__} state must be a tuple of {len(reference)} arrays (from initial_state), "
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

    def _pilot_actions(self, obs: np.ndarray) -> np.ndarray:
        """The pilot's action ``a_h`` of each row; a ValueError when the last A values are not a one-hot."""
        one_hot = obs[:, STATE_DIM:]
        if np.any(np.abs(one_hot.sum(axis=1) - 1.0) > 1e-4) or np.any((one_hot != 0) & (one_hot != 1)):
            raise ValueError(
                f"The last {self.n_actions} values of each observation must be a one-hot of the pilot's "
                "action (SharedAutonomyEnv's layout); got rows that are not."
            )
        return one_hot.argmax(axis=1)

    def __repr__(self) -> str:
        config = ", ".join(f"{k}={v!r}" for k, v in self._config().items())
        return f"{type(self).__name__}({config})"


class PriorMeanDecoder(IntentDecoder):
    """Always estimates the centre of the target range: the floor any decoder should beat (state: a step count).

    :param n_actions: number of discrete actions A
    :param target_range: ``(low, high)`` range of the target's x (observation units)
    """

    def _initial_rows(self, n: int) -> DecoderState:
        return (np.zeros(n, dtype=np.int64),)

    def _step(self, obs: np.ndarray, state: DecoderState) -> tuple[np.ndarray, DecoderState]:
        return np.full(obs.shape[0], self.prior_mean), (state[0] + 1,)


__all__ = [
    "FORMAT_VERSION",
    "DecoderState",
    "IntentDecoder",
    "PriorMeanDecoder",
    "UnknownDecoderClassError",
    "check_n_candidates",
    "check_target_range",
]
