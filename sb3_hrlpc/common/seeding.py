"""The one check of a random seed, shared by the command line and the functions that hand a seed to gymnasium,
numpy or Optuna. Pure Python (no torch), so the command line's argument types can use it."""

from __future__ import annotations

import numbers
from typing import Any

#: The largest seed: gymnasium's ``reset(seed=...)`` takes any seed >= 0, but numpy's legacy ``np.random.seed``
#: (which Stable-Baselines3 and Optuna's samplers call) takes at most ``2**32 - 1``.
MAX_SEED = 2**32 - 1


def check_seed(seed: Any, name: str = "seed", allow_none: bool = True) -> int | None:
    """Return ``seed`` as an int; raise a :class:`ValueError` unless it is a whole number in ``[0, MAX_SEED]``.

    :param seed: the seed to check
    :param name: the argument's name, for the message
    :param allow_none: accept ``None`` (unseeded) and return it
    """
    if seed is None and allow_none:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{name} must be a whole number between 0 and {MAX_SEED}, got {seed!r}.")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"{name} must be a whole number between 0 and {MAX_SEED}, got {seed}.")
    return int(seed)
