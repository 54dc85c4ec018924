"""Checks of HRLPC's arguments, each raising an error that says what was wrong and what to do."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_hrlpc.constraints.base import PolicyConstraint

#: The values of HRLPC's ``update_members``, ``td_error_scale`` and ``bootstrap``.
UPDATE_MEMBERS = ("active", "explorer")
TD_ERROR_SCALES = ("reward", "value", "return")
BOOTSTRAPS = ("constraint", "supported")


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return ``value``; raise unless it is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}.")
    return value


def check_positive_int(name: str, value: Any) -> int:
    """Return ``value`` as an int; raise unless it is a positive integer."""
    if int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return int(value)


def _whole_number(name: str, value: Any, lowest: int, meaning: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest:
        raise ValueError(f"{name} must be a whole number >= {lowest}{meaning}, got {value!r}.")


def _number_in(name: str, value: Any, low: float, high: float, low_open: bool = False) -> None:
    ok = isinstance(value, (int, float, np.number)) and not isinstance(value, bool) and low <= value <= high
    if not ok or (low_open and value == low):
        raise ValueError(f"{name} must be a number in {'(' if low_open else '['}{low}, {high}], got {value!r}.")


def check_training_numbers(
    buffer_size: Any,
    learning_starts: Any,
    batch_size: Any,
    gradient_steps: Any,
    tau: Any,
    gamma: Any,
    exploration: tuple[Any, Any, Any],
    max_grad_norm: Any,
    stats_window_size: Any,
    looser_check_observations: Any,
    seed: Any,
) -> None:
    """Raise a :class:`ValueError` naming the first of HRLPC's numbers out of range (they would fail later).

    Ranges: ``buffer_size``, ``batch_size``, ``stats_window_size``, ``looser_check_observations`` >= 1;
    ``learning_starts`` >= 0; ``gradient_steps`` >= -1; ``tau``, ``gamma`` and the two epsilons of ``exploration``
    (fraction, initial, final) in [0, 1], the fraction in (0, 1]; ``max_grad_norm`` ``None`` or > 0; ``seed``
    ``None`` or in [0, 2**32 - 1].
    """
    from sb3_hrlpc.common.seeding import check_seed

    _whole_number("buffer_size", buffer_size, 1)
    _whole_number("learning_starts", learning_starts, 0)
    _whole_number("batch_size", batch_size, 1)
    _whole_number("gradient_steps", gradient_steps, -1, " (-1: as many as the env steps collected)")
    _number_in("tau", tau, 0.0, 1.0)
    _number_in("gamma", gamma, 0.0, 1.0)
    fraction, initial_eps, final_eps = exploration
    _number_in("exploration_fraction", fraction, 0.0, 1.0, low_open=True)
    _number_in("exploration_initial_eps", initial_eps, 0.0, 1.0)
    _number_in("exploration_final_eps", final_eps, 0.0, 1.0)
    if max_grad_norm is not None:
        _number_in("max_grad_norm", max_grad_norm, 0.0, float("inf"), low_open=True)
    _whole_number("stats_window_size", stats_window_size, 1)
    _whole_number("looser_check_observations", looser_check_observations, 1)
    check_seed(seed)


def check_conservative_weight(conservative_weight: float) -> float:
    """Return ``conservative_weight`` as a float; raise unless it is ``>= 0``."""
    if not float(conservative_weight) >= 0:
        raise ValueError(f"conservative_weight must be >= 0 (0 = off), got {conservative_weight!r}.")
    return float(conservative_weight)


def check_train_freq(train_freq: TrainFreq, n_envs: int) -> None:
    """Raise when ``train_freq`` counts episodes while the env has several copies (SB3 does not support it)."""
    if n_envs > 1 and train_freq.unit == TrainFrequencyUnit.EPISODE:
        raise ValueError(
            f"train_freq={train_freq!r} counts episodes, which SB3 supports with one env only, but "
            f"the env has {n_envs} copies: use train_freq=(n, 'step') with several envs."
        )


def warn_target_update_interval(n_envs: int, target_update_interval: int) -> None:
    """QR-DQN's warning when the target networks would be updated at every ``env.step()``."""
    if n_envs > target_update_interval:
        warnings.warn(
            "The number of environments used is greater than the target network update interval "
            f"({n_envs} > {target_update_interval}), therefore the target network will be updated after each call "
            f"to env.step() which corresponds to {n_envs} steps."
        )


