"""A target-aware expert pilot: a cascaded PD controller that flies to the pad at the target x."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, NOOP, TARGET_INDEX
from sb3_hrlpc.pilots.base import DeterministicPilot, PilotWrapper, break_ties_toward

#: The :class:`HeuristicPilot`'s gains, in its signature's order.
GAIN_NAMES = tuple(
    "aim_offset position_gain max_speed velocity_gain max_tilt angle_gain spin_gain hover_gain altitude_gain sink_gain "
    "threshold".split()
)


def heuristic_commands(obs: np.ndarray, **gains: Any) -> tuple[np.ndarray, np.ndarray]:
    """The :class:`HeuristicPilot`'s ``(turn, lift)`` commands on ``obs (N, 9)``; ``(M, 1)`` gains give ``(M, N)``."""
    g = gains
    x, y, vx, vy, angle, spin = (obs[:, i] for i in range(6))
    touching = (obs[:, 6] > 0.5) | (obs[:, 7] > 0.5)
    error = x - (obs[:, TARGET_INDEX] + g["aim_offset"])
    # np.minimum/np.maximum rather than np.clip: the same values, far less per-call overhead
    wanted_speed = -np.minimum(np.maximum(g["position_gain"] * error, -g["max_speed"]), g["max_speed"])
    wanted_angle = np.minimum(np.maximum(g["velocity_gain"] * (vx - wanted_speed), -g["max_tilt"]), g["max_tilt"])
    turn = g["angle_gain"] * (wanted_angle - angle) - g["spin_gain"] * spin
    lift = g["altitude_gain"] * (g["hover_gain"] * np.abs(error) - y) - g["sink_gain"] * vy
    turn = np.where(touching, 0.0, turn)
    lift = np.where(touching, -g["sink_gain"] * vy, lift)
    return turn, lift


def heuristic_actions(obs: np.ndarray, **gains: Any) -> np.ndarray:
    """The :class:`HeuristicPilot` control law on ``obs (N, 9)``; ``(M, 1)`` gains give ``(M, N)``."""
    turn, lift = heuristic_commands(obs, **gains)
    return _choose(turn, lift, gains["threshold"])


def _choose(turn: np.ndarray, lift: np.ndarray, threshold: Any) -> np.ndarray:
    """The choice rule (step 6 of :class:`HeuristicPilot`)."""
    actions = np.full(np.broadcast_shapes(turn.shape, lift.shape), NOOP, dtype=np.int64)
    threshold = np.broadcast_to(threshold, actions.shape)
    actions[turn < -threshold] = FIRE_RIGHT
    actions[turn > threshold] = FIRE_LEFT
    actions[(lift > np.abs(turn)) & (lift > threshold)] = FIRE_MAIN
    return actions


def heuristic_preferences(obs: np.ndarray, **gains: Any) -> np.ndarray:
    """The :class:`HeuristicPilot`'s action scores on ``obs (N, 9)``, ``(N, 4)`` (``(M, N, 4)`` for ``(M, 1)`` gains):
    noop ``threshold``, left ``turn``, main ``lift``, right ``-turn``."""
    return _scores(*heuristic_commands(obs, **gains), gains["threshold"])


def _scores(turn: np.ndarray, lift: np.ndarray, threshold: Any) -> np.ndarray:
    shape = np.broadcast_shapes(turn.shape, lift.shape)
    scores = np.empty((*shape, 4), dtype=np.float64)
    scores[..., NOOP] = np.broadcast_to(threshold, shape)
    scores[..., FIRE_LEFT] = turn
    scores[..., FIRE_MAIN] = lift
    scores[..., FIRE_RIGHT] = -turn
    return scores


class HeuristicPilot(DeterministicPilot):
    """Scripted expert that lands on the target at observation index 8: a cascaded PD controller, batched.

    1. ``e = x - (target_x + aim_offset)``; wanted speed ``v* = -clip(position_gain * e, +-max_speed)``.
    2. Wanted lean ``angle* = clip(velocity_gain * (vx - v*), +-max_tilt)``.
    3. ``turn = angle_gain * (angle* - angle) - spin_gain * angular_velocity`` (> 0: left engine, 1).
    4. ``lift = altitude_gain * (hover_gain * |e| - y) - sink_gain * vy``.
    5. A leg down: no turning, ``lift = -sink_gain * vy``.
    6. Main engine (2) if ``lift > |turn|`` and ``lift > threshold``; else left (1) if ``turn > threshold``,
       right (3) if ``turn < -threshold``; else noop (0).

    Worse pilots are detuned gains (``docs/pilots.md``).

    :param name: the pilot's name
    :param aim_offset: added to the target's x (observation units; the pad's half-width is 0.2)
    :param position_gain: wanted horizontal speed per unit of horizontal error
    :param max_speed: largest wanted horizontal speed (observation units per step)
    :param velocity_gain: wanted lean (rad) per unit of horizontal speed error
    :param max_tilt: largest wanted lean (rad)
    :param angle_gain: turn command per radian of angle error (P of the attitude loop)
    :param spin_gain: turn command per unit of angular velocity (D of the attitude loop)
    :param hover_gain: wanted height per unit of horizontal error (hover while far from the target)
    :param altitude_gain: lift command per unit of height error (P of the height loop)
    :param sink_gain: lift command per unit of vertical speed (D of the height loop)
    :param threshold: reaction threshold: smallest command that makes the pilot fire an engine
    """

    def __init__(
        self,
        name: str = "expert",
        aim_offset: float = 0.0,
        position_gain: float = 0.6,
        max_speed: float = 0.3,
        velocity_gain: float = 1.5,
        max_tilt: float = 0.35,
        angle_gain: float = 0.6,
        spin_gain: float = 1.0,
        hover_gain: float = 0.5,
        altitude_gain: float = 0.5,
        sink_gain: float = 0.8,
        threshold: float = 0.05,
    ) -> None:
        super().__init__(name)
        if max_speed <= 0 or max_tilt <= 0:
            raise ValueError(f"max_speed and max_tilt must be > 0, got {max_speed} and {max_tilt}.")
        if threshold < 0:
            raise ValueError(f"threshold must be >= 0, got {threshold}.")
        given = locals()
        for key in GAIN_NAMES:
            setattr(self, key, float(given[key]))

    @property
    def gains(self) -> dict[str, float]:
        """The controller's parameters by name (everything but ``name``)."""
        return {key: getattr(self, key) for key in GAIN_NAMES}

    def _intended_actions(self, obs: np.ndarray) -> np.ndarray:
        return heuristic_actions(obs, **self.gains)

    def _action_preferences(self, obs: np.ndarray) -> np.ndarray:
        return heuristic_preferences(obs, **self.gains)

    def __repr__(self) -> str:
        gains = ", ".join(f"{k}={v:g}" for k, v in self.gains.items())
        return f"HeuristicPilot(name={self.name!r}, {gains})"


