"""Default action similarities rho(a, a_h) for shared control."""

from __future__ import annotations

import numpy as np

from sb3_hrlpc.common.layout import FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT, N_ACTIONS, NOOP

#: Similarity of the no-op to every engine action.
NOOP_SIMILARITY = 0.5
#: Similarity of the main engine to either side engine.
MAIN_SIDE_SIMILARITY = 0.25


def lunar_lander_similarity() -> np.ndarray:
    """The default similarity ``rho[a, a_h]`` between LunarLander's four discrete actions.

    Actions: 0 no-op, 1 fire the left orientation engine, 2 fire the main engine, 3 fire the right orientation
    engine. The matrix is symmetric with values in [0, 1]::

                  noop  left  main  right
        noop      1     0.5   0.5   0.5
        left      0.5   1     0.25  0
        main      0.5   0.25  1     0.25
        right     0.5   0     0.25  1

    Reasoning, for a human who asked for ``a_h`` but whose action is not good enough to be taken as is:

    - Each action is most similar to itself (unit diagonal), so a near-optimal human action is kept.
    - The no-op is moderately similar (0.5) to every engine: coasting is the mildest departure from any
      single firing, and doing nothing is the natural stand-in when the human's engine is not tolerated.
    - The left and right orientation engines have mirror-image effects (opposite torque and opposite lateral
      push), so they are opposite (0): replacing one by the other would fight the human's intent.
    - The main engine shares with a side engine the fact of firing (slowing the fall, consuming fuel) but acts
      along another axis, hence partly similar (0.25), less than the no-op.

    So when a side engine is not allowed, the copilot prefers coasting, then the main engine, and takes the
    opposite side engine only when nothing else is near-optimal.

    :return: a new ``(4, 4)`` float64 array, ``rho[a, a_h]``.
    """
    rho = np.eye(N_ACTIONS)
    for engine in (FIRE_LEFT, FIRE_MAIN, FIRE_RIGHT):
        rho[NOOP, engine] = rho[engine, NOOP] = NOOP_SIMILARITY
    for side in (FIRE_LEFT, FIRE_RIGHT):
        rho[FIRE_MAIN, side] = rho[side, FIRE_MAIN] = MAIN_SIDE_SIMILARITY
    rho[FIRE_LEFT, FIRE_RIGHT] = rho[FIRE_RIGHT, FIRE_LEFT] = 0.0  # opposite engines
    return rho
