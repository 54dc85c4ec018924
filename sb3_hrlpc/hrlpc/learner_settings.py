"""Named settings of the members' learner: ``"paper"`` (HRLPC's defaults, the paper's Table 1) and ``"tuned"``.

``"tuned"``: RL Zoo's tuned QR-DQN settings for LunarLander where they measured better
(``benchmarks/results/learner.md``); the command line and the benchmarks use it unless ``--paper-settings``::

    model = HRLPC("MlpPolicy", env, constraints=family, **learner_settings("tuned"))
"""

from __future__ import annotations

import copy
from typing import Any

from stable_baselines3.common.utils import LinearSchedule

#: The settings by name; each is a dict of :class:`~sb3_hrlpc.HRLPC` keyword arguments.
LEARNER_SETTINGS: dict[str, dict[str, Any]] = {
    "paper": dict(
        learning_rate=1e-4,
        batch_size=64,
        gamma=0.99,
        target_update_interval=4,
        exploration_fraction=0.1,
        exploration_final_eps=0.05,
        n_quantiles=25,
        policy_kwargs=dict(net_arch=[128, 128]),
    ),
    "tuned": dict(
        learning_rate=LinearSchedule(1.5e-3, 0.0, 1.0),
        batch_size=64,
        gamma=0.995,
        target_update_interval=1,
        exploration_fraction=0.24,
        exploration_final_eps=0.07,
        n_quantiles=25,
        policy_kwargs=dict(net_arch=[128, 128]),
    ),
}

#: What ``hrlpc train`` and ``hrlpc demo`` use unless told ``--paper-settings``.
DEFAULT_LEARNER = "tuned"


def learner_settings(name: str = DEFAULT_LEARNER) -> dict[str, Any]:
    """A fresh copy of the named learner settings (:data:`LEARNER_SETTINGS`), as HRLPC keyword arguments.

    :param name: ``"tuned"`` (what measured best) or ``"paper"`` (the paper's Table 1)
    :raises ValueError: for another name
    """
    if name not in LEARNER_SETTINGS:
        raise ValueError(f"Unknown learner settings {name!r}; choose from {sorted(LEARNER_SETTINGS)}.")
    return copy.deepcopy(LEARNER_SETTINGS[name])


__all__ = ["DEFAULT_LEARNER", "LEARNER_SETTINGS", "learner_settings"]
