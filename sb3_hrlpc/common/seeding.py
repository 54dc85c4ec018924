"""The one check of a random seed (pure Python, so the command line's argument types can use it)."""

from __future__ import annotations

import numbers
from typing import Any

#: The largest seed numpy's legacy ``np.random.seed`` (called by SB3 and Optuna) takes.
MAX_SEED = 2**32 - 1


def check_seed(seed: Any, name: str = "seed", allow_none: bool = True) -> int | None:
    """Return ``seed`` as an int; raise a :class:`ValueError` unless it is a whole number in ``[0, MAX_SEED]``.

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