def gain_variants(n: int, spread: float, seed: int = 0, base: HeuristicPilot | None = None) -> list[HeuristicPilot]:
    """``n`` random :class:`HeuristicPilot` s around ``base``: every gain but ``aim_offset`` (the target stays put)
    scaled by its own log-uniform factor ``exp(U(-spread, spread))``.

    :param n: number of variants (>= 1)
    :param spread: half-width of the log-scale factor (> 0; 0.7 scales each gain by 0.5-2)
    :param seed: seed of the factors
    :param base: the pilot whose gains are varied; default ``HeuristicPilot()``
    :return: pilots named ``gain_variant_000``, ``gain_variant_001``, ...
    """
    if int(n) < 1:
        raise ValueError(f"n must be >= 1, got {n}.")
    if not float(spread) > 0:
        raise ValueError(f"spread must be > 0, got {spread}.")
    gains = (base or HeuristicPilot()).gains
    factors = np.exp(np.random.default_rng(seed).uniform(-spread, spread, size=(int(n), len(gains))))
    variants = []
    for i, row in enumerate(factors):
        scaled = {key: value * f for (key, value), f in zip(gains.items(), row, strict=True)}
        scaled["aim_offset"] = gains["aim_offset"]
        variants.append(HeuristicPilot(f"gain_variant_{i:03d}", **scaled))
    return variants


class HeuristicBank:
    """Several (wrapped) heuristic pilots' intended actions computed together: ``(N, 9) -> (M, N)`` in one pass.

    :param models: the pilot models, in order
    :raises TypeError: when a model is not a (wrapped) HeuristicPilot; see :meth:`from_models`
    """

    def __init__(self, models: Sequence[Any]) -> None:
        rows = [self._resolve(model) for model in models]
        for model, row in zip(models, rows):
            if row is None:
                raise TypeError(f"{model!r} is not a HeuristicPilot or a mistake wrapper of one.")
        self.gains = {key: np.array([row[key] for row in rows], dtype=np.float64)[:, None] for key in GAIN_NAMES}

    @staticmethod
    def _resolve(model: Any) -> dict[str, float] | None:
        """The gains that reproduce ``model``'s intended actions; ``None`` unless its classes are exactly ours."""
        from sb3_hrlpc.pilots.mistakes import BiasedPilot, FatiguePilot, LaggyPilot, NoisyPilot

        shift = 0.0
        while isinstance(model, PilotWrapper):
            if type(model) not in (NoisyPilot, LaggyPilot, FatiguePilot, BiasedPilot):
                return None
            shift += float(getattr(model, "bias", 0.0))  # BiasedPilot shows the inner pilot target + bias
            model = model.pilot
        if type(model) is not HeuristicPilot:
            return None
        gains = model.gains
        gains["aim_offset"] += shift
        return gains

    @classmethod
    def from_models(cls, models: Sequence[Any]) -> HeuristicBank | None:
        """A bank of ``models``, or ``None`` when some model is not a (wrapped) HeuristicPilot."""
        if any(cls._resolve(model) is None for model in models):
            return None
        return cls(models)

    def intended_actions(self, obs: np.ndarray) -> np.ndarray:
        """The M models' intended actions on ``obs (N, 9)``: ``(M, N)`` int64."""
        return heuristic_actions(np.asarray(obs, dtype=np.float64), **self.gains)

    def action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """The M models' ``action_preferences`` on ``obs (N, 9)``: ``(M, N, 4)`` float64."""
        turn, lift = heuristic_commands(np.asarray(obs, dtype=np.float64), **self.gains)
        scores = _scores(turn, lift, self.gains["threshold"])
        actions = _choose(turn, lift, self.gains["threshold"])
        flat = break_ties_toward(scores.reshape(-1, scores.shape[-1]), actions.reshape(-1))
        return flat.reshape(scores.shape)
