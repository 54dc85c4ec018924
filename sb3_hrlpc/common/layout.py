"""The world's layout, which every module that reads an observation by index or names an action imports (pure
Python: no Box2D).

**Observation** of :class:`~sb3_hrlpc.envs.LunarLanderTarget` (``OBS_DIM`` = 9 floats)::

    index  0  1  2   3   4      5                 6         7          8
           x  y  vx  vy  angle  angular velocity  left leg  right leg  target x

The first ``STATE_DIM`` = 8 values are gymnasium's LunarLander state; the target's x is at ``TARGET_INDEX``, in
the same units as ``x`` (observation units: -1 and +1 are the screen's edges). In shared control the target is
hidden: :class:`~sb3_hrlpc.envs.SharedAutonomyEnv` gives ``s* = [state (8); one-hot(a_h) (N_ACTIONS)]``.
"""

from __future__ import annotations

#: Number of LunarLander state values (x, y, vx, vy, angle, angular velocity, two leg contacts).
STATE_DIM = 8
#: Index of the target's x in the full observation (right after the state).
TARGET_INDEX = STATE_DIM
#: Size of the full observation that the env gives and every pilot sees: the state and the target's x.
OBS_DIM = STATE_DIM + 1

#: Number of discrete actions.
N_ACTIONS = 4
#: The actions; the left engine turns the lander counter-clockwise (angle grows) and pushes it left (vx falls),
#: the right one the other way (measured in ``tests/test_pilots.py``).
NOOP, FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT = 0, 1, 2, 3

#: Default range ``(low, high)`` from which the env draws the pad's centre each episode (observation units).
DEFAULT_TARGET_RANGE = (-0.5, 0.5)
#: Half-width of the landing pad in observation units (the standard pad: 4 of the screen's 20 world units).
PAD_HALF_WIDTH_OBS = 0.2
#: Margin (observation units) kept between the pad's edge and the screen's edge.
SCREEN_MARGIN = 0.05
#: Largest ``|target x|`` the env accepts (``1 - PAD_HALF_WIDTH_OBS - SCREEN_MARGIN``): the pad stays on screen.
TARGET_LIMIT = 0.75

#: The episode's outcomes, as ``info["outcome"]`` reports them; only ``"landed"`` is a success.
OUTCOMES = ("landed", "landed_off_target", "crashed", "out_of_bounds", "timeout")

#: Steps before an episode is truncated (outcome ``"timeout"``): the env's default and the registered limit.
MAX_EPISODE_STEPS = 1000

__all__ = [
    "DEFAULT_TARGET_RANGE",
    "FIRE_LEFT",
    "FIRE_MAIN",
    "FIRE_RIGHT",
    "MAX_EPISODE_STEPS",
    "NOOP",
    "N_ACTIONS",
    "OBS_DIM",
    "OUTCOMES",
    "PAD_HALF_WIDTH_OBS",
    "SCREEN_MARGIN",
    "STATE_DIM",
    "TARGET_INDEX",
    "TARGET_LIMIT",
]
