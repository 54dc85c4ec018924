"""Rollout data for intent decoders: pilots flying alone, recorded as padded ``s*`` episodes, and error metrics."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from sb3_hrlpc.common.layout import N_ACTIONS, STATE_DIM
from sb3_hrlpc.common.seeding import check_seed
from sb3_hrlpc.envs import LunarLanderTarget, SharedAutonomyEnv
from sb3_hrlpc.pilots.base import named_pilots
from sb3_hrlpc.shared_control.intent.base import IntentDecoder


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

    def check_finite(self) -> None:
        """Raise a ValueError naming the first episode whose target or valid observations are not finite."""
        targets = np.asarray(self.targets, dtype=np.float64)
        steps = np.where(self.mask[:, :, None], np.asarray(self.observations, dtype=np.float64), 0.0)
        bad = ~np.isfinite(targets) | ~np.isfinite(steps).all(axis=(1, 2))
        if bad.any():
            i = int(np.argmax(bad))
            what = f"target {targets[i]}" if not np.isfinite(targets[i]) else "a non-finite observation"
            raise ValueError(
                f"Episode {i} of the dataset (pilot {self.pilot_names[i]}, seed {self.seeds[i]}) has {what}; every "
                "target and observation must be a finite number. Leave that episode out, or record it again."
            )

    @classmethod
    def from_flights(cls, flights: Sequence[Any], max_steps: int | None = None) -> IntentDataset:
        """Recorded flights (:mod:`sb3_hrlpc.demonstrations`) as episodes of ``s* = [state; one-hot(pilot's action)]``.

        :param flights: the recorded :class:`~sb3_hrlpc.demonstrations.Flight` objects
        :param max_steps: cut each flight after this many steps (default: the longest flight)
        :return: the padded episodes (seed -1 where a flight has none)
        :raises ValueError: when there is no flight, no flight has a step, or ``max_steps < 1``
        """
        if isinstance(flights, (str, os.PathLike)):
            raise TypeError(
                f"from_flights takes Flight objects, got the path {str(flights)!r}: read the file first, "
                "IntentDataset.from_flights(sb3_hrlpc.demonstrations.read_flights(path))."
            )
        flights = list(flights)
        longest = max((f.steps for f in flights), default=0)
        if longest == 0:
            raise ValueError("No recorded steps: give at least one flight with a step (hrlpc play --solo --record).")
        horizon = longest if max_steps is None else int(max_steps)
        if horizon < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}.")
        observations = np.zeros((len(flights), horizon, STATE_DIM + N_ACTIONS), dtype=np.float32)
        lengths = np.array([min(f.steps, horizon) for f in flights], dtype=np.int64)
        for i, (flight, length) in enumerate(zip(flights, lengths)):
            observations[i, :length, :STATE_DIM] = flight.observations[:length, :STATE_DIM]
            observations[i, np.arange(length), STATE_DIM + flight.actions[:length]] = 1.0
        return cls(
            observations,
            np.array([f.target_x for f in flights], dtype=np.float64),
            lengths,
            np.array([f.pilot for f in flights]).astype(str),
            np.array([-1 if f.seed is None else f.seed for f in flights], dtype=np.int64),
        )

    def subset(self, index: np.ndarray) -> IntentDataset:
        """The episodes at ``index`` (an integer or boolean array)."""
        return IntentDataset(
            self.observations[index], self.targets[index], self.lengths[index], self.pilot_names[index],
            self.seeds[index],
        )  # fmt: skip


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

    :param pilots: the pilots (a list of pilots with a ``name``, or a mapping name -> pilot)
    :param n_episodes: number of episodes N; episode ``i`` is flown by pilot ``i mod len(pilots)``
    :param seed: episode ``i`` is reset (env and pilot) with ``seed + i``
    :param max_steps: episodes are truncated (and padded) to this length T
    :param env_kwargs: keyword arguments of :class:`~sb3_hrlpc.envs.LunarLanderTarget` (e.g. ``target_range``)
    :param progress_bar: show a tqdm progress bar
    :param description: the progress bar's label
    :return: the padded episodes
    """
    items = named_pilots(pilots)
    if int(n_episodes) < 1 or int(max_steps) < 1:
        raise ValueError(f"n_episodes and max_steps must be >= 1, got {n_episodes} and {max_steps}.")
    n_episodes, max_steps = int(n_episodes), int(max_steps)
    seed = check_seed(seed, allow_none=False)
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
    """``(N, T)`` absolute target errors ``|estimate - target|`` of ``decoder``, NaN past episode ends."""
    estimates = decoder.decode_episodes(dataset.observations, dataset.lengths)
    return np.abs(estimates - dataset.targets[:, None])


def mean_target_error(decoder: IntentDecoder, dataset: IntentDataset) -> float:
    """Mean absolute target error of ``decoder`` over every valid step of ``dataset``."""
    return float(np.nanmean(target_errors(decoder, dataset)))


__all__ = ["IntentDataset", "collect_pilot_rollouts", "mean_target_error", "target_errors"]
