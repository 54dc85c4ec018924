"""Default action similarities rho(a, a_h) for shared control."""

from __future__ import annotations

import numpy as np

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, N_ACTIONS, NOOP

#: Similarity of the no-op to every engine action.
NOOP_SIMILARITY = 0.5
#: Similarity of the main engine to either side engine.
MAIN_SIDE_SIMILARITY = 0.25


def lunar_lander_similarity() -> np.ndarray:
    """The default similarity ``rho[a, a_h]`` between LunarLander's four actions (symmetric, in [0, 1])::

                  noop  left  main  right
        noop      1     0.5   0.5   0.5
        left      0.5   1     0.25  0
        main      0.5   0.25  1     0.25
        right     0.5   0     0.25  1

    Coasting is the mildest departure from any engine; the side engines push in opposite directions (0); the main
    engine shares firing with a side engine but acts along another axis (0.25).

    :return: a new ``(4, 4)`` float64 array
    """
    rho = np.eye(N_ACTIONS)
    for engine in (FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT):
        rho[NOOP, engine] = rho[engine, NOOP] = NOOP_SIMILARITY
    for side in (FIRE_LEFT, FIRE_RIGHT):
        rho[FIRE_MAIN, side] = rho[side, FIRE_MAIN] = MAIN_SIDE_SIMILARITY
    rho[FIRE_LEFT, FIRE_RIGHT] = rho[FIRE_RIGHT, FIRE_LEFT] = 0.0  # opposite engines
    return rho
