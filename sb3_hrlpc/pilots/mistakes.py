"""Mistake models: wrappers that make any pilot err like a person does, and Reddy's sensor pilot.

Wrappers always call the inner pilot's ``act`` (a stateful inner pilot sees every step), then change its action.
Mistakes are not knowledge: ``intended_action`` is the inner pilot's, except :class:`BiasedPilot`'s (its bias is
a belief).
"""

from __future__ import annotations

import numpy as np

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_RIGHT, N_ACTIONS, NOOP, TARGET_INDEX
from sb3_hrlpc.pilots.base import DeterministicPilot, Pilot, PilotWrapper

#: Swaps the two side engines: index with an action to get the mirrored one.
SWAP_SIDES = np.array([NOOP, FIRE_RIGHT, 2, FIRE_LEFT], dtype=np.int64)


def _check_probability(value: float, what: str) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{what} must be a probability in [0, 1], got {value}.")
    return value


class NoisyPilot(PilotWrapper):
    """Takes a uniformly random action with probability ``epsilon`` (Reddy et al.: 0.15), else the inner one's.

    :param pilot: the pilot to wrap
    :param epsilon: probability of replacing the action by a uniformly random one
    :param name: the pilot's name; default ``"noisy(<inner name>)"``
    """

    kind = "noisy"

    def __init__(self, pilot: Pilot, epsilon: float = 0.15, name: str | None = None) -> None:
        super().__init__(pilot, name)
        self.epsilon = _check_probability(epsilon, "epsilon")

    def act(self, obs: np.ndarray) -> int:
        """Return the inner action, replaced by a random one with probability ``epsilon``."""
        action = super().act(obs)
        if self.rng.random() < self.epsilon:
            action = int(self.rng.integers(N_ACTIONS))
        return action


class LaggyPilot(PilotWrapper):
    """Repeats its previous action with probability ``p_repeat`` (Reddy et al.: 0.8), else the inner one's.

    :param pilot: the pilot to wrap
    :param p_repeat: probability of repeating the previous action (the lag)
    :param name: the pilot's name; default ``"laggy(<inner name>)"``
    """

    kind = "laggy"

    def __init__(self, pilot: Pilot, p_repeat: float = 0.8, name: str | None = None) -> None:
        super().__init__(pilot, name)
        self.p_repeat = _check_probability(p_repeat, "p_repeat")
        self._reset_state()

    def _reset_state(self) -> None:
        self.last_action: int | None = None

    def act(self, obs: np.ndarray) -> int:
        """Return the previous action with probability ``p_repeat``, else the inner pilot's action."""
        action = super().act(obs)
        if self.last_action is not None and self.rng.random() < self.p_repeat:
            action = self.last_action
        self.last_action = action
        return action