def check_action_space(env: Any) -> None:
    """Raise unless ``env`` (env, VecEnv, or an id, not checked) has a Discrete action space."""
    space = getattr(env, "action_space", None)
    if space is not None and not isinstance(space, spaces.Discrete):
        raise ValueError(
            f"HRLPC needs a Discrete action space (its members are masked QR-DQNs: one Q-value per action, and "
            f"constraints allow a subset of the actions), got {space}. Discretise the actions with a wrapper, or use "
            "an algorithm for continuous actions (SB3's SAC or TD3)."
        )


def check_observation_space(observation_space: spaces.Space) -> None:
    """Raise unless the observations are a 1-D ``Box`` (constraints take ``(B, obs_dim)`` arrays)."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
        raise ValueError(
            f"HRLPC needs a 1-D Box observation space (constraints take (B, obs_dim) arrays), got {observation_space}."
        )


def constraint_list(constraints: Sequence[PolicyConstraint] | None) -> list[PolicyConstraint]:
    """``constraints`` as a list (``None``: empty); one constraint not in a list is a :class:`TypeError`."""
    if constraints is None:
        return []
    if isinstance(constraints, PolicyConstraint):
        raise TypeError(f"constraints must be a list of constraints (one member each); pass [{constraints!r}].")
    return list(constraints)


def check_constraints(
    constraints: Sequence[PolicyConstraint], action_space: spaces.Discrete, observation_space: spaces.Box | None = None
) -> None:
    """Raise unless there are constraints, each a :class:`PolicyConstraint` over the action space's actions, with
    unique names and (given ``observation_space``) able to read its observations."""
    if len(constraints) == 0:
        raise ValueError(
            "HRLPC needs at least one constraint (one member per constraint), got none; pass e.g. "
            "constraints=[Unconstrained(env.action_space.n)]."
        )
    n_actions = int(action_space.n)
    names = set()
    for i, c in enumerate(constraints):
        if not isinstance(c, PolicyConstraint):
            raise TypeError(f"constraints[{i}] is a {type(c).__name__}, expected a PolicyConstraint.")
        if c.n_actions != n_actions:
            raise ValueError(
                f"Constraint '{c.name}' has n_actions={c.n_actions} but the action space is {action_space} "
                f"({n_actions} actions); build it with n_actions={n_actions}."
            )
        if c.name in names:
            raise ValueError(f"Two constraints are named '{c.name}'; member names must be unique.")
        names.add(c.name)
        if observation_space is not None:
            c.check_observation_space(observation_space)


def check_observation(observation: np.ndarray, observation_space: spaces.Box, where: str) -> tuple[np.ndarray, bool]:
    """Return ``observation`` as a float32 batch ``(B, obs_dim)`` and whether it was one observation.

    :param where: the method that got it, for the message (``"predict"``)
    :raises ValueError: when its shape is neither the space's nor a batch of it
    """
    obs = np.asarray(observation, dtype=np.float32)
    shape = observation_space.shape
    if obs.shape == shape:
        return obs[None], True
    if obs.ndim == 2 and obs.shape[1:] == shape:
        return obs, False
    raise ValueError(
        f"HRLPC.{where}: observation of shape {obs.shape} does not match the observation space shape {shape}; "
        f"pass one observation {shape} or a batch (B, {shape[0]})."
    )


def hrlpc_policy_kwargs(
    policy_kwargs: dict[str, Any], n_members: int, n_quantiles: int, dueling: bool, batch_size: int, device: th.device
) -> dict[str, Any]:
    """``policy_kwargs`` with ``n_members``, ``n_quantiles``, ``dueling`` and, unless an optimizer is given, (fused)
    Adam with sb3_contrib.QRDQN's ``eps``.

    :raises ValueError: when ``policy_kwargs`` sets one of the first three to another value
    """
    for key, value in (("n_members", n_members), ("n_quantiles", n_quantiles)):
        if key in policy_kwargs and policy_kwargs[key] != value:
            raise ValueError(
                f"policy_kwargs[{key!r}]={policy_kwargs[key]!r} conflicts with HRLPC's {key}={value}; "
                "drop it from policy_kwargs (HRLPC sets it)."
            )
    if "dueling" in policy_kwargs and bool(policy_kwargs["dueling"]) != dueling:
        raise ValueError("policy_kwargs['dueling'] conflicts with HRLPC's dueling argument; drop one.")
    kwargs = {**policy_kwargs, "n_members": n_members, "n_quantiles": n_quantiles, "dueling": dueling}
    if "optimizer_class" not in kwargs:
        kwargs["optimizer_class"] = th.optim.Adam
        kwargs["optimizer_kwargs"] = dict(eps=0.01 / batch_size)
        if device.type in ("cpu", "cuda"):
            kwargs["optimizer_kwargs"]["fused"] = True
    return kwargs