class FatiguePilot(PilotWrapper):
    """A tiring pilot: bursts of wrong steering, starting w.p. ``min(1, burst_rate * (1 + fatigue_growth * t))``
    per step (``t``: steps since ``reset``). ``in_burst``: the last action was in one; ``n_bursts``: bursts so far.

    :param pilot: the pilot to wrap
    :param burst_rate: probability per step of starting a burst at the start of an episode
    :param burst_length: ``(min, max)`` steps of a burst, drawn uniformly (inclusive)
    :param fatigue_growth: relative growth of the burst rate per step (0: constant rate)
    :param mode: ``"swap"`` (left and right engines swapped) or ``"mirror"`` (shown the target mirrored about
        the lander's x)
    :param name: the pilot's name; default ``"fatigue(<inner name>)"``
    """

    kind = "fatigue"
    modes = ("swap", "mirror")

    def __init__(
        self,
        pilot: Pilot,
        burst_rate: float = 0.01,
        burst_length: tuple[int, int] = (10, 30),
        fatigue_growth: float = 0.0,
        mode: str = "swap",
        name: str | None = None,
    ) -> None:
        super().__init__(pilot, name)
        self.burst_rate = _check_probability(burst_rate, "burst_rate")
        low, high = int(burst_length[0]), int(burst_length[1])
        if not 1 <= low <= high:
            raise ValueError(f"burst_length must be (min, max) with 1 <= min <= max, got {burst_length}.")
        if fatigue_growth < 0:
            raise ValueError(f"fatigue_growth must be >= 0, got {fatigue_growth}.")
        if mode not in self.modes:
            raise ValueError(f"mode must be one of {self.modes}, got {mode!r}.")
        self.burst_length = (low, high)
        self.fatigue_growth = float(fatigue_growth)
        self.mode = mode
        self._reset_state()

    def _reset_state(self) -> None:
        self.t, self.burst_left, self.in_burst, self.n_bursts = 0, 0, False, 0

    def current_rate(self) -> float:
        """Probability that a burst starts at the current step (when none is under way)."""
        return min(1.0, self.burst_rate * (1.0 + self.fatigue_growth * self.t))

    def act(self, obs: np.ndarray) -> int:
        """Return the inner pilot's action, steered the wrong way during a burst."""
        if self.burst_left == 0 and self.rng.random() < self.current_rate():
            self.burst_left = int(self.rng.integers(self.burst_length[0], self.burst_length[1] + 1))
            self.n_bursts += 1
        self.in_burst = self.burst_left > 0
        self.t += 1
        obs = np.asarray(obs)
        if not self.in_burst:
            return super().act(obs)
        self.burst_left -= 1
        if self.mode == "swap":
            return int(SWAP_SIDES[super().act(obs)])
        mirrored = np.array(obs, dtype=np.float64, copy=True)
        mirrored[TARGET_INDEX] = 2.0 * mirrored[0] - mirrored[TARGET_INDEX]
        return super().act(mirrored)


class BiasedPilot(PilotWrapper):
    """Aims systematically beside the target: the inner pilot sees (and intends for) ``target_x + bias``.

    :param pilot: the pilot to wrap
    :param bias: shift of the target's x, in observation units (the pad's half-width is 0.2)
    :param name: the pilot's name; default ``"biased(<inner name>)"``
    """

    kind = "biased"

    def __init__(self, pilot: Pilot, bias: float, name: str | None = None) -> None:
        super().__init__(pilot, name)
        self.bias = float(bias)

    def _transform_obs(self, obs: np.ndarray) -> np.ndarray:
        shifted = np.array(obs, dtype=np.float64, copy=True)
        shifted[..., TARGET_INDEX] += self.bias
        return shifted


class SensorPilot(DeterministicPilot):
    """Reddy et al.'s sensor pilot: the side engine toward the target beyond ``deadband``, else noop; no main one.

    :param name: the pilot's name
    :param deadband: horizontal distance (observation units) within which it does nothing
    """

    def __init__(self, name: str = "sensor", deadband: float = 0.1) -> None:
        super().__init__(name)
        if deadband < 0:
            raise ValueError(f"deadband must be >= 0, got {deadband}.")
        self.deadband = float(deadband)

    def _intended_actions(self, obs: np.ndarray) -> np.ndarray:
        to_target = obs[:, TARGET_INDEX] - obs[:, 0]
        return np.select([to_target > self.deadband, to_target < -self.deadband], [FIRE_RIGHT, FIRE_LEFT], NOOP)

    def _action_preferences(self, obs: np.ndarray) -> np.ndarray:
        """Right ``d - deadband``, left ``-d - deadband`` (``d``: distance to the target), noop 0, main below all."""
        to_target = obs[:, TARGET_INDEX] - obs[:, 0]
        scores = np.zeros((len(obs), N_ACTIONS), dtype=np.float64)
        scores[:, FIRE_RIGHT] = to_target - self.deadband
        scores[:, FIRE_LEFT] = -to_target - self.deadband
        scores[:, 2] = -np.abs(to_target) - self.deadband - 1.0
        return scores
